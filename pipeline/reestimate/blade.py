"""The measured paddle: the blade frame at any time from the measured joints, the gap of
a fitted ball from the moving blade, and the time a fit meets the blade (compiled kernels
of ``pipeline.reestimate``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..robot import angular_velocity, blade_axes
from .flights import ballistic


@njit(cache=True)
def _joints_at(tj, q, qd, t, out_q, out_qd):
    """Cubic Hermite interpolation of the measured joints (angles and rates) at t [s]."""
    m = tj.shape[0]
    if t <= tj[0] or m == 1:
        for j in range(3):
            out_q[j] = q[0, j] + qd[0, j] * (t - tj[0])
            out_qd[j] = qd[0, j]
        return
    if t >= tj[m - 1]:
        for j in range(3):
            out_q[j] = q[m - 1, j] + qd[m - 1, j] * (t - tj[m - 1])
            out_qd[j] = qd[m - 1, j]
        return
    i = np.searchsorted(tj, t) - 1
    h = tj[i + 1] - tj[i]
    s = (t - tj[i]) / h
    s2 = s * s
    s3 = s2 * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = s3 - 2 * s2 + s
    h01 = -2 * s3 + 3 * s2
    h11 = s3 - s2
    d00 = (6 * s2 - 6 * s) / h
    d10 = 3 * s2 - 4 * s + 1
    d01 = (-6 * s2 + 6 * s) / h
    d11 = 3 * s2 - 2 * s
    for j in range(3):
        out_q[j] = h00 * q[i, j] + h10 * h * qd[i, j] + h01 * q[i + 1, j] + h11 * h * qd[i + 1, j]
        out_qd[j] = d00 * q[i, j] + d10 * qd[i, j] + d01 * q[i + 1, j] + d11 * qd[i + 1, j]


@njit(cache=True)
def frame_at(tj, q, qd, t):
    """Blade frame (a, l, n) (3,) each and angular velocity w (3,) at time t [s]."""
    qq = np.empty(3)
    qv = np.empty(3)
    _joints_at(tj, q, qd, t, qq, qv)
    a, lat, n = blade_axes(qq[0], qq[1], qq[2])
    w = angular_velocity(qq[0], qq[1], qq[2], qv[0], qv[1], qv[2])
    return a, lat, n, w


@njit(cache=True)
def gap_along(theta, t_ref, t, g, r, tj, q, qd):
    """Signed distance [m] of the fitted ball's surface from the blade plane at t, and
    the in-plane coordinates (s, w) [m] of the ball centre."""
    p, _v = ballistic(theta, t_ref, t, g)
    a, lat, n, _w = frame_at(tj, q, qd, t)
    return (n[0] * p[0] + n[1] * p[1] + n[2] * p[2] - r, a[0] * p[0] + a[1] * p[1] + a[2] * p[2],
            lat[0] * p[0] + lat[1] * p[1] + lat[2] * p[2])


def gap_chi2(tr, members, fit) -> tuple[float, float]:
    """chi^2 of the measured distances from the blade of the frames ``members`` (indices
    into the track ``tr``) about those of the arc ``fit``, and about the blade itself
    (distance 0): (about the arc, about the blade). (0, 0) without members. The evidence
    by which a hop, a drop or a rest is told from the frames (``hop_evidence_chi2``)."""
    mm = np.asarray(members, dtype=np.int64)
    if not len(mm):
        return 0.0, 0.0
    h = np.array([gap_along(fit.theta, fit.t_ref, tr.t[k], tr.g, tr.r, tr.tj, tr.q, tr.qd)[0] for k in mm])
    gk, sk = tr.gap[mm], tr.sig_n[mm]
    return float(np.sum(((gk - h) / sk) ** 2)), float(np.sum((gk / sk) ** 2))


@njit(cache=True)
def _bisect_on(theta, t_ref, t_off, t_on, g, r, tj, q, qd):
    """Bisect [t_off, t_on] (either order; the gap > 0 at t_off, <= 0 at t_on) to 1 us;
    returns the time on the blade side."""
    for _ in range(40):
        mid = 0.5 * (t_off + t_on)
        gm, _a, _b = gap_along(theta, t_ref, mid, g, r, tj, q, qd)
        if gm > 0.0:
            t_off = mid
        else:
            t_on = mid
        if abs(t_on - t_off) < 1e-6:
            break
    return t_on


@njit(cache=True)
def blade_root(theta, t_ref, ta, tb, g, r, tj, q, qd, s_min, s_max, hw, direction):
    """First time in [ta, tb] [s] where the fitted ball surface meets the moving blade
    inside its rectangle (widened by the margins already in s_min/s_max/hw).

    direction +1: the ball approaches (gap goes from > 0 to <= 0), searched forward from
    ta; -1: searched backward from tb for the latest time the ball was on the blade
    (gap <= 0 before, > 0 after). Either way the scan looks for the first step from a time
    off the blade to one on it. Returns -1.0 when there is none. Sampled at 1 ms, then
    bisected to 1 us."""
    step = 0.001
    nstep = max(int(math.ceil((tb - ta) / step)), 1)
    h = (tb - ta) / nstep
    start = ta if direction > 0 else tb
    hs = h if direction > 0 else -h
    t_prev = start
    g_prev, _s, _w = gap_along(theta, t_ref, t_prev, g, r, tj, q, qd)
    for k in range(1, nstep + 1):
        t_k = start + k * hs
        g_k, _s, _w = gap_along(theta, t_ref, t_k, g, r, tj, q, qd)
        if g_prev > 0.0 and g_k <= 0.0:
            t_on = _bisect_on(theta, t_ref, t_prev, t_k, g, r, tj, q, qd)
            _gm, sm, wm = gap_along(theta, t_ref, t_on, g, r, tj, q, qd)
            if s_min <= sm <= s_max and abs(wm) <= hw:
                return t_on
        t_prev = t_k
        g_prev = g_k
    return -1.0

