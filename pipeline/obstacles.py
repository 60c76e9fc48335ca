"""Static box obstacles: the ball's first contact, the paddle's intersection, occlusion.

Boxes are axis-aligned, given as rows (min x, y, z, max x, y, z) [m] of an (n, 6) array
(pipeline.params.Workspace.array). What is exact and what is a simple model:

- Ball: a sphere of radius r in ballistic flight. It touches a box when the distance from
  its centre to the box is r, i.e. the centre meets the box inflated by r with rounded
  edges and corners (the exact Minkowski sum of box and sphere, not a bigger box).
  ``first_contact`` finds the first such time within a flight piece by conservative
  advancement: the gap d(t) = dist(centre(t), box) - r shrinks at most as fast as the
  ball's speed bound, so stepping by d / speed never steps over a contact; it stops when
  the gap is below CONTACT_TOL_M (1 nm). A ball resting or rolling on the blade is tested
  at the end of each servo tick only.
- Paddle: the blade is the rectangle of pipeline.robot (zero thickness) and the arm is one
  link, the segment from the base (the origin, where the joint axes meet) to the blade root
  s_min a. Both are tested against every box exactly (separating axes for the rectangle,
  a slab test for the segment) at the end of every servo tick; a collision between ticks
  that is over by the tick end is not seen.
- Occlusion: the line of sight from a camera centre to the ball centre is tested against
  the (not inflated) boxes with a slab test, like the blade occlusion (a ball half hidden
  by an edge counts as visible when its centre is).
"""

from __future__ import annotations

import math

from numba import njit

CONTACT_TOL_M = 1e-9
MAX_STEPS = 200000  # conservative steps per flight piece; only a flight tangent to a box within nm needs many


@njit(cache=True)
def box_distance(x: float, y: float, z: float, b) -> float:
    """Euclidean distance [m] from the point (x, y, z) to the box row b (0 inside)."""
    dx = max(b[0] - x, 0.0, x - b[3])
    dy = max(b[1] - y, 0.0, y - b[4])
    dz = max(b[2] - z, 0.0, z - b[5])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True)
def ball_gap(p, r: float, boxes) -> tuple:
    """(gap [m], index): the smallest distance from the ball surface (centre p, radius r) to
    any box, and that box's row (-1 without boxes)."""
    best, k = math.inf, -1
    for i in range(boxes.shape[0]):
        d = box_distance(p[0], p[1], p[2], boxes[i]) - r
        if d < best:
            best, k = d, i
    return best, k


@njit(cache=True)
def first_contact(p, v, T: float, g: float, r: float, boxes) -> tuple:
    """(tau, index): the first time tau in [0, T] [s] at which the ball in flight from (p, v)
    touches a box, and the box's row; (-1.0, -1) when it touches none within T."""
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + g * T  # bound on |v(t)| over [0, T]
    reach = speed * T + CONTACT_TOL_M
    best, k = -1.0, -1
    for i in range(boxes.shape[0]):
        b = boxes[i]
        d = box_distance(p[0], p[1], p[2], b) - r
        if d > reach:
            continue
        tau = 0.0
        hit = False
        for _ in range(MAX_STEPS):
            if d <= CONTACT_TOL_M:
                hit = True
                break
            tau += d / speed
            if tau > T or (best >= 0.0 and tau >= best):
                break
            x = p[0] + v[0] * tau
            y = p[1] + v[1] * tau
            z = p[2] + v[2] * tau - 0.5 * g * tau * tau
            d = box_distance(x, y, z, b) - r
        else:
            hit = tau <= T  # tangent within nanometres for MAX_STEPS steps: counted as a touch
        if hit and (best < 0.0 or tau < best):
            best, k = tau, i
    return best, k


@njit(cache=True)
def segment_hits_box(p0, p1, b) -> bool:
    """True when the segment p0 -> p1 ((3,) each, m) meets the closed box row b (slab test)."""
    t0, t1 = 0.0, 1.0
    for j in range(3):
        d = p1[j] - p0[j]
        lo, hi = b[j], b[3 + j]
        if abs(d) < 1e-15:
            if p0[j] < lo or p0[j] > hi:
                return False
        else:
            a = (lo - p0[j]) / d
            c = (hi - p0[j]) / d
            if a > c:
                a, c = c, a
            t0 = max(t0, a)
            t1 = min(t1, c)
            if t0 > t1:
                return False
    return True


@njit(cache=True)
def _separated(c, ea, el, b, x: float, y: float, z: float) -> bool:
    """True when the axis (x, y, z) separates the rectangle c +- ea +- el from box row b."""
    if x * x + y * y + z * z < 1e-24:
        return False  # a degenerate cross product: not a separating axis
    m = c[0] * x + c[1] * y + c[2] * z
    e = abs(ea[0] * x + ea[1] * y + ea[2] * z) + abs(el[0] * x + el[1] * y + el[2] * z)
    bc = 0.5 * ((b[0] + b[3]) * x + (b[1] + b[4]) * y + (b[2] + b[5]) * z)
    be = 0.5 * ((b[3] - b[0]) * abs(x) + (b[4] - b[1]) * abs(y) + (b[5] - b[2]) * abs(z))
    return m + e < bc - be or m - e > bc + be


@njit(cache=True)
def rect_hits_box(c, ea, el, b) -> bool:
    """True when the rectangle {c + u ea + w el : |u|, |w| <= 1} ((3,) vectors, m) meets the
    box row b: no separating axis among the box axes, the rectangle normal and the cross
    products of the rectangle's edges with the box axes (exact for these convex sets)."""
    if (_separated(c, ea, el, b, 1.0, 0.0, 0.0) or _separated(c, ea, el, b, 0.0, 1.0, 0.0)
            or _separated(c, ea, el, b, 0.0, 0.0, 1.0)):
        return False
    if _separated(c, ea, el, b, ea[1] * el[2] - ea[2] * el[1], ea[2] * el[0] - ea[0] * el[2],
                  ea[0] * el[1] - ea[1] * el[0]):
        return False
    for e in range(2):
        d = ea if e == 0 else el
        # d x e_x, d x e_y, d x e_z
        if (_separated(c, ea, el, b, 0.0, d[2], -d[1]) or _separated(c, ea, el, b, -d[2], 0.0, d[0])
                or _separated(c, ea, el, b, d[1], -d[0], 0.0)):
            return False
    return True


@njit(cache=True)
def paddle_hits(a, lat, s_min: float, s_max: float, half_width: float, boxes, W) -> int:
    """Row of the first box the paddle meets (blade rectangle or the arm link from the origin
    to s_min a, a (3,) arm axis, lat (3,) lateral), or -1. W: (>= 5, 3) scratch."""
    c, ea, el, root = W[0], W[1], W[2], W[3]
    sm = 0.5 * (s_min + s_max)
    hs = 0.5 * (s_max - s_min)
    for j in range(3):
        c[j] = sm * a[j]
        ea[j] = hs * a[j]
        el[j] = half_width * lat[j]
        root[j] = s_min * a[j]
    origin = W[4]
    origin[:] = 0.0
    for i in range(boxes.shape[0]):
        if rect_hits_box(c, ea, el, boxes[i]) or segment_hits_box(origin, root, boxes[i]):
            return i
    return -1


@njit(cache=True)
def boxes_occlude(center, X, boxes) -> bool:
    """True when the segment camera centre -> ball centre ((3,) each, m) meets a box."""
    for i in range(boxes.shape[0]):
        if segment_hits_box(center, X, boxes[i]):
            return True
    return False
