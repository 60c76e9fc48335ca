"""The ready pose whose passive bounces keep clear of the workspace (issue 14, the beam task).

Before the observer's first estimate (about 0.1 s after a throw) the arm waits at its ready
pose, and a low throw can meet that still blade before any behaviour has acted on it: on
seed 1415 (throw 238 of the far-side benchmark) the blade waiting over the far side, raised
0.23 rad and not rolled, bounced a low throw towards the base and into the beam's top. The
blade's normal then points back along the arm, and at the far-side bearing that is towards
the beam. This module tests a pose against every throw it can meet and chooses one:

* ``throw_grid``: a deterministic grid over the support of the throw distribution
  (``simulator.draw_throw``: positions on the disc, heights, vertical speeds, horizontal
  velocities up to the maximum speed at evenly spaced bearings), its extremes included;
* ``passive_bounce_hits``: the ball's flight from the throw meets the still blade (the
  plane n . p = r through the origin, the contact point inside the blade rectangle; the
  exact root of the ballistic flight); the rebound keeps the tangential velocity and
  reverses the normal one at every restitution in ``rebound_factors`` times the physics'
  (``READY_REBOUNDS``: 0, 1/4, ..., 1 of it: the still blade, and the blade moving away
  along its normal at the impact, as a behaviour that starts moving it just then does);
  each rebound's flight down to the impact plane z = r (from a blade below that plane,
  back down to its own height) must touch no box (the law's
  inflated boxes, obstacles.first_contact, exact to 1 nm);
* ``choose_ready_pose``: among candidate poses within the joint limits whose paddle meets
  no box, those for which no throw of the grid fails that test; of them the one whose blade
  meets the most throws of the grid (the ready pose is there to be under the ball when the
  first estimate comes), ties broken by the smaller joint distance to a reference pose.

What is exact: the flight to the still blade and each rebound's flight against the
inflated boxes. What is a model: the blade is taken as still or moving only along its
normal (the simulator's impact keeps the tangential velocity, so a yawing or rolling blade
changes the rebound only through its normal speed); a blade striking upwards at the
impact (a faster rebound than the still blade's) is not covered; a throw off the grid is
not tested (the grid holds the distribution's extremes); the rebound is followed to the
impact plane, not through a second bounce. Pure computation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .obstacles import first_contact, paddle_hits
from .robot import blade_frame_into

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
def still_blade_contact(q, b, g: float, r: float, s_min: float, s_max: float, half_width: float, F, p, v) -> float:
    """The time [s] at which the ball in flight from b (6,) first touches the still blade at
    pose q (3,) [rad] (its centre on the plane n . p = r through the origin, coming down onto
    it, the contact point inside the blade rectangle: the exact root of the ballistic
    flight), -1.0 when it does not (it starts below the blade plane or passes beside the
    rectangle). Writes the blade frame to F (3, 3) and the ball's centre and velocity then
    to p (3,), v (3,)."""
    blade_frame_into(q[0], q[1], q[2], F)
    n0, n1, n2 = F[2, 0], F[2, 1], F[2, 2]
    c0 = n0 * b[0] + n1 * b[1] + n2 * b[2] - r   # n . p(t) - r = c0 + c1 t - c2 t^2
    c1 = n0 * b[3] + n1 * b[4] + n2 * b[5]
    c2 = 0.5 * g * n2
    if c0 <= 0.0 or c2 <= 0.0:
        return -1.0
    t = (c1 + math.sqrt(c1 * c1 + 4.0 * c2 * c0)) / (2.0 * c2)
    for j in range(3):
        p[j] = b[j] + b[3 + j] * t
        v[j] = b[3 + j]
    p[2] -= 0.5 * g * t * t
    v[2] -= g * t
    s = lat = 0.0
    for j in range(3):
        c = p[j] - r * F[2, j]
        s += F[0, j] * c
        lat += F[1, j] * c
    if not (s_min <= s <= s_max and abs(lat) <= half_width):
        return -1.0
    return t


@njit(cache=True)
def passive_bounce_hits(q, b, g: float, r: float, alpha: float, s_min: float, s_max: float, half_width: float,
                        boxes, factors) -> int:
    """For a ball thrown from b (6,) towards the still blade at pose q (3,) [rad]: -1 when its
    flight does not meet the blade (still_blade_contact), else the number of rebounds
    (restitution alpha * factors[k], the tangential velocity kept) whose flight down to the
    impact plane z = r touches one of ``boxes`` (0: every rebound clear)."""
    F = np.empty((3, 3))
    p = np.empty(3)
    v = np.empty(3)
    if still_blade_contact(q, b, g, r, s_min, s_max, half_width, F, p, v) < 0.0:
        return -1
    n = F[2]
    vn = v[0] * n[0] + v[1] * n[1] + v[2] * n[2]
    out = np.empty(3)
    hits = 0
    for k in range(factors.shape[0]):
        e = 1.0 + alpha * factors[k]
        for j in range(3):
            out[j] = v[j] - e * vn * n[j]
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


def failing_throws(q, throws, phys, robot, boxes, factors=READY_REBOUNDS) -> list[int]:
    """The indices of ``throws`` whose passive bounce off the still blade at q touches a box."""
    qq = np.asarray(q, dtype=np.float64)
    f = np.asarray(factors, dtype=np.float64)
    bx = np.ascontiguousarray(boxes)
    return [i for i in range(len(throws))
            if passive_bounce_hits(qq, np.ascontiguousarray(throws[i], dtype=np.float64), phys.gravity_mps2,
                                   phys.ball_radius_m, phys.restitution, robot.blade_s_min_m, robot.blade_s_max_m,
                                   robot.blade_half_width_m, bx, f) > 0]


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
