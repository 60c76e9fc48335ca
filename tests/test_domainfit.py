"""Per-behaviour domain fits from probe runs (pipeline.domainfit)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.deployment import BehaviourSpec, default_deployment
from pipeline.domainfit import chain_floor, check_domain, domain_shape, fit_behaviour, probe_behaviour
from pipeline.fit import FitConfig, FitError
from pipeline.params import SimConfig, Thresholds

CFG = SimConfig(frames=False)
SPEC = default_deployment(Thresholds())


def test_palm_probes_start_about_the_own_goal_and_fit_with_the_evidence_rules():
    p = probe_behaviour(SPEC, "palm", CFG, 160, 5)
    assert p.n_drawn == 160 and p.n_unsafe == 0 and len(p.success) == 160 - p.n_lockon_lost - p.n_never_ran
    # the evidence is the truth at the first invocation, after the ~0.1 s lock-on: energy
    # is kept in flight, phi moves by at most kappa_max x the lock-on
    assert np.all(p.features[:, 0] <= 10.0 + 1e-6) and np.all(p.features[:, 1] <= 0.12 + 0.4 * 0.2)
    assert 0.6 < p.success.mean() < 1.0  # palm alone fails on some energetic starts
    box, fit = fit_behaviour(p, domain_shape(SPEC, "palm"), FitConfig(target=0.8, min_evidence=30, min_shell=10))
    assert box.phi_m == math.inf and fit.lcb >= 0.8 and fit.lcb_shell >= 0.8 and fit.n >= 30
    k, n, (lo, hi) = check_domain(p, box)
    assert n == fit.n and k == fit.successes and lo <= k / n <= hi
    with pytest.raises(FitError, match="no palm domain reaches the target"):
        fit_behaviour(p, ("eta_jpkg",), FitConfig(target=0.999))


def test_success_is_reaching_the_handover_domain_about_its_goal():
    """A juggle whose goal is moved 5 cm off: its evidence is about its own goal and its
    success is reaching catch's domain about catch's goal."""
    far = BehaviourSpec("juggle", "juggle", (0.6, 0.05, 0.0), 0.08, 0.06, 0.8, 0.05)
    spec = dataclasses.replace(SPEC, behaviours=SPEC.behaviours[:2] + (far,))
    p = probe_behaviour(spec, "juggle", CFG, 12, 3)
    assert np.all(p.features[:, 1] <= 0.3 + 0.6 * 0.2)  # the juggle preset's phi range about (0.6, 0.05), moved during the lock-on
    assert p.success.any()
    assert domain_shape(spec, "juggle") == () and domain_shape(spec, "catch") == ("eta_jpkg", "phi_m", "kappa_mps")
    with pytest.raises(FitError, match="not supported"):
        fit_behaviour(p, ("phi_m",))


def _cup():
    from ingest.deployment import read_deployment
    from pipeline.params import config_from_toml
    from pathlib import Path

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    cfg = config_from_toml((fx / "workspace_cup.toml").read_text(), "workspace_cup.toml")
    return read_deployment(fx / "deployment_cup.json").spec, dataclasses.replace(cfg, frames=False)


def test_the_chain_floor_is_the_goal_handed_over_in_the_receivers_features():
    from pipeline.featuresets import GOAL_TOL

    spec, cfg = _cup()
    g, r = cfg.physics.gravity_mps2, cfg.physics.ball_radius_m
    # palm (goal 0.6 m, at rest) and catch (goal orbit 0.1 m high there) hand over to place
    # (goal 0.8 m): 0.2 m off, eta of catch's orbit top
    assert chain_floor(spec, "place", cfg) == pytest.approx((g * (0.1 + r) + GOAL_TOL[0], 0.2 + GOAL_TOL[1],
                                                             GOAL_TOL[2]))
    assert chain_floor(spec, "toss", cfg) == pytest.approx((g * r + GOAL_TOL[0], GOAL_TOL[1], GOAL_TOL[2]))
    assert chain_floor(spec, "juggle", cfg) == (0.0, 0.0, 0.0)  # nothing hands over to juggle
    p = probe_behaviour(SPEC, "palm", CFG, 160, 5)
    box, _fit = fit_behaviour(p, ("eta_jpkg",), FitConfig(target=0.8, min_evidence=30, min_shell=10))
    with pytest.raises(FitError, match="does not contain the goal handed to it"):
        fit_behaviour(p, ("eta_jpkg",), FitConfig(target=0.8, min_evidence=30, min_shell=10),
                      above=(box.eta_jpkg + 1.0, 0.0, 0.0))


def test_toss_probes_count_every_episode_and_succeed_when_placed():

    spec, cfg = _cup()
    from pipeline.domainfit import probed_box

    p = probe_behaviour(spec, "toss", cfg, 12, 2)
    assert p.n_drawn == 12 and p.n_in_target == 0  # the task goal has no handover domain
    assert p.probed == probed_box(spec, "toss") == (18.0, 0.08, 0.6)  # a fit of it is capped at that box
    assert p.success.any() and len(p.success) == 12 - p.n_lockon_lost - p.n_never_ran - p.n_not_handed
    # handed over in the toss preset's box about the launch point by the estimate: the
    # truth there lies within the estimate's error (a few cm on a falling ball) of it
    assert np.all((p.features < [18.0, 0.08 + 0.05, 0.6 + 0.1]).all(axis=1))
    with pytest.raises(FitError, match="the toss domain"):  # refused in the behaviour's own name
        fit_behaviour(p, domain_shape(spec, "toss"), FitConfig(target=0.9))
    q = probe_behaviour(spec, "place", cfg, 12, 2)
    assert q.n_drawn == 12 and len(q.success) >= 6
    assert q.probed == (3.0, 0.35, 0.5) and probe_behaviour(spec, "palm", cfg, 1, 2).probed == (math.inf,) * 3
    assert q.success.mean() >= 0.9  # place carries what the composite hands it to the launch point
    assert np.all((q.features < [3.0 + 6.0, 0.35 + 0.05, 0.5 + 0.1]).all(axis=1))  # about place's preset box


def test_handover_probes_start_where_the_composite_hands_the_ball_over():
    """Place's handover probes: the evidence of probe i is the true state where the
    composite (place's domain widened to its probe preset), on default throw i, first runs
    place: the same as in that composite episode run on its own, without the hand-over."""
    from pipeline.camera import default_stereo
    from pipeline.domainfit import _features, handover_law
    from pipeline.params import PROBE_PRESETS
    from pipeline.simulator import EpisodeRunner

    spec, cfg = _cup()
    law, index = handover_law(spec, "place", cfg)
    assert law.rule.order[index].name == "place"
    pre = PROBE_PRESETS["place"]
    assert law.rule.order[index].domain.upper() == (pre.eta_max_jpkg, pre.phi_max_m, pre.kappa_max_mps)
    p = probe_behaviour(spec, "place", cfg, 4, 6)
    assert p.n_drawn == 4 and p.n_lockon_lost == p.n_never_ran == p.n_unsafe == 0
    calib, g, goal = default_stereo(cfg.cameras), cfg.physics.gravity_mps2, (0.8, 0.0, 0.0)
    expected = []
    for ep in range(4):  # each composite episode, run to its end as it is
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([6, ep]), episode=ep)
        segs = list(run.segments())
        modes = np.concatenate([s.modes for s in segs])
        truth = np.concatenate([s.truth for s in segs])
        mine = modes[modes["behaviour"] == index]
        if len(mine) == 0:
            continue
        t0 = mine["t_s"][0]
        x0 = np.array([np.interp(t0, truth["t_s"], c) for c in np.hstack((truth["pos_m"], truth["vel_mps"])).T])
        expected.append(_features(x0[None, :3], x0[None, 3:], goal, g)[0])
        assert mine["eta_jpkg"][0] < pre.eta_max_jpkg and mine["phi_m"][0] < pre.phi_max_m  # handed over in the box
    assert len(expected) == len(p.success) + p.n_in_target >= 3 and p.n_not_handed == 4 - len(expected)
    assert p.n_in_target == 0  # these four seeds: every handed-over state is evidence, so all are compared
    assert np.allclose(p.features, np.array(expected), atol=1e-12)


def test_hand_to_runs_the_new_law_alone_until_its_timeout():
    """EpisodeRunner.hand_to: after the hand-over only the probe law's row runs (a probe
    table has one), and the episode ends by the given timeout at the latest."""
    from pipeline.camera import default_stereo
    from pipeline.controller import deployment_law
    from pipeline.domainfit import hand_over, handover_law
    from pipeline.features import HOLD
    from pipeline.simulator import EpisodeRunner

    spec, cfg = _cup()
    law, index = handover_law(spec, "place", cfg)
    alone = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe="place", boxes=cfg.workspace.array())
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng([6, 0]), episode=0)
    segs, t0 = hand_over(run, index, alone, 0.5)
    assert t0 == t0
    modes = np.concatenate([s.modes for s in segs])
    later = modes[modes["t_s"] > t0 + 0.011]  # after the stretch in which it was handed over
    assert len(later) and set(later["behaviour"]) <= {0, -1}
    assert set(later["mode"]) <= {int(alone.rule.table[0]["law"]), HOLD}
    assert run.result().duration_s <= t0 + 0.01 + 0.5 + 1e-9


def test_the_shipped_fitted_cup_deployment_carries_fits_that_pass_above_the_chain():
    """dpp/defaults/deployment_cup_fitted.json (bench_domainfit --out): every bounded
    behaviour fitted, its evidence passing the target inside and in the shell with the
    one-sided Wilson bound it records, its fresh probes at the target, and each domain above
    the goals handed to it; the laws and set points are the hand-tuned cup deployment's."""
    import json
    from pathlib import Path

    from ingest.deployment import read_deployment

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    doc = json.loads((fx / "deployment_cup_fitted.json").read_text())
    fitted = read_deployment(fx / "deployment_cup_fitted.json").spec
    spec, cfg = _cup()
    ev = doc["evidence"]
    assert set(ev) == {"toss", "place", "palm", "catch"}  # juggle is unbounded
    _check_fitted(fitted, spec, ev, cfg)
    from pipeline.domainfit import probed_box

    for name in ("toss", "place"):  # capped at the box they were probed in (domainfit.CAPPED_LAWS)
        box = next(b for b in fitted.behaviours if b.name == name).domain
        assert all(u <= c for u, c in zip(box.upper(), probed_box(spec, name)))


def _check_fitted(fitted, spec, ev, cfg):
    """Only the domains differ from the hand-set file; each fitted one's evidence passes the
    target inside and in the shell with the one-sided Wilson bound it records, its fresh
    probes reach the target, and it lies above the goals handed to it in the fitted chain."""
    from pipeline.fitbase import wilson_lower

    for b in fitted.behaviours:
        hand = next(h for h in spec.behaviours if h.name == b.name)
        assert dataclasses.replace(b, domain=hand.domain) == hand  # only the domains differ
        if b.name not in ev:
            assert b.domain == hand.domain
            continue
        e = ev[b.name]
        for k, n, lcb in ((e["successes"], e["n"], e["lcb"]), (e["successes_shell"], e["n_shell"], e["lcb_shell"])):
            assert lcb == pytest.approx(float(wilson_lower(np.array([k]), np.array([n]), 0.95)[0]))
            assert lcb >= 0.9
        assert e["fresh_successes"] >= 0.9 * e["fresh_inside"] > 0
        floor = chain_floor(fitted, b.name, cfg)
        assert all(u > f for u, f in zip(b.domain.upper(), floor))


def _far():
    from ingest.deployment import read_deployment
    from pipeline.params import config_from_toml
    from pathlib import Path

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    cfg = config_from_toml((fx / "workspace_beam.toml").read_text(), "workspace_beam.toml")
    return read_deployment(fx / "deployment_ferry_far.json").spec, dataclasses.replace(cfg, frames=False)


def test_a_throw_disc_about_a_centre_is_the_goal_disc_moved():
    """simulator.draw_throw about another centre (bench_workspace's throws): the same draws,
    moved by the centre's offset; the radius scales the disc."""
    from pipeline.simulator import draw_throw

    home = draw_throw(CFG, np.random.default_rng([3, 1, 1]))
    far = draw_throw(CFG, np.random.default_rng([3, 1, 1]), (0.6, 0.42))
    assert np.allclose(far - home, [0.0, 0.42, 0, 0, 0, 0], atol=1e-15)
    small = draw_throw(CFG, np.random.default_rng([3, 1, 1]), (0.6, 0.42), 0.06)
    assert np.allclose(small[2:], home[2:]) and math.hypot(small[0] - 0.6, small[1] - 0.42) <= 0.06


def test_the_ferry_is_probed_from_the_far_side_throws_it_is_handed():
    """handover=True with a throw disc: the ferry (the chain's first behaviour) is handed
    every far-side throw; its evidence is the truth at its first invocation, about its goal
    (0.6, 0): 0.42 +- 0.06 m away, moved by at most the throws' 0.3 m/s over the lock-on."""
    spec, cfg = _far()
    p = probe_behaviour(spec, "ferry", cfg, 6, 1, True, (0.6, 0.42, 0.06))
    assert p.n_drawn == 6 and p.n_unsafe == 0 and p.n_not_handed + len(p.success) == 6 and len(p.success) >= 5
    assert np.all(np.abs(p.features[:, 1] - 0.42) <= 0.06 + 0.3 * 0.2)
    assert domain_shape(spec, "ferry") == ("eta_jpkg",)


def test_the_shipped_fitted_far_side_deployment_carries_fits_that_pass_above_the_chain():
    """dpp/defaults/deployment_ferry_far_fitted.json (bench_domainfit --handover all --centre
    0.6 0.42 --radius 0.06 --out): the fitted behaviours' evidence passes the target inside
    and in the shell with the lower bound it records, their fresh probes reach it, each
    domain lies above the goals handed to it; the rest of the file is the hand-set one."""
    import json
    from pathlib import Path

    from ingest.deployment import read_deployment

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    doc = json.loads((fx / "deployment_ferry_far_fitted.json").read_text())
    fitted = read_deployment(fx / "deployment_ferry_far_fitted.json").spec
    spec, cfg = _far()
    assert fitted.ready_q_rad == spec.ready_q_rad
    ev = doc["evidence"]
    assert set(ev) == {"palm", "ferry"}  # catch and juggle found no valid box (README)
    _check_fitted(fitted, spec, ev, cfg)


def test_the_shipped_fitted_two_behaviour_far_side_deployment_carries_fits_that_pass_above_the_chain():
    """dpp/defaults/deployment_ferry_palm_fitted.json (the same bench_domainfit command on
    deployment_ferry_palm.json): both behaviours fitted and passing, palm above the ferry's goal."""
    import json
    from pathlib import Path

    from ingest.deployment import read_deployment

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    doc = json.loads((fx / "deployment_ferry_palm_fitted.json").read_text())
    fitted = read_deployment(fx / "deployment_ferry_palm_fitted.json").spec
    spec = read_deployment(fx / "deployment_ferry_palm.json").spec
    assert set(doc["evidence"]) == {"palm", "ferry"} == set(spec.names())
    _check_fitted(fitted, spec, doc["evidence"], _far()[1])


def test_place_is_fitted_after_the_toss_and_nothing_else_waits():
    """fitted_first: the cup's place (capped) hands over to the toss (capped), so it is probed
    in the deployment with the toss's fitted domain; nothing else waits for another's fit."""
    from pipeline.domainfit import fitted_first

    spec, cfg = _cup()
    assert fitted_first(spec, cfg, {"toss", "place", "palm", "catch"}) == {"place": "toss"}
    assert fitted_first(spec, cfg, {"place", "palm", "catch"}) == {}  # the toss is not fitted: its own domain
    assert fitted_first(SPEC, CFG, set(SPEC.names())) == {}  # the default deployment: no capped law


def test_fit_behaviour_caps_a_handover_probed_box_in_every_feature_at_the_box_it_was_probed_in():
    """fit_behaviour passes ``probes.probed`` (eta, phi, kappa) to the fits in their own
    orders: probes that succeed everywhere in a wide box fit past the cap when unbounded and
    stay inside it, feature by feature, when capped. The cap's three values differ in
    scale, so a cap passed in the wrong order binds the wrong feature and fails here."""
    from pipeline.domainfit import BehaviourProbes

    rng = np.random.default_rng(15)
    n = 4000
    feats = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 0.4, n), rng.uniform(0, 2.0, n)))
    cap = (6.0, 0.15, 0.9)  # eta [J/kg], phi [m], kappa [m/s]
    free = BehaviourProbes("toss", feats, np.ones(n, dtype=bool), 0)
    capped = dataclasses.replace(free, probed=cap)
    cfg = FitConfig(target=0.9)
    for shape, dims in ((("eta_jpkg", "phi_m", "kappa_mps"), range(3)), (("eta_jpkg",), range(1))):
        wide, _ = fit_behaviour(free, shape, cfg)
        box, _ = fit_behaviour(capped, shape, cfg)
        for i in dims:
            assert wide.upper()[i] > cap[i], (shape, i, wide.upper())  # the cap binds in every feature
            assert box.upper()[i] <= cap[i], (shape, i, box.upper())
            assert box.upper()[i] > 0.5 * cap[i], (shape, i, box.upper())  # and the box still fills it
