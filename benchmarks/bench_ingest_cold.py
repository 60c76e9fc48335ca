"""Cold-pool ingest benchmark: whole `dpp ingest` commands of this tree against a base revision (prints figures, asserts nothing).

Each figure is the wall time of ``dpp ingest FILES --out NEW --workers N --quiet`` as a
fresh process (imports, a cold pool, its shutdown), median of --reps runs, the variants
interleaved within each repetition so that they see the same machine load:

- ``base w2``: the tree of ``--base REV`` (``git archive`` into .cache/bench_ingest_cold/,
  run with the same interpreter and packages, ``PYTHONPATH`` set to that tree; or ``--base
  FOLDER``, a checkout such as ``git worktree add --detach /tmp/base main``) with
  ``--workers 2``;
- ``this w2`` and ``this w1``: this tree with ``--workers 2`` and ``--workers 1`` (and ``base w1``,
  so that each tree's 1 -> 2 worker ratio is printed).

The batches (simulated once, cached in .cache/bench_ingest_cold/):
- 8 default recordings (frames on, JPEG, 2 episodes each, seed 13) and their first 2:
  batches shorter than a pool's start-up;
- 2 long no-frames recordings (--long-episodes episodes each, seed 16): files longer than
  a worker's warm-up, the case where the second file should not wait for the first.

The default base, 7b3a686^, is the tree before the change that lets the pool start on the
next files while the ``dpp ingest`` process ingests the first (review D3 of issue 13).
Before timing, each tree runs one untimed command (its numba cache filled, the page cache
warm). ``--reps 0`` only prepares (recordings, base tree, caches) and times nothing. Where the
base revision cannot be found (a source export or a shallow clone has no history) only
this tree is timed, and the first line says so. The defaults are sized for ``make bench``
(3 repetitions, 100-episode long files); the README's figures give the options they used.

Usage: python benchmarks/bench_ingest_cold.py [--base 7b3a686^] [--reps 3] [--long-episodes 100]
       [--batches frames,two,long]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_ingest  # noqa: E402  (its whole-command timer)

CACHE = ROOT / ".cache" / "bench_ingest_cold"


def _run(args: list[str], tree: pathlib.Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree))
    return subprocess.run([sys.executable, *args], cwd=tree, env=env, capture_output=True, text=True)


def recordings(name: str, episodes: int, per_file: int, seed: int, no_frames: bool) -> list[str]:
    """Recordings simulated once by this tree's `dpp simulate` (folder named by the parameters)."""
    folder = CACHE / name
    if not (folder / ".complete").exists():
        shutil.rmtree(folder, ignore_errors=True)
        t = time.perf_counter()
        r = _run(["-m", "dpp.cli", "simulate", "--episodes", str(episodes), "--per-file", str(per_file), "--seed",
                  str(seed), "--out", str(folder), "--workers", "2", "--quiet"] + (["--no-frames"] if no_frames else []),
                 ROOT)
        if r.returncode:
            raise SystemExit(f"dpp simulate failed: {r.stderr[-2000:]}")
        print(f"  (simulated {episodes} episodes into {folder.relative_to(ROOT)} in {time.perf_counter() - t:.0f} s)")
        (folder / ".complete").write_text("ok\n")
    return sorted(str(p) for p in folder.glob("*.mcap"))


def base_commit(rev: str) -> str | None:
    """The commit ``rev`` names in this checkout, or None when there is none to find (a
    source export or a shallow clone has no history; git may be absent)."""
    try:
        r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", rev + "^{commit}"],
                           capture_output=True, text=True)
    except OSError:
        return None
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else None


def base_tree(commit: str) -> pathlib.Path:
    """The folder of ``commit``'s tree, extracted once."""
    folder = CACHE / f"tree-{commit[:12]}"
    if not (folder / ".complete").exists():
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
        (folder / ".complete").write_text(commit + "\n")
    return folder


def command(tree: pathlib.Path, files: list[str], workers: int) -> float:
    """Wall seconds of ``dpp ingest FILES --workers N`` from ``tree`` as a fresh process
    (bench_ingest.command, the same timer)."""
    return bench_ingest.command(files, workers, tree)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="7b3a686^", help="the revision compared with this tree")
    ap.add_argument("--reps", type=int, default=3, help="interleaved runs of each variant (median); 0: prepare only")
    ap.add_argument("--long-episodes", type=int, default=100, help="episodes in each of the 2 long no-frames files")
    ap.add_argument("--batches", default="frames,two,long",
                    help="which batches to time: frames (the 8 frame files), two (their first 2), long (the 2 long files)")
    a = ap.parse_args()
    base_dir = pathlib.Path(a.base) if pathlib.Path(a.base).is_dir() else None  # a checkout given as a folder
    commit = None if base_dir else base_commit(a.base)  # before anything is simulated
    if commit is None and base_dir is None:
        print(f"base {a.base}: not found in this checkout (a source export or a shallow clone has no history); "
              f"only this tree is timed")
    frames = recordings("frames-16x2-s13", 16, 2, 13, False)
    long = recordings(f"long-{2 * a.long_episodes}x{a.long_episodes}-s16", 2 * a.long_episodes, a.long_episodes,
                      16, True)
    trees = {"base": base_dir.resolve(), "this": ROOT} if base_dir else \
        {"this": ROOT} if commit is None else {"base": base_tree(commit), "this": ROOT}
    for tree in trees.values():  # which tree each variant imports: checked, not assumed
        r = _run(["-c", "import ingest.ingest as m; print(m.__file__)"], tree)
        where = pathlib.Path(r.stdout.strip()).resolve()
        if r.returncode or not where.is_relative_to(tree.resolve()):
            raise SystemExit(f"the variant of {tree} imports {r.stdout.strip() or r.stderr[-500:]}")
        command(tree, frames[:1] + long[:1], 1)  # untimed: numba cache, page cache
    mb = {name: sum(os.path.getsize(p) for p in fs) / 1e6 for name, fs in (("frames", frames), ("long", long))}
    print(f"base {a.base} = {commit[:12] if commit else 'a folder' if base_dir else 'none'}; this tree {ROOT.name}; recordings: {len(frames)} frame files "
          f"({mb['frames']:.0f} MB), {len(long)} long no-frames files ({mb['long']:.0f} MB)")
    if a.reps <= 0:
        return
    chosen = a.batches.split(",")
    batches = {name: files for key, name, files in (
        ("frames", f"{len(frames)} frame files", frames), ("two", "2 frame files", frames[:2]),
        ("long", f"2 long no-frames files ({a.long_episodes} episodes each)", long)) if key in chosen}
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; wall s, median of {a.reps} "
          f"(each run in brackets)")
    for name, files in batches.items():
        walls: dict[str, list[float]] = {k: [] for k in ("base w1", "base w2", "this w2", "this w1") if k[:4] in trees}
        for _ in range(a.reps):
            for k in walls:
                walls[k].append(command(trees[k[:4]], files, int(k[-1])))
        med = {k: statistics.median(v) for k, v in walls.items()}
        vs_base = f"--workers 2 this/base {med['this w2'] / med['base w2']:.2f}, " if "base" in trees else ""
        print(f"{name}: " + ", ".join(f"{k} {med[k]:.2f} ({'/'.join(f'{x:.2f}' for x in v)})"
                                      for k, v in walls.items())
              + f"; {vs_base}1 -> 2 workers (this) {med['this w1'] / med['this w2']:.2f}x"
              + (f", (base) {med['base w1'] / med['base w2']:.2f}x" if "base" in trees else ""))
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
