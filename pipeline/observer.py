"""The online observer: a linear ballistic Kalman filter on triangulated positions, with
impact resets from the microphone and a blade-contact constraint (SCIENCE.md "Sensing").

The filter keeps its posterior (x_f (6,), P_f (6,6)) at the filter time t_f [s]; the
estimate at any later time t is the flight-model prediction from t_f (closed form), so
the mirror law can run at the servo rate on a continuous predicted state without
propagating a covariance every tick. A measurement captured at t_k and delivered later
(latency) is applied at t_k: the posterior moves to t_k and the prediction carries it to
"now". A microphone event at t_m, when the predicted ball is near the blade, replaces the
estimate by the predicted post-impact state (restitution model) and inflates the velocity
variance; events far from the blade are rejected as false alarms.

While the estimate says the ball rests on the blade (``contact``), prediction is
constant-velocity in the blade plane instead of ballistic.

Impacts are revisable until the next measurement confirms them: the record keeps the flight
posterior from just before the last impact (microphone or blade constraint) with the
paddle state at its time. A measurement of that flight which arrives after the impact
(the camera latency is a frame, the microphone's 2 ms) updates the kept flight and the
impact is applied again from it, instead of being thrown away; a microphone event close
to a blade-constraint impact replaces it (the constraint fires when the prediction
crosses the blade, which is early when the estimate lags; the microphone gives the
time). Only data already received is used: the observer stays causal.

``valid`` says the track can drive the controller: set once the velocity has converged
after a track start (sigma < valid_vel_sigma after three updates), cleared only when the
track is lost or restarted. A measurement that fails the innovation gate is held back
until the next one: if that one agrees with the prediction, the held one was a lone
outlier and is dropped; if it fails too, the model broke, both are applied and the
velocity variance is inflated (the filter then follows the measurements faster). Neither
clears ``valid``: a short variance spike is no reason to freeze the paddle (the hold rule
is the controller's: no valid track, or an estimate older than its age limit). Since the
paddle is no longer frozen while the estimate is unsure, a single outlier must not be
allowed to throw the estimate: with the variance widened on it, one 3.5-sigma
triangulation error (12 mm per axis) turned a ball resting in the palm into one falling at
1.3 m/s, the controller switched to juggle and flung the ball off the palm.

State lives in a numpy record (``OBSERVER_DTYPE``) so the compiled simulator can carry it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .linalg import inv3, matmul
from .physics import flight, on_blade, restitute
from .robot import (angular_velocity, angular_velocity_into, blade_axes, blade_frame_into, blade_normal_xyz,
                    cross, dot3, point_velocity_into)

OBSERVER_DTYPE = np.dtype([
    ("x", "f8", (6,)),      # posterior mean at t_f: position [m], velocity [m/s]
    ("P", "f8", (6, 6)),    # posterior covariance at t_f
    ("t_f", "f8"),          # time of the mean x [s]
    ("t_P", "f8"),          # time of the covariance P [s] (<= t_f; propagated lazily)
    ("tracking", "i8"),     # 1 while a track exists
    ("valid", "i8"),        # 1 when the estimate is good enough to drive the controller
    ("contact", "i8"),      # 1 while the estimate rests on the blade
    ("misses", "i8"),       # consecutive frames without a stereo detection
    ("n_updates", "i8"),
    ("n_resets", "i8"),     # measurements that failed the innovation gate
    ("t_meas", "f8"),       # capture time of the newest measurement applied [s]
    # the last impact applied to the estimate (microphone or blade constraint), kept until
    # the first measurement after it, so that a measurement of the flight before it that
    # arrives late, or a microphone event after a constraint impact, can revise it
    ("imp_kind", "i8"),     # 0 none (or already confirmed by a later measurement), IMPACT_MIC, IMPACT_BLADE
    ("imp_t", "f8"),        # its time [s]
    ("imp_q", "f8", (3,)), ("imp_qd", "f8", (3,)),  # the paddle joints at that time [rad], [rad/s]
    ("imp_par", "f8", (5,)),  # r [m], alpha, contact speed [m/s], velocity sigma [m/s], accel sigma [m/s^2]
    ("pre_x", "f8", (6,)), ("pre_P", "f8", (6, 6)),  # the flight posterior just before it
    ("pre_t_f", "f8"), ("pre_t_P", "f8"),
    ("n_impacts", "i8"),    # impacts applied (microphone and blade constraint)
    ("n_revised", "i8"),    # ... revised by a late measurement or a microphone event
    # a measurement that failed the innovation gate, held back until the next one says
    # whether it was an outlier (the next one passes: dropped) or the model broke (it fails
    # too: both applied, the velocity widened)
    ("gate_t", "f8"), ("gate_X", "f8", (3,)),
    ("gate_held", "i8"),    # 1 while one is held
    ("gate_imp", "i8"),     # n_impacts when it was held (an impact since then makes it stale)
    ("n_outliers", "i8"),   # measurements dropped as single outliers
])

IMPACT_MIC, IMPACT_BLADE = 1, 2
MIC_REPLACES_S = 0.03    # a microphone event this close to a blade-constraint impact replaces it

INNOVATION_GATE = 16.3   # chi-square, 3 dof, 99.9 %: beyond it the flight model broke
REINIT_VEL_SIGMA = 1.0   # m/s added to the velocity std when the gate fails
REINIT_LAG_S = 1.0 / 60.0  # ... as if the unmodelled jump happened one frame earlier


def new_observer():
    """A fresh observer record (no track)."""
    ob = np.zeros(1, dtype=OBSERVER_DTYPE)
    return ob


@njit(cache=True)
def predict(ob, t: float, g: float):
    """Estimate (6,) at time t >= t_f [s] by the flight (or in-contact) model."""
    dt = t - ob.t_f
    p = ob.x[:3].copy()
    v = ob.x[3:].copy()
    if ob.contact == 1:
        return np.concatenate((p + v * dt, v))
    p2, v2 = flight(p, v, dt, g)
    return np.concatenate((p2, v2))


@njit(cache=True)
def predict_into(ob, t: float, g: float, out) -> None:
    """predict() writing into out (6,) (no allocation)."""
    dt = t - ob.t_f
    for i in range(3):
        out[i] = ob.x[i] + ob.x[i + 3] * dt
        out[i + 3] = ob.x[i + 3]
    if ob.contact == 0:
        out[2] -= 0.5 * g * dt * dt
        out[5] -= g * dt


@njit(cache=True)
def _propagate_cov(P, dt: float, accel_sigma: float):
    """Covariance after dt [s] of ballistic motion with white acceleration noise
    accel_sigma [m/s^2]: F P F^T + Q with F = [[I, dt I], [0, I]] (explicit, no BLAS)."""
    out = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            v = P[i, j]
            if i < 3:
                v += dt * P[i + 3, j]
            if j < 3:
                v += dt * P[i, j + 3]
                if i < 3:
                    v += dt * dt * P[i + 3, j + 3]
            out[i, j] = v
    q = accel_sigma * accel_sigma
    for i in range(3):
        out[i, i] += q * dt ** 4 / 4.0
        out[i, i + 3] += q * dt ** 3 / 2.0
        out[i + 3, i] += q * dt ** 3 / 2.0
        out[i + 3, i + 3] += q * dt * dt
    return out


@njit(cache=True)
def start_track(ob, t: float, X, meas_sigma: float, vel_sigma0: float):
    """Start a track at time t [s] from a triangulated position X (3,) [m], velocity unknown."""
    ob.x[:3] = X
    ob.x[3:] = 0.0
    ob.P[:, :] = 0.0
    for i in range(3):
        ob.P[i, i] = meas_sigma * meas_sigma
        ob.P[i + 3, i + 3] = vel_sigma0 * vel_sigma0
    ob.t_f = t
    ob.t_P = t
    ob.tracking = 1
    ob.valid = 0
    ob.contact = 0
    ob.misses = 0
    ob.n_updates = 1
    ob.t_meas = t
    ob.imp_kind = 0
    ob.gate_held = 0


@njit(cache=True)
def update_position(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
                    valid_vel_sigma: float) -> bool:
    """Kalman update with the position X (3,) [m] measured at t_k [s]. A measurement
    older than the filter time that belongs to the flight before the last impact (it was
    captured before the impact and delivered after it) updates that flight and the impact
    is applied again; otherwise, in flight, a measurement older than the filter time is
    discarded: returns False."""
    if t_k < ob.t_f and ob.imp_kind != 0 and ob.pre_t_f <= t_k < ob.imp_t:
        _restore_pre(ob)
        _kalman(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma)
        _reapply(ob, g)
        ob.n_revised += 1
        return True
    if t_k < ob.t_f and ob.contact == 0:
        return False
    ok = _kalman(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma)
    if ok and ob.imp_kind != 0 and t_k >= ob.imp_t:
        ob.imp_kind = 0  # a measurement after the impact: it is part of the track now
    return ok


@njit(cache=True)
def _kalman(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
            valid_vel_sigma: float) -> bool:
    """The Kalman update of update_position at t_k [s] (t_k >= t_f, or in contact), with
    the innovation gate: a measurement off the prediction (chi-square above
    INNOVATION_GATE) is held back, not applied (returns False), and the next one decides.
    If it passes the gate, the held one was a lone outlier (dropped: the tails of the
    triangulation noise, 12 mm per axis, fail the gate about once in a thousand frames, and
    widening the velocity on one of them threw the estimate of a resting ball to ~1 m/s
    and the paddle with it). If it fails too, the model broke (an impact the microphone
    missed, a poke): the held one is applied with the velocity widened, then the new one.
    A held measurement goes stale when an impact is applied after it."""
    d2 = _gate_d2(ob, t_k, X, meas_sigma, accel_sigma, g)
    if d2 < 0.0:
        return False
    if d2 <= INNOVATION_GATE:
        if ob.gate_held == 1:
            ob.n_outliers += 1
        ob.gate_held = 0
        _apply(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, False)
        return True
    if ob.gate_held == 1 and ob.gate_imp == ob.n_impacts and ob.gate_t < t_k:
        ob.gate_held = 0
        if _gate_d2(ob, ob.gate_t, ob.gate_X, meas_sigma, accel_sigma, g) >= 0.0:
            _apply(ob, ob.gate_t, ob.gate_X.copy(), meas_sigma, accel_sigma, g, valid_vel_sigma, True)
        d2 = _gate_d2(ob, t_k, X, meas_sigma, accel_sigma, g)
        if d2 < 0.0:
            return False
        _apply(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, d2 > INNOVATION_GATE)
        return True
    if ob.gate_held == 1:
        ob.n_outliers += 1   # the one held before is superseded (stale or out of order)
    ob.gate_held = 1
    ob.gate_t = t_k
    ob.gate_X[:] = X
    ob.gate_imp = ob.n_impacts
    return False


@njit(cache=True)
def _prior(ob, t_k: float, g: float, accel_sigma: float):
    """(ok, predicted state (6,), covariance (6, 6), back [s]) for a measurement at t_k [s].
    In contact the mean sits at t_f (the contact constraint moves it), so an older
    measurement is carried over by the in-plane constant-velocity model (back > 0); in
    flight an older one cannot be used (ok False)."""
    back = 0.0
    if t_k < ob.t_f:
        if ob.contact == 0:
            return False, ob.x.copy(), ob.P.copy(), 0.0
        back = ob.t_f - t_k
        xk = ob.x.copy()
        xk[:3] -= xk[3:] * back
    else:
        xk = predict(ob, t_k, g)
    Pk = _propagate_cov(ob.P, max(t_k - ob.t_P, 0.0), accel_sigma)
    return True, xk, Pk, back


@njit(cache=True)
def _gate_d2(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float) -> float:
    """Squared Mahalanobis distance of the measurement X at t_k [s] from the prediction
    (-1 when it cannot be used, see _prior)."""
    ok, xk, Pk, _back = _prior(ob, t_k, g, accel_sigma)
    if not ok:
        return -1.0
    innov = X - xk[:3]
    S = Pk[:3, :3].copy()
    for i in range(3):
        S[i, i] += meas_sigma * meas_sigma
    Si = inv3(S)
    d2 = 0.0
    for i in range(3):
        for j in range(3):
            d2 += innov[i] * Si[i, j] * innov[j]
    return d2


@njit(cache=True)
def _apply(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
           valid_vel_sigma: float, widen: bool) -> None:
    """Apply the measurement X at t_k [s] (usable: _prior ok). widen: the model broke (an
    impact the microphone missed or a false reset): the velocity is not to be trusted any
    more; widen it and let this measurement pull harder (a velocity jump of
    REINIT_VEL_SIGMA one frame ago: F D F^T with D on the velocity)."""
    _ok, xk, Pk, back = _prior(ob, t_k, g, accel_sigma)
    innov = X - xk[:3]
    r2 = meas_sigma * meas_sigma
    if widen:
        sv2 = REINIT_VEL_SIGMA * REINIT_VEL_SIGMA
        lag = REINIT_LAG_S
        for i in range(3):
            Pk[i, i] += sv2 * lag * lag
            Pk[i, i + 3] += sv2 * lag
            Pk[i + 3, i] += sv2 * lag
            Pk[i + 3, i + 3] += sv2
        ob.n_resets += 1
    S = Pk[:3, :3].copy()
    for i in range(3):
        S[i, i] += r2
    Si = inv3(S)
    K = matmul(Pk[:, :3], Si)
    for i in range(6):
        ob.x[i] = xk[i] + K[i, 0] * innov[0] + K[i, 1] * innov[1] + K[i, 2] * innov[2]
    for i in range(6):
        for j in range(6):
            ob.P[i, j] = Pk[i, j] - (K[i, 0] * Pk[0, j] + K[i, 1] * Pk[1, j] + K[i, 2] * Pk[2, j])
    ob.t_P = t_k
    if back > 0.0:
        ob.x[:3] += ob.x[3:] * back
    else:
        ob.t_f = t_k
    ob.misses = 0
    ob.n_updates += 1
    ob.t_meas = max(ob.t_meas, t_k)
    if ob.valid == 0:
        vs = math.sqrt(max(ob.P[3, 3], ob.P[4, 4], ob.P[5, 5]))
        ob.valid = 1 if (vs < valid_vel_sigma and ob.n_updates >= 3) else 0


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
def _restore_pre(ob) -> None:
    ob.x[:] = ob.pre_x
    ob.P[:, :] = ob.pre_P
    ob.t_f = ob.pre_t_f
    ob.t_P = ob.pre_t_P
    ob.contact = 0


@njit(cache=True)
def _widen_velocity(ob, t: float, accel_sigma: float, vel_sigma: float) -> None:
    """The covariance propagated to t, its velocity variances widened by vel_sigma^2."""
    ob.P[:, :] = _propagate_cov(ob.P, t - ob.t_P, accel_sigma)
    ob.t_P = t
    for i in range(3, 6):
        ob.P[i, i] += vel_sigma * vel_sigma


@njit(cache=True)
def _set_state(ob, t: float, p, v) -> None:
    """The flight state: position p and velocity v at time t."""
    ob.x[:3] = p
    ob.x[3:] = v
    ob.t_f = t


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
        ob.contact = 1
    if vel_sigma > 0.0:
        _widen_velocity(ob, t_i, accel_sigma, vel_sigma)
    _set_state(ob, t_i, p, v)


@njit(cache=True)
def _reapply(ob, g: float) -> None:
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
        _restore_pre(ob)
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
        _widen_velocity(ob, t_m, accel_sigma, vel_sigma)
        _set_state(ob, t_m, p, v)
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
                     c_roll: float, W) -> None:
    """Keep the estimate out of the blade at time t [s]: a predicted ball that has passed
    through the blade surface is put back on it. Slow relative normal motion (< contact_speed)
    means resting contact; faster means an impact the microphone missed (restitution).
    In contact the estimate is held on the blade surface, rolling with the acceleration
    c_roll * (gravity along the blade), until it is measured more than exit_gap [m] above
    it or off the blade. W: (>= 6, 3) scratch array."""
    if ob.tracking == 0:
        return
    if ob.contact == 0:
        # cheap test first: is the predicted ball above the blade plane?
        dt = t - ob.t_f
        nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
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
    blade_frame_into(q[0], q[1], q[2], F)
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
    angular_velocity_into(q, qd, w)
    point_velocity_into(w, p, r, n, u)
    vn = dot3(v, n) - dot3(u, n)
    for i in range(3):
        p[i] -= gap * n[i]
        v[i] -= vn * n[i]
    ob.x[:3] = p
    ob.x[3:] = v
    ob.t_f = t


@njit(cache=True)
def variances(ob, t: float, accel_sigma: float):
    """Diagonal of the covariance (6,) propagated to t [s]."""
    P = _propagate_cov(ob.P, t - ob.t_P, accel_sigma)
    out = np.empty(6)
    for i in range(6):
        out[i] = P[i, i]
    return out
