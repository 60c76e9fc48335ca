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
    from pipeline.simulator import EpisodeRunner  # noqa: F401 (the runner the probes use)

    spec, cfg = _cup()
    p = probe_behaviour(spec, "toss", cfg, 12, 2)
    assert p.n_drawn == 12 and p.n_in_target == 0  # the task goal has no handover domain
    assert p.success.any() and len(p.success) == 12 - p.n_lockon_lost - p.n_never_ran
    assert np.all(p.features[:, 0] <= 18.0 + 1e-6)  # the toss preset about the launch point
    with pytest.raises(FitError, match="the toss domain"):  # refused in the behaviour's own name
        fit_behaviour(p, domain_shape(spec, "toss"), FitConfig(target=0.9))
    q = probe_behaviour(spec, "place", cfg, 12, 2)
    assert q.n_drawn == 12 and q.n_in_target > 0  # starts within toss's domain already: set apart
