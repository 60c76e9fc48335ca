"""The observer's state record and what follows from it without a measurement: the
flight (or in-contact) prediction, the covariance propagated by the ballistic model with
white acceleration noise, and the two state writes the impacts use.

The record (``OBSERVER_DTYPE``) keeps the posterior (x, P) at the filter time t_f (the
covariance at t_P <= t_f, propagated lazily), the track flags and counters, the last
impact kept for revision and a measurement held back by the innovation gate; the
docstring of ``pipeline.observer`` says how they are used.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .physics import flight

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
    # the contact release (pipeline.observer_release; off by default): when the estimate's
    # contact began, the newest measured heights above the blade and their capture times
    ("contact_t", "f8"),    # [s]
    ("rel_h", "f8", (8,)), ("rel_t", "f8", (8,)),  # [m], [s], newest first (RELEASE_RING)
    ("rel_n", "i8"),        # heights kept
    ("n_released", "i8"),   # releases made
    ("release_t", "f8"),    # capture time of the measurement that made the last one [s]
    # poke detection (pipeline.observer; off by default): the last measurement whose
    # innovation exceeded the poke gate in flight, its time and n_impacts then
    ("pk_innov", "f8", (3,)), ("pk_t", "f8"),
    ("pk_held", "i8"),      # 1 while the last measurement exceeded it
    ("pk_imp", "i8"),
    ("n_pokes", "i8"),      # velocity jumps detected
    # scratch of the Kalman update (pipeline.observer._prior_into, _gate_d2, _apply) and of
    # variances_into, so that a delivered measurement allocates nothing: the prior state and
    # covariance, the innovation, S and its inverse, the gain. Not state: written before read
    ("sx", "f8", (6,)), ("sP", "f8", (6, 6)), ("sv", "f8", (3,)), ("sS", "f8", (3, 3)), ("sSi", "f8", (3, 3)),
    ("sK", "f8", (6, 3)),
    # the newest measurements, newest first (pipeline.observer_refit: the in-contact re-initialisation)
    ("ms_X", "f8", (12, 3)), ("ms_t", "f8", (12,)),  # [m], [s] (RING)
    ("ms_n", "i8"),         # measurements kept
    ("n_refits", "i8"),     # in-contact re-initialisations from them
    # the blade's motion in contact (pipeline.observer_impacts.blade_constraint_trig, contact_blade_accel > 0): the
    # blade's angular velocity at the last constraint step in contact and its time (bw_t < 0: none)
    ("bw", "f8", (3,)), ("bw_t", "f8"),
])

IMPACT_MIC, IMPACT_BLADE = 1, 2  # imp_kind: the last impact came from the microphone / the blade constraint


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
def propagate_cov(P, dt: float, accel_sigma: float):
    """Covariance after dt [s] of ballistic motion with white acceleration noise
    accel_sigma [m/s^2]: F P F^T + Q with F = [[I, dt I], [0, I]] (explicit, no BLAS)."""
    out = np.empty((6, 6))
    propagate_cov_into(P, dt, accel_sigma, out)
    return out


@njit(cache=True)
def propagate_cov_into(P, dt: float, accel_sigma: float, out) -> None:
    """propagate_cov writing into out (6, 6) (no allocation; out must not be P)."""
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


@njit(cache=True)
def variances(ob, t: float, accel_sigma: float):
    """Diagonal of the covariance (6,) propagated to t [s]."""
    out = np.empty(6)
    variances_into(ob, t, accel_sigma, out)
    return out


@njit(cache=True)
def variances_into(ob, t: float, accel_sigma: float, out) -> None:
    """variances writing into out (6,) (no allocation: the propagated covariance goes
    into the record's scratch ob.sP)."""
    propagate_cov_into(ob.P, t - ob.t_P, accel_sigma, ob.sP)
    for i in range(6):
        out[i] = ob.sP[i, i]


@njit(cache=True)
def set_state(ob, t: float, p, v) -> None:
    """The flight state: position p and velocity v at time t."""
    ob.x[:3] = p
    ob.x[3:] = v
    ob.t_f = t


@njit(cache=True)
def widen_velocity(ob, t: float, accel_sigma: float, vel_sigma: float) -> None:
    """The covariance propagated to t, its velocity variances widened by vel_sigma^2."""
    ob.P[:, :] = propagate_cov(ob.P, t - ob.t_P, accel_sigma)
    ob.t_P = t
    for i in range(3, 6):
        ob.P[i, i] += vel_sigma * vel_sigma
