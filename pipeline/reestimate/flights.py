"""Ballistic flights with known gravity: the trajectory, its weighted least-squares fit
(plain and Tukey-reweighted), distances of points from a fit and the variances of the
fitted state (compiled kernels of ``pipeline.reestimate``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..linalg import inv3, inv3_quad, spd_inv


@njit(cache=True)
def ballistic(theta, t_ref, t, g):
    """Position (3,) and velocity (3,) at t [s] of the fit theta = (p, v) at t_ref [s]."""
    tau = t - t_ref
    p = np.empty(3)
    v = np.empty(3)
    for i in range(3):
        p[i] = theta[i] + theta[i + 3] * tau
        v[i] = theta[i + 3]
    p[2] -= 0.5 * g * tau * tau
    v[2] -= g * tau
    return p, v


@njit(cache=True)
def fit_flight(t, X, W, idx, wts, t_ref, g):
    """Weighted LS fit of p(t) = p + v (t - t_ref) - g (t - t_ref)^2 / 2 z to the points idx.

    t (n,) s, X (n, 3) m, W (n, 3, 3) information matrices, idx (m,) int64 member
    indices, wts (m,) robust weights in [0, 1]. Returns (theta (6,) = (p [m], v [m/s])
    at t_ref, cov (6, 6) = inverse normal matrix, ok)."""
    N = np.zeros((6, 6))
    b = np.zeros(6)
    for ii in range(idx.shape[0]):
        k = idx[ii]
        w = wts[ii]
        if w <= 0.0:
            continue
        tau = t[k] - t_ref
        y0 = X[k, 0]
        y1 = X[k, 1]
        y2 = X[k, 2] + 0.5 * g * tau * tau
        for a in range(3):
            wy = w * (W[k, a, 0] * y0 + W[k, a, 1] * y1 + W[k, a, 2] * y2)
            b[a] += wy
            b[a + 3] += tau * wy
            for c in range(3):
                wac = w * W[k, a, c]
                N[a, c] += wac
                N[a, c + 3] += tau * wac
                N[a + 3, c] += tau * wac
                N[a + 3, c + 3] += tau * tau * wac
    theta = np.zeros(6)
    cov = np.zeros((6, 6))
    # guard: a singular system (fewer than 2 usable points)
    tr = 0.0
    for a in range(6):
        tr += N[a, a]
    if not tr > 0.0:
        return theta, cov, False
    cov, good = spd_inv(N)
    if not good:
        return theta, cov, False
    for a in range(6):
        acc = 0.0
        for c in range(6):
            acc += cov[a, c] * b[c]
        theta[a] = acc
    ok = True
    for a in range(6):
        if not (math.isfinite(theta[a]) and cov[a, a] > 0.0):
            ok = False
    return theta, cov, ok


@njit(cache=True)
def d2_point(theta, t_ref, tk, Xk, Wk, g):
    """Squared Mahalanobis distance of one point from a fit (information matrix Wk)."""
    p, _v = ballistic(theta, t_ref, tk, g)
    r0 = Xk[0] - p[0]
    r1 = Xk[1] - p[1]
    r2 = Xk[2] - p[2]
    return (r0 * (Wk[0, 0] * r0 + Wk[0, 1] * r1 + Wk[0, 2] * r2)
            + r1 * (Wk[1, 0] * r0 + Wk[1, 1] * r1 + Wk[1, 2] * r2)
            + r2 * (Wk[2, 0] * r0 + Wk[2, 1] * r1 + Wk[2, 2] * r2))


@njit(cache=True)
def d2_pred(theta, cov, t_ref, tk, Xk, Wk, g):
    """Squared Mahalanobis distance of a new point from a fit's prediction, counting the
    prediction's own uncertainty (innovation covariance W^-1 + A cov A^T)."""
    p, _v = ballistic(theta, t_ref, tk, g)
    tau = tk - t_ref
    S = inv3(Wk)
    for a in range(3):
        for c in range(3):
            S[a, c] += cov[a, c] + tau * (cov[a, c + 3] + cov[a + 3, c]) + tau * tau * cov[a + 3, c + 3]
    r = np.empty(3)
    for a in range(3):
        r[a] = Xk[a] - p[a]
    return inv3_quad(r, S)


@njit(cache=True)
def robust_flight(t, X, W, idx, t_ref, g, c_tukey, iters):
    """IRLS fit of a flight epoch: Tukey biweight on the Mahalanobis distance.

    Starts from the plain LS fit. Returns (theta, cov, weights (m,), ok)."""
    m = idx.shape[0]
    wts = np.ones(m)
    theta, cov, ok = fit_flight(t, X, W, idx, wts, t_ref, g)
    if not ok:
        return theta, cov, wts, False
    for _ in range(iters):
        changed = 0.0
        for ii in range(m):
            k = idx[ii]
            d = math.sqrt(d2_point(theta, t_ref, t[k], X[k], W[k], g) / 3.0)
            u = d / c_tukey
            nw = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
            changed = max(changed, abs(nw - wts[ii]))
            wts[ii] = nw
        th2, cov2, ok2 = fit_flight(t, X, W, idx, wts, t_ref, g)
        if not ok2:
            break
        theta, cov = th2, cov2
        if changed < 1e-3:
            break
    return theta, cov, wts, True


@njit(cache=True)
def state_cov(cov, t_ref, t):
    """Diagonal variances (6,) of the fitted state at t [s] (position m^2, velocity (m/s)^2)."""
    tau = t - t_ref
    out = np.empty(6)
    for a in range(3):
        out[a] = cov[a, a] + 2.0 * tau * cov[a, a + 3] + tau * tau * cov[a + 3, a + 3]
        out[a + 3] = cov[a + 3, a + 3]
    return out


@njit(cache=True)
def gap_var(cov, t_ref, t, n):
    """Variance [m^2] of n . p(t) of a fit."""
    tau = t - t_ref
    acc = 0.0
    for a in range(3):
        for c in range(3):
            pc = cov[a, c] + tau * (cov[a, c + 3] + cov[a + 3, c]) + tau * tau * cov[a + 3, c + 3]
            acc += n[a] * pc * n[c]
    return acc

