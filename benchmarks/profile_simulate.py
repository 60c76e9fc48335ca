"""Where the CPU of a no-frames ``dpp simulate`` goes: milliseconds of CPU per simulated
second, by part, for one recording written serially (the loop and the recording on one
thread, which is what one core can do at best).

    python benchmarks/profile_simulate.py [--episodes 10] [--repeats 3]

Each part is timed with ``time.thread_time`` around the function that does it, so the
figures hold on a loaded machine better than wall time does (run it under the CPU lock all
the same). Parts nest: the recording's total contains its sub-parts, and "other" is the
rest of ``run_job`` (the runner's Python, episode starts and ends, closing the file). The
chunk close is mcap's own writer method; it is timed by its (private) name and skipped if a
future mcap renames it. The first run warms the caches and is not counted; the figures are
medians over the repeats.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mcap.writer  # noqa: E402

import ingest.stages.simulate as simulate  # noqa: E402
import pipeline.simulator as simulator  # noqa: E402
from ingest.recording import mcapout, rowpack, wire  # noqa: E402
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
        setattr(owner, name, _timed(fn, label, spent))
        found.append(label)
    return found


def profile(episodes: int, repeats: int) -> tuple[float, float, dict[str, float], list[str]]:
    spent: collections.Counter = collections.Counter()
    labels = instrument(spent)
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text((ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text())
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10, help="episodes in the recording (default 10)")
    ap.add_argument("--repeats", type=int, default=3, help="counted runs after one warm-up (default 3)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.repeats < 1:
        ap.error(f"--episodes and --repeats must be >= 1 (got {args.episodes}, {args.repeats})")
    simulated, total, med, labels = profile(args.episodes, args.repeats)
    print(f"no-frames run_job, serial, {args.episodes} episodes ({simulated:.0f} s simulated), "
          f"median of {args.repeats}: CPU ms per simulated s")
    loop = sum(v for k, v in med.items() if k.startswith("loop"))
    recording = med.get("recording, all (write_segment)", 0.0)
    for label in labels:
        print(f"  {label:46s} {med[label]:7.3f}")
    print(f"  {'other (the rest of run_job)':46s} {total - loop - recording:7.3f}")
    print(f"  {'whole run_job':46s} {total:7.3f}   ({1e3 / total:.0f} simulated s per CPU s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
