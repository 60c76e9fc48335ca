"""Per-behaviour domain fits from probe runs (pipeline.domainfit)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.deployment import BehaviourSpec, default_deployment
from pipeline.domainfit import check_domain, domain_shape, fit_behaviour, probe_behaviour
from pipeline.fit import FitConfig, FitError
from pipeline.params import SimConfig, Thresholds

CFG = SimConfig(frames=False)
SPEC = default_deployment(Thresholds())


def test_palm_probes_start_about_the_own_goal_and_fit_with_the_evidence_rules():
    p = probe_behaviour(SPEC, "palm", CFG, 160, 5)
    assert len(p.success) == 160 and p.n_unsafe == 0
    assert np.all(p.features[:, 0] <= 10.0 + 1e-9) and np.all(p.features[:, 1] <= 0.12 + 1e-9)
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
    assert np.all(p.features[:, 1] <= 0.3 + 1e-9)  # the juggle preset's phi range about (0.6, 0.05)
    assert p.success.any()
    assert domain_shape(spec, "juggle") == () and domain_shape(spec, "catch") == ("eta_jpkg", "phi_m", "kappa_mps")
    with pytest.raises(FitError, match="not supported"):
        fit_behaviour(p, ("phi_m",))
