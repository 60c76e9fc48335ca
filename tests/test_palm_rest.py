"""Palm's still blade near rest (pipeline.palmrest; deployment keys ``rest_m``, ``rest_mps``,
``rest_exit_m``, ``rest_exit_mps``): the latch and its hysteresis in the live controller,
the simulator running the same control step, and the file's validation.

A palm row with rest_m > 0 commands a level, still blade (elevation and roll 0, the yaw it
had when it latched, all rates 0; the follow-through fades the step to it) once the estimate
is within rest_m of the goal and slower than rest_mps, and the palm law's PD again once it is
rest_exit_m or farther, or rest_exit_mps or faster.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os

import numpy as np
import pytest

from pipeline.camera import default_stereo
from pipeline.controller import Controller, deployment_law
from pipeline.deployment import BehaviourSpec, DeploymentSpec, dump_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.palmrest import palm_yaw_band_into
from pipeline.params import Physics, config_from_dict
from pipeline.simulator import EpisodeRunner

PH = Physics()
R = PH.ball_radius_m
GOAL = (0.6, 0.0, 0.0)
PD = BehaviourSpec("palm", "palm", GOAL, 0.28, 0.33, follow_through_tau_s=0.19, follow_through_rate_radps=1.8,
                   task_goal=True)
STILL = dataclasses.replace(PD, rest_m=0.015, rest_mps=0.01, rest_exit_m=0.025, rest_exit_mps=0.05)
ROOT = os.path.join(os.path.dirname(__file__), "..")
# the shipped files with palm's still blade or yaw band: the containment rig's palm has the yaw band (README "Palm near rest")
SHIPPED_WITH = {"deployment_contain.json", "deployment_contain_nobat.json", "deployment_contain_fitted.json",
                "deployment_contain_roll.json", "deployment_contain_band_fitted.json", "deployment_contain_brake.json",
                "deployment_contain_rolling.json"}


def _controller(palm: BehaviourSpec) -> Controller:
    cfg = config_from_dict({"frames": False})
    return Controller.of(deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot))


def _hold(ctl: Controller, state, t0_ns: int, seconds: float):
    """Step ctl at 1 kHz for ``seconds`` with the same (fresh) estimate ``state``; the last output."""
    out = None
    for k in range(int(round(seconds * 1000))):
        t = t0_ns + k * 1_000_000
        out = ctl.step_ns(t, t, np.asarray(state, float))
    return out, t0_ns + int(round(seconds * 1000)) * 1_000_000


def _pd_tilts(state) -> tuple[float, float]:
    """The palm law's elevation and roll for a ball estimate (pipeline.mirror's palm, gains of PD)."""
    x, y, _z, vx, vy, _vz = state
    rho = math.hypot(x, y)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / rho ** 2
    dphi = math.atan2(y, x) - math.atan2(GOAL[1], GOAL[0])
    return PD.kp_radpm * (rho - math.hypot(*GOAL[:2])) + PD.kd_radspm * rhod, \
        PD.kp_radpm * rho * dphi + PD.kd_radspm * rho * phid


def test_the_still_blade_goes_level_near_rest_holds_its_yaw_and_lets_go_with_hysteresis():
    near = [0.61, 0.005, R, 0.0, 0.0, 0.0]   # 11 mm from the goal, at rest
    th_pd, ps_pd = _pd_tilts(near)
    assert abs(th_pd) > 2e-3 and abs(ps_pd) > 1e-3  # the PD would tilt the blade under this ball
    still, pd = _controller(STILL), _controller(PD)
    a, t = _hold(still, near, 0, 3.0)
    b, _ = _hold(pd, near, 0, 3.0)
    np.testing.assert_allclose(b.q_ref_rad[1:], [th_pd, ps_pd], atol=1e-6)  # the pd law's tilts, faded in
    assert np.all(a.q_ref_rad[1:] == 0.0) and np.all(np.abs(a.qd_ref_radps) < 1e-6)  # level, still
    assert a.q_ref_rad[0] == pytest.approx(math.atan2(near[1], near[0]), abs=1e-6)  # the yaw it latched with
    # hysteresis: 20 mm off, or 11 mm off at 20 mm/s (between the entry and the exit bounds), keep the latch ...
    yaw = math.atan2(near[1], near[0])
    for between in ([0.62, 0.0, R, 0.0, 0.0, 0.0], [0.61, 0.005, R, 0.0, 0.02, 0.0]):
        a, t = _hold(still, between, t, 1.0)
        assert np.all(a.q_ref_rad[1:] == 0.0) and a.q_ref_rad[0] == pytest.approx(yaw, abs=1e-6)
        # ... but do not take it: a fresh controller there tilts the blade (the PD)
        fresh, _ = _hold(_controller(STILL), between, 0, 2.0)
        assert np.any(np.abs(fresh.q_ref_rad[1:]) > 1e-3)
    fresh, _ = _hold(_controller(STILL), [0.62, 0.0, R, 0.0, 0.0, 0.0], 0, 3.0)
    np.testing.assert_allclose(fresh.q_ref_rad[1:], _pd_tilts([0.62, 0.0, R, 0.0, 0.0, 0.0]), atol=1e-6)
    # out at rest_exit_m: the PD again (the follow-through fades the step back in)
    far = [0.626, 0.0, R, 0.0, 0.0, 0.0]
    a, t = _hold(still, far, t, 2.0)
    np.testing.assert_allclose(a.q_ref_rad, [0.0, *_pd_tilts(far)], atol=1e-6)
    # and at rest_exit_mps (a poke's speed) from inside the latch
    _hold(still, near, t, 2.0)
    a, _ = _hold(still, [0.61, 0.005, R, 0.06, 0.0, 0.0], t + 2_000_000_000, 0.001)
    assert abs(a.qd_ref_radps[1]) > 0.0  # the first step after the exit moves the blade again


def test_another_row_running_clears_the_latch_and_a_hold_keeps_it():
    """review15a: the latch is the palm row's; when another row runs it lets go, so palm,
    taking the ball back between the entry and the exit bounds, runs its PD again instead of
    the level blade it had latched before (a hold, no row, keeps the latch)."""
    doc = json.loads(DOC_CATCH)
    doc["behaviours"][0].update({"rest_m": 0.015, "rest_mps": 0.01, "rest_exit_m": 0.025, "rest_exit_mps": 0.05,
                                 "domain": {"eta_jpkg": 1.0}})
    cfg = config_from_dict({"frames": False})
    spec = load_deployment(json.dumps(doc))[0]
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot)
    ctl = Controller.of(law)
    near, between = [0.61, 0.005, R, 0.0, 0.0, 0.0], [0.62, 0.0, R, 0.0, 0.0, 0.0]
    high = [0.6, 0.0, 0.3, 0.0, 0.0, 0.0]  # eta 2.9 J/kg above the goal: outside palm's box, catch's ball
    _o, t = _hold(ctl, near, 0, 3.0)
    palm_row = int(ctl.state[0]["behaviour"])
    assert palm_row >= 0 and int(ctl.state[0]["rest"]) == palm_row + 1  # latched
    _o, t = _hold(ctl, high, t, 0.05)
    assert int(ctl.state[0]["behaviour"]) not in (-1, palm_row) and int(ctl.state[0]["rest"]) == 0
    a, t = _hold(ctl, between, t, 3.0)
    assert int(ctl.state[0]["behaviour"]) == palm_row and int(ctl.state[0]["rest"]) == 0
    np.testing.assert_allclose(a.q_ref_rad[1:], _pd_tilts(between), atol=1e-6)  # the PD, not the level blade
    # while latched, a between-state keeps the level blade (the hysteresis): the clearing above is the row's doing
    kept = Controller.of(law)
    _o, t = _hold(kept, near, 0, 3.0)
    b, _ = _hold(kept, between, t, 3.0)
    assert int(kept.state[0]["rest"]) == palm_row + 1 and np.all(b.q_ref_rad[1:] == 0.0)


def _rest_episode(palm: BehaviourSpec, seed: int):
    """A ball set down at rest 8 mm beyond the goal and 4 mm aside, the default rig's cameras
    and observer, no pokes, a palm-only deployment: (law, result, control stream, joints)."""
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": 4.0}})
    law = deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(seed),
                        initial=np.array([GOAL[0] + 0.008, 0.004, R + 0.0005, 0.0, 0.0, 0.0]))
    segs = list(run.segments())
    return (law, run.result(), np.concatenate([s.control for s in segs]), np.concatenate([s.joints for s in segs]))


def _replay(palm: BehaviourSpec, seed: int, check) -> tuple[int, int, int]:
    """_rest_episode's loop (it must end in success), its control stream replayed through a live
    Controller of the same law and one of the PD palm. At every step ``check(output, state)``
    (the live controller's) returns whether that step counts; where the loop logged its joints
    the loop's commanded reference must equal the live controller's bit for bit.
    (counted steps, matched joint rows, matched rows whose reference is not the PD palm's)."""
    law, res, ctl, joints = _rest_episode(palm, seed)
    assert res.outcome == "success", seed
    live, pd = Controller.of(law), _controller(PD)
    at = {int(round(t * 1e9)): i for i, t in enumerate(joints["t_s"])}  # logged at the tick's end
    counted = matched = unlike_pd = 0
    for row in ctl:
        args = (int(row["t_ns"]), int(row["estimate_t_ns"]), row["state"], bool(row["valid"]))
        out, ref = live.step_ns(*args), pd.step_ns(*args)
        counted += bool(check(out, live.state[0]))
        i = at.get(int(row["t_ns"]) + 1_000_000)
        if i is not None:
            matched += 1
            np.testing.assert_array_equal(joints["q_ref_rad"][i], out.q_ref_rad)  # the loop's reference, bit for bit
            unlike_pd += bool(np.any(joints["q_ref_rad"][i] != ref.q_ref_rad))
    return counted, matched, unlike_pd


def test_the_simulator_runs_the_same_still_blade_as_the_live_controller():
    def latched(_out, st):
        if st["rest"] != 1:
            return False  # latched: the law's output is the level, still blade at the yaw it latched with
        assert st["m"][0] == st["rest_yaw"] and np.all(st["m"][1:] == 0.0) and np.all(st["md"] == 0.0)
        return True
    for seed in range(3):
        n_latched, matched, unlike_pd = _replay(STILL, seed, latched)
        assert matched > 100, seed
        assert n_latched > 100, seed  # the ball came to rest with the still blade latched (0.1 s at least)
        assert unlike_pd > 50, seed  # and the loop's reference is not the pd law's on the same estimates


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@pytest.mark.parametrize("goal_az", [0.0, 1.2, -2.0, 3.1])  # off the x axis too, and across +-pi (review15a)
def test_the_yaw_band_holds_the_goals_azimuth_near_it_and_follows_the_ball_beyond_continuously(goal_az):
    band, rng = 0.04, np.random.default_rng(3)
    gx, gy = 0.6 * math.cos(goal_az), 0.6 * math.sin(goal_az)
    for _ in range(500):
        rho, s = rng.uniform(0.4, 0.9), rng.uniform(-0.15, 0.15)   # the ball's radius and sideways arc about the goal
        ph = goal_az + s / rho
        b = np.array([rho * math.cos(ph), rho * math.sin(ph), R, *rng.uniform(-0.5, 0.5, 2), 0.0])
        q, qd = np.array([ph, 0.1, -0.1]), np.array([9.0, 1.0, 2.0])
        palm_yaw_band_into(b, gx, gy, band, q, qd)
        assert q[1:].tolist() == [0.1, -0.1] and qd[1:].tolist() == [1.0, 2.0]  # the tilts are the law's
        if abs(s) <= band:
            assert abs(_wrap(q[0] - goal_az)) < 1e-12 and qd[0] == 0.0  # the goal's azimuth, still
        else:
            assert rho * abs(_wrap(ph - q[0])) == pytest.approx(band)  # the ball stays band from the blade's axis
            assert abs(_wrap(q[0] - goal_az)) < abs(s / rho)  # between the goal's azimuth and the ball's
            # the rate: the chain rule along the estimate's motion (a finite step along it)
            h = 1e-7
            b2 = b.copy()
            b2[:2] += h * b[3:5]
            q2, qd2 = q.copy(), qd.copy()
            palm_yaw_band_into(b2, gx, gy, band, q2, qd2)
            if (abs(_wrap(math.atan2(b2[1], b2[0]) - goal_az)) * math.hypot(*b2[:2]) > band) == (abs(s) > band):
                assert _wrap(q2[0] - q[0]) / h == pytest.approx(qd[0], rel=1e-4, abs=1e-6)
    # continuous at the band's edge
    for side in (1, -1):
        qs = []
        for s in (side * (band - 1e-9), side * (band + 1e-9)):
            b = np.array([0.6 * math.cos(goal_az + s / 0.6), 0.6 * math.sin(goal_az + s / 0.6), R, 0, 0, 0])
            q, qd = np.zeros(3), np.zeros(3)
            palm_yaw_band_into(b, gx, gy, band, q, qd)
            qs.append(q[0])
        assert abs(_wrap(qs[1] - qs[0])) < 1e-8


def test_the_simulator_runs_the_same_yaw_band_as_the_live_controller():
    def held(out, st):
        if out.behaviour != "palm":
            return False
        assert st["m"][0] == 0.0 and st["md"][0] == 0.0  # 9 mm off sideways at most: in the band, the goal's yaw
        return True
    for seed in range(2):
        n_held, matched, unlike_pd = _replay(dataclasses.replace(PD, yaw_band_m=0.02), seed, held)
        assert matched > 100 and n_held > 500 and unlike_pd > 50, seed


DOC = {"format": "dpp.deployment", "version": 1,
       "behaviours": [{"name": "palm", "law": "palm", "goal_m": list(GOAL), "kp_radpm": 0.28, "kd_radspm": 0.33,
                       "task_goal": True}]}


def _doc(extra) -> str:
    d = json.loads(json.dumps(DOC))
    d["behaviours"][0].update(extra)
    return json.dumps(d)


def test_the_rest_keys_are_palms_validated_and_left_out_of_a_file_at_their_defaults():
    keys = {"rest_m": 0.012, "rest_mps": 0.008, "rest_exit_m": 0.03, "rest_exit_mps": 0.1}
    spec = load_deployment(_doc(keys))[0]
    palm = spec.behaviours[0]
    assert (palm.rest_m, palm.rest_mps, palm.rest_exit_m, palm.rest_exit_mps) == tuple(keys.values())
    assert load_deployment(dump_deployment(spec))[0] == spec
    bare = load_deployment(_doc({"rest_m": 0.015}))[0]
    text = dump_deployment(bare)
    assert '"rest_m": 0.015' in text and "rest_mps" not in text and "rest_exit" not in text
    assert (bare.behaviours[0].rest_mps, bare.behaviours[0].rest_exit_m, bare.behaviours[0].rest_exit_mps) == \
        (0.01, 0.025, 0.05)
    plain = load_deployment(_doc({}))[0]
    assert plain.behaviours[0].rest_m == 0.0 and "rest_" not in dump_deployment(plain)
    assert load_deployment(_doc({"rest_m": 0}))[0] == plain
    for extra, match in (
            ({"rest_m": 0.2}, r"rest_m': expected a number in \[0.0, 0.1\]"),
            ({"rest_m": -0.01}, "rest_m"),
            ({"rest_m": "near"}, "rest_m': expected a number"),
            ({"rest_mps": 0.01}, r"rest_mps' \(palm\): only a palm with a still blade near rest \(rest_m > 0\)"),
            ({"rest_m": 0, "rest_exit_m": 0.03}, "rest_exit_m' .palm.: only a palm with a still blade"),
            ({"rest_m": 0.015, "rest_exit_m": 0.01}, r"rest_exit_m' \(palm\): expected at least rest_m \(0.015"),
            ({"rest_m": 0.015, "rest_mps": 0.08}, r"rest_exit_mps' \(palm\): expected at least rest_mps \(0.08"),
            ({"rest_m": 0.015, "rest_mps": 0.6}, r"rest_mps': expected a number in \[0.001, 0.5\]"),
            ({"rest_m": 0.015, "rest_exit_mps": 3.0}, "rest_exit_mps': expected a number"),
            ({"rest_m": 0.015, "profile": "shaped"}, r"profile' \(palm\): a palm with a still blade near rest"),
            ({"rest_m": 0.015, "absorb_kappa": 0.3}, r"absorb_kappa' \(palm\): a palm with a still blade"),
            ({"rest_m": 0.015, "absorb_window_m": 0.05}, "absorb_window_m")):
        with pytest.raises(DeploymentError, match=match):
            load_deployment(_doc(extra))
    band = load_deployment(_doc({"yaw_band_m": 0.05}))[0]
    assert band.behaviours[0].yaw_band_m == 0.05 and load_deployment(dump_deployment(band))[0] == band
    assert "yaw_band_m" not in dump_deployment(load_deployment(_doc({"yaw_band_m": 0}))[0])
    for extra, match in (({"yaw_band_m": 0.09}, r"yaw_band_m': expected a number in \[0.0, 0.08\]"),
                         ({"yaw_band_m": -0.01}, "yaw_band_m"), ({"yaw_band_m": True}, "yaw_band_m': expected a number")):
        with pytest.raises(DeploymentError, match=match):
            load_deployment(_doc(extra))
    cat = json.loads(DOC_CATCH)
    cat["behaviours"][1]["rest_m"] = 0.015
    with pytest.raises(DeploymentError, match=r"rest_m' \(catch\) is unknown for a catch"):
        load_deployment(json.dumps(cat))
    cat["behaviours"][1].pop("rest_m")
    cat["behaviours"][1]["yaw_band_m"] = 0.03
    with pytest.raises(DeploymentError, match=r"yaw_band_m' \(catch\) is unknown for a catch"):
        load_deployment(json.dumps(cat))
    # built in code, not from a file: the table refuses what the file would
    with pytest.raises(ValueError, match="still blade near rest"):
        _controller(dataclasses.replace(STILL, absorb_kappa=0.3))


DOC_CATCH = json.dumps({**DOC, "behaviours": DOC["behaviours"] + [
    {"name": "catch", "law": "catch", "goal_m": list(GOAL), "apex_m": 0.1, "kappa1_kgpj": 0.3, "kp_radpm": 0.3,
     "kd_radspm": 0.2}]})


def test_shipped_deployments_have_the_still_blade_only_where_named():
    with_rest = set()
    for path in sorted(glob.glob(os.path.join(ROOT, "fixtures", "deployment*.json"))
                       + glob.glob(os.path.join(ROOT, "dpp", "**", "*deployment*.json"), recursive=True)):
        with open(path, encoding="utf-8") as fh:
            spec = load_deployment(fh.read())[0]
        if any(b.rest_m > 0 or b.yaw_band_m > 0 for b in spec.behaviours):
            with_rest.add(os.path.basename(path))
    assert with_rest == SHIPPED_WITH
