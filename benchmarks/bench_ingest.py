"""Ingest benchmark (prints figures, asserts nothing).

A batch of default simulated recordings (frames on, JPEG, 10 episodes per file) is made
once and cached in .cache/bench_ingest/. Then, interleaved and repeated (median of
--repeat runs; this machine may be shared, so the figures of one run are compared with
each other, never with another run's):

1. the bare time-ordered mcap read of the batch: ``make_reader(f).iter_messages()`` over
   every file, one process (the yardstick of the issue);
2. ``dpp ingest`` of the same files into a fresh dataset with one worker (in-process)
   and with two workers (a spawn process pool started and warmed before timing, so the
   figure is the steady state; the cold end-to-end wall time is printed too);

in messages per second and simulated seconds per wall second, the ratio ingest / bare
read and the 1 -> 2 worker speed-up. Peak RSS per worker is ru_maxrss of the worker
processes, for this batch and for one long recording (--long-episodes episodes in one
file) ingested by a fresh worker process, to show that memory does not grow with the
recording length. Last, ``dpp ingest`` as whole commands (fresh processes: imports, a
cold pool, its shutdown) with ``--workers 1`` and ``--workers 2``, interleaved, median of
--commands runs, on the batch and on its first two files.

Usage: python benchmarks/bench_ingest.py [--files 8] [--repeat 5] [--long-episodes 60] [--commands 3]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from ingest.executors import InlineExecutor, LocalExecutor, warm_up  # noqa: E402
from ingest.ingest import ingest  # noqa: E402
from ingest.recording import crc  # noqa: E402
from ingest.stages.simulate import simulate_batch  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


def recordings(folder: pathlib.Path, episodes: int, per_file: int, seed: int) -> list[str]:
    """Simulated default recordings, made once (folder named by the parameters)."""
    done = folder / ".complete"
    if not done.exists():
        if folder.exists():
            shutil.rmtree(folder)
        t = time.perf_counter()
        simulate_batch(folder, episodes, seed, SimConfig(), THRESHOLDS, workers=2, per_file=per_file)
        print(f"  (simulated {episodes} episodes into {folder.relative_to(ROOT)} in {time.perf_counter() - t:.0f} s)")
        done.write_text("ok\n")
    return sorted(str(p) for p in folder.glob("*.mcap"))


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bare_read(files: list[str]) -> tuple[float, int, float]:
    """(wall s, messages, CPU s) of the time-ordered read of every file."""
    t, c = time.perf_counter(), _cpu_s()
    n = 0
    for p in files:
        with open(p, "rb") as f:
            for _ in make_reader(f).iter_messages():
                n += 1
    return time.perf_counter() - t, n, _cpu_s() - c


def timed_ingest(files: list[str], executor) -> tuple[float, object]:
    out = tempfile.mkdtemp(prefix="bench_ingest_ds_")
    try:
        t = time.perf_counter()
        s = ingest(files, out, executor=executor)
        wall = time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if s.exit_code or s.ingested != len(files):
        raise SystemExit(f"ingest failed: {s.failed}")
    return wall, s


def command(files: list[str], workers: int, tree: pathlib.Path | None = None) -> float:
    """Wall seconds of ``dpp ingest FILES --workers N`` as a fresh process (a new dataset);
    ``tree``: run that source tree's dpp (PYTHONPATH and cwd set to it; bench_ingest_cold.py)
    instead of this one's."""
    out = tempfile.mkdtemp(prefix="bench_ingest_ds_")
    env = None if tree is None else dict(os.environ, PYTHONPATH=str(tree))
    try:
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "dpp.cli", "ingest", *files, "--out", out, "--workers",
                            str(workers), "--quiet"], cwd=tree or ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if r.returncode:
        raise SystemExit(f"dpp ingest ({tree or ROOT}) failed: {r.stderr[-2000:]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=8, help="recordings in the batch (10 episodes each)")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of each variant (median)")
    ap.add_argument("--long-episodes", type=int, default=60, help="episodes of the long single recording (0: skip)")
    ap.add_argument("--commands", type=int, default=3, help="runs of each whole-command variant (0: skip)")
    a = ap.parse_args()
    cache = ROOT / ".cache" / "bench_ingest"
    files = recordings(cache / f"default-{a.files}x10", a.files * 10, 10, 2026)
    size_mb = sum(os.path.getsize(p) for p in files) / 1e6
    print(f"batch: {len(files)} default recordings (frames on, JPEG, 10 episodes each), {size_mb:.0f} MB")
    print(f"CRC-32: {crc.implementation()}")

    pool = LocalExecutor(2)
    list(pool.run(warm_up, [0.5, 0.5]))  # both workers started and warm
    inline = InlineExecutor()
    timed_ingest(files[:1], inline)  # warm this process (imports, page cache)
    bare_read(files)
    t_bare, t1, t2, c_bare, c1, c2 = [], [], [], [], [], []
    s1 = s2 = None
    n_msg = 0
    load = os.getloadavg()[0]
    for _ in range(a.repeat):
        dt, n_msg, cpu = bare_read(files)
        t_bare.append(dt)
        c_bare.append(cpu)
        dt, s1 = timed_ingest(files, inline)
        t1.append(dt)
        c1.append(s1.task_cpu_s)
        dt, s2 = timed_ingest(files, pool)
        t2.append(dt)
        c2.append(s2.task_cpu_s)
    load = (load + os.getloadavg()[0]) / 2
    pool.close()
    t = time.perf_counter()
    out = tempfile.mkdtemp(prefix="bench_ingest_ds_")
    cold = ingest(files, out, workers=2)
    cold_wall = time.perf_counter() - t
    shutil.rmtree(out, ignore_errors=True)

    sim_s = s1.simulated_s
    mb, m1, m2 = statistics.median(t_bare), statistics.median(t1), statistics.median(t2)
    print(f"messages {n_msg} ({s1.messages} ingested), simulated {sim_s:.0f} s; median of {a.repeat} runs")
    print(f"{'':34}{'wall s':>8}{'messages/s':>12}{'sim s/s':>10}{'vs bare':>9}")
    for name, w in (("bare mcap read (time-ordered)", mb), ("dpp ingest, 1 worker", m1), ("dpp ingest, 2 workers", m2)):
        print(f"{name:34}{w:8.2f}{n_msg / w:12,.0f}{sim_s / w:10.0f}{mb / w:9.2f}")
    print(f"speed-up 1 -> 2 workers: {m1 / m2:.2f}x (steady state, pool warm); cold start with 2 workers: "
          f"{cold_wall:.2f} s end to end")
    print(f"ingest / bare read on one worker: {mb / m1:.2f}x (goal >= 1.0); per-run min/max 1 worker "
          f"{min(t1):.2f}/{max(t1):.2f} s, bare {min(t_bare):.2f}/{max(t_bare):.2f} s")
    cb, cc1, cc2 = statistics.median(c_bare), statistics.median(c1), statistics.median(c2)
    print(f"CPU per file (load-independent): bare read {cb / len(files) * 1e3:.0f} ms, ingest task "
          f"{cc1 / len(files) * 1e3:.0f} ms in-process, {cc2 / len(files) * 1e3:.0f} ms in the pool -> CPU ratio "
          f"{cb / cc1:.2f} (hashing, CRCs and Parquet encoding run on helper threads, so one worker uses more "
          f"than one CPU)")
    print(f"machine load average during the runs: {load:.1f} on {os.cpu_count()} CPUs (other jobs slow the "
          f"2-worker figure most)")
    print(f"peak RSS per worker, this batch: {s2.peak_worker_rss_mb:.0f} MB (2-worker pool), "
          f"{cold.peak_worker_rss_mb:.0f} MB (cold pool)")

    if a.long_episodes:
        long = recordings(cache / f"long-{a.long_episodes}", a.long_episodes, a.long_episodes, 7)
        size = os.path.getsize(long[0]) / 1e6
        one = LocalExecutor(1)  # a fresh worker process: its ru_maxrss is this file's peak
        wall, s = timed_ingest(long, one)
        one.close()
        print(f"long recording: {a.long_episodes} episodes, {s.simulated_s:.0f} s simulated, {size:.0f} MB, "
              f"{s.messages} messages: ingested in {wall:.2f} s, peak worker RSS {s.peak_worker_rss_mb:.0f} MB "
              f"(goal <= 500 MB whatever the length)")

    if a.commands:
        for batch in (files, files[:2]):
            walls: dict[int, list[float]] = {1: [], 2: []}
            for _ in range(a.commands):
                for w in (1, 2):
                    walls[w].append(command(batch, w))
            w1, w2 = statistics.median(walls[1]), statistics.median(walls[2])
            print(f"whole commands, {len(batch)} files (fresh processes, cold pool), median of {a.commands}: "
                  f"--workers 1 {w1:.2f} s, --workers 2 {w2:.2f} s -> 1 -> 2 workers {w1 / w2:.2f}x")


if __name__ == "__main__":
    main()
