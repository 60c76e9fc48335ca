"""The controller's modes, defined once: the codes the switching rule returns (numba reads
them as constants), the recording's uint32 field (ingest.recording.channels.MODE_NAMES is this tuple)
and every table and report that names them. ``hold``: no valid estimate, the paddle holds;
``toss`` and ``place``: the cup task's behaviours (appended: codes never change).

Codes are positions in MODE_NAMES and never change (recordings store the code).
"""

from enum import IntEnum

MODE_NAMES = ("juggle", "catch", "palm", "hold", "toss", "place")
Mode = IntEnum("Mode", [(name.upper(), code) for code, name in enumerate(MODE_NAMES)])
Mode.__doc__ = "A controller mode; ``Mode(code)`` of a recorded code, ``Mode.PALM.name.lower()`` its name."
# plain ints as well: numba's compiled switching rule reads module-level ints as constants
JUGGLE, CATCH, PALM, HOLD, TOSS, PLACE = (int(m) for m in Mode)
BEHAVIOURS = MODE_NAMES[:3]  # the modes that are behaviours of the palm/catch/juggle composition (hold is not)
# every law a deployment's behaviour can run: those three, tossing into the cup (pipeline.toss)
# and placing (palm towards a moving goal), ferrying over an obstacle, batting an escaping ball back
# (pipeline.bat); a law's code is its recorded mode
STRIKE_LAWS = ("ferry", "bat")
LAWS = BEHAVIOURS + MODE_NAMES[4:] + STRIKE_LAWS
# the recorded mode of each law: its own code, except the strike laws ferry (pipeline.ferry) and bat
# (pipeline.bat), recorded as toss
LAW_MODES = {**{name: MODE_NAMES.index(name) for name in LAWS if name not in STRIKE_LAWS},
             **{name: TOSS for name in STRIKE_LAWS}}

__all__ = ["BEHAVIOURS", "CATCH", "HOLD", "JUGGLE", "LAWS", "LAW_MODES", "MODE_NAMES", "Mode", "PALM", "PLACE", "STRIKE_LAWS", "TOSS"]
