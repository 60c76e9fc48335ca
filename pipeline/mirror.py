"""Mirror laws juggle, catch and palm (SCIENCE.md "Mirror laws") and their exact time
derivative along the flight model (chain rule dM/db . bdot, never differencing).

``mirror_reference(mode, b, dep, phys)`` maps a ball-state estimate b (6,) [m, m/s] to the
joint reference q_r (3,) [rad] and its rate qd_r (3,) [rad/s]. ``dep`` is a
pipeline.params.Deployment, ``phys`` a pipeline.params.Physics.
Ball in arm-like coordinates: rho_b = |(x, y)|, phi_b = atan2(y, x),
theta_b = atan2(z - r, rho_b) (the ball's lowest point, so that the blade line reaches the
ball surface at theta_b = 0, the impact plane z = 0).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .features import CATCH, PALM
from .robot import blade_normal_xyz


@njit(cache=True)
def wrap_angle(x: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(x), math.cos(x))


@njit(cache=True)
def kappa_gain(eta: float, apex_m: float, kappa1: float, alpha: float, g: float, kmin: float, kmax: float):
    """Vertical gain kappa(eta) = kappa0 + kappa1 (eta_bar - eta), clipped; returns (kappa, clipped)."""
    k0 = (1.0 - alpha) / (1.0 + alpha)
    k = k0 + kappa1 * (g * apex_m - eta)
    if k < kmin:
        return kmin, True
    if k > kmax:
        return kmax, True
    return k, False


@njit(cache=True)
def mirror_reference(mode: int, b, dep, phys):
    """Joint reference (q_r, qd_r) of behaviour ``mode`` for ball estimate b."""
    q = np.empty(3)
    qd = np.empty(3)
    mirror_reference_into(mode, b, dep, phys, q, qd)
    return q, qd


@njit(cache=True)
def mirror_reference_into(mode: int, b, dep, phys, q, qd) -> None:
    """mirror_reference writing q_r into q (3,) and qd_r into qd (3,) (no allocation): the
    law of ``mode`` with the set points and gains of the palm/catch/juggle deployment dep."""
    if mode == PALM:
        kp, kd, apex, k1 = dep.palm_kp_radpm, dep.palm_kd_radspm, 0.0, 0.0
    elif mode == CATCH:
        kp, kd, apex, k1 = dep.catch_kp_radpm, dep.catch_kd_radspm, dep.catch_apex_m, dep.catch_kappa1_kgpj
    else:
        kp, kd, apex, k1 = dep.juggle_kp_radpm, dep.juggle_kd_radspm, dep.juggle_apex_m, dep.juggle_kappa1_kgpj
    mirror_law_into(mode, b, dep.goal_x_m, dep.goal_y_m, kp, kd, apex, k1, dep.kappa_min, dep.kappa_max, phys,
                    q, qd)


@njit(cache=True)
def goal_polar(goal_x: float, goal_y: float):
    """(rho_goal [m], phi_goal [rad]) = (hypot(goal_x, goal_y), atan2(goal_y, goal_x)): the
    goal's radius and angle as the mirror law takes them (compiled: libm's hypot and atan2,
    the functions mirror_law_into calls; CPython's math.hypot is not the same function). The
    behaviour table holds them per row (pipeline.behaviours: goal_rho_m, goal_phi_rad)."""
    return math.hypot(goal_x, goal_y), math.atan2(goal_y, goal_x)


@njit(cache=True)
def mirror_law_into(law: int, b, goal_x: float, goal_y: float, kp: float, kd: float, apex: float, k1: float,
                    kappa_min: float, kappa_max: float, phys, q, qd) -> None:
    """THE mirror law: ``law`` (PALM, CATCH or JUGGLE; catch is the juggle law) regulating
    the ball b toward the goal (goal_x, goal_y) [m] with radial/lateral gains kp [rad/m],
    kd [rad s/m] and (juggle, catch) the set-point apex [m], energy gain k1 [kg/J] and the
    gain clip [kappa_min, kappa_max]; writes q_r into q (3,), qd_r into qd (3,). (The goal
    taken to polar form by goal_polar, then mirror_law_polar_into.)"""
    rho_goal, phi_goal = goal_polar(goal_x, goal_y)
    mirror_law_polar_into(law, b, rho_goal, phi_goal, kp, kd, apex, k1, kappa_min, kappa_max, phys, q, qd)


@njit(cache=True, inline="always")
def mirror_law_polar_into(law: int, b, rho_goal: float, phi_goal: float, kp: float, kd: float, apex: float,
                          k1: float, kappa_min: float, kappa_max: float, phys, q, qd) -> None:
    """mirror_law_into with the goal given as its radius rho_goal [m] and angle phi_goal [rad]
    (goal_polar of the goal point: a behaviour's fixed goal is taken to polar form once, in
    its table row)."""
    g, r = phys.gravity_mps2, phys.ball_radius_m
    x, y, z, vx, vy, vz = b[0], b[1], b[2], b[3], b[4], b[5]
    rho = max(math.hypot(x, y), 1e-6)
    phib = math.atan2(y, x)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / (rho * rho)
    dphi = wrap_angle(phib - phi_goal)
    rhodd = rho * phid * phid  # flight: no horizontal acceleration
    # radial (shoulder) and lateral (roll) regulation; lateral error as arc length rho*dphi
    th = kp * (rho - rho_goal) + kd * rhod
    thd = kp * rhod + kd * rhodd
    ps = kp * rho * dphi + kd * rho * phid
    psd = kp * (rhod * dphi + rho * phid) - kd * rhod * phid
    if law != PALM:
        zr = z - r
        thb = math.atan2(zr, rho)
        thbd = (vz * rho - zr * rhod) / (rho * rho + zr * zr)
        eta = g * zr + 0.5 * vz * vz
        kap, _clipped = kappa_gain(eta, apex, k1, phys.restitution, g, kappa_min, kappa_max)
        th += -kap * thb
        thd += -kap * thbd  # eta is constant along the flight model
    q[0], q[1], q[2] = phib, th, ps
    qd[0], qd[1], qd[2] = phid, thd, psd


@njit(cache=True)
def absorb_into(b, kappa_a: float, window_m: float, phys, q, qd) -> None:
    """Palm's absorbing term, added to the palm law's output q (3,), qd (3,) in place.

    d [m] is the gap between the ball's surface and the blade as the palm law commands it
    (q: the plane through the origin with normal n; d = n.p - r) and d' [m/s] its rate along
    the flight model and the commanded motion (qd: d' = n.(v - omega x p)), so a blade the
    palm has tilted (radial error: it stands rho theta above or below the impact plane at the
    ball's radius) is measured where it is. The blade's elevation at the ball's radius rho is
    offset by u = w kappa_a F(d) [m], theta_r += u / rho [rad], for a ball approaching the
    blade (d' < 0) within H = window_m of it: F(d) = d (1 - d / H)^2 (0 outside (0, H) and
    for a ball moving away), with the weight w = clip(eta_n / (g_n H) - 1, 0, 1) of the
    ball's approach energy eta_n = g_n d + d'^2 / 2 [J/kg], g_n = g n_z: 0 for a ball whose
    apex above the blade is below H (its fall through the window too short for the blade; a
    resting ball), 1 from an apex of 2 H. The rate is the chain rule of F along d' (w taken
    constant: exact for a still blade, where eta_n is constant in flight). The commanded
    blade is level and still until the falling ball is H above it, rises to meet it by at
    most (4/27) kappa_a H and comes down with it (u < d: it never outruns the ball for
    kappa_a < 1), back on the palm's commanded plane at the impact and moving down along the
    normal at w kappa_a times the ball's approach speed: v_out = -(alpha - (1 + alpha) w
    kappa_a) v_in along the normal, zero rebound at kappa_a = alpha / (1 + alpha). These are
    statements about the commanded reference: the servo lags it (README, "Palm's absorbing
    term"). A ball moving away from the blade, low or resting, sees the passive palm's blade."""
    x, y, z, vx, vy, vz = b[0], b[1], b[2], b[3], b[4], b[5]
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    d = nx * x + ny * y + nz * z - phys.ball_radius_m
    if d >= window_m or d <= 0.0 or nz <= 0.0:
        return
    # omega x p of the commanded motion (pipeline.robot.angular_velocity, in scalars)
    cph, sph = math.cos(q[0]), math.sin(q[0])
    cth, sth = math.cos(q[1]), math.sin(q[1])
    wx = qd[1] * sph + qd[2] * cth * cph
    wy = -qd[1] * cph + qd[2] * cth * sph
    wz = qd[0] + qd[2] * sth
    ux, uy, uz = vx - (wy * z - wz * y), vy - (wz * x - wx * z), vz - (wx * y - wy * x)
    dd = nx * ux + ny * uy + nz * uz
    if dd >= 0.0:
        return
    gn = phys.gravity_mps2 * nz
    w = min((gn * d + 0.5 * dd * dd) / (gn * window_m) - 1.0, 1.0)
    if w <= 0.0:
        return
    s = 1.0 - d / window_m
    k = kappa_a * w
    u, ud = k * d * s * s, k * s * (1.0 - 3.0 * d / window_m) * dd
    rho = max(math.hypot(x, y), 1e-6)
    rhod = (x * vx + y * vy) / rho
    q[1] += u / rho
    qd[1] += ud / rho - u * rhod / (rho * rho)
