"""The receptacle (a cup on the floor of the workspace): exact ball contact and capture.

The cup is a solid of revolution about a vertical axis through (x, y): a flat floor disc
and a cylindrical wall of thickness ``wall`` whose inner face has radius R and whose flat
top (the rim) is ``rim height`` above the floor's upper face. It is given as the row
``(x, y, z_floor, R, wall, h)`` [m] (``CUP_FIELDS``). What is exact and what is a model:

- Contact: the ball (a sphere of radius r in ballistic flight) touches the cup when the
  distance from its centre to the solid is r. The solid is rotationally symmetric, so that
  distance is the planar distance, in the meridian half-plane through the centre, from
  (rho, z) to the L-shaped cross-section (wall rectangle and floor rectangle): exact, with
  rounded rim edges as the Minkowski sum gives them. ``first_contact`` finds the first
  touch by conservative advancement (the gap shrinks no faster than the ball's speed
  bound, so a step of gap / speed never jumps over a contact), to CONTACT_TOL_M.
- Bounce: at a touch the velocity's component along the contact normal (from the nearest
  point of the solid to the ball centre) is reversed and scaled by the cup's restitution;
  the tangential component is kept (no friction, no spin: a model).
- Capture (the task outcome ``placed``): the ball is inside when its centre is within
  R - r of the axis and below the rim top. It is *at rest* when a floor bounce leaves it
  less than ``REST_SPEED_MPS`` of normal speed: from then on it lies on the floor (the
  wall is at least a ball diameter high, ``check_cup``, so it cannot roll out). A ball
  that meets the rim or the outer wall bounces off; whether it then falls in is the
  flight's business, decided by the same contacts.

Units: metres, seconds, m/s. Pure computation, numba-compiled like pipeline.obstacles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .errors import ConfigError

CUP_FIELDS = ("x_m", "y_m", "z_floor_m", "inner_radius_m", "wall_m", "rim_height_m")
CONTACT_TOL_M = 1e-9
MAX_STEPS = 200000
REST_SPEED_MPS = 0.05  # a floor bounce slower than this ends the bouncing: at rest
# the part of the cup a contact is with (the normal's direction decides)
FLOOR, INNER_WALL, RIM, OUTER_WALL, UNDERSIDE = range(5)
PART_NAMES = ("floor", "inner_wall", "rim", "outer_wall", "underside")


def check_cup(cup, ball_radius_m: float) -> np.ndarray:
    """The cup row as a float64 (6,) array, validated: ConfigError naming the field,
    the expected range and the value otherwise."""
    arr = np.asarray(cup, dtype=np.float64).reshape(-1)
    if arr.shape != (6,) or not np.isfinite(arr).all():
        raise ConfigError(f"receptacle: expected 6 finite numbers {CUP_FIELDS}, got {list(np.ravel(cup))!r}")
    R, wall, h = arr[3], arr[4], arr[5]
    if R <= ball_radius_m:
        raise ConfigError(f"receptacle inner_radius_m: expected more than the ball radius {ball_radius_m} m, got {R}")
    if wall <= 0.0:
        raise ConfigError(f"receptacle wall_m: expected > 0, got {wall}")
    if h < 2.0 * ball_radius_m:
        raise ConfigError(f"receptacle rim_height_m: expected at least the ball diameter {2 * ball_radius_m} m "
                          f"(a ball at rest inside must not roll out), got {h}")
    return arr


@njit(cache=True)
def _rect_gap(rho: float, z: float, r0: float, r1: float, z0: float, z1: float) -> tuple:
    """(distance, nearest rho, nearest z) from (rho, z) to the rectangle [r0, r1] x [z0, z1]."""
    qr = min(max(rho, r0), r1)
    qz = min(max(z, z0), z1)
    return math.hypot(rho - qr, z - qz), qr, qz


@njit(cache=True)
def cup_distance(x: float, y: float, z: float, cup) -> tuple:
    """(distance [m], nx, ny, nz, part): from the point to the cup solid, the unit normal
    from the solid's nearest point towards the point, and which part that point is on."""
    cx, cy, zf, R, w, h = cup[0], cup[1], cup[2], cup[3], cup[4], cup[5]
    dx, dy = x - cx, y - cy
    rho = math.hypot(dx, dy)
    ex, ey = (dx / rho, dy / rho) if rho > 1e-15 else (1.0, 0.0)
    d_wall, qr_w, qz_w = _rect_gap(rho, z, R, R + w, zf - w, zf + h)
    d_floor, qr_f, qz_f = _rect_gap(rho, z, 0.0, R + w, zf - w, zf)
    if d_wall <= d_floor:
        d, qr, qz = d_wall, qr_w, qz_w
    else:
        d, qr, qz = d_floor, qr_f, qz_f
    nr, nz = rho - qr, z - qz
    norm = math.hypot(nr, nz)
    if norm > 1e-15:
        nr, nz = nr / norm, nz / norm
    else:
        nr, nz = 0.0, 1.0  # on the surface itself: the normal is not needed
    if nz > 0.7071 and qz >= zf + h - 1e-12:
        part = RIM
    elif nz > 0.7071:
        part = FLOOR
    elif nz < -0.7071:
        part = UNDERSIDE
    elif nr < 0.0:
        part = INNER_WALL
    else:
        part = OUTER_WALL if qr >= R + w - 1e-12 else INNER_WALL
    return d, nr * ex, nr * ey, nz, part


@njit(cache=True)
def first_contact(p, v, T: float, g: float, r: float, cup) -> float:
    """The first time tau in [0, T] [s] at which the ball in flight from (p, v) touches the
    cup, or -1.0 when it touches nothing within T."""
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + g * T  # bound on |v(t)| over [0, T]
    d = cup_distance(p[0], p[1], p[2], cup)[0] - r
    if d > speed * T + CONTACT_TOL_M:
        return -1.0
    tau = 0.0
    for _ in range(MAX_STEPS):
        if d <= CONTACT_TOL_M:
            return tau
        tau += d / speed
        if tau > T:
            return -1.0
        d = cup_distance(p[0] + v[0] * tau, p[1] + v[1] * tau, p[2] + v[2] * tau - 0.5 * g * tau * tau, cup)[0] - r
    return tau if tau <= T else -1.0  # tangent within nanometres for MAX_STEPS steps: a touch


@njit(cache=True)
def inside(p, r: float, cup) -> bool:
    """True when the ball centre p is inside the cup: within R - r of the axis, above the
    floor and below the rim top."""
    rho = math.hypot(p[0] - cup[0], p[1] - cup[1])
    return rho <= cup[3] - r and cup[2] < p[2] < cup[2] + cup[5]


@njit(cache=True)
def bounce(p, v, r: float, restitution: float, cup) -> tuple:
    """The velocity after a touch at p (the contact point's normal from ``cup_distance``):
    (vx, vy, vz, part, normal speed after [m/s]). A ball moving away is left as it is."""
    _, nx, ny, nz, part = cup_distance(p[0], p[1], p[2], cup)
    vn = v[0] * nx + v[1] * ny + v[2] * nz
    if vn >= 0.0:
        return v[0], v[1], v[2], part, vn
    k = (1.0 + restitution) * vn
    return v[0] - k * nx, v[1] - k * ny, v[2] - k * nz, part, -restitution * vn


@njit(cache=True)
def settle(p, v, r: float, restitution: float, cup) -> tuple:
    """The ball touching the cup at p with velocity v, in place: bounced (``bounce``) and,
    when that was a floor bounce inside slower than REST_SPEED_MPS, put at rest on the
    floor (v = 0); otherwise stepped off the surface by the tolerance, so that the next
    contact search starts outside the solid. Returns (at_rest, part of the contact)."""
    vx, vy, vz, part, vn_after = bounce(p, v, r, restitution, cup)
    v[0], v[1], v[2] = vx, vy, vz
    if part == FLOOR and vn_after < REST_SPEED_MPS and inside(p, r, cup):
        p[2] = cup[2] + r
        v[0], v[1], v[2] = 0.0, 0.0, 0.0
        return True, part
    d, nx, ny, nz, _ = cup_distance(p[0], p[1], p[2], cup)
    lift = 2.0 * CONTACT_TOL_M + max(r - d, 0.0)
    p[0] += lift * nx
    p[1] += lift * ny
    p[2] += lift * nz
    return False, part


@njit(cache=True)
def fly(p0, v0, T: float, g: float, r: float, restitution: float, cup, max_contacts: int = 1000) -> tuple:
    """The ball's flight among the cup alone (no paddle) for up to T seconds from (p0, v0).

    Returns (t_end, x, y, z, vx, vy, vz, at_rest, n_contacts, first_part): the time the
    ball came to rest on the cup floor (at_rest True, velocity 0) or T; the state then; the
    number of contacts; the part of the first contact (-1 without any)."""
    p = np.empty(3)
    v = np.empty(3)
    p[:] = p0
    v[:] = v0
    t = 0.0
    first = -1
    for n in range(max_contacts):
        tau = first_contact(p, v, T - t, g, r, cup)
        if tau < 0.0:
            tau = T - t
        p[0] += v[0] * tau
        p[1] += v[1] * tau
        p[2] += v[2] * tau - 0.5 * g * tau * tau
        v[2] -= g * tau
        t += tau
        if t >= T:
            return T, p[0], p[1], p[2], v[0], v[1], v[2], False, n, first
        at_rest, part = settle(p, v, r, restitution, cup)
        if first < 0:
            first = part
        if at_rest:
            return t, p[0], p[1], p[2], 0.0, 0.0, 0.0, True, n + 1, first
    return t, p[0], p[1], p[2], v[0], v[1], v[2], False, max_contacts, first
