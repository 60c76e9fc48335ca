"""A pool's tail when the caller did every item: whole one-run `dpp estimate --workers 2` and one-file
`dpp ingest --workers 2` commands, this tree against a base tree (prints figures, asserts nothing).

With ``--workers 2`` the command starts a forkserver that imports the stage's code and loads its
kernels (ingest.preload), and runs items itself while it starts; a batch of one run or one file is
done by the command before the forkserver has forked a worker. Before session 19 the command then
waited for the rest of the forkserver's preload before it ended; now it kills it and ends. Each figure
is the wall time of the command as a fresh process (imports, the pool's start, its end), from this
script's start of the process to its exit, and the processes of its session still alive 0.5 s after
it ended (none expected in either tree: main's forkserver leaves when the command does).

- ``estimate``: ``dpp estimate DS --workers 2 --force --quiet`` on a dataset of one run (one recording
  of --episodes episodes with frames, seed 19, made by this tree's ``dpp simulate`` and ``dpp ingest``;
  each tree gets its own copy of the dataset);
- ``ingest``: ``dpp ingest REC --out NEW --workers 2 --quiet`` of that recording into a new dataset;
- ``uptodate``: ``dpp estimate DS --workers 2 --quiet`` on that dataset once estimated (the run is
  skipped: nothing to do, the forkserver started all the same).

The trees alternate within each repetition (the base first in odd repetitions, this tree first in even
ones), after one untimed command of each (its numba cache filled, the page cache warm). Both trees run
with this interpreter and its packages (``PYTHONPATH`` and the working folder set to the tree).

Usage: python benchmarks/bench_pool_tail.py --base FOLDER [--reps 5] [--episodes 2]
       [--only estimate,ingest,uptodate]
(``FOLDER``: a checkout of the base revision, e.g. ``git worktree add --detach /tmp/base main``.)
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
CACHE = ROOT / ".cache" / "bench_pool_tail"


def _run(args: list[str], tree: pathlib.Path) -> tuple[float, subprocess.CompletedProcess, int]:
    """(wall s, the finished process, the processes of its session alive 0.5 s after it ended)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "dpp.cli", *args], cwd=tree, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - t
    time.sleep(0.5)
    left = _session_processes(proc.pid)
    return wall, subprocess.CompletedProcess(proc.args, proc.returncode, out, err), left


def _session_processes(sid: int) -> int:
    n = 0
    for name in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
                    n += 1
            except (OSError, IndexError, ValueError):
                pass
    return n


def _check(r: subprocess.CompletedProcess, what: str) -> None:
    if r.returncode:
        raise SystemExit(f"{what} failed ({r.returncode}): {r.stderr[-2000:]}")


def prepare(episodes: int) -> pathlib.Path:
    """One recording (this tree's dpp simulate, cached) and the dataset of its one run."""
    folder = CACHE / f"rec-e{episodes}"
    if not (folder / ".complete").exists():
        shutil.rmtree(folder, ignore_errors=True)
        _, r, _ = _run(["simulate", "--episodes", str(episodes), "--per-file", str(episodes), "--seed", "19",
                        "--out", str(folder), "--quiet"], ROOT)
        _check(r, "dpp simulate")
        (folder / ".complete").write_text("ok\n")
    (rec,) = sorted(folder.glob("*.mcap"))
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="a checkout of the base revision")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--only", default="estimate,ingest,uptodate")
    a = ap.parse_args()
    trees = {"base": pathlib.Path(a.base).resolve(), "this": ROOT}
    rec = prepare(a.episodes)
    work = CACHE / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    datasets = {}
    for name in trees:
        datasets[name] = work / f"ds-{name}"
        _, r, _ = _run(["ingest", str(rec), "--out", str(datasets[name]), "--quiet"], ROOT)
        _check(r, "dpp ingest (the estimate's dataset)")

    def command(kind: str, name: str, i: int) -> list[str]:
        if kind == "estimate":
            return ["estimate", str(datasets[name]), "--workers", "2", "--force", "--quiet"]
        if kind == "uptodate":
            return ["estimate", str(datasets[name]), "--workers", "2", "--quiet"]
        out = work / f"ingest-{name}-{i}"
        shutil.rmtree(out, ignore_errors=True)
        return ["ingest", str(rec), "--out", str(out), "--workers", "2", "--quiet"]

    kinds = [k for k in a.only.split(",") if k]
    print(f"recording {rec.relative_to(ROOT)} ({a.episodes} episodes, frames); base {trees['base']}; "
          f"{a.reps} repetitions, trees alternated; load {os.getloadavg()[0]:.1f}")
    for kind in kinds:
        for name, tree in trees.items():  # untimed: numba cache, page cache
            _, r, _ = _run(command(kind, name, -1), tree)
            _check(r, f"{name} {kind} (untimed)")
        walls: dict[str, list[float]] = {n: [] for n in trees}
        lefts: dict[str, list[int]] = {n: [] for n in trees}
        for i in range(a.reps):
            order = ["base", "this"] if i % 2 == 0 else ["this", "base"]
            for name in order:
                wall, r, left = _run(command(kind, name, i), trees[name])
                _check(r, f"{name} {kind}")
                walls[name].append(wall)
                lefts[name].append(left)
        t0 = time.strftime("%H:%M UTC", time.gmtime())
        mb, mt = statistics.median(walls["base"]), statistics.median(walls["this"])
        what = {"estimate": "one run", "ingest": "one file", "uptodate": "one run, up to date"}[kind]
        print(f"{kind} --workers 2 ({what}), wall s, median of {a.reps} "
              f"(ended {t0}, load {os.getloadavg()[0]:.1f}):")
        for name in trees:
            print(f"  {name:5s} median {statistics.median(walls[name]):.2f}  runs "
                  + " ".join(f"{w:.2f}" for w in walls[name]) + f"  processes left {max(lefts[name])}")
        print(f"  this / base = {mt / mb:.2f} ({mb - mt:+.2f} s saved by this tree)")


if __name__ == "__main__":
    main()
