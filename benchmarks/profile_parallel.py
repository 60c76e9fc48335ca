"""Where the serial time of ``dpp estimate`` and ``dpp ingest`` with 2 workers goes, by CPU time
(prints figures, asserts nothing).

A wall-clock 1 -> 2 worker ratio on a shared 2-core machine measures the load more than the
design, so this measures CPU seconds, which the load changes much less, and derives from them
the best speed-up the design could give on two idle cores (an Amdahl bound):

- one worker (in-process): the process's CPU over all its threads (getrusage) and the main
  thread's (``time.thread_time``);
- two workers, a pool started by the call itself (cold, as a ``dpp`` command does) and a pool
  started and warmed before the call (warm): the driver's CPU (getrusage of this process, all
  threads, and its main thread) and, inside every worker, a probe around each task (the
  worker's own CPU from getrusage at the task's start and end, its pid and wall clock): so a
  worker's start-up (interpreter, imports, compiled kernels' cache, warm-up) is its CPU before
  its first task, its task CPU the sum over its tasks, and its idle time at the end the wall
  between its last result and the call's end. A forkserver's own CPU (its imports and warm-up,
  paid once for the workers it forks) is read from /proc while it runs.

The bound: with two idle cores the 2-worker wall is at least max(all CPU / 2, the longest
single chain: a worker's start-up plus its tasks, or the driver's main thread), and the
1-worker wall at least max(its main thread's CPU, its CPU / 2); bound = the second over the
first (the "single-threaded" variant uses the 1-worker process CPU instead: what the ratio
would be if one worker had no helper threads to put on the second core). It bounds the
speed-up where one worker runs at its CPU limit (estimate's single-threaded task does); a
1-worker run that also waits (ingest's reads and writers) leaves a second worker more room.
A warm pool's start-up was paid before the call and is left out. With --runs > 1 only a
process's first cold call starts its forkserver (later ones fork from the running one).

Stages: ``estimate`` (bench_estimate.py section 5's input: 32 default throws with JPEG frames in
8 recordings, simulated and ingested once into .cache/profile_parallel/) and ``ingest``
(bench_ingest.py's 8 recordings, made by it in .cache/bench_ingest/). With ``--base TREE`` (a
checkout of another revision, e.g. ``git worktree add --detach /tmp/base main``) each round
runs a fresh process of each tree, alternated, on the same inputs.

Usage: python benchmarks/profile_parallel.py --stage estimate|ingest [--rounds 3] [--base TREE]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent

PROBE = r'''
import json, os, resource, time

def _cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

def _timed(fn, task):
    c0, w0 = _cpu(), time.time()
    out = fn(task)
    p = {"pid": os.getpid(), "cpu0": c0, "cpu1": _cpu(), "w0": w0, "w1": time.time()}
    with open(os.environ["PAR_PROBE_LOG"], "a") as f:  # one short line per task (O_APPEND)
        f.write(json.dumps(p) + "\n")
    return out

def estimate_run(task):
    from ingest.stages import estimate as E
    return _timed(getattr(E, "real_estimate_run", E.estimate_run), task)  # (the driver's is patched)

def ingest_task(task):
    from ingest.filetask import ingest_task as fn
    return _timed(fn, task)
'''

CHILD = r'''
import json, os, resource, shutil, sys, tempfile, time
tree, stage, inputs, runs = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), int(sys.argv[4])
sys.path.insert(0, tree)
import psutil
import _par_probe as P
LOG = os.environ["PAR_PROBE_LOG"]

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

def forkservers():
    out = {}
    for c in psutil.Process().children(recursive=True):
        try:
            if "forkserver" in " ".join(c.cmdline()):
                t = c.cpu_times()
                out[c.pid] = t.user + t.system
        except psutil.Error:
            pass
    return out

def measured(call):
    open(LOG, "w").close()
    fs0 = forkservers()
    c0, m0, t0 = cpu(), time.thread_time(), time.time()
    s = call()
    t1 = time.time()
    c1, m1 = cpu(), time.thread_time()
    fs1 = forkservers()
    probes = [json.loads(x) for x in open(LOG) if x.strip()]
    by = {}
    for p in probes:
        by.setdefault(p["pid"], []).append(p)
    workers = []
    for pid, ps in by.items():
        if pid == os.getpid():
            continue  # tasks the driver ran itself (while the pool started) are in its own CPU
        ps.sort(key=lambda p: p["w0"])
        workers.append({"start_cpu": ps[0]["cpu0"], "task_cpu": sum(p["cpu1"] - p["cpu0"] for p in ps),
                        "tasks": len(ps), "first_w": ps[0]["w0"] - t0, "idle_end": t1 - ps[-1]["w1"]})
    here = [p for p in probes if p["pid"] == os.getpid()]
    return s, {"wall": t1 - t0, "driver_cpu": c1 - c0, "driver_main": m1 - m0,
               "forkserver_cpu": sum(v - fs0.get(k, 0.0) for k, v in fs1.items()), "workers": workers,
               "driver_tasks": len(here), "driver_task_cpu": sum(p["cpu1"] - p["cpu0"] for p in here)}

out = {"one": [], "cold": [], "warm": []}
if stage == "estimate":
    from ingest.dataset import Dataset
    from ingest.stages import estimate as E
    from ingest.executors import LocalExecutor
    ds = inputs["dataset"]
    E.estimate_dataset(ds, Dataset(ds).run_ids[:1], force=True)  # this process warm (imports, kernels)
    real = E.real_estimate_run = E.estimate_run
    for _ in range(runs):
        c0, m0, t0 = cpu(), time.thread_time(), time.time()
        s = E.estimate_dataset(ds, force=True)
        out["one"].append({"wall": time.time() - t0, "cpu": cpu() - c0, "main": time.thread_time() - m0})
        E.estimate_run = P.estimate_run
        try:
            _, r = measured(lambda: E.estimate_dataset(ds, workers=2, force=True))
            out["cold"].append(r)
            pool = LocalExecutor(2)
            list(pool.run(E.warm_up, [None, None]))
            _, r = measured(lambda: E.estimate_dataset(ds, executor=pool, force=True))
            pool.close()
            out["warm"].append(r)
        finally:
            E.estimate_run = real
    out["work"] = {"runs": s.runs, "simulated_s": s.simulated_s, "frames": s.frames}
else:
    from ingest import ingest as I
    from ingest.executors import InlineExecutor, LocalExecutor, warm_up
    files = inputs["files"]
    real = I.ingest_task

    outs = []

    def go(**kw):  # the dataset removed later (outside the timed call)
        outs.append(tempfile.mkdtemp(prefix="par_ingest_"))
        s = I.ingest(files, outs[-1], **kw)
        assert s.exit_code == 0 and s.ingested == len(files), s.failed
        return s

    def clean():
        while outs:
            shutil.rmtree(outs.pop(), ignore_errors=True)
    go(executor=InlineExecutor())
    clean()
    for _ in range(runs):
        c0, m0, t0 = cpu(), time.thread_time(), time.time()
        go(executor=InlineExecutor())
        out["one"].append({"wall": time.time() - t0, "cpu": cpu() - c0, "main": time.thread_time() - m0})
        clean()
        I.ingest_task = P.ingest_task
        try:
            _, r = measured(lambda: go(workers=2))
            out["cold"].append(r)
            clean()
            pool = LocalExecutor(2)
            list(pool.run(warm_up, [0.3, 0.3]))
            _, r = measured(lambda: go(executor=pool))
            pool.close()
            out["warm"].append(r)
            clean()
        finally:
            I.ingest_task = real
    out["work"] = {"files": len(files)}
print(json.dumps(out))
'''


def estimate_inputs() -> dict:
    """bench_estimate.py section 5's dataset, made once: 32 default throws, JPEG frames, 8 files."""
    sys.path.insert(0, str(ROOT))
    folder = ROOT / ".cache" / "profile_parallel" / "estimate-32x8"
    done = folder / ".complete"
    if not done.exists():
        import shutil

        from ingest.ingest import ingest
        from ingest.stages.simulate import simulate_batch
        from pipeline.params import SimConfig
        if folder.exists():
            shutil.rmtree(folder)
        thresholds = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
        simulate_batch(folder / "runs", 32, 9, SimConfig(), thresholds, workers=2, per_file=4)
        s = ingest([str(folder / "runs")], str(folder / "ds"), workers=2)
        if s.exit_code:
            raise SystemExit(f"ingest failed: {s.failed}")
        done.write_text("ok\n")
    return {"dataset": str(folder / "ds")}


def ingest_inputs() -> dict:
    folder = ROOT / ".cache" / "bench_ingest" / "default-8x10"
    if not (folder / ".complete").exists():
        raise SystemExit("run benchmarks/bench_ingest.py once first (it makes the 8 recordings)")
    return {"files": sorted(str(p) for p in folder.glob("*.mcap"))}


def bound(one: dict, two: dict, cold: bool) -> tuple[float, float, dict]:
    """(bound on 2 idle cores, the single-threaded variant, the figures it came from); a warm pool's
    start-up was paid before the call and is not counted."""
    chains = [(w["start_cpu"] if cold else 0.0) + w["task_cpu"] for w in two["workers"]]
    allcpu = two["driver_cpu"] + sum(chains) + two["forkserver_cpu"]
    chain = max(chains + [two["driver_main"]])
    t2 = max(allcpu / 2, chain)
    t1 = max(one["main"], one["cpu"] / 2)
    return t1 / t2, one["cpu"] / t2, {"all_cpu": allcpu, "chain": chain, "t2_min": t2, "t1_min": t1}


def summarise(tree: str, res: list[dict]) -> None:
    med = statistics.median
    ones = [o for r in res for o in r["one"]]
    w1 = med(o["wall"] for o in ones)
    print(f"tree {tree}: {len(ones)} runs of each variant (medians)")
    print(f"  1 worker, in-process: wall {w1:.2f} s; CPU, all threads {med(o['cpu'] for o in ones):.2f} s, "
          f"main thread {med(o['main'] for o in ones):.2f} s")
    for kind in ("cold", "warm"):
        twos = [t for r in res for t in r[kind]]
        ws = [w for t in twos for w in t["workers"]]
        bs = [bound(o, t, kind == "cold") for o, t in zip(ones, twos)]
        print(f"  2 workers, {kind} pool: wall {med(t['wall'] for t in twos):.2f} s -> 1 -> 2 workers "
              f"{w1 / med(t['wall'] for t in twos):.2f}x (the goal's wall figure, loaded)")
        print(f"    driver CPU {med(t['driver_cpu'] for t in twos):.2f} s (main thread {med(t['driver_main'] for t in twos):.2f}; "
              f"of it {med(t['driver_tasks'] for t in twos):.0f} task(s) it ran itself, "
              f"{med(t['driver_task_cpu'] for t in twos):.2f} s); forkserver {med(t['forkserver_cpu'] for t in twos):.2f} s")
        if ws:
            print(f"    per worker (median of {len(ws)}): start-up CPU before its first task{'' if kind == 'cold' else ' (before the call)'} {med(w['start_cpu'] for w in ws):.2f} s, "
                  f"tasks {med(w['task_cpu'] for w in ws):.2f} s CPU ({med(w['tasks'] for w in ws):.0f} tasks), "
                  f"first task at {med(w['first_w'] for w in ws):.2f} s wall, idle at the end {med(w['idle_end'] for w in ws):.2f} s")
        print(f"    CPU in all {med(b[2]['all_cpu'] for b in bs):.2f} s, longest chain {med(b[2]['chain'] for b in bs):.2f} s "
              f"-> 2-worker wall >= {med(b[2]['t2_min'] for b in bs):.2f} s on 2 idle cores; 1 worker >= "
              f"{med(b[2]['t1_min'] for b in bs):.2f} s: Amdahl bound {med(b[0] for b in bs):.2f}x "
              f"({med(b[1] for b in bs):.2f}x were one worker single-threaded)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=("estimate", "ingest"), required=True)
    ap.add_argument("--rounds", type=int, default=3, help="fresh processes per tree (alternated)")
    ap.add_argument("--runs", type=int, default=1, help="runs of each variant per process")
    ap.add_argument("--base", default="", help="another tree to alternate with (a checkout of the baseline)")
    ap.add_argument("--json", action="store_true", help="print the raw figures too")
    a = ap.parse_args()
    inputs = estimate_inputs() if a.stage == "estimate" else ingest_inputs()
    trees = [str(ROOT)] + ([str(pathlib.Path(a.base).resolve())] if a.base else [])
    res: dict[str, list[dict]] = {t: [] for t in trees}
    with tempfile.TemporaryDirectory() as probe_dir:
        pathlib.Path(probe_dir, "_par_probe.py").write_text(PROBE)
        for _ in range(a.rounds):
            for tree in trees:
                env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, probe_dir]),
                           PAR_PROBE_LOG=str(pathlib.Path(probe_dir, "probes.jsonl")))
                r = subprocess.run([sys.executable, "-c", CHILD, tree, a.stage, json.dumps(inputs), str(a.runs)],
                                   cwd=tree, env=env, capture_output=True, text=True)
                if r.returncode:
                    raise SystemExit(f"{tree}: {r.stderr[-3000:]}")
                res[tree].append(json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"stage {a.stage}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for tree in trees:
        summarise(tree, res[tree])
    if a.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
