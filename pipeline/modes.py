"""The controller's modes, defined once: the codes the switching rule returns (numba reads
them as constants), the recording's uint32 field (ingest.recording.channels.MODE_NAMES is this tuple)
and every table and report that names them. ``hold``: no valid estimate, the paddle holds.

Codes are positions in MODE_NAMES and never change (recordings store the code).
"""

from enum import IntEnum

MODE_NAMES = ("juggle", "catch", "palm", "hold")
Mode = IntEnum("Mode", [(name.upper(), code) for code, name in enumerate(MODE_NAMES)])
Mode.__doc__ = "A controller mode; ``Mode(code)`` of a recorded code, ``Mode.PALM.name.lower()`` its name."
# plain ints as well: numba's compiled switching rule reads module-level ints as constants
JUGGLE, CATCH, PALM, HOLD = (int(m) for m in Mode)
BEHAVIOURS = MODE_NAMES[:3]  # the modes that are behaviours (hold is not)

__all__ = ["BEHAVIOURS", "CATCH", "HOLD", "JUGGLE", "MODE_NAMES", "Mode", "PALM"]
