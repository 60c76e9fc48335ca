"""benchmarks/palm_pokes.py: its renewal model against closed forms, and the benchmark's
three simulated parts on a few episodes of the containment rig."""
from __future__ import annotations

import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import palm_pokes  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_without_pokes_a_probe_succeeds_when_its_settle_time_fits_the_timeout():
    got = palm_pokes.renewal_success(np.array([1.0, 2.0, math.inf, 10.0]), np.array([1.0]), 0.0, 8.0, 20000,
                                     np.random.default_rng(1))
    assert abs(got - 0.5) < 0.02


def test_the_renewal_model_matches_its_closed_form_for_a_constant_time():
    # settle = recovery = c, horizon H in [c, 2c], Poisson rate lam: the probe succeeds iff no
    # poke falls in (u, s + c], s the last poke in [0, u] (0 without one), u = H - c; so
    # P = exp(-lam c) (1 + lam (H - c)); at H = c only the first try can succeed: exp(-lam c)
    c, lam = 2.0, 0.5
    for horizon, want in ((3.5, math.exp(-lam * c) * (1 + lam * 1.5)), (2.0, math.exp(-lam * c))):
        got = palm_pokes.renewal_success(np.array([c]), np.array([c]), lam, horizon, 40000, np.random.default_rng(2))
        assert abs(got - want) < 0.012, (horizon, got, want)


def test_the_benchmark_runs_its_parts_on_the_containment_rig(capsys):
    assert palm_pokes.main(["--deployment", os.path.join(ROOT, "fixtures", "deployment_contain.json"),
                            "--config", os.path.join(ROOT, "fixtures", "sim_contain.toml"),
                            "--episodes", "3", "--seed", "5", "--long", "10"]) == 0
    out = capsys.readouterr().out
    for head in ("1. pokes on: ", "2. no pokes: ", "3. one poke: ", "4. the renewal model: "):
        assert head in out, out
    assert "eta < 1.5 J/kg" in out and "pokes 0.2/s, timeout 8 s" in out
