"""Ground truth of the fit on the simulator: fresh probes whose TRUE state, when the
behaviour first runs, lies inside the fitted domains succeed at the target rate (scored by
pipeline.probefit.truth_check, independent of the fit's labelling); the benchmark
bench_fit_truth.py runs the full-size check."""

import pandas as pd

from pipeline.fit import FitConfig, fit_deployment
from pipeline.params import PROBE_PRESETS, SimConfig
from pipeline.probefit import probe_tables, truth_check
from pipeline.stats import wilson_interval

TARGET = 0.85


def test_fitted_domains_hold_their_target_on_fresh_probes():
    base = SimConfig(frames=False)
    tables = [probe_tables("palm", 260, 31, base), probe_tables("catch", 420, 32, base)]
    modes, states, episodes = (pd.concat(t, ignore_index=True) for t in zip(*tables))
    fit = fit_deployment(modes, states, episodes, FitConfig(target=TARGET, bootstrap=0))
    th = fit.thresholds
    assert not fit.chain.problems
    # every probe episode is accounted for: one invocation, or a ball lost during the lock-on
    inv = fit.invocations
    assert len(inv) == len(episodes) and sum(fit.lockon_losses.values()) == (inv.behaviour == "hold").sum()
    # fresh probes drawn inside each fitted domain (other seeds)
    pp = PROBE_PRESETS["palm"]._replace(eta_max_jpkg=th.k1_jpkg)
    pc = PROBE_PRESETS["catch"]._replace(eta_max_jpkg=th.k4_jpkg, phi_max_m=th.k2_m, kappa_max_mps=th.k3_mps)
    for b, probe, seed in (("palm", pp, 33), ("catch", pc, 34)):
        tc = truth_check(b, *probe_tables(b, 200, seed, base, probe), th)
        assert tc.n >= 60 and tc.n + tc.outside + tc.lockon_losses + tc.in_target + tc.never_ran == 200
        # the true rate is at or above the target: the fresh sample is not significantly below it
        _lo, hi = wilson_interval(tc.successes, tc.n, confidence=0.95)
        assert hi >= TARGET, tc
        assert tc.rate >= TARGET - 0.05, tc
