"""The cup task from default throws (issue 15's figure).

    python benchmarks/bench_cup.py --config fixtures/workspace_cup.toml \
        --deployment fixtures/deployment_cup.json --throws 500 --seed 15 --workers 2

Throw i: the config's default throw distribution drawn by the simulator from
``default_rng([seed, i])`` (noisy sensing: cameras without frames, microphone, observer).
Prints the episodes placed in the cup (rate, 95 % Wilson interval), the median time to
placed [s], and the failures by cause: the episode's outcome, and whether the ball had been
struck by the toss law before it was lost ("after a toss") or never reached a toss
("before a toss"); the same failures by the behaviour last in force (that of the last mode
sample in which one was; "none" when none ever was); also the strikes per placed episode.
``--pokes RATE`` sets random pokes per second (the config's pokes.rate_hz otherwise);
``--perfect`` feeds the controller the true state (no observer: what the laws do without
estimation error). No recordings are written.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.modes import TOSS  # noqa: E402
from pipeline.params import config_from_toml  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402


def toss_strikes(seg, mode_now: int) -> tuple[int, int]:
    """(strikes made while the toss law was in force, the mode at the segment's end) for one
    segment: a bounce on the blade counts when the last mode logged before it was toss."""
    modes, imp = seg.modes, seg.truth_impacts
    n = 0
    for t, kind in zip(imp["t_s"], imp["kind"]):
        if kind != IMPACT_BOUNCE:
            continue
        k = int(np.searchsorted(modes["t_s"], t, side="right")) - 1
        if (modes["mode"][k] if k >= 0 else mode_now) == TOSS:
            n += 1
    return n, int(modes["mode"][-1]) if len(modes) else mode_now


def _run(job) -> list[tuple[int, str, float, int, str]]:
    cfg, spec, seed, episodes, perfect = job
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    names = [b.name for b in law.rule.order]
    calib = cam.default_stereo(cfg.cameras)
    out = []
    for ep in episodes:
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep, perfect_sensing=perfect)
        strikes, mode, last = 0, -1, -1
        for seg in run.segments():
            n, mode = toss_strikes(seg, mode)
            strikes += n
            ran = seg.modes["behaviour"][seg.modes["behaviour"] >= 0]
            last = int(ran[-1]) if len(ran) else last
        res = run.result()
        out.append((ep, res.outcome, res.duration_s, strikes, names[last] if last >= 0 else "none"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--deployment", required=True)
    ap.add_argument("--throws", type=int, default=500)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pokes", type=float, default=None, help="random pokes per second (default: the config's)")
    ap.add_argument("--perfect", action="store_true", help="perfect sensing: the controller gets the true state")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    a = ap.parse_args(argv)
    with open(a.config, encoding="utf-8") as fh:
        cfg = config_from_toml(fh.read(), a.config)
    if a.pokes is not None:
        cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=float(a.pokes)))
    if cfg.workspace.cup is None:
        print(f"{a.config}: no [workspace.cup]; the cup task needs one", file=sys.stderr)
        return 2
    spec = read_deployment(a.deployment).spec
    eps = list(range(a.throws))
    jobs = [(cfg, spec, a.seed, eps[i::a.workers], a.perfect) for i in range(a.workers)]
    t0 = time.perf_counter()
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as pool:
            rows = [r for part in pool.map(_run, jobs) for r in part]
    else:
        rows = _run(jobs[0])
    wall = time.perf_counter() - t0
    rows.sort()
    placed = [r for r in rows if r[1] == "placed"]
    k, n = len(placed), len(rows)
    lo, hi = wilson_interval(k, n)
    causes = collections.Counter(f"{r[1]} {'after' if r[3] else 'before'} a toss" for r in rows if r[1] != "placed")
    last = collections.Counter(f"{r[1]}, last {r[4]}" for r in rows if r[1] != "placed")
    fig = {"throws": n, "placed": k, "rate": k / n, "wilson95": [lo, hi],
           "median_time_to_placed_s": float(np.median([r[2] for r in placed])) if placed else None,
           "strikes_per_placed": float(np.mean([r[3] for r in placed])) if placed else None,
           "failures": dict(sorted(causes.items())), "failures_by_last_behaviour": dict(sorted(last.items())),
           "wall_s": wall,
           "simulated_s_per_wall_s": sum(r[2] for r in rows) / wall,
           "config": a.config, "deployment": a.deployment, "seed": a.seed,
           "pokes_rate_hz": cfg.pokes.rate_hz, "perfect_sensing": a.perfect}
    if a.json:
        print(json.dumps(fig, sort_keys=True))
        return 0
    print(f"cup task: {n} default throws, seed {a.seed}, pokes {cfg.pokes.rate_hz}/s, "
          f"{'perfect sensing' if a.perfect else 'observer'}, {a.deployment}")
    print(f"placed {k} of {n} = {100 * k / n:.1f} % (95 % Wilson [{100 * lo:.1f}, {100 * hi:.1f}] %)")
    if placed:
        print(f"median time to placed {fig['median_time_to_placed_s']:.2f} s; "
              f"toss strikes per placed episode {fig['strikes_per_placed']:.2f}")
    for cause, c in sorted(causes.items(), key=lambda kv: -kv[1]):
        print(f"  failed: {cause:28s} {c}")
    for cause, c in sorted(last.items(), key=lambda kv: -kv[1]):
        print(f"  failed: {cause:28s} {c} (the behaviour last in force)")
    print(f"wall {wall:.1f} s ({fig['simulated_s_per_wall_s']:.0f} simulated s per wall s, {a.workers} workers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
