"""Oracle benchmark: holds per second of catch probe, the observer's velocity error after
catch impacts, hand-tuned success with and without pokes, simulator speed with frames.

Prints figures only (no asserts); each is measured against the simulator's own truth,
sampled at the same frame times as the observer's log. Run:
.venv/bin/python benchmarks/bench_oracle.py [--quick] [--workers N] [--frames]

- holds /s: switches into HOLD (the paddle frozen for want of a usable estimate) per
  simulated second of catch probe (``dpp simulate --probe catch --no-frames``), goal <= 0.05;
  also the total time held.
- velocity RMSE: |v_observer - v_truth| over every logged observer sample in the 100 ms
  after each true impact of the catch probes (sample times (t_i, t_i + 0.1 s]).
- success: hand-tuned thresholds, default throws, pokes off and 0.2 /s, >= 500 throws each,
  95 % Wilson intervals; without frames unless --frames (frames on are ~100x slower).
- speed: simulated s per wall s of the compiled loop with frames (median of runs, goal >= 15).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline import camera as cam  # noqa: E402
from pipeline.controller import load_thresholds  # noqa: E402
from pipeline.features import HOLD  # noqa: E402
from pipeline.params import SimConfig, config_from_dict, with_probe  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE, concat  # noqa: E402
from pipeline.simulator import EpisodeRunner, hot_pixels  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402

HAND_TUNED = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
SEED_PROBE, SEED_THROWS, SEED_POKES = 9101, 9102, 9103
WINDOW_S = 0.1


def _episodes(cfg_dict: dict, probe: str, seed: int, first: int, count: int) -> dict:
    """Run episodes [first, first + count) of a seeded batch; per-batch tallies."""
    cfg = config_from_dict(cfg_dict)
    if probe:
        cfg = with_probe(cfg, probe)
    th, _v, _h = load_thresholds(HAND_TUNED)
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, seed)
    out = {"n": 0, "success": 0, "sim_s": 0.0, "holds": 0, "held_s": 0.0, "sq": 0.0, "n_v": 0, "n_imp": 0}
    for ep in range(first, first + count):
        run = EpisodeRunner(cfg, calib, th, np.random.default_rng([seed, ep]), episode=ep,
                            hot_pixels=hot)
        segs = list(run.segments())
        res = run.result()
        out["n"] += 1
        out["success"] += res.outcome == "success"
        out["sim_s"] += res.duration_s
        md = concat(segs, "modes")
        m = md["mode"]
        into = (m[1:] == HOLD) & (m[:-1] != HOLD)
        out["holds"] += int(into.sum())
        # time held: from each switch into HOLD to the next mode sample that is not HOLD
        t = md["t_s"]
        in_hold = m == HOLD
        out["held_s"] += float(np.sum(np.diff(np.append(t, res.duration_s))[in_hold & (t > t[~in_hold][0])])) \
            if (~in_hold).any() else 0.0
        if probe:
            tr = concat(segs, "truth")
            ob = concat(segs, "observer")
            ti = concat(segs, "truth_impacts")
            hits = ti["t_s"][ti["kind"] == IMPACT_BOUNCE]
            out["n_imp"] += len(hits)
            if not len(hits) or not len(ob):
                continue
            idx = np.searchsorted(tr["t_s"], ob["t_s"])
            ok = (idx < len(tr)) & (tr["t_s"][np.minimum(idx, len(tr) - 1)] == ob["t_s"])
            ob, tv = ob[ok], tr[idx[ok]]
            k = np.searchsorted(hits, ob["t_s"], side="left") - 1   # last impact strictly before the sample
            near = (k >= 0) & (ob["t_s"] - hits[np.maximum(k, 0)] <= WINDOW_S)
            err = ob["vel_mps"][near] - tv["vel_mps"][near]
            out["sq"] += float(np.sum(err * err))
            out["n_v"] += int(near.sum())
    return out


def batch(cfg: SimConfig, probe: str, seed: int, episodes: int, workers: int) -> dict:
    cd = cfg.to_dict()
    chunk = max(1, episodes // (4 * workers))
    parts = [(cd, probe, seed, f, min(chunk, episodes - f)) for f in range(0, episodes, chunk)]
    if workers <= 1:
        outs = [_episodes(*p) for p in parts]
    else:
        with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            outs = list(pool.map(_episodes, *zip(*parts)))
    tot = {k: sum(o[k] for o in outs) for k in outs[0]}
    return tot


def loop_speed(cfg: SimConfig, episodes: int, repeats: int) -> float:
    th, _v, _h = load_thresholds(HAND_TUNED)
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, 0)

    def once(first: int) -> float:
        sim, t0 = 0.0, time.perf_counter()
        for ep in range(first, first + episodes):
            run = EpisodeRunner(cfg, calib, th, np.random.default_rng([0, ep]), hot_pixels=hot)
            for _ in run.segments():
                pass
            sim += run.result().duration_s
        return sim / (time.perf_counter() - t0)

    once(10_000)
    return float(np.median([once(1000 * (k + 1)) for k in range(repeats)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller batches (a smoke run; figures not quotable)")
    ap.add_argument("--workers", type=int, default=1, help="processes (figures do not depend on it)")
    ap.add_argument("--frames", action="store_true", help="success batches with frames on (slow)")
    ap.add_argument("--skip-speed", action="store_true", help="leave out the speed line")
    a = ap.parse_args()
    n_probe = 60 if a.quick else 400
    n_throw = 60 if a.quick else 500
    nof = config_from_dict({"frames": False})

    p = batch(nof, "catch", SEED_PROBE, n_probe, a.workers)
    print(f"catch probe, no frames, {p['n']} episodes (seed {SEED_PROBE}), {p['sim_s']:.0f} simulated s:")
    print(f"  holds {p['holds']} = {p['holds'] / p['sim_s']:.3f} /s (goal <= 0.05), "
          f"time held {p['held_s']:.2f} s = {100 * p['held_s'] / p['sim_s']:.2f} %")
    rmse = np.sqrt(p["sq"] / max(p["n_v"], 1))
    print(f"  observer velocity RMSE in the {1000 * WINDOW_S:.0f} ms after {p['n_imp']} impacts: "
          f"{rmse:.4f} m/s over {p['n_v']} samples")

    base = SimConfig() if a.frames else nof
    label = "frames on" if a.frames else "no frames"
    for name, seed, cfg in (("no pokes", SEED_THROWS, base),
                            ("pokes 0.2 /s", SEED_POKES,
                             dataclasses.replace(base, pokes=base.pokes._replace(rate_hz=0.2)))):
        s = batch(cfg, "", seed, n_throw, a.workers)
        lo, hi = wilson_interval(s["success"], s["n"])
        print(f"hand-tuned, default throws, {name}, {label} (seed {seed}): {s['success']}/{s['n']} = "
              f"{s['success'] / s['n']:.3f} (95 % Wilson {lo:.3f}-{hi:.3f}); holds {s['holds'] / s['sim_s']:.3f} /s")

    if not a.skip_speed:
        sp = loop_speed(SimConfig(), 2 if a.quick else 3, 3)
        print(f"simulator loop with frames: {sp:.1f} simulated s per wall s, one core (median of 3; goal >= 15)")


if __name__ == "__main__":
    main()
