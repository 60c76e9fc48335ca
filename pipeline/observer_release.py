"""The contact release of the observer's estimate: a ball the estimate holds on the blade
(``contact``, pipeline.observer_impacts.blade_constraint) that the cameras measure above it.

The blade constraint puts the estimate back on the blade surface at every control step and
takes out its speed along the normal, so a Kalman update that lifts the estimate by less
than ``contact_exit_gap_m`` is undone at the next step: a ball hopping 1-6 cm over the blade
after a poke or a bounce stays pinned to it in the estimate (its measured heights a few
noise sigmas up, frame after frame). The release reads the measurements themselves: each
camera position X delivered while in contact, captured at t_k after the contact began, is
turned into its height h = n(t_k) . X - r above the blade as measured at t_k (the joints at
the capture time, so the blade's own motion is not taken for the ball's). When the mean of
the last ``frames`` heights exceeds ``sigmas`` x meas_sigma / sqrt(frames) (a one-sided test
of "the ball is on the blade" at ``sigmas`` standard errors of that mean) and the heights'
least-squares slope is not negative (a ball measured above the blade but coming down lands again
before a release helps, and a false release with a falling fit is what crossed the blade at
once and made a phantom bounce), the estimate is released: its height and its speed along the normal at t_k are the least-squares line
through those heights after taking out the fall g n_z tau^2 / 2 (a ballistic hop relative
to a blade that does not accelerate), its in-plane state is the contact estimate's, the
covariance is widened along the normal by the fit's variances, and it is in flight from
t_k (the blade constraint puts it back when its prediction comes down through the blade).

The test runs at every frame, so on a ball truly at rest with height noise meas_sigma it
fires falsely at about 60 Hz x Phi(-sigmas) / 2 (half the false means have a falling slope);
``frames`` >= 3, because over 2 frames the slope is a difference 1/60 s apart with an
sd of about 1 m/s (0.5 m/s over 3, 0.32 over 4), which a false release hands to the estimate.

Off (``sigmas`` = 0, the default of ``pipeline.params.Observer.contact_release_sigmas``)
nothing here runs and the observer is exactly as before. Units: metres, seconds.
"""

from __future__ import annotations

import math

from numba import njit

from .observer_state import propagate_cov
from .robot import blade_normal_xyz

RELEASE_RING = 8  # heights kept (the most frames a release test may use)


@njit(cache=True)
def contact_release(ob, t_k: float, X, q, r: float, g: float, meas_sigma: float, accel_sigma: float,
                    sigmas: float, frames: int) -> bool:
    """Test the measurement X (3,) [m] captured at t_k [s], the blade at joints q (3,) [rad]
    as measured at t_k, for the contact release (module docstring); release when it fires.
    Returns True when the estimate was released (X is then used up: the caller does not
    apply it again). Outside contact, or for a measurement captured before the contact
    began, the heights kept are cleared / the measurement is not counted."""
    if ob.contact == 0:
        ob.rel_n = 0
        return False
    if sigmas <= 0.0 or t_k < ob.contact_t:
        return False
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    h = nx * X[0] + ny * X[1] + nz * X[2] - r
    m = min(frames, RELEASE_RING)
    for i in range(RELEASE_RING - 1, 0, -1):
        ob.rel_h[i] = ob.rel_h[i - 1]
        ob.rel_t[i] = ob.rel_t[i - 1]
    ob.rel_h[0] = h
    ob.rel_t[0] = t_k
    ob.rel_n = min(ob.rel_n + 1, RELEASE_RING)
    if ob.rel_n < m:
        return False
    mean = 0.0
    for i in range(m):
        mean += ob.rel_h[i]
    mean /= m
    if mean <= sigmas * meas_sigma / math.sqrt(m):
        return False
    # the hop's height a and normal speed b at t_k: y = h + g_n tau^2 / 2 = a + b tau
    gn = g * nz
    tm, ym = 0.0, 0.0
    for i in range(m):
        tau = ob.rel_t[i] - t_k
        tm += tau
        ym += ob.rel_h[i] + 0.5 * gn * tau * tau
    tm /= m
    ym /= m
    stt, sty = 0.0, 0.0
    for i in range(m):
        tau = ob.rel_t[i] - t_k
        y = ob.rel_h[i] + 0.5 * gn * tau * tau
        stt += (tau - tm) * (tau - tm)
        sty += (tau - tm) * (y - ym)
    b = sty / stt if stt > 0.0 else 0.0
    # the measured heights' own least-squares slope (the hop's speed at the frames' mean
    # time): negative, the ball is above the blade but coming down and lands before a
    # release would help
    sth = 0.0
    for i in range(m):
        sth += (ob.rel_t[i] - t_k - tm) * (ob.rel_h[i] - mean)
    if sth < 0.0:
        return False
    a = ym - b * tm
    s2 = meas_sigma * meas_sigma
    var_b = s2 / stt if stt > 0.0 else 0.0
    var_a = s2 / m + tm * tm * var_b
    cov_ab = -tm * var_b
    # the contact estimate at t_k (its in-plane constant-velocity model), lifted to height a
    back = ob.t_f - t_k
    n = (nx, ny, nz)
    hk = -r
    for i in range(3):
        ob.x[i] -= ob.x[i + 3] * back
        hk += n[i] * ob.x[i]
    for i in range(3):
        ob.x[i] += (a - hk) * n[i]
        ob.x[i + 3] += b * n[i]
    P = propagate_cov(ob.P, max(t_k - ob.t_P, 0.0), accel_sigma)
    for i in range(3):
        for j in range(3):
            nn = n[i] * n[j]
            P[i, j] += var_a * nn
            P[i, j + 3] += cov_ab * nn
            P[i + 3, j] += cov_ab * nn
            P[i + 3, j + 3] += var_b * nn
    ob.P[:, :] = P
    ob.t_f = t_k
    ob.t_P = t_k
    ob.contact = 0
    ob.rel_n = 0
    ob.imp_kind = 0
    ob.gate_held = 0
    ob.misses = 0
    ob.n_updates += 1
    ob.t_meas = max(ob.t_meas, t_k)
    ob.n_released += 1
    ob.release_t = t_k
    return True
