"""Ground truth of the fit on the simulator: fresh probes inside the fitted domains
succeed at the target rate (the benchmark bench_fit_truth.py runs the full-size check)."""


from pipeline.probefit import in_box, probe_invocations
from pipeline.fit import FitConfig, fit_catch_box, fit_palm
from pipeline.params import PROBE_PRESETS, SimConfig, Thresholds
from pipeline.stats import wilson_interval

TARGET = 0.9


def test_fitted_domains_hold_their_target_on_fresh_probes():
    base = SimConfig(frames=False)
    cfg = FitConfig(target=TARGET, bootstrap=0)
    palm = probe_invocations("palm", 260, 31, Thresholds(), base)
    k1 = fit_palm(palm.eta_jpkg, palm.success, cfg).bounds["k1_jpkg"]
    th = Thresholds()._replace(k1_jpkg=k1)
    catch = probe_invocations("catch", 420, 32, th, base)
    box = fit_catch_box(catch.phi_m, catch.kappa_mps, catch.eta_jpkg, catch.success, cfg).bounds
    th = th._replace(**box)
    # fresh probes drawn inside each fitted domain; kept when the invocation starts inside
    fresh_p = probe_invocations("palm", 200, 33, th, base, PROBE_PRESETS["palm"]._replace(eta_max_jpkg=k1))
    fresh_p = fresh_p[fresh_p.eta_jpkg < k1]
    pc = PROBE_PRESETS["catch"]._replace(eta_max_jpkg=th.k4_jpkg, phi_max_m=th.k2_m, kappa_max_mps=th.k3_mps)
    fresh_c = probe_invocations("catch", 200, 34, th, base, pc)
    fresh_c = fresh_c[in_box(fresh_c, th.k2_m, th.k3_mps, th.k4_jpkg)]
    for inv in (fresh_p, fresh_c):
        k, n = int(inv.success.sum()), len(inv)
        assert n >= 60
        # the true rate is at or above the target: the fresh sample is not significantly below it
        _lo, hi = wilson_interval(k, n, confidence=0.95)
        assert hi >= TARGET, (k, n)
        assert k / n >= TARGET - 0.05
