"""The cup in the workspace and the simulated rig, and the toss law (issue 15).

Closed forms where there are any: the outcome ``placed`` at the time pipeline.receptacle.fly
gives for the same flight, the toss plan's strike against the restitution law and the
ballistic arc, and the simulated landing point of a toss against the law's aim.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from dpp.resources import default_text
from pipeline import receptacle as rc
from pipeline import toss
from pipeline.camera import default_stereo
from pipeline.controller import deployment_law
from pipeline.deployment import BehaviourSpec, DeploymentSpec, dump_deployment, load_deployment
from pipeline.errors import ConfigError, DeploymentError
from pipeline.params import SimConfig, Thresholds, config_from_dict, config_from_toml
from pipeline.segments import IMPACT_BOUNCE, concat
from pipeline.simulator import EpisodeRunner

G, R_BALL, ALPHA = 9.81, 0.02, 0.7
CUP = {"centre_m": [1.35, 0.0, -0.35], "inner_radius_m": 0.08, "wall_m": 0.005, "rim_height_m": 0.12}
CFG = config_from_dict({"frames": False, "workspace": {"cup": CUP}})
CALIB = default_stereo(CFG.cameras)
AIM = toss.aim_point(CFG.workspace.cup.array(), R_BALL)
LAUNCH = (0.8, 0.0, 0.0)


def test_the_cup_is_read_validated_and_round_trips():
    cup = CFG.workspace.cup
    assert cup.centre_m == (1.35, 0.0, -0.35) and cup.inner_radius_m == 0.08 and cup.restitution == 0.3
    assert config_from_dict(CFG.to_dict()) == CFG
    assert "workspace" not in SimConfig().to_dict()  # no cup, no boxes: the config as before
    assert CFG.workspace.cup_array().shape == (7,) and SimConfig().workspace.cup_array().shape == (0,)
    shipped = Path(__file__).resolve().parent.parent / "fixtures" / "workspace_cup.toml"
    assert config_from_toml(shipped.read_text(), str(shipped)) == CFG
    with pytest.raises(ConfigError, match=r"\[workspace.cup\]: receptacle rim_height_m"):
        config_from_dict({"workspace": {"cup": {**CUP, "rim_height_m": 0.01}}})
    with pytest.raises(ConfigError, match="workspace.cup.centre_m' is missing"):
        config_from_dict({"workspace": {"cup": {"inner_radius_m": 0.08}}})
    with pytest.raises(ConfigError, match="workspace.cup.lid"):
        config_from_dict({"workspace": {"cup": {**CUP, "lid": True}}})
    with pytest.raises(ConfigError, match="inner_radius_m: expected more than the ball radius"):
        config_from_dict({"workspace": {"cup": {**CUP, "inner_radius_m": 0.015}}})
    with pytest.raises(ConfigError, match="workspace.cup.restitution.*out of range"):
        config_from_dict({"workspace": {"cup": {**CUP, "restitution": 1.5}}})


def _episode(initial, cfg=CFG, control=Thresholds(), seed=0, perfect=False):
    """(result, truth, truth impacts) of one episode; initial None: a default throw."""
    runner = EpisodeRunner(cfg, CALIB, control, np.random.default_rng(seed), episode=np.ravel(seed)[-1],
                           initial=None if initial is None else np.asarray(initial, float), perfect_sensing=perfect)
    segs = list(runner.segments())
    return runner.result(), concat(segs, "truth"), concat(segs, "truth_impacts")


def test_a_ball_dropped_into_the_cup_is_placed_at_the_receptacles_closed_form_time():
    # out of the paddle's reach: it falls through the impact plane beside the arm (which
    # would be out_of_reach without the cup) and comes to rest on the cup floor
    p0, v0 = np.array([1.37, 0.01, 0.3]), np.array([0.0, 0.0, 0.5])
    cup = CFG.workspace.cup
    t_rest, x, y, z, *_v, at_rest, _n, first = rc.fly(p0, v0, 5.0, G, R_BALL, cup.restitution, cup.array())
    assert at_rest and first == rc.FLOOR
    res, truth, _imp = _episode([*p0, *v0])
    assert res.outcome == "placed"
    assert res.duration_s == pytest.approx(t_rest, abs=1e-6) and res.time_to_rest_s == pytest.approx(t_rest, abs=1e-6)  # contact tolerance 1e-9 m
    assert truth["pos_m"][-1] == pytest.approx([x, y, z], abs=0.05)  # the last frame before rest


def test_a_ball_beside_the_cup_is_not_placed():
    # 3 cm outside the outer wall: its flight misses the cup, so falling through the
    # impact plane out of the paddle's reach is out_of_reach, as without a cup
    p0 = np.array([1.35 + 0.08 + 0.005 + R_BALL + 0.03, 0.0, 0.3])
    assert rc.first_contact(p0, np.zeros(3), 2.0, G, R_BALL, CFG.workspace.cup.array()) < 0
    res, _truth, _imp = _episode([*p0, 0.0, 0.0, 0.0])
    assert res.outcome == "out_of_reach"


def test_without_a_cup_nothing_changes_for_the_same_throw():
    p0 = [1.37, 0.01, 0.3, 0.0, 0.0, 0.5]
    res, _t, _i = _episode(p0, cfg=config_from_dict({"frames": False}))
    assert res.outcome == "out_of_reach"


@pytest.mark.parametrize("b", [
    [0.8, 0.0, 0.3, 0.0, 0.0, 0.0],        # dropped from 0.3 m above the launch point
    [0.78, 0.02, 0.1, 0.1, -0.05, 1.5],    # rising, off the launch point
    [0.82, -0.01, 0.05, -0.1, 0.0, -2.0],  # falling fast
])
def test_the_strike_plan_meets_the_blade_plane_and_restitution_gives_the_arc_to_the_aim(b):
    b = np.array(b)
    plan = np.zeros(14)
    t_c = toss.strike_plan(b, AIM, 0.3, 2.0, G, R_BALL, ALPHA, plan)
    p_c, v_in, v_out, n, u_n = plan[1:4], plan[4:7], plan[7:10], plan[10:13], plan[13]
    assert t_c > 0
    assert p_c == pytest.approx([b[0] + b[3] * t_c, b[1] + b[4] * t_c, b[2] + b[5] * t_c - 0.5 * G * t_c ** 2])
    assert n @ p_c - R_BALL == pytest.approx(0.0, abs=1e-9)  # the ball touches the plane through the origin
    assert np.linalg.norm(n) == pytest.approx(1.0)
    after = v_in - (1 + ALPHA) * (v_in @ n - u_n) * n  # the impact law of pipeline.physics.restitute
    assert after == pytest.approx(v_out, abs=1e-9)
    land = np.zeros(2)
    t_f = toss.landing_point(p_c, v_out, AIM[2], G, land)
    assert land == pytest.approx(AIM[:2], abs=1e-9)
    assert t_f > 0 and v_out[2] == pytest.approx(math.sqrt(2 * G * 0.3))


def test_the_reference_puts_the_contact_point_on_the_arm_axis_with_the_planned_normal():
    from pipeline.robot import blade_axes

    b = np.array([0.8, 0.01, 0.3, 0.0, 0.0, 0.0])
    q, qd, plan = np.zeros(3), np.zeros(3), np.zeros(14)
    toss.toss_reference_into(b, AIM, 0.3, 0.06, 0.06, 2.0, G, R_BALL, ALPHA, plan, np.zeros(3), np.zeros(3), q, qd)
    assert plan[0] > 0.06  # far from the strike: the cocked pose, at rest
    assert qd[1] == 0.0
    phi, theta, psi, thd = toss.strike_pose(plan, R_BALL)
    assert q == pytest.approx([phi, theta - thd * 0.06, psi])
    a, _lat, n = blade_axes(phi, theta, psi)  # the pose the ramp reaches at the strike
    c = plan[1:4] - R_BALL * plan[10:13]
    assert n == pytest.approx(plan[10:13], abs=1e-9)
    assert a == pytest.approx(c / np.linalg.norm(c), abs=1e-9)


def _toss_only(apex_m=0.3, **kw):
    spec = DeploymentSpec((BehaviourSpec("toss", "toss", LAUNCH, apex_m=apex_m, target_m=tuple(AIM), task_goal=True,
                                         follow_through_tau_s=0.01, **kw),))
    return deployment_law(spec, CFG.deployment, CFG.physics, CFG.robot, probe="toss")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_toss_from_rest_lands_where_the_law_aims_with_perfect_sensing(seed):
    rng = np.random.default_rng(100 + seed)
    start = [0.8 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), R_BALL, 0.0, 0.0, 0.0]
    res, truth, imp = _episode(start, control=_toss_only(), seed=seed, perfect=True)
    strikes = imp[imp["kind"] == IMPACT_BOUNCE]
    assert len(strikes) == 1  # popped, struck once, let go
    k = int(np.searchsorted(truth["t_s"], strikes["t_s"][0] + 1e-9))
    land = np.zeros(2)
    toss.landing_point(truth["pos_m"][k], truth["vel_mps"][k], AIM[2], G, land)
    assert np.hypot(*(land - AIM[:2])) < 0.01  # the simulated landing point against the aim
    assert res.outcome == "placed"


def test_a_tossed_ball_near_the_blade_coasts_and_is_let_go_once_clear():
    from pipeline.robot import blade_normal

    # a ball just struck towards the aim: its estimate 1 cm above the blade of the current
    # reference, then 5 cm above it
    p = np.array([0.8, 0.0, R_BALL + 0.01])
    v = np.zeros(3)
    toss.arc_velocity(p, AIM, 0.3, G, v)
    b = np.array([*p, *v])
    assert toss.tossed(b, AIM, 0.06, G)
    q_now, qd_now = np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.5, 0.0])
    q, qd, plan = np.zeros(3), np.zeros(3), np.zeros(14)
    assert blade_normal(*q_now) @ b[:3] - R_BALL == pytest.approx(0.01)
    assert toss.toss_reference_into(b, AIM, 0.3, 0.06, 0.06, 2.0, G, R_BALL, ALPHA, plan, q_now, qd_now, q, qd)
    assert list(q) == list(q_now) and list(qd) == list(qd_now)  # coasting: the reference carries on
    b[2] += 0.04
    assert not toss.toss_reference_into(b, AIM, 0.3, 0.06, 0.06, 2.0, G, R_BALL, ALPHA, plan, q_now, qd_now, q, qd)
    assert q == pytest.approx([0.0, -toss.LET_GO_RAD, 0.0]) and list(qd) == [0.0, 0.0, 0.0]  # let go


def test_a_coasting_toss_carries_the_reference_on_at_its_rate():
    from pipeline.controller import Controller

    ctl = Controller.of(_toss_only())
    b = np.array([0.8, 0.0, 0.1, 0.0, 0.0, -2.0])  # falling onto the launch point: on the ramp
    ctl.step_ns(0, 0, b)
    ctl.step_ns(1_000_000, 1_000_000, b)
    qr, qdr = ctl.state["qr"][0].copy(), ctl.state["qdr"][0].copy()
    assert abs(qdr[1]) > 1.0  # the shoulder moving (here still the follow-through from the home pose)
    p = np.array([0.8, 0.0, R_BALL + 0.005])
    v = np.zeros(3)
    toss.arc_velocity(p, AIM, 0.3, G, v)  # then seen struck and on its way, 5 mm above the blade
    ctl.step_ns(2_000_000, 2_000_000, np.array([*p, *v]))
    assert ctl.state["qr"][0] == pytest.approx(qr + qdr * 1e-3, abs=1e-12)
    assert ctl.state["qdr"][0] == pytest.approx(qdr, abs=1e-12)


@pytest.mark.parametrize("n", [20])
def test_strikes_of_falling_balls_with_the_observer_give_the_planned_arc(n):
    # balls dropped from 0.4-0.9 m onto the launch point, noisy sensing: the observer's
    # blade constraint says "struck" 1-2 ms before the true impact; a blade let go then was
    # moving away at the strike (5 of these 20 left at 1.4-2.5 m/s instead of 2.8, the
    # arc's sqrt(2 g apex), before the coast)
    law, vz = _toss_only(lead_s=0.1, pop_mps=5.0, apex_m=0.4), []
    for s in range(n):
        rng = np.random.default_rng([77, s])
        start = [0.8 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.4, 0.9), 0, 0, 0]
        _res, truth, imp = _episode(start, control=law, seed=[78, s])
        t = imp["t_s"][imp["kind"] == IMPACT_BOUNCE][0]
        k = int(np.searchsorted(truth["t_s"], t))
        vz.append(truth["vel_mps"][k][2] + G * (truth["t_s"][k] - t))
    assert np.all(np.abs(np.array(vz) / math.sqrt(2 * G * 0.4) - 1.0) < 0.1), vz


def test_toss_and_place_behaviours_in_a_deployment_file():
    spec = DeploymentSpec((
        BehaviourSpec("toss", "toss", LAUNCH, apex_m=0.3, target_m=tuple(AIM), task_goal=True, pop_mps=3.0),
        BehaviourSpec("place", "place", LAUNCH, 0.2, 0.2, step_m=0.04),
    ))
    text = dump_deployment(spec)
    assert load_deployment(text)[0] == spec
    bad = text.replace('"target_m"', '"aim_m"')
    with pytest.raises(DeploymentError, match="target_m.*missing|aim_m.*unknown"):
        load_deployment(bad)
    with pytest.raises(DeploymentError, match="kappa1_kgpj.*unknown for a toss"):
        load_deployment(text.replace('"lead_s"', '"kappa1_kgpj"'))


FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"


def _cup_task_law():
    from ingest.deployment import read_deployment

    spec = read_deployment(FIXTURES / "deployment_cup.json").spec
    return spec, deployment_law(spec, CFG.deployment, CFG.physics, CFG.robot)


def test_the_cup_deployment_backchains_from_the_toss():
    spec, law = _cup_task_law()
    assert [b.name for b in law.rule.order] == ["toss", "place", "palm", "catch", "juggle"]
    assert spec.task_goal.name == "toss" and tuple(spec.task_goal.target_m) == pytest.approx(tuple(AIM))


def test_a_flight_into_the_cup_is_the_tosss_whatever_its_domain():
    from pipeline.safety import choose_safe_behaviour

    _spec, law = _cup_task_law()
    table, limits, _age, boxes = law.kernel_args()
    st = law.new_state()
    # leaving the launch point towards the aim: far outside the toss domain's kappa bound
    p = np.array([0.8, 0.0, 0.0])
    v = np.zeros(3)
    toss.arc_velocity(p, AIM, 0.4, G, v)
    b = np.array([*p, *v])
    assert toss.tossed(b, AIM, 0.06, G)
    assert choose_safe_behaviour(b, table, law.deployment, law.physics, law.robot, limits, boxes, st[0]) == 0
    b[3] += 0.3  # 0.3 m/s too fast: it would miss, and the juggle (everything else) has it
    assert not toss.tossed(b, AIM, 0.06, G)
    assert law.rule.order[choose_safe_behaviour(b, table, law.deployment, law.physics, law.robot, limits, boxes,
                                                st[0])].name == "juggle"


def test_a_keeping_toss_keeps_the_ball_it_ran_on():
    """"keep": true (the cup deployment's toss and place): when the toss ran on the step before, the
    switching rule leaves the ball with it whatever the estimate's features (here its own
    pop flight read 0.5 m/s sideways, beyond its kappa bound 0.4 m/s; not on its way into
    the cup); after a hold, after another behaviour, or without keep the domains decide (the
    juggle, which bounds nothing, has that ball). A keeping place is kept from only the
    behaviours after it: the toss still takes a ball inside its domain."""
    from pipeline.safety import choose_safe_behaviour

    spec, law = _cup_task_law()
    assert spec.task_goal.keep and {b.name for b in spec.behaviours if b.keep} == {"toss", "place"}

    def keeping(*laws):
        return deployment_law(dataclasses.replace(spec, behaviours=tuple(dataclasses.replace(b, keep=b.law in laws)
                                                                         for b in spec.behaviours)),
                              CFG.deployment, CFG.physics, CFG.robot)

    plain, toss_only = keeping(), keeping("toss")
    b = np.array([0.8, 0.0, 0.1, 0.5, 0.0, 1.5])
    assert not toss.tossed(b, AIM, 0.06, G)

    def chosen(law, before):
        table, limits, _age, boxes = law.kernel_args()
        st = law.new_state()
        st[0]["behaviour"] = [b.name for b in law.rule.order].index(before) if before else -1
        row = choose_safe_behaviour(b, table, law.deployment, law.physics, law.robot, limits, boxes, st[0])
        return law.rule.order[row].name

    assert chosen(law, "toss") == "toss"
    assert chosen(law, None) == chosen(toss_only, "place") == chosen(plain, "toss") == "juggle"
    # the shipped keeping place keeps the ball from those after it (palm, catch, juggle), not from the toss
    assert chosen(law, "place") == "place" and chosen(law, "palm") == "juggle"
    b[:] = [0.79, 0.0, 0.021, 0.05, 0.0, 0.0]  # at rest by the launch point: the toss's domain
    assert chosen(law, "place") == chosen(law, "palm") == "toss"
    with pytest.raises(DeploymentError, match=r"behaviours\[2\]\.keep' \(palm\): only a toss or a place keeps"):
        load_deployment(dump_deployment(spec).replace('"law": "palm",', '"keep": true, "law": "palm",'))
    with pytest.raises(DeploymentError, match=r"\.keep' \(toss\): a keeping behaviour cannot be safe"):
        load_deployment(dump_deployment(spec).replace('"keep": true,', '"keep": true, "safe": true,', 1))
    with pytest.raises(DeploymentError, match="keep' \\(toss\\): expected true or false"):
        load_deployment(dump_deployment(spec).replace('"keep": true', '"keep": 1'))
    assert load_deployment(dump_deployment(spec))[0] == spec


def test_default_throws_end_in_the_cup():
    # fixed seeds, noisy sensing: the composite catches, palms, places and tosses
    _spec, law = _cup_task_law()
    outcomes = [_episode(None, control=law, seed=[15, ep])[0].outcome for ep in range(6)]
    assert outcomes.count("placed") >= 5, outcomes


def test_every_mode_has_its_colour_in_the_report():
    from pipeline.modes import MODE_NAMES
    from reports.figures import MODE_COLORS

    assert len(MODE_COLORS) == len(MODE_NAMES) == len(set(MODE_COLORS))


def test_the_cup_is_recorded_in_the_run_config_and_drawn_in_the_scene(tmp_path):
    import json

    from dpp.resources import HAND_TUNED
    from ingest.recording import channels as ch
    from ingest.recording.reader import iter_decoded, read_info
    from ingest.stages.simulate import simulate_batch

    from ingest.deployment import read_deployment

    # the cup task under its deployment file, as dpp simulate --deployment runs it
    summ = simulate_batch(tmp_path / "rec", 2, 15, CFG, default_text(HAND_TUNED),
                          deployment=read_deployment(FIXTURES / "deployment_cup.json"))
    assert summ.outcomes["placed"] == 2 and summ.success_rate == 1.0  # with a cup, placed is the task's success
    cfg = CFG
    path = summ.files[0]
    assert json.loads(read_info(path).metadata[ch.METADATA_RUN]["config_json"])["workspace"]["cup"] == \
        cfg.workspace.to_dict()["cup"]
    scenes = list(iter_decoded(path, [ch.WORKSPACE_SCENE]))
    assert len(scenes) == 1
    (e,) = scenes[0].data.entities
    c = e.cylinders[0]
    cup = cfg.workspace.cup
    assert e.id == "cup" and c.size.x == pytest.approx(2 * (cup.inner_radius_m + cup.wall_m))
    assert c.pose.position.z - c.size.z / 2 == pytest.approx(cup.centre_m[2] - cup.wall_m)
    assert c.pose.position.z + c.size.z / 2 == pytest.approx(cup.centre_m[2] + cup.rim_height_m)


def test_probe_tables_run_a_keeping_behaviour_without_its_keep():
    """A probe runs one behaviour alone from its start state (pipeline.composition): its
    table carries no keep, whatever the file says, so a probe of the toss or of place is
    scored by its own law and domain-free bounds, as the fit's evidence rule assumes."""
    from pipeline.behaviours import behaviour_table

    spec, _ = _cup_task_law()
    keepers = [b for b in spec.behaviours if b.keep]
    assert {b.name for b in keepers} == {"toss", "place"}
    full = behaviour_table(list(spec.behaviours))
    assert [bool(k) for k in full["keep"]] == [b.keep for b in spec.behaviours]
    for b in keepers:
        probe = behaviour_table([b], probe=True)
        assert probe["keep"][0] == 0 and np.isinf(probe["upper"][0]).all()
