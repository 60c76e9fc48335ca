"""The simulator's speeds, shared by bench_simulate.py (in process) and its --baseline
children (``python benchmarks/simspeeds.py ROOT FRAMES EPISODES``: the checkout at ROOT
measured, one JSON line printed: the loop alone, end to end in wall and CPU time, and end
to end with the process pinned to one CPU, ``e2e_1core``).

The functions import the simulator when called, so that a child measures the checkout
whose root it put first on sys.path, not this one.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path


def loop_speed(cfg, episodes: int, first: int) -> float:
    """Simulated s per wall s of the compiled loop alone (no recording), episodes
    [first, first + episodes) of the default thresholds."""
    import numpy as np

    from ingest.stages.simulate import hot_pixels
    from pipeline import camera as cam
    from pipeline.params import Thresholds
    from pipeline.simulator import EpisodeRunner

    calib, hot = cam.default_stereo(cfg.cameras), hot_pixels(cfg, 0)
    sim, t0 = 0.0, time.perf_counter()
    for ep in range(first, first + episodes):
        run = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([0, ep]), hot_pixels=hot)
        for _ in run.segments():
            pass
        sim += run.result().duration_s
    return sim / (time.perf_counter() - t0)


def end_to_end_speed(cfg, episodes: int, seed: int, thresholds_text: str) -> tuple[float, float]:
    """(simulated s per wall s, per CPU s of this process, all threads) of
    simulate_batch, one worker, the episodes into one file."""
    from ingest.stages.simulate import simulate_batch

    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        s = simulate_batch(Path(d) / "r", episodes, seed, cfg, thresholds_text, workers=1, per_file=episodes)
        return s.simulated_s / s.wall_s, s.simulated_s / (time.process_time() - c0)


def one_core_speed(cfg, episodes: int, seed: int, thresholds_text: str) -> float:
    """Simulated s per wall s of simulate_batch as ``end_to_end_speed``, the process pinned
    to one CPU (the goal's "one core": the writer thread and the loop share it)."""
    import os

    cpus = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(cpus)})
        return end_to_end_speed(cfg, episodes, seed, thresholds_text)[0]
    finally:
        os.sched_setaffinity(0, cpus)


def main(root: str, frames: str, episodes: str) -> None:
    sys.path.insert(0, root)
    from pipeline.params import SimConfig

    cfg = dataclasses.replace(SimConfig(), frames=frames == "1")
    n = int(episodes)
    text = Path(root, "fixtures", "thresholds_hand_tuned.json").read_text()
    loop_speed(cfg, n, 10_000), end_to_end_speed(cfg, n, 99, text)  # warm-up (JIT cache load)
    wall, cpu = end_to_end_speed(cfg, n, 100, text)
    one = one_core_speed(cfg, n, 100, text)
    print(json.dumps({"loop": loop_speed(cfg, n, 1000), "e2e": wall, "e2e_cpu": cpu, "e2e_1core": one}))


if __name__ == "__main__":
    main(*sys.argv[1:4])
