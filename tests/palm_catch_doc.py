"""The two-behaviour deployment document the palm option tests validate (test_palm_absorb,
test_palm_shaped): palm at the goal with the given gains, then catch; extra keys per row."""

from __future__ import annotations

import json

GOAL = (0.6, 0.0, 0.0)
CATCH = {"name": "catch", "law": "catch", "goal_m": list(GOAL), "apex_m": 0.1, "kappa1_kgpj": 0.3,
         "kp_radpm": 0.3, "kd_radspm": 0.2}


def palm_catch_doc(kp_radpm: float, kd_radspm: float, palm_extra=None, catch_extra=None) -> str:
    """The deployment file's JSON text: palm (gains kp_radpm, kd_radspm) and catch."""
    palm = {"name": "palm", "law": "palm", "goal_m": list(GOAL), "kp_radpm": kp_radpm, "kd_radspm": kd_radspm,
            "task_goal": True}
    return json.dumps({"format": "dpp.deployment", "version": 1,
                       "behaviours": [{**palm, **(palm_extra or {})}, {**CATCH, **(catch_extra or {})}]})
