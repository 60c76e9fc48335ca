"""A searched deployment against the hand-tuned one on fresh paired throws (issue 15's figure).

    python benchmarks/bench_deploy.py --a runs/deploy/deployment.json \
        --b fixtures/deployment_default.json --throws 500 --seed 1015 --pokes 0.2 --workers 2 \
        [--config fixtures/workspace_cup.toml]

Throw i of both arms is default_rng([seed, i]) (pipeline.deploy.run_throws: the default
throw distribution, noisy sensing, no frames), so the arms are paired; use a seed the
search did not use (fresh throws). Prints per arm the task's success rate (placed with a
cup, else success; 95 % Wilson interval) and median time to the goal, the exact McNemar
test on the throws exactly one arm succeeded on, and the exact sign test on the paired
times of the throws both succeeded on.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from ingest.executors import LocalExecutor  # noqa: E402
from ingest.stages.deploy import evaluate_throws  # noqa: E402
from pipeline.deploy import task_success  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.stats import mcnemar_exact, sign_test, wilson_interval  # noqa: E402


def _arm(cfg, spec, seed: int, throws: int, workers: int) -> dict[int, tuple[str, float]]:
    """The throws split over ``workers`` processes exactly as dpp deploy scores a candidate."""
    pool = LocalExecutor(workers) if workers > 1 else None
    try:
        return {e: (o, d) for e, o, d in evaluate_throws(cfg, spec, seed, throws, pool)}
    finally:
        if pool is not None:
            pool.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", required=True, help="deployment file of arm A (e.g. dpp deploy's)")
    ap.add_argument("--b", required=True, help="deployment file of arm B (e.g. the hand-tuned one)")
    ap.add_argument("--config", help="TOML of the simulated rig (default: the plain workspace)")
    ap.add_argument("--throws", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1015)
    ap.add_argument("--pokes", type=float, default=0.2, help="random pokes per second (default 0.2)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    cfg = SimConfig()
    if a.config:
        with open(a.config, encoding="utf-8") as fh:
            cfg = config_from_toml(fh.read(), a.config)
    cfg = dataclasses.replace(cfg, frames=False, pokes=cfg.pokes._replace(rate_hz=a.pokes))
    goal = task_success(cfg)
    t0 = time.perf_counter()
    arms = {k: _arm(cfg, read_deployment(p).spec, a.seed, a.throws, a.workers) for k, p in (("A", a.a), ("B", a.b))}
    wall = time.perf_counter() - t0
    print(f"{a.throws} paired fresh throws, seed {a.seed}, pokes {a.pokes}/s, task {goal}, "
          f"{a.config or 'plain workspace'}")
    for k, path in (("A", a.a), ("B", a.b)):
        res = arms[k]
        ok = [d for o, d in res.values() if o == goal]
        lo, hi = wilson_interval(len(ok), a.throws)
        print(f"  {k}: {goal} {len(ok)} = {100 * len(ok) / a.throws:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}], "
              f"median time {np.median(ok) if ok else float('nan'):.2f} s  {path}")
    a_only = sum(1 for e in range(a.throws) if arms["A"][e][0] == goal and arms["B"][e][0] != goal)
    b_only = sum(1 for e in range(a.throws) if arms["B"][e][0] == goal and arms["A"][e][0] != goal)
    both = [arms["A"][e][1] - arms["B"][e][1] for e in range(a.throws)
            if arms["A"][e][0] == goal and arms["B"][e][0] == goal]
    print(f"  A alone {a_only}, B alone {b_only}: exact McNemar p = {mcnemar_exact(a_only, b_only):.3g}")
    print(f"  both {len(both)}: median time A - B {np.median(both) if both else float('nan'):+.2f} s, "
          f"sign test p = {sign_test(both):.3g}")
    print(f"wall {wall:.1f} s ({a.workers} workers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
