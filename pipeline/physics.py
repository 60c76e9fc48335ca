"""Ball flight, restitution impacts against the moving finite blade, resting contact.

SCIENCE.md "Ball flight and impacts". Units: metres, seconds, m/s. The servo of each
joint is a critically damped second-order follower of a reference that moves linearly
within one servo tick; its motion inside the tick is therefore known in closed form
(``servo_state``), and impacts are found as exact roots of the ball-plane distance along
that motion (``find_impact``), never by stepping past them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .robot import (angular_velocity_cached, angular_velocity_into, blade_axes, blade_frame_cached, blade_frame_into,
                    blade_normal_cached, blade_normal_xyz, dot3, point_velocity_into)


@njit(cache=True)
def flight(p, v, dt: float, g: float):
    """Closed-form ballistic flight F^dt: position [m] and velocity [m/s] after dt [s]."""
    p2 = p + v * dt
    p2[2] -= 0.5 * g * dt * dt
    v2 = v.copy()
    v2[2] -= g * dt
    return p2, v2


@njit(cache=True)
def flight_inplace(p, v, dt: float, g: float) -> None:
    """Ballistic flight of (p, v) over dt [s], in place."""
    p[0] += v[0] * dt
    p[1] += v[1] * dt
    p[2] += v[2] * dt - 0.5 * g * dt * dt
    v[2] -= g * dt


@njit(cache=True)
def restitute(v, u, n, alpha: float):
    """Post-impact ball velocity: v+.n = u.n - alpha (v-.n - u.n); tangential part unchanged."""
    vn = dot3(v - u, n)
    return v - (1.0 + alpha) * vn * n


@njit(cache=True)
def servo_state(q0: float, qd0: float, qr: float, qdr: float, w: float, tau: float):
    """Joint angle and rate after tau [s] of a critically damped follower (bandwidth w [rad/s])
    of the reference qr + qdr * tau, starting from (q0, qd0). Exact (the error e = q - q_ref
    obeys e'' = -w^2 e - 2 w e')."""
    return _servo_state_ex(q0, qd0, qr, qdr, w, tau, math.exp(-w * tau))


@njit(cache=True, inline="always")
def _servo_state_ex(q0: float, qd0: float, qr: float, qdr: float, w: float, tau: float, ex: float):
    """servo_state with its decay ex = exp(-w tau) given (the same for every joint)."""
    e0 = q0 - qr
    ed0 = qd0 - qdr
    b = ed0 + w * e0
    e = (e0 + b * tau) * ex
    ed = (b - w * (e0 + b * tau)) * ex
    return qr + qdr * tau + e, qdr + ed


@njit(cache=True)
def servo_joints(q0, qd0, qr, qdr, w: float, tau: float):
    """servo_state for the three joints; returns (q (3,), qd (3,))."""
    q = np.empty(3)
    qd = np.empty(3)
    for j in range(3):
        q[j], qd[j] = servo_state(q0[j], qd0[j], qr[j], qdr[j], w, tau)
    return q, qd


@njit(cache=True, inline="always")
def servo_into(q0, qd0, qr, qdr, w: float, tau: float, q, qd) -> None:
    """servo_joints writing into q, qd (3,); the reference is qr + qdr * tau (q, qd may be
    qr, qdr: each joint is read before it is written)."""
    ex = math.exp(-w * tau)  # servo_state's decay, one for the three joints
    for j in range(3):
        q[j], qd[j] = _servo_state_ex(q0[j], qd0[j], qr[j], qdr[j], w, tau, ex)


@njit(cache=True)
def free_gap(p0, v0, tau: float, g: float, q0, qd0, qr, qdr, w: float, r: float):
    """Signed distance [m] of the ball surface from the blade plane at tau into the tick:
    flight, servo_joints and blade_normal in scalars (the same operations in the same
    order, without their arrays: the impact search calls this up to 62 times; the contact
    piece asks it whether a ball leaving the blade would meet it again within the piece)."""
    px = p0[0] + v0[0] * tau
    py = p0[1] + v0[1] * tau
    pz = p0[2] + v0[2] * tau
    pz -= 0.5 * g * tau * tau
    ex = math.exp(-w * tau)  # servo_state's decay, one for the three joints
    phi, _ = _servo_state_ex(q0[0], qd0[0], qr[0], qdr[0], w, tau, ex)
    theta, _ = _servo_state_ex(q0[1], qd0[1], qr[1], qdr[1], w, tau, ex)
    psi, _ = _servo_state_ex(q0[2], qd0[2], qr[2], qdr[2], w, tau, ex)
    nx, ny, nz = blade_normal_xyz(phi, theta, psi)
    return nx * px + ny * py + nz * pz - r


@njit(cache=True, inline="always")
def on_blade(p, a, lat, s_min: float, s_max: float, half_width: float) -> bool:
    """True when the projection of p onto the blade plane lies inside the blade rectangle."""
    s = dot3(a, p)
    wl = dot3(lat, p)
    return s_min <= s <= s_max and abs(wl) <= half_width


@njit(cache=True)
def still_blade_contact(q, b, g: float, r: float, s_min: float, s_max: float, half_width: float, F, p, v) -> float:
    """The time [s] at which the ball in flight from b (6,) first meets the blade held still at
    pose q (3,) [rad]: its centre comes down onto the plane n . p = r through the origin with
    the centre's projection inside the blade rectangle (on_blade: find_impact's rule for a
    blade that does not move, here the closed-form root of the ballistic flight instead of
    the bisection); -1.0 when it does not. Exact for the simulator's blade model, with one
    gap: a ball whose centre starts at or below the blade plane (beside the rectangle, below
    its extended plane) is "not met" even if it would rise and come down onto the blade
    later. Writes the blade frame to F (3, 3) (rows a, lat, n) and the ball's centre and
    velocity at the contact to p (3,), v (3,)."""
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
    if not on_blade(p, F[0], F[1], s_min, s_max, half_width):
        return -1.0
    return t


@njit(cache=True)
def servo_accel_bound(q, qd, qr, qdr, w: float) -> float:
    """Upper bound [rad/s^2] on the sum over joints of |joint acceleration| within one tick
    (w tau <= 1) of the servo_state follower from (q, qd) towards qr + qdr tau: the error
    e obeys e'' = -w^2 e - 2 w e', so |e''(tau)| <= 4 w^2 |e0| + 3 w |e0'|."""
    acc = 0.0
    for j in range(3):
        acc += 4.0 * w * w * abs(q[j] - qr[j]) + 3.0 * w * abs(qd[j] - qdr[j])
    return acc


@njit(cache=True)
def gap_bound(p, v, q, qd, dt: float, g: float, r: float, s_max: float, acc: float = 0.0):
    """(gap [m], bound [m]): the ball surface's distance from the blade plane now, and an
    upper bound on how much it can shrink within dt [s] (ball speed plus the fastest blade
    point within reach, the joint rates growing by at most acc [rad/s^2] summed over the
    joints, see servo_accel_bound). gap > bound proves that no impact can happen within dt."""
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    return _gap_bound(nx, ny, nz, p, v, qd, dt, g, r, s_max, acc)


@njit(cache=True, inline="always")
def gap_bound_cached(p, v, q, qd, dt: float, g: float, r: float, s_max: float, acc: float, trig):
    """gap_bound with the trig cache (pipeline.robot.new_trig; bit for bit the same)."""
    nx, ny, nz = blade_normal_cached(trig, q)
    return _gap_bound(nx, ny, nz, p, v, qd, dt, g, r, s_max, acc)


@njit(cache=True, inline="always")
def _gap_bound(nx: float, ny: float, nz: float, p, v, qd, dt: float, g: float, r: float, s_max: float, acc: float):
    gap = nx * p[0] + ny * p[1] + nz * p[2] - r
    reach = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) + s_max
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + g * dt
    wmax = abs(qd[0]) + abs(qd[1]) + abs(qd[2]) + acc * dt
    return gap, (speed + wmax * reach) * dt + 1e-6


@njit(cache=True)
def find_impact(p0, v0, dt: float, g: float, q0, qd0, qr, qdr, w: float, r: float,
                s_min: float, s_max: float, half_width: float):
    """First time tau in (0, dt] [s] at which the falling ball surface meets the moving blade
    inside its rectangle, or -1.0. The ball must start on the +n side (gap >= -1e-9)."""
    d0 = free_gap(p0, v0, 0.0, g, q0, qd0, qr, qdr, w, r)
    d1 = free_gap(p0, v0, dt, g, q0, qd0, qr, qdr, w, r)
    if d0 < -1e-9 or d1 > 0.0:
        return -1.0
    lo, hi = 0.0, dt
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if free_gap(p0, v0, mid, g, q0, qd0, qr, qdr, w, r) > 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    tau = hi
    p, _ = flight(p0, v0, tau, g)
    q, _ = servo_joints(q0, qd0, qr, qdr, w, tau)
    a, lat, _n = blade_axes(q[0], q[1], q[2])
    if not on_blade(p, a, lat, s_min, s_max, half_width):
        return -1.0
    return tau


@njit(cache=True)
def contact_step(p, v, q0, qd0, q1, qd1, dt: float, g: float, r: float, c_roll: float, W, may_leave=True):
    """Advance a ball in resting contact with the blade over one tick [s], in place.

    The ball rolls without slipping: its tangential acceleration is (1 - c) of the blade
    point's tangential acceleration plus c times gravity's (c = 5/7 for a solid ball; on a
    static blade tilted by delta this is c g sin(delta) downhill); its normal motion follows
    the blade. W is a (>= 11, 3) scratch array (rows 8-10 hold the end frame). Returns True
    when the blade would have to pull the ball (normal force < 0): the ball separates and
    (p, v) are left unchanged; with may_leave False the ball follows the blade whatever the
    normal force (the caller found that the free ball would meet the blade again within dt)."""
    F0, F1 = W[0:3], W[8:11]
    w0, w1 = W[3], W[4]
    blade_frame_into(q0[0], q0[1], q0[2], F0)
    angular_velocity_into(q0, qd0, w0)
    angular_velocity_into(q1, qd1, w1)
    blade_frame_into(q1[0], q1[1], q1[2], F1)
    return _contact_step(p, v, dt, g, r, c_roll, W, F0, F1, may_leave)


@njit(cache=True, inline="always")
def contact_step_cached(p, v, q0, qd0, q1, qd1, dt: float, g: float, r: float, c_roll: float, W, trig,
                        may_leave=True):
    """contact_step with the trig cache (pipeline.robot.new_trig; bit for bit the same);
    W (>= 11, 3): the blade frame at q1 is left in W[8:11]."""
    F0, F1 = W[0:3], W[8:11]
    w0, w1 = W[3], W[4]
    blade_frame_cached(trig, q0, F0)
    angular_velocity_cached(trig, q0, qd0, w0)
    angular_velocity_cached(trig, q1, qd1, w1)
    blade_frame_cached(trig, q1, F1)
    return _contact_step(p, v, dt, g, r, c_roll, W, F0, F1, may_leave)


@njit(cache=True, inline="always")
def _contact_step(p, v, dt: float, g: float, r: float, c_roll: float, W, F0, F1, may_leave):
    """contact_step's motion: the blade frames F0 at the start and F1 at the end, the
    angular velocities in W[3], W[4]."""
    n0 = F0[2]
    w0, w1, acc = W[3], W[4], W[5]
    ps = W[6]
    for i in range(3):
        ps[i] = p[i] - r * n0[i]
    # blade point acceleration: (dw/dt) x ps + w0 x (w0 x ps)
    ax, ay, az = (w1[0] - w0[0]) / dt, (w1[1] - w0[1]) / dt, (w1[2] - w0[2]) / dt
    cx = w0[1] * ps[2] - w0[2] * ps[1]
    cy = w0[2] * ps[0] - w0[0] * ps[2]
    cz = w0[0] * ps[1] - w0[1] * ps[0]
    acc[0] = ay * ps[2] - az * ps[1] + w0[1] * cz - w0[2] * cy
    acc[1] = az * ps[0] - ax * ps[2] + w0[2] * cx - w0[0] * cz
    acc[2] = ax * ps[1] - ay * ps[0] + w0[0] * cy - w0[1] * cx
    an = dot3(acc, n0)
    normal_force = an + g * n0[2]
    if normal_force < 0.0 and may_leave:
        return True
    gn = -g * n0[2]
    for i in range(3):
        tang_s = acc[i] - an * n0[i]
        tang_g = (-g if i == 2 else 0.0) - gn * n0[i]
        v[i] += ((1.0 - c_roll) * tang_s + c_roll * tang_g + an * n0[i]) * dt
        p[i] += v[i] * dt
    n1 = F1[2]
    gap = dot3(n1, p) - r
    for i in range(3):
        p[i] -= gap * n1[i]
    us = W[7]
    point_velocity_into(w1, p, r, n1, us)
    vn = dot3(n1, v) - dot3(n1, us)
    for i in range(3):
        v[i] -= vn * n1[i]
    return False
