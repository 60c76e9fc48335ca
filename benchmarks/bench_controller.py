"""Latency of the live controller step and of the bare numba calls under it.

Controller.step is the thin wrapper over pipeline.controller.control_step, the compiled
step the simulator's loop calls (hold rule, switching rule, mirror law, follow-through,
clipping); the calls come at 1 kHz times with a 20 ms old estimate, as on the rig.

Script, no asserts: prints median and p99 [us] per call over N calls with realistic
varying ball estimates (ballistic flights around the goal point, mixed modes, small
estimate noise), after a warm-up that triggers JIT compilation / cache loading.
Goals: median <= 20 us, p99 <= 100 us per Controller.step call.

Run from the repository root:  python benchmarks/bench_controller.py [N]
"""

from __future__ import annotations

import gc
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

import numpy as np  # noqa: E402

from pipeline.controller import Controller, control_step  # noqa: E402
from pipeline.features import choose_mode, features  # noqa: E402
from pipeline.mirror import mirror_reference  # noqa: E402
from pipeline.params import Deployment, Physics, Thresholds  # noqa: E402

GOAL_MEDIAN_US, GOAL_P99_US = 20.0, 100.0


def make_states(n: int, seed: int = 1) -> np.ndarray:
    """(n, 6) ball estimates [m, m/s]: short ballistic arcs from random throws near the goal,
    with apexes from a few cm (palm/catch) to ~1.2 m (juggle), plus 2 mm / 3 cm/s noise."""
    rng = np.random.default_rng(seed)
    g, goal = Physics().gravity_mps2, np.array([0.6, 0.0])
    out = np.empty((n, 6))
    i = 0
    while i < n:
        k = min(n - i, int(rng.integers(20, 120)))
        p0 = goal + rng.normal(0.0, rng.choice([0.02, 0.15]), 2)
        v0 = rng.normal(0.0, rng.choice([0.1, 0.4]), 2)
        apex = rng.choice([0.03, 0.1, 0.8, 1.2]) * rng.uniform(0.5, 1.3)
        vz0 = np.sqrt(2.0 * g * apex)
        t = np.linspace(0.0, 2.0 * vz0 / g, k)
        out[i:i + k, 0:2] = p0 + np.outer(t, v0)
        out[i:i + k, 2] = 0.02 + vz0 * t - 0.5 * g * t * t
        out[i:i + k, 3:5] = v0
        out[i:i + k, 5] = vz0 - g * t
        i += k
    out[:, :3] += rng.normal(0.0, 0.002, (n, 3))
    out[:, 3:] += rng.normal(0.0, 0.03, (n, 3))
    return out


def timed(fn, rows) -> np.ndarray:
    """Per-call wall time [ns] of fn(row) for each row."""
    ts = np.empty(len(rows), dtype=np.int64)
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i, r in enumerate(rows):
            t0 = clock()
            fn(r)
            ts[i] = clock() - t0
    finally:
        if gc_was:
            gc.enable()
    return ts


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    states = make_states(n)
    rows = [states[i] for i in range(n)]  # (6,) C-contiguous float64 views
    dep, phys = Deployment(), Physics()
    ctrl = Controller(Thresholds(), dep, phys)
    law = ctrl.law
    bounds, modes = law.rule.bounds, law.rule.modes
    gx, gy, gz, g = dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, phys.gravity_mps2
    kstate = law.new_state()
    clock = {"t": 0}

    def step(b):
        clock["t"] += 1
        t = clock["t"] * 0.001
        return ctrl.step(t, t - 0.02, b)

    def kernel(b):
        clock["t"] += 1
        t_ns = clock["t"] * 1_000_000
        return control_step(kstate, t_ns, t_ns - 20_000_000, b, True, law.deployment, law.physics, law.robot,
                            *law.kernel_args())

    def feats(b):
        return features(b, gx, gy, gz, g)

    def choose(b):
        return choose_mode(b[2], b[0], b[3], bounds, modes)

    def mirror(b):
        return mirror_reference(1, b, dep, phys)

    cases = [("Controller.step", step), ("control_step (njit, one call)", kernel),
             ("features (njit)", feats), ("choose_mode (njit)", choose), ("mirror_reference (njit)", mirror)]
    for _, fn in cases:  # warm-up: compile or load the numba cache, settle caches
        timed(fn, rows[:2000])
    counts = np.bincount([step(r).mode for r in rows[:20000]], minlength=4)

    print(f"controller latency over {n} calls per row (us per call; goals: median <= {GOAL_MEDIAN_US:g}, "
          f"p99 <= {GOAL_P99_US:g} for Controller.step)")
    print(f"modes in the first 20000 states: juggle {counts[0]}, catch {counts[1]}, palm {counts[2]}, hold {counts[3]}")
    print(f"{'call':34s} {'median':>8s} {'p99':>8s} {'max':>9s}  goal")
    for name, fn in cases:
        us = timed(fn, rows) / 1000.0
        med, p99 = float(np.median(us)), float(np.percentile(us, 99))
        if fn is step:
            ok = "met" if med <= GOAL_MEDIAN_US and p99 <= GOAL_P99_US else "MISSED"
            goal = f"<= {GOAL_MEDIAN_US:g} / <= {GOAL_P99_US:g}: {ok}"
        else:
            goal = "-"
        print(f"{name:34s} {med:8.2f} {p99:8.2f} {us.max():9.1f}  {goal}")


if __name__ == "__main__":
    main()
