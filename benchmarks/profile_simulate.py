"""Where the CPU of a no-frames ``dpp simulate`` goes: milliseconds of CPU per simulated
second, by part, for one recording written serially (the loop and the recording on one
thread, which is what one core can do at best).

    python benchmarks/profile_simulate.py [--episodes 10] [--repeats 3]

Each part is timed with ``time.thread_time`` around the function that does it, so the
figures hold on a loaded machine better than wall time does (run it under the CPU lock all
the same). Parts nest: the recording's total contains its sub-parts, and "other" is the
rest of ``run_job`` (the runner's Python, episode starts and ends, closing the file). The
chunk close is ingest.recording.chunkclose's (the project's, since session 17) and, where
the writer closes a chunk itself (or in a tree before it), mcap's own writer method, timed
by its (private) name and skipped if a future mcap renames it. The first run warms the caches and is not counted; the figures are
medians over the repeats.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import subprocess
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
# --base runs this script in children with DPP_PROFILE_ROOT set to the checkout they measure
TREE = Path(os.environ.get("DPP_PROFILE_ROOT", ROOT)).resolve()
sys.path.insert(0, str(TREE))

import mcap.writer  # noqa: E402
import zstandard  # noqa: E402

import ingest.stages.simulate as simulate  # noqa: E402
import pipeline.simulator as simulator  # noqa: E402
from ingest.recording import mcapout, recorder, rowpack, wire  # noqa: E402
from ingest.stages import segmentwrite  # noqa: E402

try:  # the one-call segment path (a tree before it has none)
    from ingest.recording import segmentchunk  # noqa: E402
except ImportError:
    segmentchunk = None
try:  # the chunk close of the project's own (a tree before it has none: mcap's close only)
    from ingest.recording import chunkclose  # noqa: E402
except ImportError:
    chunkclose = None
from ingest.thresholds import ThresholdsFile  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

# (label, owner, attribute); an owner is a module or a class
PARTS: tuple[tuple[str, Any, str], ...] = (
    ("loop: compiled advance", simulator, "advance"),
    ("loop: copying a segment out (take_segment)", simulator, "take_segment"),
    ("recording, all (write_segment)", simulate, "write_segment"),
    ("  batch messages packed (Rows.encode)", rowpack.Rows, "encode"),
    ("  other batch encoding (wire.encode_batch)", wire, "encode_batch"),
    ("  messages into the chunk (McapOut.write)", mcapout.McapOut, "write"),
    ("  chunk close (zstd, CRCs, indexes)", mcap.writer.Writer, "_Writer__finalize_chunk"),
    ("", getattr(chunkclose, "ChunkClose", None), "close"),
    ("    of it: zstd", zstandard, "compress"),
    ("", chunkclose, "zstd_frame"),
    ("    of it: CRC-32 (the project's close)", chunkclose, "crc32"),
    ("  one-call segments (SegmentChunker.write, all)", getattr(segmentchunk, "SegmentChunker", None), "write"),
    ("    of it: the kernel (_segment)", segmentchunk, "_segment"),
    ("    of it: records into the chunk (add_records)", mcapout._ChunkFastPath, "add_records"),
    ("  batch streams (Recorder.add_rows, all)", recorder.Recorder, "add_rows"),
    ("  events (write_segment's _write_events, all)", segmentwrite, "_write_events"),
    ("    paddle poses (blade_quaternions)", segmentwrite, "blade_quaternions"),
    ("    paddle poses (Recorder.add_paddle_poses)", recorder.Recorder, "add_paddle_poses"),
    ("    impacts (Recorder.add_impacts)", recorder.Recorder, "add_impacts"),
    ("episode setup (EpisodeRunner.__init__)", simulator.EpisodeRunner, "__init__"),
    ("episode start and end (Recorder.episode_*)", recorder.Recorder, "episode_start"),
    # the end: run_job's end_episode (since session 17: the pending batches in the one-call
    # path's kernel, whose time the kernel's row above then includes too), else episode_end
    ("", simulate, "end_episode") if hasattr(simulate, "end_episode") else ("", recorder.Recorder, "episode_end"),
)


class _Serial:
    """Stands in for the writer thread: each write runs at once, on the caller's thread."""

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        fn(*args, **kwargs)

    def close(self) -> None:
        pass


def _timed(fn: Callable[..., Any], label: str, spent: collections.Counter) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[label] += time.thread_time() - t
    return wrapper


def instrument(spent: collections.Counter) -> list[str]:
    """Wraps every part that exists; returns the labels of those that do."""
    simulate.WriteThread = _Serial
    found = []
    for label, owner, name in PARTS:
        fn = getattr(owner, name, None)
        if fn is None:
            continue
        label = label or found[-1]  # "": timed with the part before
        setattr(owner, name, _timed(fn, label, spent))
        if label not in found:
            found.append(label)
    return found


def profile(episodes: int, repeats: int) -> tuple[float, float, dict[str, float], list[str]]:
    spent: collections.Counter = collections.Counter()
    labels = instrument(spent)
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text((TREE / "fixtures" / "thresholds_hand_tuned.json").read_text())
    totals, parts, simulated = [], [], 0.0
    for k in range(repeats + 1):
        spent.clear()
        with tempfile.TemporaryDirectory() as d:
            job = simulate.SimJob(str(Path(d) / "p.mcap"), 100, 0, episodes, simulate.config_json(cfg), th)
            t0 = time.thread_time()
            records = simulate.run_job(job)
            cpu = time.thread_time() - t0
        simulated = sum(r.duration_s for r in records)
        if k == 0:
            continue  # warm-up
        totals.append(1e3 * cpu / simulated)
        parts.append({label: 1e3 * spent[label] / simulated for label in labels})
    med = {label: statistics.median(p[label] for p in parts) for label in labels}
    return simulated, statistics.median(totals), med, labels


def cprofile(episodes: int, top: int) -> int:
    """One serial no-frames run_job under cProfile (the Python side of the run: compiled
    code shows as the call that enters it)."""
    import cProfile
    import pstats

    simulate.WriteThread = _Serial
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text((TREE / "fixtures" / "thresholds_hand_tuned.json").read_text())
    prof = cProfile.Profile()
    for k in range(2):
        with tempfile.TemporaryDirectory() as d:
            job = simulate.SimJob(str(Path(d) / "p.mcap"), 100, 0, episodes, simulate.config_json(cfg), th)
            if k:
                prof.enable()
            simulate.run_job(job)
            prof.disable()
    st = pstats.Stats(prof)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    return 0


def against_base(base: Path, rounds: int, episodes: int, repeats: int) -> int:
    """This checkout against the checkout ``base``: children of this script measuring one
    tree each (DPP_PROFILE_ROOT), taking turns (the order swapped every round), each printing
    its medians; then per part the median over the rounds in each tree and the ratio
    here / base (below 1: less CPU here), and the paired ratio: the median over the rounds of
    here / base within a round. A part the base lacks is left blank."""
    runs: dict[str, list[dict]] = {"base": [], "here": []}
    for r in range(rounds):
        order = (("base", base), ("here", ROOT)) if r % 2 == 0 else (("here", ROOT), ("base", base))
        for key, tree in order:
            env = dict(os.environ, DPP_PROFILE_ROOT=str(tree))
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--episodes", str(episodes),
                                  "--repeats", str(repeats), "--json"], env=env, capture_output=True, text=True,
                                 check=True)
            runs[key].append(json.loads(out.stdout.strip().splitlines()[-1]))
        h = runs["here"][-1]["parts"]["whole run_job"]
        b = runs["base"][-1]["parts"]["whole run_job"]
        print(f"round {r + 1}: whole run_job base {b:.3f}, here {h:.3f} ms CPU per simulated s", flush=True)
    labels = list(runs["here"][0]["parts"])
    print(f"\nno-frames run_job, serial, {episodes} episodes, CPU ms per simulated s: medians of {rounds} rounds "
          f"(each the median of {repeats} runs)\n  base {base}\n  here {ROOT}")
    print(f"  {'':50s} {'base':>7s} {'here':>7s} {'ratio':>6s} {'paired':>7s}")
    for label in labels:
        h = statistics.median(r["parts"][label] for r in runs["here"])
        have = [r["parts"][label] for r in runs["base"] if label in r["parts"]]
        if len(have) == len(runs["base"]):
            b = statistics.median(have)
            # paired: the median over the rounds of here / base within a round (the two children
            # of a round ran back to back, so a load that drifts over the run cancels better)
            pairs = [rh["parts"][label] / rb["parts"][label] for rh, rb in zip(runs["here"], runs["base"])
                     if rb["parts"][label]]
            paired = f"{statistics.median(pairs):7.2f}" if pairs else ""
            print(f"  {label:50s} {b:7.3f} {h:7.3f} {h / b if b else float('nan'):6.2f} {paired}")
        else:
            print(f"  {label:50s} {'':7s} {h:7.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10, help="episodes in the recording (default 10)")
    ap.add_argument("--repeats", type=int, default=3, help="counted runs after one warm-up (default 3)")
    ap.add_argument("--cprofile", type=int, metavar="N", default=0,
                    help="instead: one serial run_job under cProfile (after a warm-up), its N top functions "
                         "by own time and by cumulative time")
    ap.add_argument("--base", type=Path, metavar="DIR",
                    help="compare with the checkout DIR (e.g. git worktree add --detach DIR main), "
                         "children taking turns; run it under the CPU lock")
    ap.add_argument("--rounds", type=int, default=5, help="with --base: children per tree (default 5)")
    ap.add_argument("--json", action="store_true", help="print the medians as one JSON line")
    args = ap.parse_args(argv)
    if args.base is not None:
        return against_base(args.base.resolve(), args.rounds, args.episodes, args.repeats)
    if args.cprofile:
        return cprofile(args.episodes, args.cprofile)
    if args.episodes < 1 or args.repeats < 1:
        ap.error(f"--episodes and --repeats must be >= 1 (got {args.episodes}, {args.repeats})")
    simulated, total, med, labels = profile(args.episodes, args.repeats)
    if args.json:
        loop = sum(v for k, v in med.items() if k.startswith("loop"))
        recording = med.get("recording, all (write_segment)", 0.0)
        outside = sum(v for k, v in med.items() if k.startswith("episode"))
        parts = {**med, "other (the rest of run_job)": total - loop - recording - outside, "whole run_job": total}
        print(json.dumps({"simulated_s": simulated, "parts": parts}))
        return 0
    print(f"no-frames run_job, serial, {args.episodes} episodes ({simulated:.0f} s simulated), "
          f"median of {args.repeats}: CPU ms per simulated s")
    loop = sum(v for k, v in med.items() if k.startswith("loop"))
    recording = med.get("recording, all (write_segment)", 0.0)
    outside = sum(v for k, v in med.items() if k.startswith("episode"))
    for label in labels:
        print(f"  {label:50s} {med[label]:7.3f}")
    print(f"  {'other (the rest of run_job)':50s} {total - loop - recording - outside:7.3f}")
    print(f"  {'whole run_job':50s} {total:7.3f}   ({1e3 / total:.0f} simulated s per CPU s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
