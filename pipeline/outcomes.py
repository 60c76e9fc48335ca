"""Episode outcomes, defined once: the simulator's codes, the recording's uint32 field
(ingest.recording.channels.OUTCOME_NAMES is this tuple) and every table and report that lists them.

Codes are positions in OUTCOMES and never change (a recording stores the code): new
outcomes are appended. ``hit_obstacle``: the ball touched a workspace obstacle (which one
is reported with the episode); ``paddle_collision``: the blade or the arm link touched one;
``placed``: the ball came to rest in the workspace's cup (the place task's goal; with a
cup, the ball at rest on the paddle is not a success).
"""
from enum import IntEnum

OUTCOMES = ("none", "success", "dropped", "out_of_reach", "timeout", "hit_obstacle", "paddle_collision", "placed")
Outcome = IntEnum("Outcome", [(name.upper(), code) for code, name in enumerate(OUTCOMES)])
Outcome.__doc__ = "An episode outcome; ``Outcome(code)`` of a recorded code, ``Outcome.SUCCESS.name.lower()`` its name."
# plain ints as well: the compiled simulator loop reads module-level ints as constants
NONE, SUCCESS, DROPPED, OUT_OF_REACH, TIMEOUT, HIT_OBSTACLE, PADDLE_COLLISION, PLACED = (int(o) for o in Outcome)
# outcomes in which the ball was lost (not merely the clock ran out)
LOSS_OUTCOMES = ("dropped", "out_of_reach", "hit_obstacle", "paddle_collision")
# outcomes that only a workspace with obstacles produces (tables show them when present)
WORKSPACE_OUTCOMES = ("hit_obstacle", "paddle_collision")
# the outcome only a workspace with a cup produces, the place task's success
CUP_OUTCOMES = ("placed",)
TASK_SUCCESSES = ("success", "placed")


def task_outcome(has_cup: bool) -> str:
    """The outcome that is the task done: placed with a cup in the workspace, else success."""
    return "placed" if has_cup else "success"
