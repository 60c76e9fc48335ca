"""Palm's braking on the way out (pipeline.palmrest.palm_brake_into; deployment keys
``brake_kd_radspm``, ``brake_ramp_m``, ``brake_max_rad``, ``brake_gap_m``): off by default
(the table runs nothing new, a file without the keys is today's law bit for bit); on, it adds
kb w v to the elevation (radially) and the roll (sideways) only while the ball moves away from
the goal, w = min(|error| / ramp, 1), each extra tilt clipped to brake_max_rad, only for a ball
on or near the commanded blade; its rates are the chain rule along the flight model; the
keys' validation."""
from __future__ import annotations

import dataclasses
import glob
import math
import os

import numpy as np
import pytest

from pipeline.behaviours import behaviour_reference_into, behaviour_table
from pipeline.camera import default_stereo
from pipeline.controller import Controller, deployment_law
from pipeline.deployment import BehaviourSpec, DeploymentSpec, load_deployment, parse_deployment
from pipeline.errors import DeploymentError
from pipeline.mirror import PALM, goal_polar, mirror_law_polar_into
from pipeline.palmrest import palm_brake_into
from pipeline.params import Deployment, Physics, Robot, config_from_dict
from pipeline.robot import blade_normal_xyz
from pipeline.simulator import EpisodeRunner

PH = Physics()
GOAL = (0.6, 0.0, 0.0)
RHO_G, PHI_G = goal_polar(GOAL[0], GOAL[1])
PALM_ROW = BehaviourSpec("palm", "palm", GOAL, 0.28, 0.33, follow_through_tau_s=0.19, follow_through_rate_radps=1.8,
                         task_goal=True, yaw_band_m=0.02)
R = PH.ball_radius_m


def _law(b):
    q, qd = np.zeros(3), np.zeros(3)
    mirror_law_polar_into(PALM, b, RHO_G, PHI_G, 0.28, 0.33, 0.0, 0.0, -0.33, 1.0, PH, q, qd)
    return q, qd


def _on_blade(x, y, vx, vy, lift=0.0, vz=0.0):
    """A ball state resting on the palm law's commanded blade (its surface ``lift`` above it)."""
    b = np.array([x, y, 0.0, vx, vy, vz])
    for _ in range(4):  # the law's blade does not depend on z: put the ball on its plane
        q, _qd = _law(b)
        nx, ny, nz = blade_normal_xyz(*q)
        b[2] = (R + lift - nx * x - ny * y) / nz
    return b


def _brake(b, kb=0.33, ramp=0.05, mx=0.05, gap=0.02):
    q, qd = _law(b)
    q2, qd2 = q.copy(), qd.copy()
    palm_brake_into(b, RHO_G, PHI_G, kb, ramp, mx, gap, PH, q2, qd2)
    return q, qd, q2, qd2


def test_it_brakes_only_a_ball_moving_away_from_the_goal_radially():
    # outward beyond the ramp: the extra elevation is kb * rhod (clip off), the roll untouched (no sideways motion)
    b = _on_blade(0.70, 0.0, 0.10, 0.0)
    q, qd, q2, qd2 = _brake(b, mx=0.3)
    assert q2[1] - q[1] == pytest.approx(0.33 * 0.10, rel=1e-12)
    assert q2[0] == q[0] and q2[2] == q[2] and qd2[0] == qd[0] and qd2[2] == qd[2]
    # inward of the goal moving further in: braked the other way
    b = _on_blade(0.50, 0.0, -0.10, 0.0)
    q, qd, q2, qd2 = _brake(b, mx=0.3)
    assert q2[1] - q[1] == pytest.approx(-0.33 * 0.10, rel=1e-12)
    # moving back towards the goal (outside or inside it): nothing
    for b in (_on_blade(0.70, 0.0, -0.10, 0.0), _on_blade(0.50, 0.0, 0.10, 0.0)):
        q, qd, q2, qd2 = _brake(b, mx=0.3)
        assert np.array_equal(q, q2) and np.array_equal(qd, qd2)


def test_the_ramp_the_clip_and_sideways():
    # within the ramp: w = |e| / ramp
    b = _on_blade(0.62, 0.0, 0.10, 0.0)
    q, _qd, q2, _qd2 = _brake(b, mx=0.3)
    assert q2[1] - q[1] == pytest.approx(0.33 * (0.02 / 0.05) * 0.10, rel=1e-9)
    # clipped: a fast ball's extra tilt is at most brake_max_rad, its rate then 0
    b = _on_blade(0.75, 0.0, 0.40, 0.0)
    q, qd, q2, qd2 = _brake(b, mx=0.05)
    assert q2[1] - q[1] == pytest.approx(0.05, abs=1e-15) and qd2[1] == qd[1]
    # sideways away from the goal's azimuth: the roll gets kb * w * rho phid (beyond the ramp); radially still
    y = 0.08
    rho = math.hypot(0.6, y)
    vt = 0.2  # along the tangent, away from the goal's azimuth
    b = _on_blade(0.6 * RHO_G / rho, y * RHO_G / rho, -vt * y / rho, vt * 0.6 / rho)
    q, qd, q2, qd2 = _brake(b, mx=0.3)
    assert q2[2] - q[2] == pytest.approx(0.33 * vt, rel=1e-9) and q2[1] == pytest.approx(q[1], abs=1e-12)
    b[3:5] *= -1.0  # back towards it: nothing
    q, qd, q2, qd2 = _brake(b, mx=0.3)
    assert np.array_equal(q, q2) and np.array_equal(qd, qd2)


def test_only_a_ball_on_or_near_the_blade():
    for lift, vz in ((0.05, 0.0), (0.0, -1.0), (0.0, 0.8), (0.3, -2.0)):  # above the gap, falling or popped fast
        b = _on_blade(0.75, 0.05, 0.2, 0.1, lift, vz)
        q, qd, q2, qd2 = _brake(b, gap=0.02)
        assert np.array_equal(q, q2) and np.array_equal(qd, qd2), (lift, vz)
    b = _on_blade(0.75, 0.05, 0.2, 0.1, 0.01, 0.1)  # a low hop inside the gap: braked
    q, _qd, q2, _qd2 = _brake(b, gap=0.02)
    assert q2[1] > q[1] and q2[2] > q[2]


def test_the_rates_are_the_chain_rule_along_the_flight_model():
    rng = np.random.default_rng(7)
    n = 0
    for _ in range(300):
        b = _on_blade(rng.uniform(0.45, 0.8), rng.uniform(-0.12, 0.12), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
        b[5] = 0.0
        h = 1e-6
        b2 = b.copy()
        b2[:2] += h * b[3:5]   # the flight model's horizontal motion (no horizontal acceleration)
        qa, qda, q2a, qd2a = _brake(b, mx=0.3, gap=0.2)
        qb, _qdb, q2b, _qd2b = _brake(b2, mx=0.3, gap=0.2)
        da, db = q2a - qa, q2b - qb   # the brake's own terms
        if not (np.all(np.sign(da) == np.sign(db))):
            continue  # a switch between the two points
        fd = (db - da) / h
        assert qd2a[1] - qda[1] == pytest.approx(fd[1], abs=1e-5)
        assert qd2a[2] - qda[2] == pytest.approx(fd[2], abs=1e-5)
        n += int(np.any(da != 0.0))
    assert n > 100


def test_off_by_default_and_the_table_runs_it_only_when_on():
    on = dataclasses.replace(PALM_ROW, brake_kd_radspm=0.33, brake_max_rad=0.3)
    rows = behaviour_table([PALM_ROW, on])
    assert list(rows["brake_kd_radspm"]) == [0.0, 0.33]
    dep, robot = Deployment(), Robot()
    limits, boxes = np.array([math.pi, 1.5, 1.5, 3.0]), np.zeros((0, 6))
    changed = 0
    rng = np.random.default_rng(5)
    for _ in range(100):
        b = _on_blade(rng.uniform(0.45, 0.8), rng.uniform(-0.12, 0.12), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
        out = []
        for row in rows:
            q, qd = np.zeros(3), np.zeros(3)
            behaviour_reference_into(row, b, dep, PH, robot, limits, boxes, np.zeros(3), np.zeros(3), q, qd)
            out.append((q, qd))
        q0, qd0 = _law(b)
        assert out[0][0][1] == q0[1] and out[0][1][1] == qd0[1]   # off: the palm law's elevation bit for bit
        changed += int(not np.array_equal(out[0][0], out[1][0]))
        assert out[1][0][0] == out[0][0][0]                       # the yaw (its band) untouched
    assert changed > 30


def _doc(**palm):
    row = {"name": "palm", "law": "palm", "goal_m": [0.6, 0.0, 0.0], "kp_radpm": 0.28, "kd_radspm": 0.33,
           "task_goal": True, "domain": {"eta_jpkg": 1.5}, **palm}
    return {"format": "dpp.deployment", "version": 1, "behaviours": [row]}


def test_the_keys_validation_defaults_and_round_trip():
    b = parse_deployment(_doc()).behaviours[0]
    assert b.brake_kd_radspm == 0.0 and not any(k.startswith("brake") for k in b.to_dict())  # today's law
    b = parse_deployment(_doc(brake_kd_radspm=0.33, brake_max_rad=0.08, brake_gap_m=0.03, brake_ramp_m=0.04)).behaviours[0]
    d = b.to_dict()
    assert (d["brake_kd_radspm"], d["brake_max_rad"], d["brake_gap_m"], d["brake_ramp_m"]) == (0.33, 0.08, 0.03, 0.04)
    assert parse_deployment({**_doc(), "behaviours": [d]}).behaviours[0] == b
    d = parse_deployment(_doc(brake_kd_radspm=0.33, brake_max_rad=0.05)).behaviours[0].to_dict()
    assert "brake_max_rad" not in d and "brake_gap_m" not in d   # defaults are not written
    for extra, match in (({"brake_kd_radspm": -0.1}, "brake_kd_radspm"), ({"brake_kd_radspm": 2.5}, "brake_kd_radspm"),
                         ({"brake_kd_radspm": True}, "brake_kd_radspm': expected a number"),
                         ({"brake_kd_radspm": 0.3, "brake_max_rad": 0.0}, "brake_max_rad"),
                         ({"brake_kd_radspm": 0.3, "brake_gap_m": 0.5}, "brake_gap_m"),
                         ({"brake_kd_radspm": 0.3, "brake_ramp_m": 0.0}, "brake_ramp_m"),
                         ({"brake_max_rad": 0.1}, r"only a palm braking on the way out"),
                         ({"brake_kd_radspm": 0.0, "brake_gap_m": 0.03}, r"only a palm braking on the way out"),
                         ({"profile": "shaped", "brake_kd_radspm": 0.3}, "shaped")):
        with pytest.raises(DeploymentError, match=match):
            parse_deployment(_doc(**extra))
    bad = _doc(brake_kd_radspm=0.3)
    bad["behaviours"][0].update(law="catch", apex_m=0.1, kappa1_kgpj=0.3)
    with pytest.raises(DeploymentError, match="unknown for a catch"):
        parse_deployment(bad)


def test_shipped_deployments_brake_only_where_named():
    root = os.path.join(os.path.dirname(__file__), "..")
    braking = set()
    for path in sorted(glob.glob(os.path.join(root, "fixtures", "deployment*.json"))
                       + glob.glob(os.path.join(root, "dpp", "**", "*deployment*.json"), recursive=True)):
        with open(path, encoding="utf-8") as fh:
            spec = load_deployment(fh.read())[0]
        if any(b.brake_kd_radspm > 0 for b in spec.behaviours):
            braking.add(os.path.basename(path))
    assert braking == {"deployment_contain_brake.json"}


BRAKE = dataclasses.replace(PALM_ROW, brake_kd_radspm=0.5, brake_ramp_m=0.1, brake_max_rad=0.1, brake_gap_m=0.03)


def _outward_roll(palm: BehaviourSpec, seed: int):
    """A ball set down on the blade 1 cm beyond the goal rolling outward (0.35 m/s) and a little
    aside, the default rig's cameras and observer, no pokes, a palm-only deployment: (law, the
    truth's largest horizontal distance from the goal, control stream, joints)."""
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": 3.0}})
    law = deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(seed),
                        initial=np.array([GOAL[0] + 0.01, 0.0, R + 0.0005, 0.35, 0.08, 0.0]))
    segs = list(run.segments())
    pos = np.concatenate([s.truth["pos_m"] for s in segs])
    far = float(np.hypot(pos[:, 0] - GOAL[0], pos[:, 1] - GOAL[1]).max())
    return law, far, np.concatenate([s.control for s in segs]), np.concatenate([s.joints for s in segs])


def test_in_the_loop_it_brakes_the_run_out_and_the_simulator_runs_the_live_controllers_law():
    for seed in range(2):
        _law0, far0, _c, _j = _outward_roll(PALM_ROW, seed)
        law, far, ctl, joints = _outward_roll(BRAKE, seed)
        assert far < far0 - 0.005, (seed, far, far0)  # the ball runs out less far (truth: 17 -> 14, 15 -> 14 cm)
        live, plain = Controller.of(law), Controller.of(_law0)
        at = {int(round(t * 1e9)): i for i, t in enumerate(joints["t_s"])}
        matched = unlike = 0
        for row in ctl:
            args = (int(row["t_ns"]), int(row["estimate_t_ns"]), row["state"], bool(row["valid"]))
            out, ref = live.step_ns(*args), plain.step_ns(*args)
            i = at.get(int(row["t_ns"]) + 1_000_000)
            if i is not None:
                matched += 1
                np.testing.assert_array_equal(joints["q_ref_rad"][i], out.q_ref_rad)  # bit for bit
                unlike += bool(np.any(joints["q_ref_rad"][i] != ref.q_ref_rad))
        assert matched > 100 and unlike > 50, (seed, matched, unlike)
