"""The controller's modes, defined once: the codes the switching rule returns (numba reads
them as constants), the recording's uint32 field (ingest.recording.channels.MODE_NAMES is this tuple)
and every table and report that names them. ``hold``: no valid estimate, the paddle holds.

Codes are positions in MODE_NAMES and never change (recordings store the code).
"""

MODE_NAMES = ("juggle", "catch", "palm", "hold")
JUGGLE, CATCH, PALM, HOLD = range(len(MODE_NAMES))
BEHAVIOURS = MODE_NAMES[:3]  # the modes that are behaviours (hold is not)

__all__ = ["BEHAVIOURS", "CATCH", "HOLD", "JUGGLE", "MODE_NAMES", "PALM"]
