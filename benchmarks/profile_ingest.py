"""Where one worker's main thread spends its time in dpp ingest, against the bare read (prints figures, asserts nothing).

bench_ingest.py's batch (8 default recordings, frames on, 10 episodes each; made by it
and cached in .cache/bench_ingest/) is ingested in-process (``InlineExecutor``, one
worker) in fresh processes, each doing one untimed warm-up and then --runs timed pairs
(the bare time-ordered ``make_reader(f).iter_messages()`` of every file, then the ingest
into a fresh dataset). Printed per tree: the median wall time of each, the median of the
per-pair ratios bare / ingest, and the main thread's CPU time (``time.thread_time``) per
file, in all and for each step, found by wrapping the steps' functions:

- reading chunks: ``McapScan._chunk`` (inflate, chunk CRC unless deferred, index kernel);
- ``ChunkPath.take`` (the compiled path's decoding of a chunk, phase 1 and 2);
- ``ChunkPath.flush`` (accepting pending batches into the buffers);
- the end of a file: ``_Extractor._finish_tables`` (building the tables, waiting for the
  Parquet writers);
- record reads: ``McapScan._body``; the rest of the pass is the remainder.

Then the CPU of every thread of the process per file: the live
threads' from ``/proc/self/task/*/schedstat`` before and after each ingest, the threads that
ended meanwhile (the hashing thread of each file, the committer, the folder's fsync and
empty-file pools) from ``time.thread_time`` around their ``run``, grouped by thread name
(``dpp-parquet_0`` and ``_1`` together), beside the process's own getrusage figure and the bare
read's CPU (one thread) of the same run. Threads without a Python name (pyarrow's, numba's)
are "other". Linux only (``/proc``).

With ``--base REV`` the same is done for the tree of REV (extracted as in
bench_ingest_cold.py), the trees alternated process by process (--rounds of each), so that
both see the same machine load.

Usage: python benchmarks/profile_ingest.py [--runs 3] [--rounds 3] [--base REV]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent

CHILD = r'''
import functools, glob, json, os, re, resource, shutil, sys, tempfile, threading, time
tree, files, runs = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
sys.path.insert(0, tree)

def group(name):
    return re.sub(r"_\d+$", "", re.sub(r"^Thread-\d+.*", "Thread-N", name))

ended = {}  # thread name group -> CPU s of the threads that ended
_run = threading.Thread.run

def counted_run(self):
    c = time.thread_time()
    try:
        _run(self)
    finally:
        k = group(self.name)
        ended[k] = ended.get(k, 0.0) + time.thread_time() - c

threading.Thread.run = counted_run

def threads_now():
    """(live thread id -> (group, CPU s), ended threads' CPU s by group, process CPU s)"""
    names = {t.native_id: t.name for t in threading.enumerate()}
    live = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                ns = int(f.read().split()[0])
        except OSError:
            continue
        tid = int(tid)
        live[tid] = ("main" if tid == os.getpid() else group(names.get(tid, "other")), ns / 1e9)
    r = resource.getrusage(resource.RUSAGE_SELF)
    return live, dict(ended), r.ru_utime + r.ru_stime

def threads_since(a):
    b = threads_now()
    out = {}
    for tid, (k, v) in b[0].items():
        out[k] = out.get(k, 0.0) + v - a[0].get(tid, (k, 0.0))[1]
    for k, v in b[1].items():
        out[k] = out.get(k, 0.0) + v - a[1].get(k, 0.0)
    return {k: v for k, v in out.items() if v > 0}, b[2] - a[2]
from mcap.reader import make_reader
from ingest import chunkpath, extract
from ingest.executors import InlineExecutor
from ingest.ingest import ingest
from ingest.recording import scan

steps = {}
busy = [False]

def wrap(cls, name, label):
    f = getattr(cls, name)
    steps[label] = 0.0

    @functools.wraps(f)
    def timed(*a, **k):
        if busy[0]:
            return f(*a, **k)
        busy[0] = True
        c = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            steps[label] += time.thread_time() - c
            busy[0] = False
    setattr(cls, name, timed)

wrap(scan.McapScan, "_chunk", "reading chunks")
wrap(chunkpath.ChunkPath, "take", "ChunkPath.take")
wrap(chunkpath.ChunkPath, "flush", "ChunkPath.flush")
wrap(extract._Extractor, "_finish_tables", "end of a file")
wrap(scan.McapScan, "_body", "record reads")

def bare():
    t, c = time.perf_counter(), time.thread_time()
    for p in files:
        with open(p, "rb") as f:
            for _ in make_reader(f).iter_messages():
                pass
    bare.cpu = time.thread_time() - c
    return time.perf_counter() - t

def one():
    out = tempfile.mkdtemp(prefix="profile_ingest_ds_")
    try:
        for k in steps:
            steps[k] = 0.0
        before = threads_now()
        t, c = time.perf_counter(), time.thread_time()
        s = ingest(files, out, executor=InlineExecutor())
        wall, cpu = time.perf_counter() - t, time.thread_time() - c
        by_thread, process = threads_since(before)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if s.exit_code or s.ingested != len(files):
        raise SystemExit(f"ingest failed: {s.failed}")
    return wall, cpu, dict(steps), by_thread, process

bare(); one()
out = []
for _ in range(runs):
    b = bare()
    w, c, st, th, proc = one()
    out.append({"bare": b, "bare_cpu": bare.cpu, "wall": w, "cpu": c, "steps": st, "threads": th, "process": proc})
print(json.dumps(out))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed pairs in each process")
    ap.add_argument("--rounds", type=int, default=3, help="fresh processes of each tree")
    ap.add_argument("--base", default=None, help="also profile this revision's tree, alternated with this one")
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_ingest
    from ingest.recording import crc  # (importable once bench_ingest put this tree on the path)

    files = bench_ingest.recordings(ROOT / ".cache" / "bench_ingest" / "default-8x10", 80, 10, 2026)
    trees = {"this tree": ROOT}
    if a.base:
        import bench_ingest_cold

        commit = bench_ingest_cold.base_commit(a.base)
        if commit is None:
            raise SystemExit(f"--base {a.base}: not found in this checkout")
        trees = {f"{a.base} ({commit[:12]})": bench_ingest_cold.base_tree(commit), "this tree": ROOT}
    results: dict[str, list] = {k: [] for k in trees}
    load = [os.getloadavg()[0]]
    for i in range(a.rounds):
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=str(tree))
            r = subprocess.run([sys.executable, "-c", CHILD, str(tree), json.dumps(files), str(a.runs)], cwd=tree,
                               env=env, capture_output=True, text=True)
            if r.returncode:
                raise SystemExit(f"{name} failed: {r.stderr[-2000:]}")
            got = json.loads(r.stdout.strip().splitlines()[-1])
            results[name] += got
            cpu = ", ".join(f"{g['cpu'] * 1e3 / len(files):.0f}" for g in got)
            take = ", ".join(f"{g['steps']['ChunkPath.take'] * 1e3 / len(files):.1f}" for g in got)
            print(f"round {i + 1}, {name}: main-thread CPU {cpu} ms a file, take {take}, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)  # (what a run cut short still shows)
        load.append(os.getloadavg()[0])
    n = len(files)
    print(f"{n} files; {a.rounds} processes x {a.runs} runs per tree; load average {min(load):.1f}-{max(load):.1f} "
          f"on {os.cpu_count()} CPUs; CRC-32: {crc.implementation()} (this process)")
    for name, runs in results.items():
        med = {k: statistics.median(r[k] for r in runs) for k in ("bare", "wall", "cpu")}
        ratio = statistics.median(r["bare"] / r["wall"] for r in runs)
        print(f"{name}: bare read {med['bare']:.2f} s, ingest {med['wall']:.2f} s, bare / ingest {ratio:.2f}x "
              f"(median of the {len(runs)} same-run ratios); main-thread CPU {med['cpu'] * 1e3 / n:.0f} ms a file")
        named = 0.0
        for step in runs[0]["steps"]:
            v = statistics.median(r["steps"][step] for r in runs) * 1e3 / n
            named += v
            print(f"  {step:20} {v:6.1f} ms a file")
        print(f"  {'the rest':20} {med['cpu'] * 1e3 / n - named:6.1f} ms a file")
        groups = sorted({k for r in runs for k in r["threads"]}, key=lambda k: (k != "main", k))
        print(f"  CPU of every thread, ms a file (median of {len(runs)}; the same ingests):")
        total = 0.0
        for k in groups:
            v = statistics.median(r["threads"].get(k, 0.0) for r in runs) * 1e3 / n
            total += v
            if v >= 0.05:
                print(f"    {k:24} {v:6.1f}")
        print(f"    {'sum of the medians':24} {total:6.1f}  (the process, getrusage: "
              f"{statistics.median(r['process'] for r in runs) * 1e3 / n:.1f}; the bare read, one thread: "
              f"{statistics.median(r['bare_cpu'] for r in runs) * 1e3 / n:.1f})")


if __name__ == "__main__":
    main()
