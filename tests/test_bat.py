"""The containing law bat (issue 14 item 4): strike an escaping ball back to the goal.

Closed forms: the planned strike's outgoing arc lands on the goal (restitution and the
ballistic arc, pipeline.toss's plan); the achievability test against the blade's ends and
the joint rate limit; a ball on the blade is braked by the palm law, not struck; the
containment test follows the flight of the behaviour the chain would run; a ball poked
outward off a palm is brought back to rest at the goal with perfect sensing.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline import bat
from pipeline.behaviours import behaviour_reference_into, behaviour_table
from pipeline.camera import default_stereo
from pipeline.controller import Controller, deployment_law
from pipeline.deployment import load_deployment
from pipeline.errors import DeploymentError
from pipeline.modes import PALM, TOSS
from pipeline.mirror import mirror_law_into
from pipeline.params import Deployment, Physics, Robot, SimConfig
from pipeline.safety import chain_apex
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.toss import landing_point, resting, strike_plan

ROOT = Path(__file__).resolve().parents[1]
PHYS, ROBOT, DEP = Physics(), Robot(), Deployment()
G, R, ALPHA = PHYS.gravity_mps2, PHYS.ball_radius_m, PHYS.restitution
LIMITS = np.array([ROBOT.phi_max_rad, ROBOT.theta_max_rad, ROBOT.psi_max_rad, ROBOT.joint_speed_max_radps])
TEXT = (ROOT / "fixtures/deployment_contain.json").read_text()
SPEC = load_deployment(TEXT)[0]
ROW = behaviour_table([b for b in SPEC.behaviours if b.name == "contain"])[0]
HOME = np.array([0.0, 0.0, 0.0])
ESCAPING = [np.array([0.85, 0.05, 0.5, 0.5, 0.0, 0.0]), np.array([0.5, -0.3, 0.7, -0.1, -0.4, 1.0]),
            np.array([0.45, 0.05, 0.4, -0.4, 0.1, -1.0])]


def test_the_containing_deployment_runs_a_bat_first_recorded_as_toss():
    law = deployment_law(SPEC)
    assert law.behaviour_names[0] == "contain" and not law.rule.problems
    assert law.rule.table[0]["law"] == TOSS and law.rule.table[0]["bat"] == 1 and law.rule.table[0]["contain"] == 1
    doc = json.loads(TEXT)
    del doc["behaviours"][0]["kd_radspm"]
    with pytest.raises(DeploymentError, match=r"kd_radspm' \(contain\) is missing; a bat behaviour needs"):
        load_deployment(json.dumps(doc))
    doc = json.loads(TEXT)
    doc["behaviours"][0]["apex_m"] = 0
    with pytest.raises(DeploymentError, match="expected a positive number"):
        load_deployment(json.dumps(doc))


@pytest.mark.parametrize("b", ESCAPING)
def test_the_bat_strike_sends_the_ball_onto_an_arc_that_lands_on_the_goal(b):
    target, plan = np.empty(3), np.empty(14)
    apex = bat.bat_plan(b, ROW, PHYS, ROBOT, LIMITS, 10.0, HOME, target_of(target), plan)
    assert apex in [ROW["apex_m"] * f for f in bat.APEX_FACTORS]
    strike_plan(b, target, apex, ROW["pop_mps"], G, R, ALPHA, plan)  # the strike the law then makes
    xy = np.empty(2)
    landing_point(plan[1:4], plan[7:10], target[2], G, xy)
    assert xy == pytest.approx(target[:2], abs=1e-6)
    vo, vi, n = plan[7:10], plan[4:7], plan[10:13]
    assert np.cross(vo - vi, n) == pytest.approx(np.zeros(3), abs=1e-9)  # the impulse is along the normal
    assert plan[1:4] @ n == pytest.approx(R, abs=1e-6)  # the ball touches the blade's plane through the base
    assert vo[2] == pytest.approx(math.sqrt(2 * G * apex))


def target_of(target):
    target[:] = (ROW["goal_m"][0], ROW["goal_m"][1], ROW["goal_m"][2] + R)
    return target


def test_achievable_refuses_a_contact_off_the_blade_and_a_move_faster_than_the_rate():
    target, plan = target_of(np.empty(3)), np.empty(14)
    b = np.array([0.7, 0.0, 0.6, 0.0, 0.0, 0.0])
    strike_plan(b, target, 0.25, 2.0, G, R, ALPHA, plan)
    q_near = np.array([0.0, -0.05, 0.0])
    assert bat.achievable(plan, R, 0.06, ROBOT, LIMITS, 10.0, q_near)
    far = np.array([1.2, 0.0, 0.0])  # 1.2 rad of yaw to go in the ~0.33 s to the strike
    assert not bat.achievable(plan, R, 0.06, ROBOT, LIMITS, 3.0, far)
    assert bat.achievable(plan, R, 0.06, ROBOT, LIMITS, 10.0, far)
    beyond = np.array([1.1, 0.0, 0.3, 0.0, 0.0, 0.0])  # falls beyond the blade's end
    strike_plan(beyond, target, 0.25, 2.0, G, R, ALPHA, plan)
    assert not bat.achievable(plan, R, 0.06, ROBOT, LIMITS, 10.0, HOME)


def test_a_ball_on_the_blade_is_braked_by_the_palm_law_not_struck():
    b = np.array([0.8, 0.0, R + 0.005, 0.45, 0.0, 0.1])  # sliding outward on the level blade
    assert bat.on_blade(b, HOME, R) and not bat.on_blade(b + np.array([0, 0, 0.05, 0, 0, 0]), HOME, R)
    q, qd, qp, qdp = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    behaviour_reference_into(ROW, b, DEP, PHYS, ROBOT, LIMITS, np.zeros((0, 6)), HOME, np.zeros(3), q, qd)
    mirror_law_into(PALM, b, ROW["goal_m"][0], ROW["goal_m"][1], ROW["kp_radpm"], ROW["kd_radspm"], 0.0, 0.0, 0.0,
                    0.0, PHYS, qp, qdp)
    assert q == pytest.approx(qp) and qd == pytest.approx(qdp)
    assert q[1] > 0.3  # tilted up against the outward slide


def test_a_ball_the_toss_would_pop_is_braked_not_popped():
    b = np.array([0.8, 0.0, -0.02, 2.0, 0.0, 0.1])  # below the level plane, slow vertically, fast outward
    q_now = np.array([0.0, -0.3, 0.0])  # the blade tilted outward: its normal has an outward part
    assert not bat.on_blade(b, q_now, R) and resting(b, R)  # not on the blade by the bat's test, resting by the toss's
    q, qd, qp, qdp = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    mirror_law_into(PALM, b, ROW["goal_m"][0], ROW["goal_m"][1], ROW["kp_radpm"], ROW["kd_radspm"], 0.0, 0.0, 0.0,
                    0.0, PHYS, qp, qdp)
    behaviour_reference_into(ROW, b, DEP, PHYS, ROBOT, LIMITS, np.zeros((0, 6)), q_now, np.zeros(3), q, qd)
    assert q == pytest.approx(qp) and qd == pytest.approx(qdp)  # braked by the palm law
    assert qd[1] != pytest.approx(ROW["pop_mps"] / 0.8)  # not the pop's shoulder rate


def test_the_reference_is_held_for_a_struck_ball_leaving_not_for_one_braked_on_the_blade():
    """A ball sliding on the blade whose estimate moves away from its plane by a rounding
    error was held by the ferry's test (pipeline.ferry.leaving) and the brake's reference
    froze; a struck ball leaving the blade is still held."""
    from pipeline.ferry import leaving
    W = np.zeros((16, 3))
    q = np.array([-0.34, -0.04, -0.14])  # the brake's tilted blade of the README's failure
    n = np.array(bat.blade_normal_xyz(q[0], q[1], q[2]))
    a = np.array([np.cos(q[0]), np.sin(q[0]), 0.0])  # along the arm, in the level plane
    t = np.cross(n, np.cross(a, n))
    t /= np.linalg.norm(t)
    p = 0.5 * t + R * n  # resting on the blade 0.5 m out
    sliding = np.concatenate((p, 0.3 * t + 1e-17 * n))
    assert leaving(sliding, q, ROBOT, R, W) and bat.on_blade(sliding, q, R)
    assert not bat.held(sliding, q, ROBOT, R, W)
    struck = np.concatenate((p + 0.005 * n, 0.2 * t + 2.5 * n))
    assert leaving(struck, q, ROBOT, R, W) and bat.held(struck, q, ROBOT, R, W)
    ctl = Controller.of(deployment_law(SPEC, probe="contain"))
    ctl.state["qr"][0][:] = q  # the brake's blade, the ball sliding on it
    qr = []
    for k in range(40):  # the bat braking the sliding ball: the reference moves with it (held: frozen at q)
        b = sliding.copy()
        b[:3] += sliding[3:] * k * 0.005
        st = ctl.step(k * 0.005, k * 0.005, b)
        assert st.behaviour == "contain"
        qr.append(ctl.state["qr"][0].copy())
    assert np.ptp(np.array(qr), axis=0).max() > 0.05


def normal_speed_at(b, q, qd):
    """The blade's speed along its normal at its point under ball b, at joints q moving at
    qd (pipeline.robot's normal and angular velocity; not the bat's own function)."""
    from pipeline.robot import angular_velocity, blade_normal

    n = np.asarray(blade_normal(*q))
    c = b[:3] - np.dot(n, b[:3]) * n
    return float(np.dot(n, np.cross(angular_velocity(*q, *qd), c)))


def test_the_brakes_blade_moves_at_the_ball_no_faster_than_the_cap_when_the_estimate_jumps():
    """README, "Why the bat fails", seed 2014 probe 20: a palmed ball poked at 0.52 m/s, the
    estimate re-locked from 0.1 to 1.94 m/s; the brake's palm law (k_d 0.8 on that velocity)
    swung the blade through the ball at ~8 rad/s in pitch (~5 m/s at the ball) and flung it
    off. The brake's commanded blade (each step's move and its rate) now moves at the ball
    at most BRAKE_SPEED_MPS along its normal, and still tilts against the ball's motion."""
    ctl = Controller.of(deployment_law(SPEC, probe="contain"))
    q0 = np.array([-0.07, 0.01, -0.03])  # probe 20's blade just before the jump
    ctl.state["qr"][0][:] = q0
    b = np.array([0.612, -0.064, R + 0.002, 0.02, -0.12, 0.0])
    prev, speeds = q0.copy(), []
    for k in range(120):
        if k == 20:
            b[3:] = (0.1, -1.94, -0.24)  # the re-lock's jump
        b[:3] += b[3:] * 0.001
        b[2] = max(b[2], R)
        st = ctl.step(k * 0.001, k * 0.001, b)
        assert st.behaviour == "contain" and bat.braking(b, prev, R)
        qr, qdr = ctl.state["qr"][0].copy(), ctl.state["qdr"][0].copy()
        if k > 0:
            speeds.append(abs(normal_speed_at(b, prev, (qr - prev) / 0.001)))
            speeds.append(abs(normal_speed_at(b, prev, qdr)))
        prev = qr
    assert max(speeds) <= bat.BRAKE_SPEED_MPS * (1 + 1e-9)
    assert max(speeds) > 0.5 * bat.BRAKE_SPEED_MPS  # it does move: the cap binds
    assert np.linalg.norm(prev - q0) > 0.05


def test_the_containment_test_follows_the_flight_of_the_behaviour_the_chain_would_run():
    law = deployment_law(SPEC)
    table = law.rule.table
    juggled = np.array([0.6, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert chain_apex(juggled, table, ROW["apex_m"], G) == pytest.approx(0.8)  # the juggle's set point
    palmed = np.array([0.6, 0.0, R, 0.0, 0.0, 0.0])
    assert chain_apex(palmed, table, ROW["apex_m"], G) == pytest.approx(ROW["apex_m"])  # palm's 0 is raised
    ctl = Controller.of(law)
    # 0.35 m/s outward from high above the goal: the juggle's 0.8 m flight takes it out, the bat's would not
    assert ctl.step(0.0, 0.0, np.array([0.6, 0.0, 1.0, 0.35, 0.0, 0.0])).behaviour == "contain"
    assert ctl.step(0.001, 0.001, np.array([0.6, 0.0, 1.0, 0.0, 0.0, 0.0])).behaviour != "contain"


def test_a_palmed_ball_poked_outward_is_brought_back_to_rest_at_the_goal():
    """A ball resting on the palm at the goal, poked outward along the arm and up: the
    containing deployment's bat brings it back to rest; palm alone loses it out of reach. (The
    poke was 0.5 / 0.25 m/s until session 18; with the liftoff from contact exact (6147a98)
    palm alone recovers that one, and this one, 0.8 / 0.4 m/s, shows the difference: at
    0.7 / 0.35 the same, at 1.0 / 0.5 both arms lose the ball.)"""
    cfg = dataclasses.replace(SimConfig(), frames=False)
    poke = np.array([[0.9, 0.8, 0.0, 0.4]])  # outward along the arm, the ball on the palm at the goal
    out = {}
    for name in ("contain", "default"):
        spec = load_deployment((ROOT / f"fixtures/deployment_{name}.json").read_text())[0]
        law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot)
        run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(5),
                            initial=np.array([0.6, 0.0, 0.3, 0.0, 0.0, 0.0]), perfect_sensing=True,
                            poke_schedule=poke)
        modes = concat(list(run.segments()), "modes")
        out[name] = (run.result().outcome, set(modes["behaviour"][modes["t_s"] > 0.9].tolist()))
    assert out["contain"][0] == "success" and 0 in out["contain"][1]  # the bat took over after the poke
    assert out["default"][0] == "out_of_reach"  # palm alone lets it go out of reach


def test_the_bat_is_probed_from_the_composites_handovers_and_bat_truth_scores_them_alike():
    """The bat's domain fit (pipeline.domainfit, HANDOVER_LAWS): under outward pokes the
    composite hands the bat escaping balls; every drawn episode is counted once. Its
    hand-set domain is its law's probe preset box, so the fit's probes and
    benchmarks/bat_truth.py --drawn-invocation (scoring code of its own) hand over alike, at
    an invocation drawn among those the composite starts: the same true starts and the same
    successes (reaching catch's domain). The probes are paired: the chain's success from
    each start too."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bat_truth
    from pipeline.domainfit import HANDOVER_LAWS, probe_behaviour
    from pipeline.params import PROBE_PRESETS, config_from_toml

    assert "bat" in HANDOVER_LAWS
    pre = PROBE_PRESETS["bat"]
    row = next(b for b in SPEC.behaviours if b.name == "contain")
    assert row.domain.upper() == (pre.eta_max_jpkg, pre.phi_max_m, pre.kappa_max_mps)
    path = ROOT / "fixtures/sim_outward_pokes.toml"
    cfg = dataclasses.replace(config_from_toml(path.read_text(), str(path)), frames=False)
    assert cfg.pokes.outward == 1.0 and cfg.pokes.rate_hz == 0.2
    n, seed = 10, 4
    p = probe_behaviour(SPEC, "contain", cfg, n, seed)
    assert p.n_drawn == n and len(p.success) >= 3
    assert p.chain_success is not None and len(p.chain_success) == len(p.success)
    law = deployment_law(SPEC, cfg.deployment, cfg.physics, cfg.robot)
    alone = deployment_law(SPEC, cfg.deployment, cfg.physics, cfg.robot, probe="contain")
    calib, g = default_stereo(cfg.cameras), cfg.physics.gravity_mps2
    catch = next(b for b in SPEC.behaviours if b.name == "catch")
    feats, ok, in_target = [], [], 0
    for ep in range(n):
        count = bat_truth.count_starts(cfg, calib, law, 0, seed, ep)
        if count == 0:
            continue
        t0, tr = bat_truth.probe(cfg, calib, law, alone, 0, pre.timeout_s, seed, ep,
                                 1 + int(np.random.default_rng([seed, ep, 2]).integers(count)))
        assert t0 == t0
        x0 = np.array([[np.interp(t0, tr["t_s"], tr[f][:, j]) for f in ("pos_m", "vel_mps") for j in range(3)]])
        if bat_truth.inside(bat_truth.feats(x0[:, :3], x0[:, 3:], catch.goal_m, g), catch.domain.upper())[0]:
            in_target += 1  # started in catch's domain already: the fit sets it apart (n_in_target)
            continue
        feats.append(bat_truth.feats(x0[:, :3], x0[:, 3:], row.goal_m, g)[0])
        after = tr["t_s"] >= t0
        ok.append(bool(bat_truth.inside(bat_truth.feats(tr["pos_m"][after], tr["vel_mps"][after], catch.goal_m, g),
                                        catch.domain.upper()).any()))
    assert len(feats) == len(p.success) and in_target == p.n_in_target
    assert p.n_not_handed == n - len(feats) - in_target
    assert np.allclose(np.array(feats), p.features, atol=1e-12) and ok == p.success.tolist()


def test_contain_causes_accounts_for_each_strike_by_the_laws_state_and_its_true_landing():
    """benchmarks/contain_causes.py --strikes: every blade bounce under the containing row,
    classed by the bat's branch replayed from the control log, scored by the true landing of
    the clean flight after it. With perfect sensing an escaping ball gets an achievable
    strike that lands near the goal, classed so."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import contain_causes

    cfg = dataclasses.replace(SimConfig(), frames=False)
    law = deployment_law(SPEC, cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(3), initial=ESCAPING[1].copy(),
                        perfect_sensing=True)
    segs = list(run.segments())
    recs = contain_causes.strike_records(segs, 0, law, run.result().outcome == "out_of_reach")
    assert recs and all(k in contain_causes.STRIKE_KINDS for k, _d, _f in recs)
    kind, d, fatal = recs[0]
    assert kind == "achievable" and d < 0.01 and not fatal
    bounces = concat(segs, "truth_impacts")
    assert len(recs) <= int((bounces["kind"] == 0).sum())
    # a clean flight from below the level plane (a ball centre under r at a tilted blade) is scored
    truth = np.zeros(2, dtype=concat(segs, "truth").dtype)
    truth["t_s"] = (0.0, 0.01)
    truth["pos_m"][1] = (0.5, 0.0, R - 0.002)
    truth["vel_mps"][1] = (0.3, 0.1, 2.0)
    xy = contain_causes.clean_landing(0.0, truth, np.array([0.0]), G, R)
    T = (2.0 + math.sqrt(4.0 + 2 * G * -0.002)) / G
    assert xy == pytest.approx((0.5 + 0.3 * T, 0.1 * T))
    assert contain_causes.clean_landing(0.0, truth, np.array([0.005]), G, R) is None  # an event before the sample


def test_bat_failures_scores_the_probes_as_bat_truth_and_gives_every_failure_one_cause():
    """benchmarks/bat_failures.py runs bat_truth --drawn-invocation's probes (same hand-over,
    same scoring) and puts each failure in one cause read from the truth."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bat_failures
    import bat_truth
    from pipeline.params import PROBE_PRESETS, config_from_toml

    path = ROOT / "fixtures/sim_contain.toml"
    cfg = dataclasses.replace(config_from_toml(path.read_text(), str(path)), frames=False)
    seed, eps = 2014, list(range(14))
    rows = bat_failures._run((cfg, SPEC, "contain", "catch", seed, eps, False))
    law = deployment_law(SPEC, cfg.deployment, cfg.physics, cfg.robot)
    alone = deployment_law(SPEC, cfg.deployment, cfg.physics, cfg.robot, probe="contain")
    calib, g = default_stereo(cfg.cameras), cfg.physics.gravity_mps2
    catch = next(b for b in SPEC.behaviours if b.name == "catch")
    row = next(b for b in SPEC.behaviours if b.name == "contain")
    kinds = []
    for ep, kind, c, _info in rows:
        count = bat_truth.count_starts(cfg, calib, law, 0, seed, ep)
        if count == 0:
            assert kind == "never"
            continue
        t0, tr = bat_truth.probe(cfg, calib, law, alone, 0, PROBE_PRESETS["bat"].timeout_s, seed, ep,
                                 1 + int(np.random.default_rng([seed, ep, 2]).integers(count)))
        x0 = np.array([[np.interp(t0, tr["t_s"], tr[f][:, j]) for f in ("pos_m", "vel_mps") for j in range(3)]])
        if not bat_truth.inside(bat_truth.feats(x0[:, :3], x0[:, 3:], row.goal_m, g), row.domain.upper())[0]:
            assert kind == "outside"
            continue
        after = tr["t_s"] >= t0
        ok = bool(bat_truth.inside(bat_truth.feats(tr["pos_m"][after], tr["vel_mps"][after], catch.goal_m, g),
                                   catch.domain.upper()).any())
        assert kind == ("ok" if ok else "fail")
        if kind == "fail":
            head = c.split(":")[0]
            assert head in {"poked_out", "poked_dropped", "struck_out", "struck_dropped", "slid_out", "slid_dropped",
                            "landed_out", "landed_dropped", "free_out", "free_dropped"} or \
                c.startswith(("timeout:", "other:"))
            if head.startswith("struck"):
                assert c.split(":")[1] in set(bat_failures.BRANCH.values())
        kinds.append(kind)
    assert "ok" in kinds and "fail" in kinds  # probe 12 fails (struck out)
