"""``dpp relabel`` speed: seconds of recordings relabelled per wall second, with 1 and 2
workers, against the bare read of the three tables it reads, measured in the same run.

Builds a dataset of no-frames recordings (default throws and catch probe episodes, the
blob channel re-estimated by ``dpp estimate``), then times ``relabel_dataset(force=True)``
(median of --repeat runs, alternating with the baseline): every run's modes, states and
impacts_reestimated loaded, the switching rule replayed over every mode sample, both
derived tables written atomically. The baseline is ``Dataset.load`` of the same three
tables for every run (pandas, all columns), one run after another, nothing computed or
written. Goal: >= 2,000 s of recordings per wall s.

Run: .venv/bin/python benchmarks/bench_relabel.py [--episodes 240] [--per-file 40] [--repeat 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ingest.dataset import Dataset  # noqa: E402
from ingest.executors import LocalExecutor  # noqa: E402
from ingest.ingest import ingest  # noqa: E402
from ingest.stages.estimate import estimate_dataset  # noqa: E402
from ingest.stages.relabel import relabel_dataset, relabel_run, RelabelTask  # noqa: E402
from ingest.stages.simulate import simulate_batch  # noqa: E402
from pipeline.simulator import SimConfig  # noqa: E402

HAND_TUNED = ROOT / "dpp" / "defaults" / "thresholds_hand_tuned.json"


def build(tmp: Path, episodes: int, per_file: int) -> str:
    """A dataset of ``episodes`` default throws and as many catch probe episodes, no
    frames, re-estimated from the blob channel."""
    cfg = dataclasses.replace(SimConfig(), frames=False)
    text = HAND_TUNED.read_text()
    simulate_batch(tmp / "throws", episodes, 11, cfg, text, workers=2, per_file=per_file)
    simulate_batch(tmp / "probes", episodes, 12, dataclasses.replace(cfg, probe_behaviour="catch"), text, workers=2,
                   per_file=per_file)
    ds = str(tmp / "ds")
    ingest([str(tmp / "throws"), str(tmp / "probes")], ds, workers=2)
    estimate_dataset(ds, workers=2)
    return ds


def bare_read(ds: str) -> float:
    t0 = time.perf_counter()
    d = Dataset(ds)
    for r in d.run_ids:
        for table in ("modes", "states", "impacts_reestimated"):
            d.load(table, runs=r)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=240, help="default throws, and as many catch probes (240)")
    ap.add_argument("--per-file", type=int, default=40, help="episodes per recording (40)")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of each (5; the median is printed)")
    a = ap.parse_args()
    print(f"os.cpu_count() = {os.cpu_count()}")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ds = build(Path(tmp), a.episodes, a.per_file)
        print(f"dataset: {a.episodes} throws + {a.episodes} catch probes, {a.per_file} per recording, no frames "
              f"(built in {time.perf_counter() - t0:.0f} s)")
        first = relabel_dataset(ds, force=True)  # warm: kernels loaded, files cached
        sim_s = first.simulated_s
        if first.failed or first.done != first.runs:
            sys.exit(f"relabel failed: {first.failed}")
        pool = LocalExecutor(2)
        try:
            list(pool.run(relabel_run, [RelabelTask(ds, Dataset(ds).run_ids[0], force=True)] * 2))  # warm the workers
            walls: dict[str, list[float]] = {"bare read": [], "1 worker": [], "2 workers": []}
            for _ in range(a.repeat):
                walls["bare read"].append(bare_read(ds))
                walls["1 worker"].append(relabel_dataset(ds, force=True).wall_s)
                walls["2 workers"].append(relabel_dataset(ds, force=True, executor=pool).wall_s)
        finally:
            pool.close()
        med = {k: statistics.median(v) for k, v in walls.items()}
        print(f"{first.runs} runs, {first.episodes} episodes, {sim_s:.0f} s of recordings; medians of {a.repeat}:")
        for k, w in med.items():
            print(f"  {k:10s} {w:6.3f} s = {sim_s / w:6.0f} s of recordings per wall s"
                  + ("" if k == "bare read" else f"  ({med['bare read'] / w:.2f}x the bare read)"))
        print(f"  speed-up 1 -> 2 workers: {med['1 worker'] / med['2 workers']:.2f}x (pool warm); goal >= 2,000 s "
              f"of recordings per wall s")


if __name__ == "__main__":
    main()
