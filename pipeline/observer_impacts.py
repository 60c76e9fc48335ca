"""Impacts of the observer's estimate: the microphone's impact reset, the blade constraint
(an estimate that crossed the blade is put back on it: resting contact, rolling, or a
missed impact with restitution) and the revisable-impact record (the flight posterior
kept from before the last impact, so that a late measurement or a microphone event can
revise it). See the docstring of ``pipeline.observer``.
"""

from __future__ import annotations

import math

from numba import njit

from .observer_state import IMPACT_BLADE, IMPACT_MIC, predict, set_state, widen_velocity
from .physics import on_blade, restitute
from .robot import (angular_velocity, angular_velocity_of_trig, blade_axes, cross, dot3, frame_of_trig,
                    normal_of_trig, point_velocity_into)

MIC_REPLACES_S = 0.03    # a microphone event this close to a blade-constraint impact replaces it
# the blade's angular acceleration in contact (contact_blade_accel) is the difference of its angular velocity at
# two constraint steps at most this far apart (the servo ticks, 1 ms at 1 kHz; a loop that skipped more gets none)
BLADE_ACCEL_MAX_GAP_S = 0.005


@njit(cache=True)
def _save_pre(ob, t_i: float, q, qd, kind: int, r: float, alpha: float, contact_speed: float,
              vel_sigma: float, accel_sigma: float) -> None:
    """Keep the flight posterior before an impact at t_i [s] and what re-applying it needs."""
    ob.pre_x[:] = ob.x
    ob.pre_P[:, :] = ob.P
    ob.pre_t_f = ob.t_f
    ob.pre_t_P = ob.t_P
    ob.imp_kind = kind
    ob.imp_t = t_i
    for i in range(3):
        ob.imp_q[i] = q[i]
        ob.imp_qd[i] = qd[i]
    ob.imp_par[0] = r
    ob.imp_par[1] = alpha
    ob.imp_par[2] = contact_speed
    ob.imp_par[3] = vel_sigma
    ob.imp_par[4] = accel_sigma


@njit(cache=True)
def restore_pre(ob) -> None:
    ob.x[:] = ob.pre_x
    ob.P[:, :] = ob.pre_P
    ob.t_f = ob.pre_t_f
    ob.t_P = ob.pre_t_P
    ob.contact = 0


@njit(cache=True)
def _bounce(ob, t_i: float, q, qd, g: float, r: float, alpha: float, contact_speed: float,
            vel_sigma: float, accel_sigma: float) -> None:
    """Move the estimate to an impact at t_i [s] with the paddle at (q, qd): the predicted
    ball put on the blade surface, restitution when it approaches the blade faster than
    contact_speed [m/s], resting contact otherwise; velocity variance + vel_sigma^2 (none
    and the covariance left as it is for vel_sigma = 0)."""
    b = predict(ob, t_i, g)
    p = b[:3].copy()
    v = b[3:].copy()
    _a, _lat, n = blade_axes(q[0], q[1], q[2])
    gap = dot3(n, p) - r
    if gap < 0.0:
        p = p - gap * n
    w = angular_velocity(q[0], q[1], q[2], qd[0], qd[1], qd[2])
    u = cross(w, p - r * n)
    vn = dot3(v - u, n)
    if vn < 0.0 and -vn >= contact_speed:
        v = restitute(v, u, n, alpha)
        ob.contact = 0
    else:
        v = v - vn * n
        if ob.contact == 0:
            ob.contact_t = t_i
            ob.rel_n = 0
        ob.contact = 1
    if vel_sigma > 0.0:
        widen_velocity(ob, t_i, accel_sigma, vel_sigma)
    set_state(ob, t_i, p, v)


@njit(cache=True)
def reapply(ob, g: float) -> None:
    """Apply the kept impact again to the (revised) flight posterior."""
    par = ob.imp_par
    _bounce(ob, ob.imp_t, ob.imp_q, ob.imp_qd, g, par[0], par[1], par[2], par[3], par[4])


@njit(cache=True)
def impact_reset(ob, t_m: float, q, qd, g: float, r: float, alpha: float, rest_speed: float,
                 gate_m: float, s_min: float, s_max: float, half_width: float,
                 vel_sigma: float, accel_sigma: float) -> bool:
    """Microphone impact at t_m [s] with the paddle at (q, qd) AT t_m: if the predicted ball
    is within gate_m of the blade, jump to the predicted post-impact state. A blade-
    constraint impact within MIC_REPLACES_S of t_m that no measurement has confirmed yet
    is undone first (the microphone times the impact). Returns accepted."""
    if ob.tracking == 0:
        return False
    if ob.imp_kind == IMPACT_BLADE and abs(t_m - ob.imp_t) < MIC_REPLACES_S and t_m >= ob.pre_t_f:
        keep_x, keep_P = ob.x.copy(), ob.P.copy()
        keep_t_f, keep_t_P, keep_c = ob.t_f, ob.t_P, ob.contact
        keep_t, keep_q, keep_qd, keep_par = ob.imp_t, ob.imp_q.copy(), ob.imp_qd.copy(), ob.imp_par.copy()
        restore_pre(ob)
        ob.imp_kind = 0
        if _mic_impact(ob, t_m, q, qd, g, r, alpha, rest_speed, gate_m, s_min, s_max, half_width,
                       vel_sigma, accel_sigma):
            ob.n_revised += 1
            return True
        # not plausible from the flight before it: keep the constraint impact (the record
        # holds that flight again, unchanged by the failed attempt)
        _save_pre(ob, keep_t, keep_q, keep_qd, IMPACT_BLADE, keep_par[0], keep_par[1], keep_par[2],
                  keep_par[3], keep_par[4])
        ob.x[:] = keep_x
        ob.P[:, :] = keep_P
        ob.t_f, ob.t_P, ob.contact = keep_t_f, keep_t_P, keep_c
        return False
    return _mic_impact(ob, t_m, q, qd, g, r, alpha, rest_speed, gate_m, s_min, s_max, half_width,
                       vel_sigma, accel_sigma)


@njit(cache=True)
def _mic_impact(ob, t_m: float, q, qd, g: float, r: float, alpha: float, rest_speed: float,
                gate_m: float, s_min: float, s_max: float, half_width: float,
                vel_sigma: float, accel_sigma: float) -> bool:
    if t_m < ob.t_f:
        return False
    b = predict(ob, t_m, g)
    p = b[:3].copy()
    v = b[3:].copy()
    a, lat, n = blade_axes(q[0], q[1], q[2])
    gap = dot3(n, p) - r
    if abs(gap) > gate_m or not on_blade(p, a, lat, s_min, s_max, half_width):
        return False
    if gap < 0.0:
        p = p - gap * n
    w = angular_velocity(q[0], q[1], q[2], qd[0], qd[1], qd[2])
    u = cross(w, p - r * n)
    vn = dot3(v - u, n)
    # a real impact happens at the predicted contact: the gap must close within the
    # microphone's timing error (a few ms) plus the estimate's position error
    if gap > 0.005 + max(-vn, 0.0) * 0.005:
        return False
    if vn >= 0.0:
        # moving away from the blade: nothing to bounce (keep the estimate, widen its velocity)
        widen_velocity(ob, t_m, accel_sigma, vel_sigma)
        set_state(ob, t_m, p, v)
        return True
    if ob.contact == 0:
        _save_pre(ob, t_m, q, qd, IMPACT_MIC, r, alpha, rest_speed, vel_sigma, accel_sigma)
    else:
        ob.imp_kind = 0  # from resting contact: nothing to revise
    _bounce(ob, t_m, q, qd, g, r, alpha, rest_speed, vel_sigma, accel_sigma)
    ob.n_impacts += 1
    return True


@njit(cache=True)
def blade_constraint(ob, t: float, q, qd, g: float, r: float, alpha: float, contact_speed: float,
                     exit_gap: float, s_min: float, s_max: float, half_width: float,
                     c_roll: float, W, blade_accel: float = 0.0) -> None:
    """Keep the estimate out of the blade at time t [s]: a predicted ball that has passed
    through the blade surface is put back on it. Slow relative normal motion (< contact_speed)
    means resting contact; faster means an impact the microphone missed (restitution).
    In contact the estimate is held on the blade surface, rolling with the acceleration
    c_roll * (gravity along the blade), until it is measured more than exit_gap [m] above
    it or off the blade. blade_accel > 0 (``Observer.contact_blade_accel``): plus blade_accel
    x (1 - c_roll) x the blade point's tangential acceleration under the ball, the rolling
    ball's other term (pipeline.physics.contact_step), from the blade's angular velocity now
    and at the previous step in the same contact (qd measured; none at a contact's first
    step or after a gap of more than BLADE_ACCEL_MAX_GAP_S). W: (>= 8, 3) scratch array.
    (blade_constraint_trig with the cosines and sines of q computed here.)"""
    if ob.tracking == 0:
        return
    blade_constraint_trig(ob, t, q, qd, math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1]),
                          math.cos(q[2]), math.sin(q[2]), g, r, alpha, contact_speed, exit_gap, s_min, s_max,
                          half_width, c_roll, W, blade_accel)


@njit(cache=True, inline="always")
def blade_constraint_trig(ob, t: float, q, qd, cph: float, sph: float, cth: float, sth: float, cps: float,
                          sps: float, g: float, r: float, alpha: float, contact_speed: float, exit_gap: float,
                          s_min: float, s_max: float, half_width: float, c_roll: float, W,
                          blade_accel: float = 0.0) -> None:
    """blade_constraint given the cosines and sines of the joints q (cph = cos q[0], sph =
    sin q[0], cth, sth of q[1], cps, sps of q[2]; math.cos / math.sin: the simulator's trig
    cache, pipeline.robot.trig_row, holds them), so that the blade's frame, normal and
    angular velocity are the same operations on the same values, none taken again."""
    if ob.tracking == 0:
        return
    if ob.contact == 0:
        # cheap test first: is the predicted ball above the blade plane?
        dt = t - ob.t_f
        nx, ny, nz = normal_of_trig(cph, sph, cth, sth, cps, sps)
        pz = ob.x[2] + ob.x[5] * dt - 0.5 * g * dt * dt
        if nx * (ob.x[0] + ob.x[3] * dt) + ny * (ob.x[1] + ob.x[4] * dt) + nz * pz - r >= 0.0:
            return
    p, v, w, u = W[0], W[1], W[2], W[3]
    F = W[4:7]
    dt = t - ob.t_f
    for i in range(3):
        p[i] = ob.x[i] + ob.x[i + 3] * dt
        v[i] = ob.x[i + 3]
    if ob.contact == 0:
        p[2] -= 0.5 * g * dt * dt
        v[2] -= g * dt
    frame_of_trig(cph, sph, cth, sth, cps, sps, F)
    n = F[2]
    gap = dot3(n, p) - r
    inside = on_blade(p, F[0], F[1], s_min, s_max, half_width)
    if ob.contact == 1:
        if not inside or gap > exit_gap:
            # measured well above the blade, or off it: back to ballistic prediction from here
            ob.x[:3] = p
            ob.x[3:] = v
            ob.t_f = t
            ob.contact = 0
            return
        # roll: c_roll times gravity along the blade
        gn = -g * n[2]
        for i in range(3):
            gt = c_roll * ((-g if i == 2 else 0.0) - gn * n[i])
            v[i] += gt * dt
            p[i] += 0.5 * gt * dt * dt
        if blade_accel > 0.0:
            _blade_accel(ob, t, dt, qd, cph, sph, cth, sth, n, p, v, r, (1.0 - c_roll) * blade_accel, W)
        gap = dot3(n, p) - r
    elif gap >= 0.0 or gap < -0.05 or not inside:
        return
    else:
        # the predicted flight crossed the blade: an impact (one the microphone missed, or
        # will report in a moment) or a landing, revisable like a microphone reset
        _save_pre(ob, t, q, qd, IMPACT_BLADE, r, alpha, contact_speed, 0.0, 0.0)
        _bounce(ob, t, q, qd, g, r, alpha, contact_speed, 0.0, 0.0)
        ob.n_impacts += 1
        return
    angular_velocity_of_trig(cph, sph, cth, sth, qd, w)
    point_velocity_into(w, p, r, n, u)
    vn = dot3(v, n) - dot3(u, n)
    for i in range(3):
        p[i] -= gap * n[i]
        v[i] -= vn * n[i]
    ob.x[:3] = p
    ob.x[3:] = v
    ob.t_f = t


@njit(cache=True, inline="always")
def _blade_accel(ob, t: float, dt: float, qd, cph: float, sph: float, cth: float, sth: float, n, p, v, r: float,
                 k: float, W) -> None:
    """The in-contact estimate (p, v at t [s], moved over dt [s] from the filter time) takes k times the blade
    point's tangential acceleration under the ball: (dw/dt) x ps + w x (w x ps), ps = p - r n, dw/dt the
    difference of the blade's angular velocity w (from qd, the trig of q) with the one kept from the previous
    step of this contact (ob.bw at ob.bw_t: none when it is from before the contact began or more than
    BLADE_ACCEL_MAX_GAP_S old). Keeps w for the next step. W[7]: scratch."""
    w = W[7]
    angular_velocity_of_trig(cph, sph, cth, sth, qd, w)
    h = t - ob.bw_t
    if ob.bw_t >= ob.contact_t and 0.0 < h <= BLADE_ACCEL_MAX_GAP_S:
        ax, ay, az = (w[0] - ob.bw[0]) / h, (w[1] - ob.bw[1]) / h, (w[2] - ob.bw[2]) / h
        sx, sy, sz = p[0] - r * n[0], p[1] - r * n[1], p[2] - r * n[2]
        cx = w[1] * sz - w[2] * sy
        cy = w[2] * sx - w[0] * sz
        cz = w[0] * sy - w[1] * sx
        a0 = ay * sz - az * sy + w[1] * cz - w[2] * cy
        a1 = az * sx - ax * sz + w[2] * cx - w[0] * cz
        a2 = ax * sy - ay * sx + w[0] * cy - w[1] * cx
        an = a0 * n[0] + a1 * n[1] + a2 * n[2]
        a0, a1, a2 = k * (a0 - an * n[0]), k * (a1 - an * n[1]), k * (a2 - an * n[2])
        v[0] += a0 * dt
        v[1] += a1 * dt
        v[2] += a2 * dt
        p[0] += 0.5 * a0 * dt * dt
        p[1] += 0.5 * a1 * dt * dt
        p[2] += 0.5 * a2 * dt * dt
    if h != 0.0:
        ob.bw[0], ob.bw[1], ob.bw[2] = w[0], w[1], w[2]
        ob.bw_t = t
