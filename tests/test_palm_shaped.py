"""Palm's shaped profile (pipeline.palmshape; deployment key ``profile``: ``"shaped"``):
the profile's bounds, the simulator's ball against them, and the file's validation.

Physics (SCIENCE.md "Ball flight and impacts", pipeline.physics.contact_step): a ball in
resting contact stays on the blade while the blade's normal acceleration at it is above
-g (the blade never pulls). The passive palm's law with large gains, fed the rig's
estimate, tilts the blade under a ball resting off the goal fast enough to launch it; the
shaped profile, same gains, moves the blade at the ball within its bounds (below g) and the
ball stays in contact.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.camera import default_stereo
from pipeline.controller import deployment_law
from pipeline.deployment import (BehaviourSpec, DeploymentSpec, dump_deployment, load_deployment)
from pipeline.errors import DeploymentError
from pipeline.palmshape import SHAPE_GAIN_PS, shape_tilt
from pipeline.params import Physics, config_from_dict
from pipeline.segments import IMPACT_LIFTOFF
from pipeline.simulator import EpisodeRunner

from palm_catch_doc import palm_catch_doc  # tests/palm_catch_doc.py

PH = Physics()
R = PH.ball_radius_m
GOAL = (0.6, 0.0, 0.0)


def test_the_profile_bounds_the_rate_and_its_change_and_closes_on_a_still_target():
    rng = np.random.default_rng(5)
    b = np.array([0.7, 0.1, R, 0.0, 0.0, 0.0])
    rho = math.hypot(0.7, 0.1)
    accel, speed, dt = 3.0, 0.25, 1e-3
    a, w = accel / rho, speed / rho
    for _ in range(2000):
        q0 = rng.uniform(-0.3, 0.3, 3)
        qd0 = rng.uniform(-w, w, 3)
        q = rng.uniform(-0.3, 0.3, 3)
        qd = rng.uniform(-2.0, 2.0, 3)
        yaw = q[0]
        shape_tilt(b, q0, qd0, q, qd, dt, accel, speed, 0.35)
        assert q[0] == yaw  # the yaw is the law's
        for j in (1, 2):
            assert abs(qd[j] - qd0[j]) <= a * dt + 1e-12
            assert abs(qd[j]) <= w + 1e-12
            assert q[j] == pytest.approx(q0[j] + 0.5 * (qd0[j] + qd[j]) * dt, abs=1e-15)
    # a still target 0.1 rad away: reached without overshoot beyond the linear part's, then held
    q, qd = np.zeros(3), np.zeros(3)
    for _ in range(3000):
        t, td = np.array([0.0, 0.1, -0.1]), np.zeros(3)
        shape_tilt(b, q, qd, t, td, dt, accel, speed, 0.35)
        q, qd = t, td
    np.testing.assert_allclose(q[1:], [0.1, -0.1], atol=1e-6)
    # no faster than the bounds allow: a rest-to-rest move of 0.1 rad takes at least 2 sqrt(0.1 / a)
    q, qd, n = np.zeros(3), np.zeros(3), 0
    while abs(q[1] - 0.1) > 0.1 / 100:
        t, td = np.array([0.0, 0.1, 0.0]), np.zeros(3)
        shape_tilt(b, q, qd, t, td, dt, accel, speed, 0.35)
        q, qd = t, td
        n += 1
    assert n * dt >= max(2.0 * math.sqrt(0.1 * 0.99 / a), 0.099 / w)
    assert n * dt < 0.1 / w + w / a + 5.0 / SHAPE_GAIN_PS


def rest_off_goal(palm: BehaviourSpec, seed: int, offset_m: float = 0.12, timeout_s: float = 6.0):
    """A ball set down at rest on the level blade offset_m beyond the goal, a palm-only
    deployment, the default rig's cameras and observer (episode rng ``seed``), no pokes:
    (outcome, liftoffs, highest ball centre [m])."""
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": timeout_s}})
    law = deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(seed),
                        initial=np.array([GOAL[0] + offset_m, GOAL[1], R + 0.0005, 0.0, 0.0, 0.0]))
    truth, imps = [], []
    for seg in run.segments():
        truth.append(seg.truth)
        imps.append(seg.truth_impacts)
    truth, imps = np.concatenate(truth), np.concatenate(imps)
    return run.result().outcome, int(np.sum(imps["kind"] == IMPACT_LIFTOFF)), float(np.max(truth["pos_m"][:, 2]))


def test_the_shaped_profile_keeps_a_ball_in_contact_that_the_same_gains_launch():
    """kp 1.3, kd 0.7 (about omega 3 rad/s, zeta 0.8 on c g sin(theta)): with the passive
    palm's tilts the estimate's errors move the blade under the ball faster than it can
    follow and it leaves the blade in every one of 8 episodes (session 14: 49-66 liftoffs
    in the five that run to the timeout; the other three end out of reach after 1-2); the
    shaped profile, same gains, same episodes: never."""
    plain = BehaviourSpec("palm", "palm", GOAL, 1.3, 0.7, follow_through_tau_s=0.1, task_goal=True)
    shaped = dataclasses.replace(plain, profile="shaped")
    lifts = []
    for seed in range(8):
        _o, lift_plain, _z = rest_off_goal(plain, seed)
        _o, lift_shaped, z_shaped = rest_off_goal(shaped, seed)
        lifts.append(lift_plain)
        assert lift_plain >= 1, seed
        assert lift_shaped == 0, seed  # the blade never had to pull it: in contact throughout
        assert z_shaped < (GOAL[0] + 0.12) * math.sin(0.2) + R / math.cos(0.2) + 1e-3  # within the tilt bound's lift
    assert sum(lifts) >= 200  # the passive palm's tilts: a ball hopping, not one slip


def _doc(palm_extra=None, catch_extra=None) -> str:
    return palm_catch_doc(0.28, 0.33, palm_extra, catch_extra)


def test_the_profile_and_its_keys_are_palms_validated_and_left_out_of_a_file_at_their_defaults():
    keys = {"profile": "shaped", "blade_accel_mps2": 3.0, "blade_speed_mps": 0.25, "tilt_max_rad": 0.15,
            "kp_far_radpm": 1.2, "kd_far_radspm": 0.7, "near_m": 0.04, "near_mps": 0.08, "lateral_gain": 0.5}
    spec = load_deployment(_doc(keys))[0]
    palm = spec.behaviours[0]
    assert (palm.profile, palm.blade_accel_mps2, palm.blade_speed_mps, palm.tilt_max_rad, palm.kp_far_radpm,
            palm.kd_far_radspm, palm.near_m, palm.near_mps, palm.lateral_gain) == tuple(keys.values())
    assert load_deployment(dump_deployment(spec))[0] == spec
    bare = load_deployment(_doc({"profile": "shaped"}))[0]
    assert bare.behaviours[0].kp_far_radpm is None  # the far gains default to kp, kd
    text = dump_deployment(bare)
    assert '"profile": "shaped"' in text and "blade_" not in text and "near_" not in text
    plain = load_deployment(_doc())[0]
    assert plain.behaviours[0].profile == "pd"
    assert load_deployment(_doc({"profile": "pd"}))[0] == plain
    dumped = dump_deployment(plain)
    assert all(k not in dumped for k in keys)  # today's files dump as before
    for extra, match in (({"profile": "fast"}, r"profile' \(palm\): expected one of pd, shaped, got 'fast'"),
                         ({"profile": 1}, "profile"),
                         ({"blade_accel_mps2": 3.0}, r"blade_accel_mps2' \(palm\): only a palm with the shaped "
                                                     r"profile"),
                         ({"profile": "pd", "near_m": 0.05}, "near_m' .palm.: only a palm with the shaped"),
                         ({"profile": "shaped", "blade_accel_mps2": 9.81}, r"blade_accel_mps2': expected a number "
                                                                          r"in \[0.1, 9.0\]"),
                         ({"profile": "shaped", "blade_speed_mps": 0.0}, "blade_speed_mps"),
                         ({"profile": "shaped", "tilt_max_rad": 0.6}, "tilt_max_rad"),
                         ({"profile": "shaped", "kp_far_radpm": -1.0}, "kp_far_radpm"),
                         ({"profile": "shaped", "near_mps": "slow"}, "near_mps': expected a number"),
                         ({"profile": "shaped", "lateral_gain": 2.5}, "lateral_gain"),
                         ({"profile": "shaped", "absorb_kappa": 0.5}, r"absorb_kappa' \(palm\): a palm with the "
                                                                      r"shaped profile has no absorbing term"),
                         ({"profile": "shaped", "absorb_window_m": 0.05}, "absorb_window_m"),
                         ({"profile": "shaped", "yaw_band_m": 0.02}, r"yaw_band_m' \(palm\): a palm with the "
                                                                    r"shaped profile has its yaw follow the ball")):
        with pytest.raises(DeploymentError, match=match):
            load_deployment(_doc(extra))
    for key, v in (("profile", "shaped"), ("kp_far_radpm", 1.0)):
        with pytest.raises(DeploymentError, match=rf"{key}' \(catch\) is unknown for a catch"):
            load_deployment(_doc(catch_extra={key: v}))


def test_every_shipped_deployment_keeps_the_pd_profile():
    import glob
    import os
    here = os.path.join(os.path.dirname(__file__), "..")
    paths = sorted(glob.glob(os.path.join(here, "dpp", "defaults", "deployment_*.json"))
                   + glob.glob(os.path.join(here, "fixtures", "deployment_*.json")))
    assert paths
    for p in paths:
        with open(p, encoding="utf-8") as fh:
            text = fh.read()
        spec = load_deployment(text)[0]
        if os.path.basename(p) in SHAPED_FILES:
            continue
        assert all(b.profile == "pd" for b in spec.behaviours), p


SHAPED_FILES = {"deployment_contain_shaped.json"}  # shipped files that use the shaped profile
