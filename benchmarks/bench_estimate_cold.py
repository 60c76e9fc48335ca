"""``dpp estimate`` as whole commands, 1 and 2 workers, this tree against a base tree (prints figures,
asserts nothing).

Each figure is the wall time of ``dpp estimate DATASET --force --workers N --quiet`` as a fresh
process (interpreter, imports, the kernels' cache, for 2 workers the pool's start-up and
shutdown), median of --reps runs, the variants interleaved within each repetition so that they
see the same machine load: ``this w1``, ``this w2`` and, with a base, ``base w1``, ``base w2``.
The 1 -> 2 worker ratio of each tree is the goal's figure of issue 13 (>= 1.7x) measured end to
end. The dataset is bench_estimate.py section 5's input (32 default throws, JPEG frames, 8
recordings of 4 throws; simulated and ingested once into .cache/profile_parallel/, shared with
profile_parallel.py).

The base: ``--base REV`` (extracted with git archive into .cache/bench_ingest_cold/, as
bench_ingest_cold.py does; its numba cache is filled by an untimed run, which can take minutes
on a fresh extraction) or ``--base PATH``, a checkout (e.g. ``git worktree add --detach
/tmp/base main``). Each tree runs one untimed command first.

Usage: python benchmarks/bench_estimate_cold.py [--base REV|PATH] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_ingest_cold  # noqa: E402  (base trees)
import profile_parallel  # noqa: E402  (the dataset)


def command(tree: pathlib.Path, dataset: str, workers: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "dpp.cli", "estimate", dataset, "--force", "--workers", str(workers),
                        "--quiet"], cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode:
        raise SystemExit(f"dpp estimate ({tree}) failed: {r.stderr[-2000:]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="", help="a revision or a checkout's folder to compare with (none: this tree only)")
    ap.add_argument("--reps", type=int, default=3, help="interleaved runs of each variant (median)")
    a = ap.parse_args()
    dataset = profile_parallel.estimate_inputs()["dataset"]
    trees = {"this": ROOT}
    if a.base:
        if pathlib.Path(a.base).is_dir():
            trees["base"] = pathlib.Path(a.base).resolve()
        else:
            commit = bench_ingest_cold.base_commit(a.base)
            if commit is None:
                raise SystemExit(f"--base {a.base}: neither a folder nor a revision of this checkout")
            trees["base"] = bench_ingest_cold.base_tree(commit)
    for tree in trees.values():
        command(tree, dataset, 1)  # untimed: numba cache, page cache
    print(f"dataset {dataset}; trees: " + ", ".join(f"{k} {v}" for k, v in trees.items()))
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; wall s, median of {a.reps}")
    walls: dict[str, list[float]] = {f"{k} w{w}": [] for k in trees for w in (1, 2)}
    for _ in range(a.reps):
        for k in walls:
            walls[k].append(command(trees[k.split()[0]], dataset, int(k[-1])))
    med = {k: statistics.median(v) for k, v in walls.items()}
    print(", ".join(f"{k} {med[k]:.2f} ({'/'.join(f'{x:.2f}' for x in v)})" for k, v in walls.items()))
    for k in trees:
        print(f"{k}: dpp estimate 1 -> 2 workers, whole commands: {med[f'{k} w1'] / med[f'{k} w2']:.2f}x (goal >= 1.7)")
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
