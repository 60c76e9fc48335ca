"""Palm's roll with its own gains (pipeline.palmrest.palm_roll_into; deployment keys
``roll_kp_radpm``, ``roll_kd_radspm``): with the elevation's gains it is the palm law's roll
bit for bit, with others it is the same lateral PD with those gains; the behaviour table
runs it only when a key is given, so a file without them is today's law; the keys'
validation, defaults and refusal with the shaped profile."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.behaviours import behaviour_reference_into, behaviour_table
from pipeline.deployment import BehaviourSpec, parse_deployment
from pipeline.errors import DeploymentError
from pipeline.mirror import PALM, goal_polar, mirror_law_polar_into
from pipeline.palmrest import palm_roll_into
from pipeline.params import Deployment, Physics, Robot

PH = Physics()
GOAL = (0.6, 0.0, 0.0)
PD = BehaviourSpec("palm", "palm", GOAL, 0.28, 0.33, follow_through_tau_s=0.19, follow_through_rate_radps=1.8,
                   task_goal=True, yaw_band_m=0.02)


def _balls(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield np.array([rng.uniform(0.4, 0.9), rng.uniform(-0.2, 0.2), rng.uniform(0.0, 0.05),
                        rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])


def _mirror(b, kp: float, kd: float, goal=GOAL):
    q, qd = np.zeros(3), np.zeros(3)
    rho_g, phi_g = goal_polar(goal[0], goal[1])
    mirror_law_polar_into(PALM, b, rho_g, phi_g, kp, kd, 0.0, 0.0, -0.33, 1.0, PH, q, qd)
    return q, qd


@pytest.mark.parametrize("goal", [GOAL, (0.55, 0.12, 0.0)])
def test_with_the_elevations_gains_it_is_the_palm_laws_roll_and_else_the_same_pd(goal):
    _rho_g, phi_g = goal_polar(goal[0], goal[1])
    for b in _balls(200, 3):
        q, qd = _mirror(b, 0.28, 0.33, goal)
        q2, qd2 = q.copy(), qd.copy()
        palm_roll_into(b, phi_g, 0.28, 0.33, q2, qd2)
        assert q2[2] == q[2] and qd2[2] == qd[2]             # bit for bit
        assert q2[0] == q[0] and q2[1] == q[1] and qd2[0] == qd[0] and qd2[1] == qd[1]   # yaw, elevation untouched
        # another pair of gains: the law's lateral PD is linear in (kp, kd)
        qa, qda = _mirror(b, 1.0, 0.0, goal)
        qb, qdb = _mirror(b, 0.0, 1.0, goal)
        palm_roll_into(b, phi_g, 0.9, 0.55, q2, qd2)
        assert q2[2] == pytest.approx(0.9 * qa[2] + 0.55 * qb[2], abs=1e-12)
        assert qd2[2] == pytest.approx(0.9 * qda[2] + 0.55 * qdb[2], abs=1e-12)


def test_the_table_runs_it_only_with_a_key_and_the_reference_follows():
    rows = behaviour_table([PD, dataclasses.replace(PD, roll_kp_radpm=0.28, roll_kd_radspm=0.33),
                            dataclasses.replace(PD, roll_kp_radpm=0.9), dataclasses.replace(PD, roll_kd_radspm=0.6)])
    assert list(rows["roll"]) == [0, 1, 1, 1]
    assert rows["roll_kp_radpm"][2] == 0.9 and rows["roll_kd_radspm"][2] == 0.33   # the other: the elevation's
    assert rows["roll_kp_radpm"][3] == 0.28 and rows["roll_kd_radspm"][3] == 0.6
    dep, robot = Deployment(), Robot()
    limits, boxes = np.array([math.pi, 1.5, 1.5, 3.0]), np.zeros((0, 6))
    for b in _balls(50, 4):
        out = []
        for row in rows:
            q, qd = np.zeros(3), np.zeros(3)
            behaviour_reference_into(row, b, dep, PH, robot, limits, boxes, np.zeros(3), np.zeros(3), q, qd)
            out.append((q, qd))
        assert np.array_equal(out[1][0], out[0][0]) and np.array_equal(out[1][1], out[0][1])  # same gains: same law
        assert out[2][0][2] != out[0][0][2] and out[2][0][1] == out[0][0][1]   # only the roll changes
        assert out[2][0][0] == out[0][0][0]                                    # the yaw band's yaw untouched


def _doc(**palm):
    row = {"name": "palm", "law": "palm", "goal_m": [0.6, 0.0, 0.0], "kp_radpm": 0.28, "kd_radspm": 0.33,
           "task_goal": True, "domain": {"eta_jpkg": 1.5}, **palm}
    return {"format": "dpp.deployment", "version": 1, "behaviours": [row]}


def test_the_keys_validation_defaults_and_the_shaped_profile():
    spec = parse_deployment(_doc())
    assert spec.behaviours[0].roll_kp_radpm is None and spec.behaviours[0].roll_kd_radspm is None
    assert "roll_kp_radpm" not in spec.behaviours[0].to_dict()            # a file without them is today's law
    spec = parse_deployment(_doc(roll_kp_radpm=0.7, roll_kd_radspm=0.5))
    d = spec.behaviours[0].to_dict()
    assert d["roll_kp_radpm"] == 0.7 and d["roll_kd_radspm"] == 0.5       # round trip
    with pytest.raises(DeploymentError, match="roll_kp_radpm"):
        parse_deployment(_doc(roll_kp_radpm=-0.1))
    with pytest.raises(DeploymentError, match="roll_kd_radspm"):
        parse_deployment(_doc(roll_kd_radspm=101.0))
    with pytest.raises(DeploymentError, match="shaped"):
        parse_deployment(_doc(profile="shaped", roll_kp_radpm=0.7))
    bad = _doc(roll_kp_radpm=0.7)
    bad["behaviours"][0]["law"] = "catch"
    bad["behaviours"][0].update(apex_m=0.1, kappa1_kgpj=0.3)
    with pytest.raises(DeploymentError, match="unknown for a catch"):
        parse_deployment(bad)
