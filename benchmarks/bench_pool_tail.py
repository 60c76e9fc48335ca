"""A pool's tail when the caller did every item: whole one-run `dpp estimate --workers 2` and one-file
`dpp ingest --workers 2` commands, this tree against a base tree (prints figures, asserts nothing).

With ``--workers 2`` the command starts a forkserver that imports the stage's code and loads its
kernels (ingest.preload), and runs items itself while it starts; a batch of one run or one file is
done by the command before the forkserver has forked a worker. Before session 20 the command then
waited for the rest of the forkserver's preload before it ended; now it kills it and ends. Each figure
is the wall time of the command as a fresh process (imports, the pool's start, its end), from this
script's start of the process to its exit, and the processes of its session still alive 0.5 s after
it ended (none expected in either tree: main's forkserver leaves when the command does, once its
preload is done). Each command's CPU time is printed too: user + system seconds of the command and of
every process it started, also those that outlived it (this script is made their "child subreaper",
``PR_SET_CHILD_SUBREAPER``, so that an orphaned forkserver or worker is re-parented to it, and it waits
for each of them before the next command: ``getrusage(RUSAGE_CHILDREN)`` before and after). On a
kernel that refuses it, the CPU time of processes that outlived the command is missing (said so).

- ``estimate``: ``dpp estimate DS --workers 2 --force --quiet`` on a dataset of one run (one recording
  of --episodes episodes with frames, seed 19, made by this tree's ``dpp simulate`` and ``dpp ingest``;
  each tree gets its own copy of the dataset);
- ``ingest``: ``dpp ingest REC --out NEW --workers 2 --quiet`` of that recording into a new dataset;
- ``uptodate``: ``dpp estimate DS --workers 2 --quiet`` on that dataset once estimated (the run is
  skipped: nothing to do; before session 21 the forkserver was started all the same, since then no
  forkserver or pool is started: ingest.stages.runner.run_stage).

The trees alternate within each repetition (the base first in odd repetitions, this tree first in even
ones), after one untimed command of each (its numba cache filled, the page cache warm). Both trees run
with this interpreter and its packages (``PYTHONPATH`` and the working folder set to the tree).

Usage: python benchmarks/bench_pool_tail.py --base FOLDER [--reps 5] [--episodes 2]
       [--only estimate,ingest,uptodate]
(``FOLDER``: a checkout of the base revision, e.g. ``git worktree add --detach /tmp/base main``.)
"""

from __future__ import annotations

import argparse
import ctypes
import os
import resource
import signal
import pathlib
import shutil
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
CACHE = ROOT / ".cache" / "bench_pool_tail"


SUBREAPER = False  # set by main (_become_subreaper)


def _become_subreaper() -> bool:
    """Have orphaned descendants re-parented to this process (Linux's PR_SET_CHILD_SUBREAPER)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _reap_orphans(sid: int, timeout: float = 300.0) -> None:
    """Wait for every child of this process (the command's descendants re-parented here), killing
    the command's session after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            if time.monotonic() > deadline:
                with_kill = True
                try:
                    os.killpg(sid, signal.SIGKILL)
                except OSError:
                    with_kill = False
                print(f"  (processes of the command's session still alive after {timeout:.0f} s: "
                      f"{'killed' if with_kill else 'not killable'})", flush=True)
                deadline = time.monotonic() + timeout
            time.sleep(0.05)


def _cpu_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(args: list[str], tree: pathlib.Path) -> tuple[float, subprocess.CompletedProcess, int, float]:
    """(wall s, the finished process, the processes of its session alive 0.5 s after it ended, CPU s of
    the command and every process it started)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cpu0 = _cpu_children()
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "dpp.cli", *args], cwd=tree, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - t
    time.sleep(0.5)
    left = _session_processes(proc.pid)
    if SUBREAPER:
        _reap_orphans(proc.pid)
    cpu = _cpu_children() - cpu0
    return wall, subprocess.CompletedProcess(proc.args, proc.returncode, out, err), left, cpu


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
        _, r, _, _ = _run(["simulate", "--episodes", str(episodes), "--per-file", str(episodes), "--seed", "19",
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
    global SUBREAPER
    SUBREAPER = _become_subreaper()
    trees = {"base": pathlib.Path(a.base).resolve(), "this": ROOT}
    rec = prepare(a.episodes)
    work = CACHE / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    datasets = {}
    for name in trees:
        datasets[name] = work / f"ds-{name}"
        _, r, _, _ = _run(["ingest", str(rec), "--out", str(datasets[name]), "--quiet"], ROOT)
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
          f"{a.reps} repetitions, trees alternated; load {os.getloadavg()[0]:.1f}; CPU time "
          + ("of the command and every process it started" if SUBREAPER else
             "WITHOUT the processes that outlived the command (PR_SET_CHILD_SUBREAPER refused)"))
    for kind in kinds:
        for name, tree in trees.items():  # untimed: numba cache, page cache
            _, r, _, _ = _run(command(kind, name, -1), tree)
            _check(r, f"{name} {kind} (untimed)")
        walls: dict[str, list[float]] = {n: [] for n in trees}
        cpus: dict[str, list[float]] = {n: [] for n in trees}
        lefts: dict[str, list[int]] = {n: [] for n in trees}
        t_start = time.strftime("%H:%M", time.gmtime())
        for i in range(a.reps):
            order = ["base", "this"] if i % 2 == 0 else ["this", "base"]
            for name in order:
                wall, r, left, cpu = _run(command(kind, name, i), trees[name])
                _check(r, f"{name} {kind}")
                walls[name].append(wall)
                cpus[name].append(cpu)
                lefts[name].append(left)
        t0 = time.strftime("%H:%M UTC", time.gmtime())
        what = {"estimate": "one run", "ingest": "one file", "uptodate": "one run, up to date"}[kind]
        print(f"{kind} --workers 2 ({what}), median of {a.reps} ({t_start}-{t0}, load {os.getloadavg()[0]:.1f}):")
        for label, values in (("wall s", walls), ("CPU s", cpus)):
            for name in trees:
                print(f"  {label:6s} {name:5s} median {statistics.median(values[name]):.2f}  runs "
                      + " ".join(f"{w:.2f}" for w in values[name])
                      + (f"  processes left {max(lefts[name])}" if label == "wall s" else ""))
            mb, mt = statistics.median(values["base"]), statistics.median(values["this"])
            print(f"  {label:6s} this / base = {mt / mb:.2f} ({mb - mt:+.2f} s saved by this tree)")


if __name__ == "__main__":
    main()
