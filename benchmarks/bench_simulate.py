"""Simulator benchmark: speed, success rate of the hand-tuned deployment, bytes per
simulated second per frame encoding, and peak memory of a 30-minute recording.

Prints figures only (no asserts). Every speed is the median of several runs in this
process, beside the goal it is measured against. Run: .venv/bin/python benchmarks/bench_simulate.py
[--quick] [--baseline DIR]. Each figure is simulated seconds per wall second of one
worker (without frames the recording is written on a second thread; the CPU figure counts
both).

``--baseline DIR`` (a checkout of another commit, e.g. ``git worktree add --detach DIR
90ef79a``) also measures the loop alone and end to end there, in child processes taking
turns with children of this checkout, and prints the ratios: this tree over the baseline,
measured in the same run. "one core" pins each child to one CPU (os.sched_setaffinity), the
goal's definition of the no-frames figure: the writer thread then shares the loop's core.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.simspeeds import loop_speed, one_core_speed  # noqa: E402
from ingest.stages.simulate import simulate_batch  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

HAND_TUNED = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


def core_speed(cfg: SimConfig, episodes: int, repeats: int) -> float:
    """Simulated s per wall s of the compiled loop alone (no recording), median of repeats."""
    loop_speed(cfg, episodes, 10_000)  # warm-up (JIT cache load)
    return float(np.median([loop_speed(cfg, episodes, 1000 * (k + 1)) for k in range(repeats)]))


def end_to_end(cfg: SimConfig, episodes: int, repeats: int) -> tuple[float, float, dict]:
    """(simulated s per wall s, bytes per simulated s, last summary) of simulate_batch, 1 worker."""
    speeds, sizes, summary = [], [], None
    for k in range(repeats + 1):
        with tempfile.TemporaryDirectory() as d:
            s = simulate_batch(Path(d) / "r", episodes, 100 + k, cfg, HAND_TUNED, workers=1, per_file=episodes)
            nbytes = sum(Path(f).stat().st_size for f in s.files)
        if k == 0:
            continue  # warm-up
        speeds.append(s.simulated_s / s.wall_s)
        sizes.append(nbytes / s.simulated_s)
        summary = s
    return float(np.median(speeds)), float(np.median(sizes)), summary.to_dict()


def success(cfg: SimConfig, episodes: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        s = simulate_batch(Path(d) / "r", episodes, 7, cfg, HAND_TUNED, workers=workers, per_file=10)
    return s.to_dict()


MEMORY_CHILD = r"""
import resource, sys, tempfile, json
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from ingest.stages.simulate import simulate_batch
from pipeline.params import SimConfig
minutes = float(sys.argv[2])
text = Path(sys.argv[1], "fixtures", "thresholds_hand_tuned.json").read_text()
cfg = SimConfig()
# episodes last ~5 s: enough of them into ONE file to fill the requested duration
n = int(minutes * 60 / 4.0)
with tempfile.TemporaryDirectory() as d:
    s = simulate_batch(Path(d) / "r", n, 11, cfg, text, workers=1, per_file=n)
    size = Path(s.files[0]).stat().st_size
print(json.dumps({"simulated_s": s.simulated_s, "wall_s": s.wall_s, "bytes": size,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def speeds_in_child(root: Path, frames: bool, episodes: int) -> dict:
    """{loop, e2e, e2e_cpu} simulated s per wall (CPU) s of the checkout at root, one child."""
    out = subprocess.run([sys.executable, str(Path(__file__).with_name("simspeeds.py")), str(root),
                          "1" if frames else "0", str(episodes)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def against_baseline(baseline: Path, repeats: int) -> None:
    """The loop alone and end to end here and in the baseline checkout, children taking
    turns, medians and the ratio here / baseline."""
    print(f"\nthis checkout against the baseline {baseline} (children taking turns, median of {repeats})")
    print(f"  {'':36s}{'baseline':>10s}{'here':>10s}{'ratio':>8s}")
    for frames, episodes in ((False, 10), (True, 3)):
        runs: dict[str, list[dict]] = {"base": [], "here": []}
        for _ in range(repeats):
            runs["base"].append(speeds_in_child(baseline, frames, episodes))
            runs["here"].append(speeds_in_child(ROOT, frames, episodes))
        label = "frames on" if frames else "--no-frames"
        for key, what in (("loop", "loop only"), ("e2e", "end to end (wall)"), ("e2e_cpu", "end to end (CPU)"),
                          ("e2e_1core", "end to end, one core")):
            b = float(np.median([r[key] for r in runs["base"]]))
            h = float(np.median([r[key] for r in runs["here"]]))
            runs_h = ", ".join(f"{r[key]:.0f}" for r in runs["here"])
            print(f"  {label + ', ' + what:36s}{b:10.0f}{h:10.0f}{h / b:8.2f}   (here: {runs_h})")


def peak_memory(minutes: float) -> dict:
    out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(ROOT), str(minutes)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes and repeats (a smoke run)")
    ap.add_argument("--baseline", type=Path, help="a checkout of another commit to compare the speeds with")
    ap.add_argument("--baseline-only", action="store_true", help="print only the comparison with --baseline")
    a = ap.parse_args()
    if a.baseline is not None:
        against_baseline(a.baseline, 3 if a.quick else 5)
        if a.baseline_only:
            return
    reps = 2 if a.quick else 5
    base = SimConfig()
    nof = dataclasses.replace(base, frames=False)

    print("simulated seconds per wall second, one core (median of %d runs)" % reps)
    c_nof = core_speed(nof, 10, reps)
    c_fr = core_speed(base, 3, reps)
    e_nof, b_nof, _ = end_to_end(nof, 10, reps)
    e_fr, b_fr, _ = end_to_end(base, 3, reps)
    print(f"  {'':34s}{'loop only':>12s}{'+ recording':>14s}{'goal':>8s}")
    print(f"  {'frames on (JPEG q90, default)':34s}{c_fr:12.0f}{e_fr:14.1f}{'>= 15':>8s}")
    print(f"  {'--no-frames':34s}{c_nof:12.0f}{e_nof:14.0f}{'':>8s}")
    one = float(np.median([one_core_speed(nof, 10, 100 + k, HAND_TUNED) for k in range(reps)]))
    print(f"  {'--no-frames, one core (pinned)':34s}{'':12s}{one:14.0f}{'>= 2000':>8s}")

    print("\nbytes per simulated second by frame encoding (goal <= 2 MB/s with the default)")
    for enc in ("raw", "png", "jpeg"):
        cfg = dataclasses.replace(base, frame_encoding=enc)
        sp, size, _ = end_to_end(cfg, 2, 1)
        print(f"  {enc:6s} {size / 1e6:7.3f} MB/s   ({sp:5.1f} simulated s per wall s)")
    print(f"  {'none':6s} {b_nof / 1e6:7.3f} MB/s   (--no-frames)")

    n = 60 if a.quick else 240
    s = success(base, n, 2)
    lo, hi = s["success_interval"]
    print(f"\nhand-tuned deployment, default throws, no pokes, frames on: {s['outcomes']['success']}/{s['episodes']}"
          f" = {s['success_rate']:.3f} (95 % Wilson {lo:.3f}-{hi:.3f}; goal >= 0.80), outcomes {s['outcomes']},"
          f" median time to rest {s['median_time_to_rest_s']:.2f} s")
    s = success(nof, n, 2)
    lo, hi = s["success_interval"]
    print(f"same with --no-frames: {s['outcomes']['success']}/{s['episodes']} = {s['success_rate']:.3f}"
          f" (95 % {lo:.3f}-{hi:.3f}), median time to rest {s['median_time_to_rest_s']:.2f} s")

    m = peak_memory(3 if a.quick else 30)
    print(f"\n{m['simulated_s'] / 60:.1f}-minute recording with frames in one file: peak RSS {m['peak_rss_mb']:.0f} MB"
          f" (goal < 300 MB), file {m['bytes'] / 1e6:.0f} MB, {m['simulated_s'] / m['wall_s']:.1f} simulated s per wall s")


if __name__ == "__main__":
    main()
