"""First run: seconds from starting a command to its first progress on a terminal, with a
cold numba cache (an empty NUMBA_CACHE_DIR: everything compiles) and a warm one (the same
folder afterwards), and when the "compiling, first run only" notice appears.

Each command runs as a fresh process whose stdout and stderr are one pseudo-terminal of
24x120 characters, as a user's terminal is (a pty without a window size has 0 columns, on
which tqdm draws nothing at all: the earlier version of this benchmark waited on such a pty
and reported "none"). Three times per run: the first progress line (the bar drawn, its
elapsed time then ticking twice a second), the first count above 0 (depends on how long
one unit of work takes), and the end. Commands: simulate, ingest, estimate, relabel, fit,
report. Goal: first progress line within 5 s on a warm cache; a visible notice on a cold
one. Baseline in the same run: `dpp --version` (interpreter start and the CLI module).
Also checks that a cold `dpp estimate` does not report "0 s of recordings per s".

    .venv/bin/python benchmarks/bench_firstrun.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import fcntl
import os
import pty
import re
import select
import statistics
import struct
import subprocess
import sys
import tempfile
import termios
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DPP = [sys.executable, "-m", "dpp.cli"]
BAR = re.compile(rb"\| *(\d+)/\d+ \[")
ROWS, COLS = 24, 120


def timed(argv: list[str], cache: Path, cwd: Path) -> dict:
    """Run ``dpp argv`` on a pty; times (s) of the first output, the notice, the first
    progress line, the first count above 0 and the end."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLS, 0, 0))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), COLUMNS=str(COLS), LINES=str(ROWS))
    t0 = time.perf_counter()
    proc = subprocess.Popen(DPP + argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave)
    os.close(slave)
    out = b""
    first = notice = bar = tick = None
    while True:
        r, _, _ = select.select([master], [], [], 0.05)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the child closed the pty
                chunk = b""
            if not chunk:
                break
            now = time.perf_counter() - t0
            out += chunk
            first = now if first is None else first
            if notice is None and b"first run only" in out:
                notice = now
            if bar is None or tick is None:
                counts = [int(m.group(1)) for m in BAR.finditer(out)]
                if counts and bar is None:
                    bar = now
                if tick is None and any(c > 0 for c in counts):
                    tick = now
        elif proc.poll() is not None:
            break
    proc.wait()
    os.close(master)
    text = out.decode(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"dpp {' '.join(argv)} failed ({proc.returncode}):\n{text}")
    return {"first_s": first, "notice_s": notice, "bar_s": bar, "tick_s": tick,
            "total_s": time.perf_counter() - t0, "text": text}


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
        rate = re.search(r"searched in [^,]*, ([^(]*s of recordings per s[^)]*\)?)", cold_est["text"])
        print(f"cold cache: simulate notice after {fmt(cold_sim['notice_s'])}, first progress line after "
              f"{fmt(cold_sim['bar_s'])}, first count after {fmt(cold_sim['tick_s'])}, done in "
              f"{fmt(cold_sim['total_s'])}; estimate notice after {fmt(cold_est['notice_s'])}, first progress "
              f"line after {fmt(cold_est['bar_s'])}, done in {fmt(cold_est['total_s'])}, reports "
              f"'{rate.group(1) if rate else cold_est['text'].strip()[-200:]}'")
        # the rest compiles here too (relabel, the probe simulations, fit, report); a fit needs probes
        timed(["relabel", "ds"], cache, root)
        for b, n in (("palm", 160), ("catch", 320)):
            timed(["simulate", "--probe", b, "--episodes", str(n), "--seed", "4", "--out", f"probes/{b}",
                   "--no-frames", "--per-file", "80", "--workers", "2", "--quiet"], cache, root)
        timed(["ingest", "probes", "--out", "probe-ds", "--quiet"], cache, root)
        fit = ["fit", "probe-ds", "--out", "th.json", "--target", "0.8", "--bootstrap", "10"]
        timed(fit, cache, root)
        report = ["report", "ds", "--out", "report", "--traces", "2"]
        timed(report, cache, root)
        cmds = {"simulate": lambda k: ["simulate", "--episodes", "4", "--seed", "1", "--out", f"rec{k}", "--per-file", "1"],
                "ingest": lambda k: ["ingest", "rec", "--out", f"ds{k}"],
                "estimate": lambda k: ["estimate", "ds", "--force"],
                "relabel": lambda k: ["relabel", "ds", "--force"],
                "fit": lambda k: fit,
                "report": lambda k: ["report", "ds", "--out", f"report{k}", "--traces", "2"]}
        base = statistics.median(timed(["--version"], cache, root)["total_s"] for _ in range(a.repeats))
        worst = 0.0
        parts = []
        for name, argv in cmds.items():
            runs = [timed(argv(k), cache, root) for k in range(a.repeats)]
            med = statistics.median(r["bar_s"] if r["bar_s"] is not None else float("inf") for r in runs)
            tick = statistics.median(r["tick_s"] if r["tick_s"] is not None else float("inf") for r in runs)
            total = statistics.median(r["total_s"] for r in runs)
            notices = [r for r in runs if r["notice_s"] is not None]
            worst = max(worst, med)
            parts.append(f"{name} {med:.1f} s ({med / base:.1f}x dpp --version; first count {tick:.1f} s, "
                         f"done {total:.1f} s)" + (f" (notice shown {len(notices)}x!)" if notices else ""))
        print(f"warm cache, median of {a.repeats}: dpp --version {base:.2f} s; first progress line: " +
              "; ".join(parts) + f". Goal <= 5 s: {'met' if worst <= 5 else 'NOT met'} (worst {worst:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
