"""Ground truth of the threshold fit on the simulator, and the closed loop.

1. Fit K1-K4 with the shipped fit (pipeline.fit.fit_deployment) from palm and catch probes
   (2,000 probe episodes in all, their states taken from the simulator's truth);
2. truth check on fresh probes (other seeds) started inside the fitted domains: the
   episodes whose TRUE state when the behaviour first runs (after the observer's lock-on)
   lies inside the domain succeed at a rate >= the target (pipeline.probefit.truth_check,
   code independent of the fit's labelling), with the balls lost during the lock-on beside;
3. the catch box's volume against the largest valid box of a brute-force sweep over a
   large independent probe sample under the same rule (goal: >= 80 %);
4. the fitted thresholds against the hand-tuned ones on paired throws with and without
   pokes (goal: higher success rate, or equal with a shorter median time to rest).
Prints figures only.
Run: .venv/bin/python benchmarks/bench_fit_truth.py [--quick] [--no-loop]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd


ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ingest.stages.evaluate import evaluate  # noqa: E402
from pipeline.controller import dump_thresholds  # noqa: E402
from pipeline.fit import FitConfig, FitError, fit_deployment  # noqa: E402
from pipeline.invocations import LabelConfig, evidence, label_invocations  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig  # noqa: E402
from pipeline.probefit import brute_force_box, probe_tables, truth_check  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402


def rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {k / max(n, 1):.3f} (95 % {lo:.3f}-{hi:.3f})"


def concat(*tables):
    return tuple(pd.concat(t, ignore_index=True) for t in zip(*tables))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a quarter of every batch")
    ap.add_argument("--no-loop", action="store_true", help="skip the closed loop (step 4)")
    a = ap.parse_args()
    q = 0.25 if a.quick else 1.0
    base = SimConfig(frames=False)
    dep, phys = base.deployment, base.physics
    t0 = time.perf_counter()
    n_palm, n_catch = int(700 * q), int(1300 * q)
    palm_t = probe_tables("palm", n_palm, 1, base)
    catch_t = probe_tables("catch", n_catch, 2, base)
    modes, states, episodes = concat(palm_t, catch_t)
    kinds = {"probe-palm-1": "probe palm", "probe-catch-2": "probe catch"}
    for target in (0.95, 0.90):
        cfg_fit = FitConfig(target=target, confidence=0.95, bootstrap=0)
        try:
            fit = fit_deployment(modes, states, episodes, cfg_fit, LabelConfig(), dep, phys, run_kinds=kinds)
            break
        except FitError as exc:
            print(f"fit at target {target} refused (goal not met at this target): {exc}")
    else:
        return
    fitted = fit.thresholds
    print(f"fit from {n_palm} palm + {n_catch} catch probe episodes ({time.perf_counter() - t0:.0f} s): "
          f"K1 {fitted.k1_jpkg:.3f} J/kg, K2 {fitted.k2_m:.4f} m, K3 {fitted.k3_mps:.3f} m/s, "
          f"K4 {fitted.k4_jpkg:.2f} J/kg at target {target}; route {fit.route}")
    ev = fit.evidence_summary()
    for b in ("palm", "catch"):
        e = ev[b]
        print(f"  {b} evidence: {e['successes']}/{e['inside']} inside (lcb {e['lower_bound']:.3f}), shell "
              f"{e['shell_successes']}/{e['shell']} (lcb {e['shell_lower_bound']:.3f}); {e['evidence']} of "
              f"{e['invocations']} invocations used ({e['starts_in_target']} started in their target, "
              f"{e['no_state_at_start']} without a start state, {e['ends_in_loss']} ended in a loss)")
    print(f"  lost during the lock-on: {ev['lockon_losses']}")
    for line in fit.chain.sentences():
        print(f"  chain: {line}")
    for note in fit.notes:
        print(f"  note: {note}")

    # 2. truth check: fresh probes drawn inside the fitted domains, scored from the true
    # state when the behaviour first runs (after the lock-on)
    n_fresh = int(500 * q)
    pp = PROBE_PRESETS["palm"]._replace(eta_max_jpkg=fitted.k1_jpkg)
    pc = PROBE_PRESETS["catch"]._replace(eta_max_jpkg=fitted.k4_jpkg, phi_max_m=fitted.k2_m,
                                         kappa_max_mps=fitted.k3_mps)
    for b, probe, seed in (("palm", pp, 3), ("catch", pc, 4)):
        tc = truth_check(b, *probe_tables(b, n_fresh, seed, base, probe), fitted, dep, phys)
        extra = f", {tc.in_target} already in catch's target (set apart)" if b == "catch" else ""
        print(f"truth check, {b}: fresh probes whose true start lies inside the fitted domain succeed "
              f"{rate(tc.successes, tc.n)} (target {target}; evidence {ev[b]['successes'] / ev[b]['inside']:.3f}); "
              f"lost during the lock-on {tc.lockon_losses}, started outside {tc.outside}{extra}")

    # 3. brute-force largest valid catch box on an independent large sample, same labels
    big_t = probe_tables("catch", int(4000 * q), 5, base)
    big_inv = label_invocations(*big_t, fitted, dep, phys, LabelConfig())
    big = evidence(big_inv, "catch")
    big_df = pd.DataFrame(big.columns())
    vol = fitted.k2_m * fitted.k3_mps * fitted.k4_jpkg
    for label, sh in (("inside, in its shell and each face (the fit's rule)", cfg_fit.shell), ("inside only", None)):
        bf = brute_force_box(big_df, target, shell=sh)
        if bf is None:
            print(f"brute force ({label}): no valid box in the sample")
            continue
        print(f"brute-force largest catch box with rate >= {target} {label}, over {len(big_df)} invocations: "
              f"K2 {bf[0]:.4f}, K3 {bf[1]:.3f}, K4 {bf[2]:.2f}; fitted/brute-force volume "
              f"{vol / (bf[0] * bf[1] * bf[2]):.2f} (goal >= 0.80)")
    if a.no_loop:
        print(json.dumps({"fitted": fitted._asdict()}))
        return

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
