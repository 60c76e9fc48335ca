"""The observer's re-initialisation in contact (pipeline.observer): when the estimate of a ball
resting on the blade is found to have lost the ball (the innovation gate failed twice, or the
pair test of ``poke_contact_gate`` fired), its horizontal position and velocity are
re-initialised from the newest measurements themselves instead of from one innovation scaled
by a guessed lag.

The measurements of the contact (at most ``RING`` frames, newest first, kept by ``push``; a lone
outlier the gate dropped is forgotten) are fitted, horizontally (x, y), by a continuous
piecewise-linear path in time with one hinge (the position continuous, the velocity jumping at
the hinge: a poke), at least ``HINGE_MIN_AFTER`` frames after it and placed where the fit is
best; or by a straight line when no hinge lowers the residual by ``HINGE_CHI2`` sigma^2. The
state becomes the fit's position and velocity now (after the hinge), their covariance the
fit's at the measurement noise, the velocity variance floored at ``REFIT_VEL_FLOOR_MPS``
squared (a hinge placed a frame off biases the slope: the filter must still follow). The
height and its rate stay the estimate's: the blade constraint keeps them, and the measured
noise along the normal would take the estimate off the blade and end its contact. Why: the
one-frame widening took the whole innovation (grown over the 0.1-0.3 s the sluggish contact
filter lagged) as one frame's motion: a 0.4 m/s roll-off after a poke read 1.7-2.3 m/s; the
pair test's 0.1 s lag overshot the same way when it fired late (README "Poke detection in
contact").

The vertical case (``rising``): holding the height is right only for a ball that stays on the
blade. When the newest two measurements are above the held estimate's height by more than
``RISE_SIGMAS`` standard errors of their mean (meas_sigma / sqrt(2)), the ball is leaving the
blade upwards (a poke up off the palm, a pop from rest with no microphone event): the
re-initialisation steps aside and the observer widens in 3-D as it did before it existed, so
the estimate is lifted and its exit gap (or the contact release) ends the contact. Holding the
height there kept such a ball on the blade in the estimate (tests/test_scenarios.py,
tests/test_cup.py failed with it)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .observer_state import propagate_cov

RING = 12                 # frames kept (0.2 s at 60 Hz)
REFIT_MIN_FRAMES = 5      # fewer in the contact: the caller falls back to the widening
HINGE_MIN_AFTER = 4       # frames after a hinge (fewer fit the noise: a 2-frame slope has a sigma of 1 m/s)
HINGE_CHI2 = 20.0        # a hinge is taken when it lowers the residual by this many sigma^2 (two axes, 2 parameters; the
# pair test picks frames for their large innovations: at 10 a false fire at rest read up to 0.84 m/s, at 20 0.19)
REFIT_VEL_FLOOR_MPS = 0.1
RISE_SIGMAS = 3.0         # the newest two measurements this many standard errors above the held height: leaving


@njit(cache=True)
def push(ob, t_k: float, X) -> None:
    """Remember the measurement X (3,) [m] captured at t_k [s], newest first."""
    n = min(ob.ms_n + 1, RING)
    for i in range(n - 1, 0, -1):
        ob.ms_t[i] = ob.ms_t[i - 1]
        for j in range(3):
            ob.ms_X[i, j] = ob.ms_X[i - 1, j]
    ob.ms_t[0] = t_k
    for j in range(3):
        ob.ms_X[0, j] = X[j]
    ob.ms_n = n


@njit(cache=True)
def forget(ob, t_k: float) -> None:
    """Drop the measurement captured at t_k [s] (a lone outlier) from the ring."""
    for i in range(ob.ms_n):
        if ob.ms_t[i] == t_k:
            for m in range(i, ob.ms_n - 1):
                ob.ms_t[m] = ob.ms_t[m + 1]
                for j in range(3):
                    ob.ms_X[m, j] = ob.ms_X[m + 1, j]
            ob.ms_n -= 1
            return


@njit(cache=True)
def _fit(ob, n: int, t_k: float, tau: float, hinge: bool, out):
    """Least squares of the newest n measurements' x and y on [1, s, min(s - tau, 0)] (hinge) or
    [1, s] (s = t - t_k): out[0:2] position at t_k, out[3:5] velocity after the hinge; returns (RSS [m^2],
    var factor of the position, of the velocity, their covariance factor) (RSS < 0: singular)."""
    m = 3 if hinge else 2
    N = np.zeros((3, 3))
    B = np.zeros((3, 3))   # B[c, axis]
    for i in range(n):
        s = ob.ms_t[i] - t_k
        row = (1.0, s, min(s - tau, 0.0) if hinge else 0.0)
        for a in range(m):
            for b in range(m):
                N[a, b] += row[a] * row[b]
            for j in range(2):
                B[a, j] += row[a] * ob.ms_X[i, j]
    # invert N (m x m) by cofactors
    Ni = np.zeros((3, 3))
    if m == 2:
        det = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
        if det <= 1e-18:
            return -1.0, 0.0, 0.0, 0.0
        Ni[0, 0], Ni[1, 1] = N[1, 1] / det, N[0, 0] / det
        Ni[0, 1] = -N[0, 1] / det
        Ni[1, 0] = Ni[0, 1]
    else:
        a_, b_, c_ = N[0, 0], N[0, 1], N[0, 2]
        d_, e_, f_ = N[1, 0], N[1, 1], N[1, 2]
        g_, h_, k_ = N[2, 0], N[2, 1], N[2, 2]
        A = e_ * k_ - f_ * h_
        Bc = -(d_ * k_ - f_ * g_)
        C = d_ * h_ - e_ * g_
        det = a_ * A + b_ * Bc + c_ * C
        if abs(det) <= 1e-24:
            return -1.0, 0.0, 0.0, 0.0
        Ni[0, 0], Ni[0, 1], Ni[0, 2] = A / det, -(b_ * k_ - c_ * h_) / det, (b_ * f_ - c_ * e_) / det
        Ni[1, 0], Ni[1, 1], Ni[1, 2] = Bc / det, (a_ * k_ - c_ * g_) / det, -(a_ * f_ - c_ * d_) / det
        Ni[2, 0], Ni[2, 1], Ni[2, 2] = C / det, -(a_ * h_ - b_ * g_) / det, (a_ * e_ - b_ * d_) / det
    coef = np.zeros((3, 3))   # coef[c, axis]
    for c in range(m):
        for j in range(2):
            acc = 0.0
            for b in range(m):
                acc += Ni[c, b] * B[b, j]
            coef[c, j] = acc
    rss = 0.0
    for i in range(n):
        s = ob.ms_t[i] - t_k
        h = min(s - tau, 0.0) if hinge else 0.0
        for j in range(2):
            r = ob.ms_X[i, j] - (coef[0, j] + coef[1, j] * s + coef[2, j] * h)
            rss += r * r
    for j in range(2):
        out[j] = coef[0, j]
        out[j + 3] = coef[1, j]
    return rss, Ni[0, 0], Ni[1, 1], Ni[0, 1]


@njit(cache=True)
def rising(ob, meas_sigma: float) -> bool:
    """Are the newest two measurements above the estimate's height (held on the blade: at the
    capture time t, x_z + v_z (t - t_f)) by more than RISE_SIGMAS standard errors of their
    mean (meas_sigma / sqrt(2))? (module docstring)"""
    if ob.ms_n < 2:
        return False
    above = 0.0
    for i in range(2):
        above += ob.ms_X[i, 2] - (ob.x[2] + ob.x[5] * (ob.ms_t[i] - ob.t_f))
    return 0.5 * above > RISE_SIGMAS * meas_sigma / math.sqrt(2.0)


@njit(cache=True)
def refit_contact(ob, t_k: float, meas_sigma: float, accel_sigma: float) -> bool:
    """Re-initialise the in-contact estimate at t_k [s] from the measurements of the contact
    (module docstring; accel_sigma [m/s^2] propagates the height's covariance to t_k). Returns
    False (nothing changed) when fewer than REFIT_MIN_FRAMES, or when the ball is leaving the
    blade upwards (rising): the caller then widens as in flight."""
    if rising(ob, meas_sigma):
        return False
    n = 0
    for i in range(ob.ms_n):
        if ob.ms_t[i] < ob.contact_t or ob.ms_t[i] > t_k + 1e-9:
            break
        n += 1
    if n < REFIT_MIN_FRAMES:
        return False
    r2 = meas_sigma * meas_sigma
    best = ob.x.copy()
    tmp = ob.x.copy()
    rss0, cp, cv, cpv = _fit(ob, n, t_k, 0.0, False, best)
    if rss0 < 0.0:
        return False
    lim = rss0 - HINGE_CHI2 * r2
    for j in range(HINGE_MIN_AFTER - 1, n - 1):   # the hinge between frames j and j + 1 (HINGE_MIN_AFTER after it)
        tau = 0.5 * (ob.ms_t[j] + ob.ms_t[j + 1]) - t_k
        rss, p_, v_, pv_ = _fit(ob, n, t_k, tau, True, tmp)
        if 0.0 <= rss < lim:
            lim = rss
            best[:] = tmp
            cp, cv, cpv = p_, v_, pv_
    vf = REFIT_VEL_FLOOR_MPS * REFIT_VEL_FLOOR_MPS
    # the height and its rate stay the estimate's at t_k (the blade constraint keeps them; measured
    # noise along the normal would take the estimate off the blade and end its contact)
    Pz = propagate_cov(ob.P, t_k - ob.t_P, accel_sigma)
    best[2] = ob.x[2] + ob.x[5] * (t_k - ob.t_f)
    best[5] = ob.x[5]
    ob.x[:] = best
    ob.P[:, :] = 0.0
    for i in range(2):
        ob.P[i, i] = r2 * cp
        ob.P[i, i + 3] = r2 * cpv
        ob.P[i + 3, i] = r2 * cpv
        ob.P[i + 3, i + 3] = max(r2 * cv, vf)
    ob.P[2, 2], ob.P[2, 5], ob.P[5, 2], ob.P[5, 5] = Pz[2, 2], Pz[2, 5], Pz[5, 2], Pz[5, 5]
    ob.t_f = t_k
    ob.t_P = t_k
    return True
