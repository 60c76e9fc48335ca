"""Episode outcomes, defined once: the simulator's codes, the recording's uint32 field
(ingest.recording.channels.OUTCOME_NAMES is this tuple) and every table and report that lists them.

Codes are positions in OUTCOMES and never change (a recording stores the code): new
outcomes are appended. ``hit_obstacle``: the ball touched a workspace obstacle (which one
is reported with the episode); ``paddle_collision``: the blade or the arm link touched one.
"""

OUTCOMES = ("none", "success", "dropped", "out_of_reach", "timeout", "hit_obstacle", "paddle_collision")
NONE, SUCCESS, DROPPED, OUT_OF_REACH, TIMEOUT, HIT_OBSTACLE, PADDLE_COLLISION = range(len(OUTCOMES))
# outcomes in which the ball was lost (not merely the clock ran out)
LOSS_OUTCOMES = ("dropped", "out_of_reach", "hit_obstacle", "paddle_collision")
# outcomes that only a workspace with obstacles produces (tables show them when present)
WORKSPACE_OUTCOMES = ("hit_obstacle", "paddle_collision")
