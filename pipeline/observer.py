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
constant-velocity in the blade plane instead of ballistic. With the contact release on
(``contact_release``, a setting, off by default) a ball the cameras measure above the blade
for a few frames is let go of: the estimate shows the hop (``pipeline.observer_release``).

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

Poke detection (a setting, ``poke_gate``, off by default): a poke of 0.6 m/s moves the ball
10 mm a frame off the prediction, inside the gate for several frames, while the filter
(accel sigma 0.3 m/s^2) takes in the jump slowly. With it on, in flight, two consecutive
measurements whose innovations both exceed ``poke_gate`` (chi-square) and point within 60
degrees of each other are a velocity jump now: the second is applied with the velocity
widened (as when the gate fails twice, by at most as much: ``POKE_VEL_CAP_MPS``), without
waiting for the gate to fail. Both must pass the innovation gate: a measurement off the
flight model goes to the hold rule above, however large (so a gross misdetection after a
merely noisy frame is dropped as before). With noise at meas_sigma the pair test fires on
ordinary noise at about 60 Hz x P(chi2_3 > gate)^2 x P(within 60 degrees) per second of
flight (the README gives the rate measured per gate, ``benchmarks/poke_false_rate.py``);
the caller keeps it quiet near a predicted impact and just after a contact release
(``pipeline.observer_deliver``).

Poke detection in contact (a setting, ``poke_contact_gate``, off by default): the same pair
test while the estimate rests on the blade, with its own chi-square gate. Without it a poke
of a resting ball waits for the innovation gate: the rig's 0.6 m/s poke at 20-70 degrees lifts
the ball 2-16 mm, below the contact release's threshold, so the estimate stays on the blade
with the contact filter's accel sigma (small, as it must be near rest), follows the ball
slowly and keeps the innovation inside the gate; measured in the containment rig its
horizontal velocity error is still 0.92 of the poke's jump 0.1 s after it and 0.52 after
0.3 s (README "Palm's recovery after a poke"). The contact filter has taken in part of the
jump before the pair fires, so there the jump was taken as ``POKE_CONTACT_LAG_S`` ago.

In contact, a jump (the gate failed twice, or the contact pair test fired) re-initialises the
estimate's horizontal position and velocity from a fit of the contact's newest measurements
(``pipeline.observer_refit``; the widening above only when the contact has too few frames, or
when the newest measurements say the ball is leaving the blade upwards, ``observer_refit.rising``):
the one-frame widening read a 0.4 m/s roll-off after a poke as 1.7-2.3 m/s, and the 0.1 s lag
overshot when the pair fired late.

State lives in a numpy record (``OBSERVER_DTYPE``) so the compiled simulator can carry it.

Rooms: ``observer_state`` (the record, prediction, covariance propagation),
``observer_impacts`` (microphone resets, blade constraint, revisable impacts),
``observer_release`` (the contact release), ``observer_refit`` (the in-contact
re-initialisation) and this
module (track start, Kalman update, gate, late measurements); the observer's interface
is this module's (``__all__``).
"""

from __future__ import annotations

import math

from numba import njit

from .linalg import inv3_into, inv3_quad_into, matmul_into
from .observer_impacts import (MIC_REPLACES_S, blade_constraint, blade_constraint_trig, impact_reset, reapply,
                               restore_pre)
from .observer_refit import forget, push, refit_contact
from .observer_release import contact_release
from .observer_state import (IMPACT_BLADE, IMPACT_MIC, OBSERVER_DTYPE, new_observer, predict, predict_into,
                             propagate_cov, propagate_cov_into, variances)

INNOVATION_GATE = 16.3   # chi-square, 3 dof, 99.9 %: beyond it the flight model broke
REINIT_VEL_SIGMA = 1.0   # m/s added to the velocity std when the gate fails
REINIT_LAG_S = 1.0 / 60.0  # ... as if the unmodelled jump happened one frame earlier
POKE_WINDOW_S = 1.5 / 60.0  # poke detection: the two measurements are consecutive frames
POKE_COS = 0.5            # ... and their innovations within 60 degrees of each other
POKE_VEL_CAP_MPS = REINIT_VEL_SIGMA  # the widening of a poke at most that of a doubly failed gate
# in contact (poke_contact_gate) the sluggish contact filter has taken in part of the jump before the pair
# fires (at an innovation of about sqrt(gate) x 13 mm, 70-190 ms after a 0.2-0.56 m/s poke): the jump is
# taken as this long ago, so the velocity it gives is about the innovation over this time, not over a frame
POKE_CONTACT_LAG_S = 0.1

__all__ = ["IMPACT_BLADE", "IMPACT_MIC", "INNOVATION_GATE", "MIC_REPLACES_S", "OBSERVER_DTYPE", "REINIT_LAG_S",
           "POKE_COS", "POKE_VEL_CAP_MPS", "POKE_WINDOW_S", "REINIT_VEL_SIGMA", "blade_constraint", "blade_constraint_trig", "contact_release", "impact_reset", "new_observer", "predict", "predict_into",
           "propagate_cov", "start_track", "update_position", "variances"]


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
    ob.rel_n = 0
    ob.ms_n = 0
    push(ob, t, X)


@njit(cache=True)
def update_position(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
                    valid_vel_sigma: float, poke_gate: float = 0.0, contact_gate: float = 0.0) -> bool:
    """Kalman update with the position X (3,) [m] measured at t_k [s]. A measurement
    older than the filter time that belongs to the flight before the last impact (it was
    captured before the impact and delivered after it) updates that flight and the impact
    is applied again; otherwise, in flight, a measurement older than the filter time is
    discarded: returns False. poke_gate > 0: poke detection in flight, contact_gate > 0: in
    contact (module docstring)."""
    if t_k < ob.t_f and ob.imp_kind != 0 and ob.pre_t_f <= t_k < ob.imp_t:
        restore_pre(ob)
        _kalman(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, poke_gate, contact_gate)
        reapply(ob, g)
        ob.n_revised += 1
        return True
    if t_k < ob.t_f and ob.contact == 0:
        return False
    push(ob, t_k, X)
    ok = _kalman(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, poke_gate, contact_gate)
    if ok and ob.imp_kind != 0 and t_k >= ob.imp_t:
        ob.imp_kind = 0  # a measurement after the impact: it is part of the track now
    return ok


@njit(cache=True)
def _kalman(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
            valid_vel_sigma: float, poke_gate: float, contact_gate: float = 0.0) -> bool:
    """The Kalman update of update_position at t_k [s] (t_k >= t_f, or in contact), with
    the innovation gate: a measurement off the prediction (chi-square above
    INNOVATION_GATE) is held back, not applied (returns False), and the next one decides.
    If it passes the gate, the held one was a lone outlier (dropped: the tails of the
    triangulation noise, 12 mm per axis, fail the gate about once in a thousand frames, and
    widening the velocity on one of them threw the estimate of a resting ball to ~1 m/s
    and the paddle with it). If it fails too, the model broke (an impact the microphone
    missed, a poke): the held one is applied with the velocity widened, then the new one.
    A held measurement goes stale when an impact is applied after it. With poke detection
    (poke_gate > 0) a measurement inside the gate confirming a velocity jump is applied
    widened at once."""
    d2 = _gate_d2(ob, t_k, X, meas_sigma, accel_sigma, g)
    if d2 < 0.0:
        return False
    if d2 <= INNOVATION_GATE:
        if ob.gate_held == 1:
            ob.n_outliers += 1
            forget(ob, ob.gate_t)
        ob.gate_held = 0
        if poke_gate > 0.0 or contact_gate > 0.0:
            sv, lag = _poked(ob, t_k, X, d2, poke_gate, g, contact_gate)
            if sv > 0.0 and ob.contact == 1 and _refit(ob, t_k, meas_sigma, accel_sigma, valid_vel_sigma):
                return True
            _apply(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, sv, lag)
        else:
            _apply(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, 0.0, 0.0)
        return True
    ob.pk_held = 0   # a measurement off the flight model is neither half of a poke (the hold rule decides)
    if ob.gate_held == 1 and ob.gate_imp == ob.n_impacts and ob.gate_t < t_k:
        ob.gate_held = 0
        if ob.contact == 1 and _refit(ob, t_k, meas_sigma, accel_sigma, valid_vel_sigma):
            return True
        if _gate_d2(ob, ob.gate_t, ob.gate_X, meas_sigma, accel_sigma, g) >= 0.0:
            _apply(ob, ob.gate_t, ob.gate_X.copy(), meas_sigma, accel_sigma, g, valid_vel_sigma, REINIT_VEL_SIGMA,
                   REINIT_LAG_S)
        d2 = _gate_d2(ob, t_k, X, meas_sigma, accel_sigma, g)
        if d2 < 0.0:
            return False
        widen = d2 > INNOVATION_GATE
        _apply(ob, t_k, X, meas_sigma, accel_sigma, g, valid_vel_sigma, REINIT_VEL_SIGMA if widen else 0.0,
               REINIT_LAG_S if widen else 0.0)
        return True
    if ob.gate_held == 1:
        ob.n_outliers += 1   # the one held before is superseded (stale or out of order)
        forget(ob, ob.gate_t)
    ob.gate_held = 1
    ob.gate_t = t_k
    ob.gate_X[:] = X
    ob.gate_imp = ob.n_impacts
    return False


@njit(cache=True)
def _poked(ob, t_k: float, X, d2: float, poke_gate: float, g: float, contact_gate: float = 0.0) -> tuple[float, float]:
    """Poke detection for the measurement X at t_k [s] of squared innovation d2: a jump when
    it and the one before (consecutive frames, no impact between) both exceed poke_gate in
    flight with innovations within 60 degrees; else this one is remembered when it exceeds.
    Only measurements inside the innovation gate come here (_kalman): one off the flight
    model goes to the hold rule and forgets the one remembered. Returns the widening for
    _apply: (velocity sigma [m/s], lag [s]) of a jump one frame before the first of the two,
    as large as this innovation demands (|innovation| / lag) up to POKE_VEL_CAP_MPS, or
    (0, 0): no jump. In contact the gate is contact_gate (0: no detection there, as before
    it existed) and the lag POKE_CONTACT_LAG_S (module docstring)."""
    gate = contact_gate if ob.contact == 1 else poke_gate
    if gate <= 0.0 or d2 <= gate:
        ob.pk_held = 0
        return 0.0, 0.0
    innov = X - predict(ob, t_k, g)[:3]
    if ob.pk_held == 1 and ob.pk_imp == ob.n_impacts and 0.0 < t_k - ob.pk_t <= POKE_WINDOW_S:
        a = innov[0] * ob.pk_innov[0] + innov[1] * ob.pk_innov[1] + innov[2] * ob.pk_innov[2]
        na = math.sqrt(innov[0] ** 2 + innov[1] ** 2 + innov[2] ** 2)
        nb = math.sqrt(ob.pk_innov[0] ** 2 + ob.pk_innov[1] ** 2 + ob.pk_innov[2] ** 2)
        if a >= POKE_COS * na * nb:
            ob.pk_held = 0
            ob.n_pokes += 1
            lag = POKE_CONTACT_LAG_S if ob.contact == 1 else t_k - ob.pk_t + REINIT_LAG_S
            return min(na / lag, POKE_VEL_CAP_MPS), lag
    ob.pk_held = 1
    ob.pk_innov[:] = innov
    ob.pk_t = t_k
    ob.pk_imp = ob.n_impacts
    return 0.0, 0.0


@njit(cache=True)
def _refit(ob, t_k: float, meas_sigma: float, accel_sigma: float, valid_vel_sigma: float) -> bool:
    """In contact, a jump (the gate failed twice, or the pair test fired): the estimate
    re-initialised from the contact's newest measurements, this one included
    (pipeline.observer_refit); False when too few (the caller widens as in flight)."""
    if not refit_contact(ob, t_k, meas_sigma, accel_sigma):
        return False
    ob.n_resets += 1
    ob.n_refits += 1
    ob.misses = 0
    ob.n_updates += 1
    ob.t_meas = max(ob.t_meas, t_k)
    if ob.valid == 0:
        vs = math.sqrt(max(ob.P[3, 3], ob.P[4, 4], ob.P[5, 5]))
        ob.valid = 1 if (vs < valid_vel_sigma and ob.n_updates >= 3) else 0
    return True


@njit(cache=True, inline="always")
def _prior_into(ob, t_k: float, g: float, accel_sigma: float):
    """The prior for a measurement at t_k [s], written into the record's scratch: the
    predicted state into ob.sx (6,), its covariance into ob.sP (6, 6) (no allocation);
    returns (ok, back [s]). In contact the mean sits at t_f (the contact constraint moves
    it), so an older measurement is carried over by the in-plane constant-velocity model
    (back > 0); in flight an older one cannot be used (ok False)."""
    xk, Pk = ob.sx, ob.sP
    back = 0.0
    if t_k < ob.t_f:
        if ob.contact == 0:
            for i in range(6):
                xk[i] = ob.x[i]
                for j in range(6):
                    Pk[i, j] = ob.P[i, j]
            return False, 0.0
        back = ob.t_f - t_k
        for i in range(6):
            xk[i] = ob.x[i]
        for i in range(3):
            xk[i] -= xk[i + 3] * back
    else:
        predict_into(ob, t_k, g, xk)
    propagate_cov_into(ob.P, max(t_k - ob.t_P, 0.0), accel_sigma, Pk)
    return True, back


@njit(cache=True)
def _gate_d2(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float) -> float:
    """Squared Mahalanobis distance of the measurement X at t_k [s] from the prediction
    (-1 when it cannot be used, see _prior_into). Allocation-free: the prior, the innovation,
    S and its inverse go into the record's scratch (ob.sx, ob.sP, ob.sv, ob.sS, ob.sSi)."""
    ok, _back = _prior_into(ob, t_k, g, accel_sigma)
    if not ok:
        return -1.0
    xk, Pk, innov, S = ob.sx, ob.sP, ob.sv, ob.sS
    for i in range(3):
        innov[i] = X[i] - xk[i]
        for j in range(3):
            S[i, j] = Pk[i, j]
    for i in range(3):
        S[i, i] += meas_sigma * meas_sigma
    return inv3_quad_into(innov, S, ob.sSi)


@njit(cache=True)
def _apply(ob, t_k: float, X, meas_sigma: float, accel_sigma: float, g: float,
           valid_vel_sigma: float, widen_sv: float, lag: float) -> None:
    """Apply the measurement X at t_k [s] (usable: _prior_into ok). widen_sv > 0: the model broke
    (an impact the microphone missed, a false reset, a poke): the velocity is not to be
    trusted any more; widen it and let this measurement pull harder (a velocity jump of
    sigma widen_sv [m/s] lag [s] ago, REINIT_VEL_SIGMA one frame ago when the gate failed
    twice: F D F^T with D on the velocity)."""
    _ok, back = _prior_into(ob, t_k, g, accel_sigma)  # allocation-free: the record's scratch
    xk, Pk, innov = ob.sx, ob.sP, ob.sv
    for i in range(3):
        innov[i] = X[i] - xk[i]
    r2 = meas_sigma * meas_sigma
    if widen_sv > 0.0:
        sv2 = widen_sv * widen_sv
        for i in range(3):
            Pk[i, i] += sv2 * lag * lag
            Pk[i, i + 3] += sv2 * lag
            Pk[i + 3, i] += sv2 * lag
            Pk[i + 3, i + 3] += sv2
        ob.n_resets += 1
    S, Si, K = ob.sS, ob.sSi, ob.sK
    for i in range(3):
        for j in range(3):
            S[i, j] = Pk[i, j]
    for i in range(3):
        S[i, i] += r2
    inv3_into(S, Si)
    matmul_into(Pk[:, :3], Si, K)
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
