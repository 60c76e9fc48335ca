"""Fit-time benchmark: K1-K4 from 100,000 synthetic invocations on one core (goal <= 10 s).

Prints the median of several runs of the fit alone (no bootstrap) and with the default
100 bootstrap resamples for the intervals: pipeline.fit.fit_from_evidence, the numerical
part of dpp fit (K1 and the catch box chosen together, coarse-to-fine box search, chain). Run: .venv/bin/python benchmarks/bench_fit.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.fit import FitConfig, fit_from_evidence  # noqa: E402


def invocations(rng, n):
    eta = rng.uniform(0, 4.0, n // 2)
    palm = {"eta_jpkg": eta, "success": rng.uniform(size=eta.size) < np.where(eta < 2.0, 0.99, 0.3)}
    m = n - n // 2
    phi, kap, e = rng.uniform(0, 0.12, m), rng.uniform(0, 0.5, m), rng.uniform(0, 14, m)
    ins = (phi < 0.05) & (kap < 0.2) & (e < 11.0)
    catch = {"phi_m": phi, "kappa_mps": kap, "eta_jpkg": e, "success": rng.uniform(size=m) < np.where(ins, 0.99, 0.3)}
    return palm, catch


def main() -> None:
    rng = np.random.default_rng(0)
    palm, catch = invocations(rng, 100_000)
    for boot in (0, 100):
        cfg = FitConfig(bootstrap=boot)
        times = []
        for k in range(5 if boot == 0 else 3):
            t0 = time.perf_counter()
            fit = fit_from_evidence(palm, lambda k1: catch, cfg, np.random.default_rng(k))
            times.append(time.perf_counter() - t0)
        th = fit.thresholds
        print(f"fit of 100,000 invocations, {boot:3d} bootstrap resamples: median {np.median(times):.3f} s "
              f"(goal <= 10 s)  K = ({th.k1_jpkg:.3f}, {th.k2_m:.4f}, {th.k3_mps:.3f}, {th.k4_jpkg:.2f})")


if __name__ == "__main__":
    main()
