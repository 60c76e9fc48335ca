"""Report and Rerun-export benchmark.

1. Simulates 1,000 episodes (no frames), ingests them, adds the derived tables the offline
   stages write (states, relabel, invocations; synthetic, as in the tests) and a fitted
   thresholds file, then times ``build_report`` (goal <= 30 s) and measures the report's
   size (goal < 20 MB with its assets) and, in headless Chromium, the time to open it
   (first screen drawn, goal < 3 s) and to draw every figure.
2. Simulates one recording of about 30 s with JPEG frames and times ``export_rrd`` with
   and without the frames.

Run: .venv/bin/python benchmarks/bench_report.py [--episodes 1000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from dpp.cli import main as dpp  # noqa: E402


def quiet(argv: list[str]) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        rc = dpp(argv)
    if rc:
        raise SystemExit(f"dpp {' '.join(argv)} failed with {rc}")


def folder_size(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def open_times(index: str, repeats: int = 3) -> tuple[list[float], list[float]] | None:
    from test_report_data import BROWSER_ARGS, chromium

    try:
        exe = chromium()
        from playwright.sync_api import sync_playwright
    except Exception as exc:  # no browser here: say so, keep the other figures
        print(f"  (no browser timing: {exc})")
        return None
    first, full = [], []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=BROWSER_ARGS)
        for _ in range(repeats):
            pg = b.new_page(viewport={"width": 1400, "height": 1000})
            errors: list[str] = []
            pg.on("pageerror", lambda e: errors.append(str(e)))
            pg.goto(Path(index).resolve().as_uri())
            pg.wait_for_selector("html[data-ready='1']", timeout=120_000)
            first.append(float(pg.evaluate("+document.documentElement.dataset.firstScreen")) / 1000)
            full.append(float(pg.evaluate("performance.now()")) / 1000)
            if errors or pg.evaluate("document.documentElement.dataset.failed") != "0":
                raise SystemExit(f"report did not draw cleanly: {errors}")
            pg.close()
        b.close()
    return first, full


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--keep", help="work folder to keep (and reuse: simulation and ingest are skipped when done)")
    a = ap.parse_args()
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="dpp-bench-report-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        from reports.html import build_report
        from reports.rerun_export import export_rrd, load_run_from_source
        from reports.source import open_source
        from test_report_data import add_derived, fit_file

        rec, ds = work / "recordings", work / "dataset"
        if not (ds / "dataset.json").exists():
            t = time.perf_counter()
            quiet(["simulate", "--episodes", str(a.episodes), "--seed", "2026", "--out", str(rec), "--no-frames",
                   "--workers", "2", "--per-file", "10", "--quiet"])
            quiet(["ingest", str(rec), "--out", str(ds), "--workers", "2", "--quiet"])
            add_derived(ds)
            print(f"setup: {a.episodes} episodes simulated, ingested and derived tables added in "
                  f"{time.perf_counter() - t:.1f} s")
        fit = fit_file(work / "thresholds.json")
        times = []
        res = None
        for k in range(3):
            out = work / f"report{k}"
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            res = build_report(open_source(ds), out, fit=fit)
            times.append(time.perf_counter() - t)
        assert res is not None
        size = folder_size(Path(res.out_dir))
        print(f"report of {res.n_episodes} episodes: build median {statistics.median(times):.2f} s "
              f"(runs {', '.join(f'{x:.2f}' for x in times)}; goal <= 30 s), {len(res.figures)} figures, "
              f"{len(res.sections) - len(res.missing_sections)}/{len(res.sections)} sections")
        print(f"  size {size / 1e6:.2f} MB in all (page {res.page_bytes / 1e6:.2f} MB, plotly-cartesian.min.js "
              f"{(Path(res.out_dir) / 'assets' / 'plotly-cartesian.min.js').stat().st_size / 1e6:.2f} MB; goal < 20 MB)")
        ot = open_times(res.index)
        if ot:
            first, full = ot
            print(f"  open in headless Chromium: first screen {statistics.median(first):.2f} s (goal < 3 s), "
                  f"every figure drawn {statistics.median(full):.2f} s (medians of {len(first)})")

        # Rerun export of a ~30 s run with frames
        rr_rec = work / "rrd_recording"
        rr_ds = work / "rrd_dataset"
        if not (rr_ds / "dataset.json").exists():
            shutil.rmtree(rr_rec, ignore_errors=True)
            quiet(["simulate", "--episodes", "5", "--seed", "31", "--out", str(rr_rec), "--per-file", "5", "--quiet"])
            quiet(["ingest", str(rr_rec), "--out", str(rr_ds), "--quiet"])
        src = open_source(rr_ds)
        run = src.table("runs").iloc[0]
        data = load_run_from_source(src, run["run_id"])
        for frames in (True, False):
            ts = []
            for k in range(3):
                t = time.perf_counter()
                r = export_rrd(data, work / f"run{k}.rrd", frames=frames)
                ts.append(time.perf_counter() - t)
            nfr = sum(r.frames.values())
            print(f"rerun export of a {run['duration_s']:.1f} s run ({run['frame_encoding']} frames "
                  f"{'on' if frames else 'off'}: {nfr} frames, {sum(r.rows.values())} rows): median "
                  f"{statistics.median(ts):.2f} s, {r.size_bytes / 1e6:.1f} MB")
        summary = {"episodes": res.n_episodes, "build_s": statistics.median(times), "size_bytes": size}
        print(json.dumps(summary))
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
