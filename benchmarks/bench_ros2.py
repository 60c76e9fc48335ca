"""ROS 2 ingest benchmark (prints figures, asserts nothing).

A few default simulated recordings (frames on, JPEG, --episodes episodes in one file) are
made once and cached in .cache/bench_ros2/, with their ROS 2 bags (``dpp export ros2``,
mono8 images; and ``--images compressed``, the recording's JPEG bytes). Then, interleaved
and repeated (median of --repeat runs; the machine may be shared, so only figures of one
run are compared with each other):

1. bare read of the bag with the same decoder ``dpp ingest --map`` uses: rosbags' Reader
   over the bag folder, ``deserialize_cdr`` of every message (the yardstick);
2. ``dpp ingest --map fixtures/ros2_map.toml`` of the bag into a fresh dataset, one worker
   in-process;
3. ``dpp ingest`` of the native recording of the same content (the native path).

Printed: messages per second and simulated seconds per wall second of each, and the
ratios ingest / bare read and ROS 2 ingest / native ingest (wall time, medians).
The bag holds one ROS message per sample (the native recording batches ~1 s of samples
per message), so messages per second are not comparable between the two paths; simulated
seconds per wall second are.

Usage: python benchmarks/bench_ros2.py [--episodes 2] [--repeat 5]
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ingest.ingest import ingest  # noqa: E402
from ingest.ros2.export import export_ros2, typestore  # noqa: E402
from ingest.stages.simulate import simulate_batch  # noqa: E402
from ingest.ros2.topicmap import load_map  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


def inputs(folder: pathlib.Path, episodes: int) -> tuple[str, dict[str, str]]:
    done = folder / ".complete"
    if not done.exists():
        if folder.exists():
            shutil.rmtree(folder)
        t = time.perf_counter()
        rec = simulate_batch(folder / "rec", episodes, 21, SimConfig(), THRESHOLDS, per_file=episodes).files[0]
        export_ros2(rec, folder / "bag_raw")
        export_ros2(rec, folder / "bag_jpeg", images="compressed")
        print(f"  (simulated {episodes} episodes and exported their bags into {folder.relative_to(ROOT)} in "
              f"{time.perf_counter() - t:.0f} s)")
        done.write_text("ok\n")
    rec = str(next((folder / "rec").glob("*.mcap")))
    return rec, {"raw": str(folder / "bag_raw"), "jpeg": str(folder / "bag_jpeg")}


def bare_read(bag: str) -> int:
    from rosbags.rosbag2 import Reader

    ts = typestore()
    n = 0
    with Reader(bag) as r:
        for conn, _t, raw in r.messages():
            ts.deserialize_cdr(raw, conn.msgtype)
            n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    rec, bags = inputs(ROOT / ".cache" / "bench_ros2" / f"e{args.episodes}", args.episodes)
    tmap = load_map(ROOT / "fixtures" / "ros2_map.toml")
    times: dict[str, list[float]] = {}
    counts: dict[str, int] = {}
    sim_s = 0.0
    for _ in range(args.repeat):
        for kind, bag in bags.items():
            t = time.perf_counter()
            counts[f"bare {kind}"] = bare_read(bag)
            times.setdefault(f"bare {kind}", []).append(time.perf_counter() - t)
            with tempfile.TemporaryDirectory() as d:
                t = time.perf_counter()
                s = ingest([bag], f"{d}/ds", topic_map=tmap)
                times.setdefault(f"ros2 {kind}", []).append(time.perf_counter() - t)
                assert s.ingested == 1, s.lines()
                counts[f"ros2 {kind}"] = s.messages
                sim_s = s.simulated_s
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            s = ingest([rec], f"{d}/ds")
            times.setdefault("native", []).append(time.perf_counter() - t)
            counts["native"] = s.messages
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"ROS 2 ingest, {args.episodes} episodes ({sim_s:.1f} s simulated), medians of {args.repeat} runs:")
    for k in ("bare raw", "ros2 raw", "bare jpeg", "ros2 jpeg", "native"):
        print(f"  {k:<10} {med[k]:7.3f} s  {counts[k] / med[k]:10,.0f} messages/s  {sim_s / med[k]:7.1f} s/s")
    for kind in bags:
        print(f"  {kind}: ingest --map / bare read {med[f'ros2 {kind}'] / med[f'bare {kind}']:.2f}x wall; "
              f"ingest --map / native ingest {med[f'ros2 {kind}'] / med['native']:.2f}x wall")


if __name__ == "__main__":
    main()
