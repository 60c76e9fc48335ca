"""The ferry law: batting a ball over the beam from a raised blade (issue 14, the beam task).

Closed forms where there are any: the crossing strike against tangential conservation,
restitution and the ballistic arc to its target; the clearance search against the exact
paddle-box test; the safe-domain rule against a box put into the planned arc; the
simulated far-side throw with perfect sensing brought to rest without a collision.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline import ferry
from pipeline.behaviours import behaviour_table
from pipeline.camera import default_stereo
from pipeline.controller import deployment_law
from pipeline.deployment import dump_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.modes import TOSS
from pipeline.params import Physics, Robot, config_from_toml
from pipeline.safety import safety_boxes
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.toss import landing_point, strike_pose

ROOT = Path(__file__).resolve().parents[1]
PHYS, ROBOT = Physics(), Robot()
G, R, ALPHA = PHYS.gravity_mps2, PHYS.ball_radius_m, PHYS.restitution
LIMITS = np.array([ROBOT.phi_max_rad, ROBOT.theta_max_rad, ROBOT.psi_max_rad, ROBOT.joint_speed_max_radps])
CFG = dataclasses.replace(config_from_toml((ROOT / "fixtures/workspace_beam.toml").read_text(), "beam"), frames=False)
BOXES = safety_boxes(CFG.workspace.array())
SPEC = load_deployment((ROOT / "fixtures/deployment_ferry.json").read_text())[0]
ROW = behaviour_table([b for b in SPEC.behaviours if b.name == "ferry"])[0]
FAR = [np.array([0.6, 0.42, 0.8, 0.0, 0.0, -0.5]), np.array([0.55, 0.45, 1.1, 0.1, -0.1, 0.3]),
       np.array([0.66, 0.38, 0.5, -0.2, 0.1, -1.0])]


def _arm(phi, theta):
    return np.array([math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta)])


@pytest.mark.parametrize("b", FAR)
def test_the_raised_strike_keeps_the_tangential_velocity_and_lands_on_its_target(b):
    target, theta_s = np.array([0.5, -0.3, 0.02]), 0.25
    plan = np.empty(14)
    t_c = ferry.raised_strike(b, target, theta_s, G, R, ALPHA, plan)
    p, vi, vo, n, u_n = plan[1:4], plan[4:7], plan[7:10], plan[10:13], plan[13]
    assert p == pytest.approx(b[:3] + b[3:] * t_c + np.array([0, 0, -0.5 * G * t_c ** 2]), abs=1e-12)
    phi, theta, psi, _thd = strike_pose(plan, R)
    a = _arm(phi, theta)
    assert theta == pytest.approx(theta_s, abs=1e-6)       # the contact point on the arm axis at theta_s
    assert n @ a == pytest.approx(0.0, abs=1e-9)            # the normal is a blade normal there ...
    assert vo @ a == pytest.approx(vi @ a, abs=1e-9)        # ... so the velocity along the arm is kept
    assert np.cross(vo - vi, n) == pytest.approx(np.zeros(3), abs=1e-9)  # the impulse is along n
    assert vo @ n == pytest.approx((1 + ALPHA) * u_n - ALPHA * (vi @ n), abs=1e-9)  # restitution
    xy = np.empty(2)
    landing_point(p, vo, target[2], G, xy)
    assert xy == pytest.approx(target[:2], abs=1e-9)        # the arc lands on the target


def test_the_clearance_search_is_the_lowest_clear_grid_elevation_over_the_beam():
    W = np.empty((10, 3))
    phi = math.atan2(0.42, 0.6)  # the far side: the beam lies under the arm
    th = ferry.clear_elevation(phi, 0.0, 0.0, LIMITS[1], ROBOT, BOXES, W)
    assert 0.1 < th < LIMITS[1]
    assert ferry.paddle_clear(phi, th, 0.0, ROBOT, BOXES, W)
    assert not ferry.paddle_clear(phi, th - ferry.LIFT_STEP_RAD, 0.0, ROBOT, BOXES, W)
    assert ferry.clear_elevation(0.0, 0.0, 0.0, LIMITS[1], ROBOT, BOXES, W) == 0.0  # the goal side: level is clear


def test_lift_clear_raises_a_commanded_pose_in_the_beam_and_leaves_a_clear_one():
    W = np.empty((10, 3))
    q, qd = np.array([0.6, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    assert not ferry.paddle_clear(q[0], q[1], q[2], ROBOT, BOXES, W)
    assert ferry.lift_clear(q, qd, 0.03, ROBOT, LIMITS, BOXES, W)
    assert ferry.paddle_clear(q[0], q[1], q[2], ROBOT, BOXES, W) and qd[1] == 0.0
    q2 = np.array([0.0, -0.1, 0.0])
    assert not ferry.lift_clear(q2, qd, 0.03, ROBOT, LIMITS, BOXES, W) and q2[1] == -0.1


@pytest.mark.parametrize("b", FAR)
def test_a_far_side_ball_gets_the_crossing_strike_whose_arc_clears_the_beam(b):
    plan, W = np.empty(14), np.empty((10, 3))
    assert ferry.ferry_plan(b, ROW, PHYS, ROBOT, LIMITS, BOXES, plan, W) == ferry.PHASE_CROSS
    phi, theta, psi, thd = strike_pose(plan, R)
    assert abs(psi) <= LIMITS[2] and theta <= LIMITS[1]
    # the cocked blade (the ramp's start) and the strike pose clear the (inflated) beam
    assert ferry.paddle_clear(phi, theta, psi, ROBOT, BOXES, W)
    assert ferry.paddle_clear(phi, theta - thd * ROW["lead_s"], psi, ROBOT, BOXES, W)
    assert ferry.ferry_is_safe(b, ROW, PHYS, ROBOT, LIMITS, BOXES)
    # a wall standing in the planned arc makes the ferry unsafe there
    p, vo = plan[1:4], plan[7:10]
    t = 0.5 * vo[2] / G
    mid = p + vo * t + np.array([0, 0, -0.5 * G * t * t])
    wall = np.vstack([BOXES, safety_boxes(np.array([[mid[0] - 0.3, mid[1] - 0.01, mid[2] - 0.05,
                                                     mid[0] + 0.3, mid[1] + 0.01, mid[2] + 0.3]]))])
    assert not ferry.ferry_is_safe(b, ROW, PHYS, ROBOT, LIMITS, wall)


def test_a_goal_side_ball_gets_the_receive_strike_towards_the_goal():
    plan, W = np.empty(14), np.empty((10, 3))
    b = np.array([0.5, -0.05, 0.6, 0.2, 0.3, 0.0])
    assert ferry.ferry_plan(b, ROW, PHYS, ROBOT, LIMITS, BOXES, plan, W) == ferry.PHASE_RECEIVE
    xy = np.empty(2)
    landing_point(plan[1:4], plan[7:10], SPEC.task_goal.goal_m[2] + R, G, xy)
    assert xy == pytest.approx(np.array(SPEC.task_goal.goal_m[:2]), abs=1e-6)


def test_the_ferry_deployment_is_validated_and_backchained():
    law = deployment_law(SPEC, CFG.deployment, CFG.physics, CFG.robot, boxes=CFG.workspace.array())
    assert law.behaviour_names == ("palm", "catch", "juggle", "ferry") and not law.rule.problems
    assert law.rule.table[3]["law"] == TOSS and law.rule.table[3]["ferry"] == 1  # recorded as toss
    doc = json.loads((ROOT / "fixtures/deployment_ferry.json").read_text())
    del doc["behaviours"][3]["lead_s"]
    with pytest.raises(DeploymentError, match=r"behaviours\[3\]\.lead_s.*missing"):
        load_deployment(json.dumps(doc))
    doc["behaviours"][3]["lead_s"] = 0.02
    doc["behaviours"][3]["kp_radpm"] = 0.1
    with pytest.raises(DeploymentError, match="unknown for a ferry behaviour"):
        load_deployment(json.dumps(doc))


@pytest.mark.parametrize("b0", [np.array([0.6, 0.42, 0.8, 0.05, 0.0, -0.3]), np.array([0.62, 0.4, 1.0, -0.1, 0.05, 0.2])])
def test_a_ball_thrown_on_the_far_side_is_ferried_to_rest_at_the_goal_with_perfect_sensing(b0):
    law = deployment_law(SPEC, CFG.deployment, CFG.physics, CFG.robot, boxes=CFG.workspace.array())
    run = EpisodeRunner(CFG, default_stereo(CFG.cameras), law, np.random.default_rng(3), initial=b0,
                        perfect_sensing=True)
    segs = list(run.segments())
    res = run.result()
    assert res.outcome == "success", res
    used = set(concat(segs, "modes")["behaviour"].tolist())
    assert {0, 3} <= used  # the ferry took it across, palm brought it to rest
    imp = concat(segs, "truth_impacts")
    assert imp["pos_m"][0][1] > 0.3  # the first strike on the far side of the beam


FAR_READY = load_deployment((ROOT / "fixtures/deployment_ferry_far.json").read_text())[0]


def _law(spec, boxes=CFG.workspace.array()):
    return deployment_law(spec, CFG.deployment, CFG.physics, CFG.robot, boxes=boxes)


def test_a_declared_ready_pose_is_where_the_arm_waits_and_is_checked_against_limits_and_boxes():
    law = _law(FAR_READY)
    assert law.home_q_rad.tolist() == list(FAR_READY.ready_q_rad) == [0.61, 0.23, 0.0]
    assert law.new_state()["qr"][0].tolist() == [0.61, 0.23, 0.0]
    run = EpisodeRunner(CFG, default_stereo(CFG.cameras), law, np.random.default_rng(3), initial=FAR[0])
    assert run.st["q"][0].tolist() == [0.61, 0.23, 0.0]
    assert _law(SPEC).home_q_rad.tolist() == [0.0, 0.0, 0.0]  # none declared: level, pointing at the goal
    assert load_deployment(dump_deployment(FAR_READY))[0] == FAR_READY
    low = dataclasses.replace(FAR_READY, ready_q_rad=(0.61, 0.05, 0.0))  # the blade in the beam
    with pytest.raises(DeploymentError, match=r"'ready_q_rad'.*meets workspace box 0"):
        _law(low)
    assert _law(low, boxes=None).home_q_rad.tolist() == [0.61, 0.05, 0.0]  # no workspace: clear
    with pytest.raises(DeploymentError, match=r"'ready_q_rad\[1\]' \(theta\).*limit"):
        _law(dataclasses.replace(FAR_READY, ready_q_rad=(0.61, 1.0, 0.0)))
    doc = json.loads((ROOT / "fixtures/deployment_ferry_far.json").read_text())
    for bad, match in (([0.6, 0.2], r"'ready_q_rad'.*3 numbers"), ([0.6, 4.0, 0.0], r"'ready_q_rad\[1\]'"),
                       ([0.6, "x", 0.0], r"'ready_q_rad\[1\]'.*number")):
        doc["ready_q_rad"] = bad
        with pytest.raises(DeploymentError, match=match):
            load_deployment(json.dumps(doc))


def test_waiting_over_the_far_side_the_ferry_reaches_a_low_throw_that_it_drops_from_the_level_home():
    b0 = np.array([0.58, 0.417, 0.38, -0.117, -0.079, -0.183])  # falls to the raised blade ~0.2 s after the throw
    out = {}
    for name, spec in (("home", SPEC), ("ready", FAR_READY)):
        run = EpisodeRunner(CFG, default_stereo(CFG.cameras), _law(spec), np.random.default_rng([7, 2]), initial=b0)
        for _ in run.segments():
            pass
        out[name] = (run.result().outcome, run.result().n_impacts)
    assert out["home"] == ("dropped", 0)  # the observer's first estimate ~0.1 s, then the swing over the beam
    assert out["ready"][0] == "success"


def test_keep_clear_lifts_before_it_swings_and_moves_no_faster_than_the_joints():
    W, dt, vmax = np.empty((16, 3)), 1e-3, LIMITS[3]
    prev = np.array([0.113, -0.116, 0.004])  # a juggle's low blade beside the beam (clear)
    assert ferry.paddle_clear(*prev, ROBOT, BOXES, W)
    qr, qdr = np.array([0.5, -0.1, 0.0]), np.array([10.0, 0.0, 0.0])  # commanded into the beam, far side
    assert not ferry.paddle_clear(*qr, ROBOT, BOXES, W)
    assert ferry.keep_clear(qr, qdr, prev, 0.03, dt, True, ROBOT, LIMITS, BOXES, W)
    assert qr[1] == pytest.approx(prev[1] + vmax * dt)  # the blade rises at the joint limit ...
    assert qr[0] == prev[0] and qdr[0] == 0.0           # ... and the yaw waits
    rng = np.random.default_rng(14)
    moved = 0
    for _ in range(2000):
        prev = np.array([rng.uniform(-0.2, 1.0), rng.uniform(-0.2, 0.5), rng.uniform(-0.3, 0.3)])
        if not ferry.paddle_clear(*prev, ROBOT, BOXES, W):
            continue
        qr = prev + rng.normal(0.0, 0.05, 3)
        qdr = rng.normal(0.0, 5.0, 3)
        cmd = qr.copy()
        rise = bool(rng.integers(2))
        if not ferry.keep_clear(qr, qdr, prev, 0.0, dt, rise, ROBOT, LIMITS, BOXES, W):
            assert qr.tolist() == cmd.tolist()  # a clear command is left alone
            continue
        assert np.all(np.abs(qr - prev) <= vmax * dt + 1e-12)
        if not rise:
            assert qr[1] <= max(cmd[1], prev[1]) + 1e-12  # a mirror law's blade is never raised into its ball
        if qr[0] != prev[0]:
            moved += 1
            assert ferry.paddle_clear(qr[0], qr[1], qr[2], ROBOT, BOXES, W)  # it swings only where it is clear
    assert moved > 10
