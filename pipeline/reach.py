"""Reachability of the arm (issue 14 item 4): can the paddle bat the ball's next impact?

The blade is the rectangle s_min <= s <= s_max along the arm axis (pipeline.robot) and the
arm's yaw is limited to |phi| <= phi_max. At the impact plane z = r the ball can be batted
when its centre's distance from the base rho lies in [s_min, s_max] and its bearing in
[-phi_max, phi_max] (the simulator's out_of_reach outcome is the complement, with the
ball radius as slack); ``reachable`` asks for ``margin_m`` more on every side. Pitch and
roll limits (theta_max 45 deg, psi_max 30 deg) do not bound the reach at the impact plane
and are not modelled.

``escaping(b, apex_m, robot, g, r, margin_m)`` is the containment test: the ball's next
impact (ballistic from the estimate b to z = r) is out of reach, or the one after it is:
from the next impact point, the horizontal velocity kept over one flight to the apex
apex_m [m] and back. A containing behaviour (pipeline.deployment, ``contain``) runs first
whenever the test holds. Pure computation.
"""

from __future__ import annotations

import math

from numba import njit

REACH_MARGIN_M = 0.05  # default: a containing behaviour takes over this far inside the reach boundary


@njit(cache=True)
def time_to_plane(z: float, vz: float, g: float, r: float) -> float:
    """Time [s] until a ball centre at height z [m] rising at vz [m/s] comes down to z = r
    (0 when it is there or below)."""
    h = z - r
    if h <= 0.0:
        return 0.0
    return (vz + math.sqrt(vz * vz + 2.0 * g * h)) / g


@njit(cache=True)
def reachable(x: float, y: float, robot, margin_m: float) -> bool:
    """True when a ball centre at (x, y) [m] on the impact plane is margin_m inside the
    blade's reach (s_min <= rho <= s_max, |bearing| <= phi_max)."""
    rho = math.hypot(x, y)
    if rho < robot.blade_s_min_m + margin_m or rho > robot.blade_s_max_m - margin_m:
        return False
    return abs(math.atan2(y, x)) <= robot.phi_max_rad - margin_m / max(rho, 1e-6)


@njit(cache=True)
def escaping(b, apex_m: float, robot, g: float, r: float, margin_m: float) -> bool:
    """True when the next impact of ball state b (6,), or the one after it (one flight to
    apex_m [m] with the horizontal velocity kept), is not reachable with margin_m."""
    T = time_to_plane(b[2], b[5], g, r)
    x, y = b[0] + b[3] * T, b[1] + b[4] * T
    if not reachable(x, y, robot, margin_m):
        return True
    T2 = 2.0 * math.sqrt(2.0 * max(apex_m, 0.0) / g)
    return not reachable(x + b[3] * T2, y + b[4] * T2, robot, margin_m)
