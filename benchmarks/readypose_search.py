"""The ready pose whose passive bounces keep clear of the workspace: a search, measured and
NOT adopted (issue 14, the beam task; README "A ready pose whose passive rebounds all clear
the beam").

    python benchmarks/readypose_search.py --config fixtures/workspace_beam.toml \
        --deployment fixtures/deployment_ferry_far_fitted.json --centre 0.6 0.42 --radius 0.06 \
        --phis 0.45 0.9 0.05 --thetas 0.1 0.45 0.025 --psis -0.5 0.5 0.05

Before the observer's first estimate (about 0.1 s after a throw) the arm waits at its ready
pose, and a low throw can meet that still blade before any behaviour has acted on it. This
script tests a pose against every throw it can meet and searches a grid of poses:

* ``throw_grid``: a deterministic grid over the support of the throw distribution
  (``simulator.draw_throw``: positions on the disc, heights, vertical speeds, horizontal
  velocities up to the maximum speed at evenly spaced bearings), its extremes included;
* ``passive_bounce_hits``: the ball's flight from the throw meets the still blade
  (physics.still_blade_contact, the exact root of the ballistic flight); the rebound is
  physics.restitute with a blade at rest, at every restitution in ``factors`` times the
  physics' (``READY_REBOUNDS``: 0, 1/4, ..., 1 of it: the still blade, and the blade moving
  away along its normal at the impact, as a behaviour that starts moving it just then does);
  each rebound's flight down to the impact plane z = r (from a blade below that plane, back
  down to its own height) must touch no box (the law's inflated boxes,
  obstacles.first_contact, exact to 1 nm);
* ``choose_ready_pose``: among candidate poses within the joint limits whose paddle meets no
  box, those for which no throw of the grid fails that test; of them the one whose blade
  meets the most throws of the grid, ties broken by the smaller joint distance to the
  deployment's ready pose.

What is exact: the flight to the still blade and each rebound's flight against the inflated
boxes. What is a model: the blade is taken as still or moving only along its normal (the
simulator's impact keeps the tangential velocity, so a yawing or rolling blade changes the
rebound only through its normal speed); a blade striking upwards at the impact is not
covered; a throw off the grid is not tested; the rebound is followed to the impact plane,
not through a second bounce. Prints the deployment's own ready pose's score, each --pose's,
and the search's result (with --still-only the restitution factor 1 alone).
"""

from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline.obstacles import first_contact, paddle_hits  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.physics import restitute, still_blade_contact  # noqa: E402
from pipeline.robot import blade_frame_into  # noqa: E402
from pipeline.safety import safety_boxes  # noqa: E402

READY_REBOUNDS = (0.0, 0.25, 0.5, 0.75, 1.0)  # restitution factors of the passive rebound tested


def throw_grid(centre_m, radius_m: float, throw, rings: int = 2, bearings: int = 8, heights: int = 4,
               vzs: int = 4, headings: int = 8) -> np.ndarray:
    """(n, 6) ball states [m, m/s] covering the support of the throw distribution of
    ``throw`` (pipeline.params.Throw) on the disc of radius_m about centre_m (x, y): the
    centre and ``rings`` rings of ``bearings`` points (the outer one on the disc's edge),
    ``heights`` heights and ``vzs`` vertical speeds evenly from the minimum to the maximum,
    and the horizontal velocity 0 or the maximum speed at ``headings`` headings."""
    cx, cy = float(centre_m[0]), float(centre_m[1])
    pos = [(cx, cy)]
    for i in range(1, rings + 1):
        rr = radius_m * i / rings
        pos += [(cx + rr * math.cos(2 * math.pi * j / bearings), cy + rr * math.sin(2 * math.pi * j / bearings))
                for j in range(bearings)]
    hv = [(0.0, 0.0)] + [(throw.hspeed_max_mps * math.cos(2 * math.pi * k / headings),
                          throw.hspeed_max_mps * math.sin(2 * math.pi * k / headings)) for k in range(headings)]
    rows = [(x, y, h, vx, vy, vz)
            for x, y in pos
            for h in np.linspace(throw.height_min_m, throw.height_max_m, heights)
            for vz in np.linspace(throw.vz_min_mps, throw.vz_max_mps, vzs)
            for vx, vy in hv]
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


@njit(cache=True)
def passive_bounce_hits(q, b, g: float, r: float, alpha: float, s_min: float, s_max: float, half_width: float,
                        boxes, factors) -> int:
    """For a ball thrown from b (6,) towards the still blade at pose q (3,) [rad]: -1 when its
    flight does not meet the blade (physics.still_blade_contact), else the number of rebounds
    (physics.restitute off the blade at rest, restitution alpha * factors[k]) whose flight
    down to the impact plane z = r touches one of ``boxes`` (0: every rebound clear)."""
    F = np.empty((3, 3))
    p = np.empty(3)
    v = np.empty(3)
    if still_blade_contact(q, b, g, r, s_min, s_max, half_width, F, p, v) < 0.0:
        return -1
    n = F[2].copy()
    still = np.zeros(3)
    hits = 0
    for k in range(factors.shape[0]):
        out = restitute(v, still, n, alpha * factors[k])
        zend = min(p[2], r)  # down to the impact plane, or back to its own height from a blade below it
        T = (out[2] + math.sqrt(out[2] * out[2] + 2.0 * g * (p[2] - zend))) / g if out[2] > 0.0 or p[2] > zend else 0.0
        tob, _i = first_contact(p, out, T, g, r, boxes)
        if tob >= 0.0:
            hits += 1
    return hits


@njit(cache=True)
def ready_pose_score(q, throws, g: float, r: float, alpha: float, s_min: float, s_max: float, half_width: float,
                     boxes, factors):
    """(met, failing): how many of ``throws`` (n, 6) meet the still blade at q, and how many
    of those have a rebound (any of factors) that touches a box."""
    met = 0
    failing = 0
    for i in range(throws.shape[0]):
        k = passive_bounce_hits(q, throws[i], g, r, alpha, s_min, s_max, half_width, boxes, factors)
        if k >= 0:
            met += 1
            if k > 0:
                failing += 1
    return met, failing


def score_pose(q, throws, phys, robot, boxes, factors=READY_REBOUNDS) -> tuple[int, int]:
    """ready_pose_score with the physics and robot records (pipeline.params)."""
    return ready_pose_score(np.asarray(q, dtype=np.float64), np.ascontiguousarray(throws, dtype=np.float64),
                            phys.gravity_mps2, phys.ball_radius_m, phys.restitution, robot.blade_s_min_m,
                            robot.blade_s_max_m, robot.blade_half_width_m, np.ascontiguousarray(boxes),
                            np.asarray(factors, dtype=np.float64))


def paddle_clear(q, robot, boxes) -> bool:
    """True when the paddle (blade and link) at pose q meets none of ``boxes``."""
    F, W = np.empty((3, 3)), np.empty((5, 3))
    blade_frame_into(float(q[0]), float(q[1]), float(q[2]), F)
    return paddle_hits(F[0], F[1], robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m,
                       np.ascontiguousarray(boxes), W) < 0


def choose_ready_pose(throws, phys, robot, boxes, phis, thetas, psis, reference, factors=READY_REBOUNDS):
    """The candidate pose (phi, theta, psi) of the grid phis x thetas x psis [rad] (each within
    the robot's joint limits) whose paddle meets no box, for which no throw fails the passive
    bounce test, and whose blade meets the most throws; ties to the smaller joint distance
    from ``reference``. Returns (pose (3,), met, table) with table the rows (phi, theta, psi,
    met, failing) of every clear candidate; (None, 0, table) when no candidate passes."""
    lim = (robot.phi_max_rad, robot.theta_max_rad, robot.psi_max_rad)
    ref = np.asarray(reference, dtype=np.float64)
    table, best, best_key = [], None, None
    for phi in phis:
        for th in thetas:
            for ps in psis:
                q = np.array([phi, th, ps], dtype=np.float64)
                if np.any(np.abs(q) > lim) or not paddle_clear(q, robot, boxes):
                    continue
                met, failing = score_pose(q, throws, phys, robot, boxes, factors)
                table.append((float(phi), float(th), float(ps), met, failing))
                if failing == 0:
                    key = (-met, float(np.linalg.norm(q - ref)))
                    if best_key is None or key < best_key:
                        best, best_key = q, key
    return best, (0 if best_key is None else -best_key[0]), table


def _axis(start: float, stop: float, step: float) -> list[float]:
    """start, start + step, ... up to stop inclusive, rounded to 1e-9 (no float drift)."""
    n = int(math.floor((stop - start) / step + 1e-9))
    return [round(start + k * step, 9) for k in range(n + 1)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=None, help="simulator TOML with the workspace")
    p.add_argument("--deployment", required=True, help="deployment file (its ready pose is the reference)")
    p.add_argument("--centre", type=float, nargs=2, required=True, help="throw centre x y [m]")
    p.add_argument("--radius", type=float, required=True, help="throw disc radius [m]")
    p.add_argument("--pose", type=float, nargs=3, action="append", default=[], help="a pose to score [rad]")
    p.add_argument("--phis", type=float, nargs=3, default=None, metavar=("START", "STOP", "STEP"))
    p.add_argument("--thetas", type=float, nargs=3, default=None, metavar=("START", "STOP", "STEP"))
    p.add_argument("--psis", type=float, nargs=3, default=None, metavar=("START", "STOP", "STEP"))
    p.add_argument("--still-only", action="store_true", help="the still blade's rebound alone (factor 1)")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    spec = read_deployment(args.deployment).spec
    boxes = safety_boxes(cfg.workspace.array())
    ready = np.array(spec.ready_q_rad if spec.ready_q_rad is not None else (0.0, 0.0, 0.0), dtype=np.float64)
    grid = throw_grid(args.centre, args.radius, cfg.throw)
    factors = (1.0,) if args.still_only else READY_REBOUNDS
    print(f"throw grid: {len(grid)} throws; rebound factors {factors} of restitution {cfg.physics.restitution}")
    for name, q in [("ready pose of the deployment", ready)] + [("pose", np.array(q)) for q in args.pose]:
        met, failing = score_pose(q, grid, cfg.physics, cfg.robot, boxes, factors)
        print(f"{name} {np.round(q, 6).tolist()}: meets {met}, of which {failing} have a rebound into an "
              f"inflated box")
    if args.phis and args.thetas and args.psis:
        phis, thetas, psis = _axis(*args.phis), _axis(*args.thetas), _axis(*args.psis)
        best, met, table = choose_ready_pose(grid, cfg.physics, cfg.robot, boxes, phis, thetas, psis, ready, factors)
        print(f"search over {len(phis)} x {len(thetas)} x {len(psis)} poses: {len(table)} with the paddle clear, "
              f"{sum(1 for r in table if r[4] == 0)} with every rebound clear")
        if best is None:
            print("no pose has every rebound clear")
        else:
            print(f"best: {np.round(best, 6).tolist()} meets {met}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
