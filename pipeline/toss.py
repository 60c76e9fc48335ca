"""Tossing Φ_T: a mirror-style law that strikes the ball onto a ballistic arc into the cup.

Computed afresh from the sensed ball state b (6,) [m, m/s] at every control step, never
replayed (SCIENCE.md "Mirror laws" for the blade and impact model):

1. ``strike_plan``: the strike. The blade is a plane through the arm's origin; a ball
   flying from b touches it at the time t_c when its centre is r from that plane. The
   outgoing velocity v_out is the arc from the centre there, p_c, to the aim point
   (``target``: the cup's floor centre, raised by the ball radius) whose apex is
   ``apex_m`` above p_c. The blade's impulse is along its normal only (no friction), so
   the normal is n = (v_out - v_in) / |v_out - v_in|; t_c solves n(t_c) . p(t_c) = r
   (Newton steps from the time b's flight falls to the level plane z = r; n is recomputed
   each step). Restitution alpha on the blade's normal speed u_n gives
   v_out . n = (1 + alpha) u_n - alpha v_in . n, so u_n = (v_out . n + alpha v_in . n) / (1 + alpha).
2. ``toss_reference_into``: the joints that put the contact point c = p_c - r n on the
   arm axis with normal n at t_c, phi = azimuth of c, theta = elevation of c, psi the roll
   that turns the unrolled normal into n; the shoulder rate that gives the contact point
   the normal speed u_n, theta_dot = u_n / (|c| cos psi) (the shoulder rotation moves c
   along the unrolled normal). The reference is the ramp that reaches that pose at t_c
   with that rate, q_r = q* - qd* min(t_c, lead_s), held at its start (the cocked pose,
   zero rate) while t_c > lead_s, and the strike pose at rest once t_c is past (a blade
   that stops cannot strike the ball again as it leaves): the servo, a critically damped follower of a linear
   reference, is on the ramp well before the impact (its error decays as exp(-w lead_s)).
   A ball resting on the blade (within REST_HEIGHT_M of the level plane, slower than
   REST_SPEED_MPS vertically) is popped: the blade under it pushes along its normal at
   pop_mps; once the ball is seen rising faster, the strike's plan cocks the blade below
   it, the blade decelerates and the ball flies free, high enough for the observer to have
   its flight well measured before the strike.
   Once the ball's flight falls into the cup's opening (``tossed``) the blade is taken out
   of its way: the law is memoryless, so this is what keeps it from striking again. Not
   before the ball is LET_GO_GAP_M clear of the blade of the current reference (``q_now``):
   until then the law coasts (the reference keeps its rate, the strike's follow-through).
   The observer's blade constraint applies an impact when the predicted ball crosses the
   blade, which is early when the estimate lags (by 1-2 ms on a ball falling at 3-4 m/s):
   the estimate then says "on its way into the cup" before the true ball has been struck,
   and a blade let go at that moment was moving away at the true impact (a strike 30 %
   weak, the ball short of the cup: most of the misses of 500 default throws, seed 15).
3. ``landing_point``: where the planned arc (or any flight) crosses a height, the law's
   own prediction that tests hold against the simulated flight.

Units: metres, seconds, radians. Pure computation, numba-compiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .robot import blade_normal_xyz

NEWTON_STEPS = 8
MAX_STRIKE_S = 2.0  # the strike is planned at most this far ahead [s]
REST_HEIGHT_M = 0.01  # a ball this near the level plane z = r ...
REST_SPEED_MPS = 0.3  # ... and slower than this vertically is resting: popped
LET_GO_RAD = 0.5  # how far below level the blade drops once the ball is on its way [rad] (clipped to the limit)
LET_GO_GAP_M = 0.03  # ... once the ball is this far above the blade of the current reference [m]
STRIKE_RESULT = ("t_c_s", "p_c_m", "v_in_mps", "v_out_mps", "n", "u_n_mps")


@njit(cache=True)
def fall_time(z: float, vz: float, z_plane: float, g: float) -> float:
    """Time [s] until a ball at height z [m] rising at vz [m/s] falls to z_plane [m] (0 when
    it is at or below it already)."""
    if z <= z_plane:
        return 0.0
    return (vz + math.sqrt(vz * vz + 2.0 * g * (z - z_plane))) / g


@njit(cache=True)
def arc_velocity(p, target, apex_m: float, g: float, out) -> float:
    """The launch velocity (into out (3,)) of the arc from p to target [m] whose apex is
    apex_m above p; returns its flight time [s]."""
    vz = math.sqrt(2.0 * g * apex_m)
    drop = p[2] - target[2]
    t_f = (vz + math.sqrt(max(vz * vz + 2.0 * g * drop, 0.0))) / g
    out[0] = (target[0] - p[0]) / t_f
    out[1] = (target[1] - p[1]) / t_f
    out[2] = vz
    return t_f


@njit(cache=True)
def strike_plan(b, target, apex_m: float, pop_mps: float, g: float, r: float, alpha: float, plan) -> float:
    """The strike of ball b (module docstring, step 1). Writes plan (14,): t_c [s],
    p_c (3,) [m], v_in (3,), v_out (3,) [m/s], n (3,), u_n [m/s] (STRIKE_RESULT); returns t_c.
    A ball not approaching the planned plane gets the pop speed, u_n = pop_mps."""
    t = fall_time(b[2], b[5], r, g)
    p = plan[1:4]
    vi = plan[4:7]
    vo = plan[7:10]
    n = plan[10:13]
    for i in range(NEWTON_STEPS):
        p[0] = b[0] + b[3] * t
        p[1] = b[1] + b[4] * t
        p[2] = b[2] + b[5] * t - 0.5 * g * t * t
        vi[0], vi[1], vi[2] = b[3], b[4], b[5] - g * t
        arc_velocity(p, target, apex_m, g, vo)
        dx, dy, dz = vo[0] - vi[0], vo[1] - vi[1], vo[2] - vi[2]
        m = math.sqrt(dx * dx + dy * dy + dz * dz)
        n[0], n[1], n[2] = dx / m, dy / m, dz / m
        f = n[0] * p[0] + n[1] * p[1] + n[2] * p[2] - r
        fd = n[0] * vi[0] + n[1] * vi[1] + n[2] * vi[2]
        if fd >= -1e-6 or abs(f) < 1e-13 or i == NEWTON_STEPS - 1:
            break  # converged, or not approaching the plane (at rest on it): strike now
        t = min(max(t - f / fd, 0.0), MAX_STRIKE_S)
    vin_n = n[0] * vi[0] + n[1] * vi[1] + n[2] * vi[2]
    vout_n = n[0] * vo[0] + n[1] * vo[1] + n[2] * vo[2]
    plan[0] = t
    plan[13] = (vout_n + alpha * vin_n) / (1.0 + alpha) if vin_n < -1e-6 else pop_mps
    return t


@njit(cache=True)
def tossed(b, target, radius_m: float, g: float) -> bool:
    """True when ball b's flight falls through the aim's height within radius_m [m] of the
    aim point: it is on its way into the cup, and the law lets it go."""
    disc = b[5] * b[5] + 2.0 * g * (b[2] - target[2])
    if disc < 0.0:
        return False
    t = (b[5] + math.sqrt(disc)) / g
    return math.hypot(b[0] + b[3] * t - target[0], b[1] + b[4] * t - target[1]) < radius_m


@njit(cache=True)
def toss_reference_into(b, target, apex_m: float, lead_s: float, radius_m: float, pop_mps: float, g: float,
                        r: float, alpha: float, plan, q_now, qd_now, q, qd) -> bool:
    """The toss law's joint reference for ball estimate b: q_r into q (3,) [rad], qd_r into
    qd (3,) [rad/s] (module docstring, step 2); plan (14,) holds the strike (strike_plan).
    A ball already on its way into the cup (``tossed``) is let go: the blade turns level
    towards it and drops LET_GO_RAD below level, out of its way, and stays there; while
    that ball is less than LET_GO_GAP_M above the blade of the current reference q_now
    (3,) [rad] (rate qd_now (3,) [rad/s]) the law coasts instead: returns True with q, qd
    the current reference and rate, which the control step carries on at that rate.
    Returns False otherwise."""
    if tossed(b, target, radius_m, g):
        nx, ny, nz = blade_normal_xyz(q_now[0], q_now[1], q_now[2])
        if nx * b[0] + ny * b[1] + nz * b[2] - r < LET_GO_GAP_M:
            for j in range(3):
                q[j], qd[j] = q_now[j], qd_now[j]
            return True
        q[0], q[1], q[2] = math.atan2(b[1], b[0]), -LET_GO_RAD, 0.0
        qd[0], qd[1], qd[2] = 0.0, 0.0, 0.0
        return False
    rho_b = math.hypot(b[0], b[1])
    if resting(b, r):
        # the pop: the blade under the ball (its contact point on the arm axis) pushing it
        # along the normal at pop_mps, kept lead_s ahead of the ball as it rises
        thd = pop_mps / rho_b
        q[0], q[1], q[2] = math.atan2(b[1], b[0]), math.atan2(b[2] - r, rho_b) + thd * lead_s, 0.0
        qd[0], qd[1], qd[2] = 0.0, thd, 0.0
        return False
    t_c = strike_plan(b, target, apex_m, pop_mps, g, r, alpha, plan)
    phi, theta, psi, thd = strike_pose(plan, r)
    lead = min(t_c, lead_s)
    q[0], q[1], q[2] = phi, theta - thd * lead, psi
    qd[0], qd[1], qd[2] = 0.0, thd if 0.0 < t_c <= lead_s else 0.0, 0.0
    return False


@njit(cache=True)
def resting(b, r: float) -> bool:
    """True when ball b (6,) is resting for the toss (module docstring, step 2): its centre
    within REST_HEIGHT_M above the level plane z = r [m] (or below it), slower than
    REST_SPEED_MPS vertically."""
    return b[2] - r < REST_HEIGHT_M and abs(b[5]) < REST_SPEED_MPS


@njit(cache=True)
def strike_pose(plan, r: float) -> tuple:
    """(phi, theta, psi [rad], theta_dot [rad/s]) of the planned strike (module docstring,
    step 2): the contact point c = p_c - r n on the arm axis, the blade normal n, and the
    shoulder rate giving c the normal speed u_n."""
    n = plan[10:13]
    cx, cy, cz = plan[1] - r * n[0], plan[2] - r * n[1], plan[3] - r * n[2]
    phi = math.atan2(cy, cx)
    rho = math.hypot(cx, cy)
    theta = math.atan2(cz, rho)
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    n0n = -sth * cph * n[0] - sth * sph * n[1] + cth * n[2]  # n . unrolled normal
    ntn = sph * n[0] - cph * n[1]                            # n . (sin phi, -cos phi, 0)
    psi = math.atan2(ntn, n0n)
    s = math.sqrt(rho * rho + cz * cz)
    return phi, theta, psi, plan[13] / (s * math.cos(psi))


@njit(cache=True)
def landing_point(p, v, z_land: float, g: float, out) -> float:
    """Where the flight from (p, v) falls through the height z_land [m]: (x, y) into out
    (2,); returns the time [s] (NaN when it never reaches that height)."""
    disc = v[2] * v[2] + 2.0 * g * (p[2] - z_land)
    if disc < 0.0:
        out[0], out[1] = math.nan, math.nan
        return math.nan
    t = (v[2] + math.sqrt(disc)) / g
    out[0] = p[0] + v[0] * t
    out[1] = p[1] + v[1] * t
    return t


def aim_point(cup_row, ball_radius_m: float) -> np.ndarray:
    """The toss's aim (3,) [m]: the ball centre at rest on the centre of the cup floor."""
    c = np.asarray(cup_row, dtype=np.float64)
    return np.array([c[0], c[1], c[2] + ball_radius_m])
