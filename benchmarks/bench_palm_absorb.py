"""Palm's absorbing term on dropped balls: the bounce-down of the passive and the absorbing palm.

    python benchmarks/bench_palm_absorb.py [--kappa 0.41] [--window 0.2] [--seeds 10] [--off-radius]

A ball dropped from rest above the goal (its lowest point 0.3 m and 1.0 m above the impact
plane) onto a palm-only deployment (the default palm: kp 0.35, kd 0.25, follow-through
0.15 s), with perfect sensing (the true state, seed 0) and with the default noisy sensing
(seeds 0 .. N-1, medians). Prints per case the landing (the first true resting contact),
the bounces before it, the time to success (at rest within the goal tolerance for the hold
time) and the largest horizontal excursion of the ball from the goal; and the closed form
of the passive bounce-down on a fixed level blade, t0 (1 + alpha) / (1 - alpha).

With --off-radius instead: 1 m drops at x0 = 0.6, 0.8, 0.85, 0.9 m (up to 0.3 m beyond the
goal radius, where palm's radial gain has tilted the blade), the successes of both palms
with perfect sensing (seed 0) and with noisy sensing (seeds 0 .. N-1).
"""

from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from pipeline.camera import default_stereo  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.deployment import BehaviourSpec, DeploymentSpec  # noqa: E402
from pipeline.params import config_from_dict  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LANDING  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402

GOAL = (0.6, 0.0, 0.0)


def episode(cfg, law, h_m: float, perfect: bool, seed: int, x_m: float = GOAL[0]) -> tuple[float, int, float, float]:
    """(landing [s] (NaN: none), bounces before it, time to success [s] (NaN: failed), largest
    horizontal distance from the goal [m]) of one drop from rest at (x_m, 0)."""
    r = cfg.physics.ball_radius_m
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(seed),
                        initial=np.array([x_m, GOAL[1], h_m + r, 0.0, 0.0, 0.0]), perfect_sensing=perfect)
    impacts, far = [], 0.0
    for seg in run.segments():
        impacts.append(seg.truth_impacts)
        if len(seg.truth):
            far = max(far, float(np.hypot(seg.truth["pos_m"][:, 0] - GOAL[0], seg.truth["pos_m"][:, 1] - GOAL[1]).max()))
    imps = np.concatenate(impacts)
    land = imps["t_s"][imps["kind"] == IMPACT_LANDING]
    t_land = float(land[0]) if len(land) else math.nan
    bounces = int(((imps["kind"] == IMPACT_BOUNCE) & (imps["t_s"] < t_land)).sum()) if len(land) else -1
    res = run.result()
    return t_land, bounces, res.duration_s if res.outcome == "success" else math.nan, far


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kappa", type=float, default=0.41, help="absorb_kappa of the absorbing palm")
    ap.add_argument("--window", type=float, default=0.2, help="its absorb_window_m [m]")
    ap.add_argument("--seeds", type=int, default=10, help="noisy-sensing drops per case")
    ap.add_argument("--off-radius", action="store_true", help="1 m drops beyond the goal radius instead")
    a = ap.parse_args(argv)
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": 8.0}})
    g, alpha = cfg.physics.gravity_mps2, cfg.physics.restitution
    laws = {}
    for name, kw in (("passive", {}), (f"absorbing {a.kappa:g}/{a.window:g} m",
                                       {"absorb_kappa": a.kappa, "absorb_window_m": a.window})):
        palm = BehaviourSpec("palm", "palm", GOAL, 0.35, 0.25, follow_through_tau_s=0.15, task_goal=True, **kw)
        laws[name] = deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot)
    if a.off_radius:
        for x0 in (0.6, 0.8, 0.85, 0.9):
            cells = []
            for name, law in laws.items():
                perfect = math.isfinite(episode(cfg, law, 1.0, True, 0, x0)[2])
                noisy = sum(math.isfinite(episode(cfg, law, 1.0, False, s, x0)[2]) for s in range(a.seeds))
                cells.append(f"{name}: perfect {'success' if perfect else 'failed'}, noisy {noisy}/{a.seeds}")
            print(f"1 m drop at x0 = {x0} m (goal radius {GOAL[0]} m): " + "; ".join(cells))
        return 0
    for h in (0.3, 1.0):
        print(f"drop from {h} m: closed form of the passive bounce-down t0 (1+a)/(1-a) = "
              f"{math.sqrt(2 * h / g) * (1 + alpha) / (1 - alpha):.3f} s")
        for name, law in laws.items():
            land, n, done, far = episode(cfg, law, h, True, 0)
            print(f"  {name:24s} perfect sensing: landing {land:.3f} s after {n} bounces, success {done:.3f} s, "
                  f"farthest {far * 100:.1f} cm")
            rows = np.array([episode(cfg, law, h, False, s) for s in range(a.seeds)])
            ok = np.isfinite(rows[:, 2])
            print(f"  {name:24s} noisy sensing ({a.seeds} seeds, medians): landing {np.nanmedian(rows[:, 0]):.3f} s "
                  f"after {np.median(rows[:, 1]):.0f} bounces, success {int(ok.sum())}/{a.seeds} at "
                  f"{np.nanmedian(rows[:, 2]) if ok.any() else math.nan:.3f} s, farthest {np.median(rows[:, 3]) * 100:.1f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
