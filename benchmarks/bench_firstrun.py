"""First run: seconds from starting a command to its first progress tick on a terminal,
with a cold numba cache (an empty NUMBA_CACHE_DIR: everything compiles) and a warm one
(the same folder afterwards), and when the "compiling, first run only" notice appears.

Each command runs as a fresh process whose stderr is a pseudo-terminal (so the progress
bar and the notice are on, as for a user); the first tick is the first time the bar shows
a count above 0. Goal: first progress within 5 s on a warm cache; a visible notice on a
cold one. Also checks that a cold `dpp estimate` does not report "0 s of recordings per s".

    .venv/bin/python benchmarks/bench_firstrun.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import pty
import re
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DPP = [sys.executable, "-m", "dpp.cli"]
TICK = re.compile(rb"\| *([1-9]\d*)/\d+ ")


def timed(argv: list[str], cache: Path, cwd: Path) -> dict:
    """Run ``dpp argv`` with stderr on a pty; times (s) of the notice, the first tick, the end."""
    master, slave = pty.openpty()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), COLUMNS="120")
    t0 = time.perf_counter()
    proc = subprocess.Popen(DPP + argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=slave)
    os.close(slave)
    err = b""
    notice = tick = None
    while True:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                chunk = b""
            if not chunk:
                break
            err += chunk
            now = time.perf_counter() - t0
            if notice is None and b"first run only" in err:
                notice = now
            if tick is None and TICK.search(err):
                tick = now
        elif proc.poll() is not None:
            break
    out = proc.stdout.read().decode()
    proc.wait()
    os.close(master)
    if proc.returncode != 0:
        raise SystemExit(f"dpp {' '.join(argv)} failed ({proc.returncode}):\n{err.decode(errors='replace')}")
    return {"notice_s": notice, "tick_s": tick, "total_s": time.perf_counter() - t0, "stdout": out}


def fmt(x: float | None) -> str:
    return "none" if x is None else f"{x:.1f} s"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--repeats", type=int, default=3, help="warm runs per command (median reported)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="dpp-bench-firstrun-") as d:
        root = Path(d)
        cache = root / "numba-cache"
        cache.mkdir()
        cold_sim = timed(["simulate", "--episodes", "4", "--seed", "1", "--out", "rec", "--per-file", "1"], cache, root)
        timed(["ingest", "rec", "--out", "ds"], cache, root)
        cold_est = timed(["estimate", "ds"], cache, root)
        rate = re.search(r"searched in [^,]*, ([^(]*s of recordings per s[^)]*\)?)", cold_est["stdout"])
        print(f"cold cache: simulate notice after {fmt(cold_sim['notice_s'])}, first progress after "
              f"{fmt(cold_sim['tick_s'])}, done in {fmt(cold_sim['total_s'])}; estimate notice after "
              f"{fmt(cold_est['notice_s'])}, first progress after {fmt(cold_est['tick_s'])}, done in "
              f"{fmt(cold_est['total_s'])}, reports '{rate.group(1) if rate else cold_est['stdout'].strip()}'")
        timed(["relabel", "ds"], cache, root)  # compile relabel's kernels too
        cmds = {"simulate": lambda k: ["simulate", "--episodes", "4", "--seed", "1", "--out", f"rec{k}", "--per-file", "1"],
                "ingest": lambda k: ["ingest", "rec", "--out", f"ds{k}"],
                "estimate": lambda k: ["estimate", "ds", "--force"],
                "relabel": lambda k: ["relabel", "ds", "--force"]}
        worst = 0.0
        parts = []
        for name, argv in cmds.items():
            runs = [timed(argv(k), cache, root) for k in range(a.repeats)]
            ticks = [r["tick_s"] for r in runs]
            notices = [r["notice_s"] for r in runs if r["notice_s"] is not None]
            med = statistics.median(t if t is not None else float("inf") for t in ticks)
            worst = max(worst, med)
            parts.append(f"{name} {med:.1f} s" + (f" (notice shown {len(notices)}x!)" if notices else ""))
        print(f"warm cache: first progress (median of {a.repeats}) " + ", ".join(parts) +
              f"; goal <= 5 s: {'met' if worst <= 5 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
