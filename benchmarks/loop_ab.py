"""The compiled simulator loop of two checkouts, side by side: CPU per simulated second of
``simloop.advance`` alone (``time.thread_time`` around each call), in child processes
that take turns, each also timing a fixed reference workload (zstd level 3 of a fixed
buffer) just before and after its loop, so that a child that ran on a busier core can be
told from a slower loop.

    python benchmarks/loop_ab.py --base DIR [--rounds 7] [--episodes 60]

Run it under the CPU lock. Per round it prints each tree's advance CPU [us per 1 ms tick]
and its reference time; at the end the medians over the rounds of the raw ratio
here / base and of the ratio normalised by the reference (below 1: less CPU here). The
episodes are the no-frames ones of ``benchmarks/simspeeds.loop_speed`` (default throws,
default thresholds, one EpisodeRunner per episode).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _reference_s() -> float:
    """CPU seconds of a fixed workload: zstd level 3 of 4 MB of fixed pseudo-random bytes."""
    import numpy as np
    import zstandard

    data = np.random.default_rng(7).integers(0, 64, size=4 << 20, dtype=np.uint8).tobytes()
    c = zstandard.ZstdCompressor(level=3)
    t = time.thread_time()
    for _ in range(3):
        c.compress(data)
    return time.thread_time() - t


def child(root: str, episodes: int) -> None:
    sys.path.insert(0, root)
    import dataclasses

    import numpy as np

    import pipeline.simulator as simulator
    from ingest.stages.simulate import hot_pixels
    from pipeline import camera as cam
    from pipeline.params import SimConfig, Thresholds

    spent = [0.0]
    advance = simulator.advance

    def timed(*args):
        t = time.thread_time()
        advance(*args)
        spent[0] += time.thread_time() - t

    simulator.advance = timed
    cfg = dataclasses.replace(SimConfig(), frames=False)
    calib, hot = cam.default_stereo(cfg.cameras), hot_pixels(cfg, 0)

    def run(first: int, n: int) -> float:
        sim = 0.0
        for ep in range(first, first + n):
            r = simulator.EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([0, ep]), hot_pixels=hot)
            for _ in r.segments():
                pass
            sim += r.result().duration_s
        return sim

    run(10_000, 2)  # loads the kernels
    ref0 = _reference_s()
    spent[0] = 0.0
    sim = run(1000, episodes)
    ref1 = _reference_s()
    print(json.dumps({"us_per_tick": 1e3 * spent[0] / sim, "simulated_s": sim, "ref_s": 0.5 * (ref0 + ref1)}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", type=Path, help="the checkout to compare with (required)")
    ap.add_argument("--rounds", type=int, default=7, help="children per tree (default 7)")
    ap.add_argument("--episodes", type=int, default=60, help="episodes per child (default 60)")
    ap.add_argument("--child", nargs=2, metavar=("ROOT", "EPISODES"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.child[0], int(a.child[1]))
        return 0
    if a.base is None:
        ap.error("--base DIR is required")
    runs: dict[str, list[dict]] = {"base": [], "here": []}
    trees = {"base": a.base.resolve(), "here": ROOT}
    for r in range(a.rounds):
        order = ("base", "here") if r % 2 == 0 else ("here", "base")
        for key in order:
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(trees[key]),
                                  str(a.episodes)], capture_output=True, text=True, check=True,
                                 cwd=str(trees[key]), env=dict(os.environ))
            runs[key].append(json.loads(out.stdout.strip().splitlines()[-1]))
        b, h = runs["base"][-1], runs["here"][-1]
        print(f"round {r + 1}: advance base {b['us_per_tick']:.3f}, here {h['us_per_tick']:.3f} us CPU per tick; "
              f"reference base {b['ref_s']:.3f}, here {h['ref_s']:.3f} s", flush=True)
    raw = [h["us_per_tick"] / b["us_per_tick"] for b, h in zip(runs["base"], runs["here"])]
    norm = [(h["us_per_tick"] / h["ref_s"]) / (b["us_per_tick"] / b["ref_s"]) for b, h in zip(runs["base"], runs["here"])]
    med = {k: statistics.median(x["us_per_tick"] for x in v) for k, v in runs.items()}
    print(f"\ncompiled advance, no frames, {a.episodes} episodes per child ({runs['here'][0]['simulated_s']:.0f} s "
          f"simulated), {a.rounds} rounds\n  base {trees['base']}\n  here {trees['here']}")
    print(f"  median us CPU per 1 ms tick: base {med['base']:.3f}, here {med['here']:.3f}")
    print(f"  ratio here / base per round: median {statistics.median(raw):.3f} (range {min(raw):.3f}-{max(raw):.3f}); "
          f"normalised by the reference: median {statistics.median(norm):.3f} "
          f"(range {min(norm):.3f}-{max(norm):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
