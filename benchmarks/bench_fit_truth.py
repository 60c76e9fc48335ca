"""Ground truth of the threshold fit on the simulator, and the closed loop.

1. Fit K1 from palm probes and the catch box from catch probes (2,000 probe episodes in
   all, labelled by the simulator's truth), 2. measure the fitted domains' TRUE success
   rate with fresh probes started uniformly inside them (goal: >= target), 3. compare
   the catch box's volume with the largest valid box of a brute-force sweep over a large
   independent probe sample (goal: >= 80 %), 4. run the fitted thresholds against the
   hand-tuned ones on paired throws with pokes (goal: higher success rate, or equal with
   a shorter median time to rest). Prints figures only.
Run: .venv/bin/python benchmarks/bench_fit_truth.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ingest.evaluate import evaluate  # noqa: E402
from pipeline.probefit import brute_force_box, in_box, probe_invocations  # noqa: E402
from pipeline.controller import dump_thresholds  # noqa: E402
from pipeline.fit import FitConfig, fit_catch_box, fit_palm  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig, Thresholds  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402


def rate(inv) -> str:
    k, n = int(inv.success.sum()), len(inv)
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {k / max(n, 1):.3f} (95 % {lo:.3f}-{hi:.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    q = 0.25 if a.quick else 1.0
    cfg_fit = FitConfig(target=0.95, confidence=0.95)
    base = SimConfig(frames=False)
    t0 = time.perf_counter()
    n_palm, n_catch = int(700 * q), int(1300 * q)
    palm = probe_invocations("palm", n_palm, 1, Thresholds(), base)
    fp = fit_palm(palm.eta_jpkg, palm.success, cfg_fit)
    k1 = fp.bounds["k1_jpkg"]
    th_k1 = Thresholds()._replace(k1_jpkg=k1)
    catch = probe_invocations("catch", n_catch, 2, th_k1, base)
    fc = fit_catch_box(catch.phi_m, catch.kappa_mps, catch.eta_jpkg, catch.success, cfg_fit)
    fitted = Thresholds(k1, fc.bounds["k2_m"], fc.bounds["k3_mps"], fc.bounds["k4_jpkg"])
    print(f"fit from {n_palm} palm + {n_catch} catch probe episodes ({time.perf_counter() - t0:.0f} s): "
          f"K1 {fitted.k1_jpkg:.3f} J/kg, K2 {fitted.k2_m:.4f} m, K3 {fitted.k3_mps:.3f} m/s, K4 {fitted.k4_jpkg:.2f} J/kg")
    print(f"  palm evidence: {fp.successes}/{fp.n} (lcb {fp.lcb:.3f}), shell {fp.successes_shell}/{fp.n_shell} "
          f"(lcb {fp.lcb_shell:.3f}); catch evidence {fc.successes}/{fc.n} (lcb {fc.lcb:.3f}), shell "
          f"{fc.successes_shell}/{fc.n_shell} (lcb {fc.lcb_shell:.3f})")

    # 2. fresh probes inside the fitted domains: drawn from the domain, kept when the
    # invocation (which starts once the observer has locked on, ~0.1 s later) starts inside
    n_fresh = int(500 * q)
    pp = PROBE_PRESETS["palm"]._replace(eta_max_jpkg=k1)
    fresh_p = probe_invocations("palm", n_fresh, 3, fitted, base, pp)
    fresh_p = fresh_p[fresh_p.eta_jpkg < k1]
    pc = PROBE_PRESETS["catch"]._replace(eta_max_jpkg=fitted.k4_jpkg, phi_max_m=fitted.k2_m,
                                         kappa_max_mps=fitted.k3_mps)
    fresh_c = probe_invocations("catch", n_fresh, 4, fitted, base, pc)
    fresh_c = fresh_c[in_box(fresh_c, fitted.k2_m, fitted.k3_mps, fitted.k4_jpkg)]
    print(f"true success inside the fitted palm domain (fresh probes): {rate(fresh_p)}   target 0.95")
    print(f"true success inside the fitted catch box (fresh probes):   {rate(fresh_c)}   target 0.95")

    # 3. brute-force largest valid catch box on an independent large sample
    big = probe_invocations("catch", int(4000 * q), 5, th_k1, base)
    vol = fitted.k2_m * fitted.k3_mps * fitted.k4_jpkg
    for label, sh in (("inside and in its shell (the fit's rule)", cfg_fit.shell), ("inside only", None)):
        bf = brute_force_box(big, 0.95, shell=sh)
        if bf is None:
            print(f"brute force ({label}): no valid box in the sample")
            continue
        print(f"brute-force largest catch box with rate >= 0.95 {label}, over {len(big)} invocations: "
              f"K2 {bf[0]:.4f}, K3 {bf[1]:.3f}, K4 {bf[2]:.2f}; fitted/brute-force volume "
              f"{vol / (bf[0] * bf[1] * bf[2]):.2f} (goal >= 0.80)")

    # 4. closed loop with pokes
    n_eval = int(500 * q)
    with tempfile.TemporaryDirectory() as d:
        fa = Path(d) / "fitted.json"
        fa.write_text(dump_thresholds(fitted))
        hand = ROOT / "fixtures" / "thresholds_hand_tuned.json"
        for pokes in (0.0, 0.2):
            cfg = dataclasses.replace(base, pokes=base.pokes._replace(rate_hz=pokes))
            r = evaluate(fa, hand, Path(d) / f"eval{pokes}", n_eval, 77, cfg, workers=2)
            A, B, P = r["A"], r["B"], r["paired"]
            print(f"closed loop, {n_eval} paired throws, pokes {pokes}/s: fitted {A['success_rate']:.3f} "
                  f"({A['success_interval'][0]:.3f}-{A['success_interval'][1]:.3f}), median rest "
                  f"{A['median_time_to_rest_s']:.2f} s, {A['switches_per_episode']:.1f} switches/ep | hand-tuned "
                  f"{B['success_rate']:.3f} ({B['success_interval'][0]:.3f}-{B['success_interval'][1]:.3f}), "
                  f"median rest {B['median_time_to_rest_s']:.2f} s, {B['switches_per_episode']:.1f} switches/ep | "
                  f"McNemar p {P['mcnemar_p']:.3g}, rest diff {P['median_rest_diff_s']:+.2f} s (sign p "
                  f"{P['sign_test_p']:.3g})")
    print(json.dumps({"fitted": fitted._asdict()}))


if __name__ == "__main__":
    main()
