"""Step 6, contact epochs (``pipeline.reestimate``): the ball on the blade, smoothed in
the blade plane by a robust local quadratic after removing the rolling acceleration."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..linalg import spd_inv
from .blade import frame_at
from .track import Track


@njit(cache=True)
def _local_quadratic_var(ts, ys, ws, t0, h):
    """``_local_quadratic`` with variances: ws are robust weights / sigma^2 (1/m^2).

    Returns (value, slope, var_value, var_slope, ok); the variances are those of the
    kernel-weighted estimator, N^-1 M N^-1 with M = sum k^2 / w x x^T."""
    N = np.zeros((3, 3))
    M = np.zeros((3, 3))
    b = np.zeros(3)
    cnt = 0
    x3 = np.empty(3)
    left = 0.0
    right = 0.0
    for i in range(ts.shape[0]):
        d = (ts[i] - t0) / h
        if abs(d) >= 1.0 or ws[i] <= 0.0:
            continue
        kern = (1.0 - abs(d) ** 3) ** 3
        if d < 0.0:
            left += kern
        elif d > 0.0:
            right += kern
        k = kern * ws[i]
        x = ts[i] - t0
        x3[0], x3[1], x3[2] = 1.0, x, x * x
        for a in range(3):
            b[a] += k * x3[a] * ys[i]
            for c in range(3):
                N[a, c] += k * x3[a] * x3[c]
                M[a, c] += k * kern * x3[a] * x3[c]  # k^2 / w = kern^2 * w
        cnt += 1
    if cnt == 0:
        return np.nan, np.nan, np.nan, np.nan, False
    deg = 3 if cnt >= 4 else (2 if cnt >= 2 else 1)
    if deg == 3 and min(left, right) < 0.25 * (left + right):
        deg = 2  # at the edge of the data a local quadratic extrapolates wildly: local linear
    Ni = np.zeros((1, 1))
    good = False
    while deg >= 1:
        Ni, good = spd_inv(N[:deg, :deg].copy())
        if good:
            break
        deg -= 1
    if not good:
        return np.nan, np.nan, np.nan, np.nan, False
    sol = np.zeros(deg)
    for a in range(deg):
        for c in range(deg):
            sol[a] += Ni[a, c] * b[c]
    C = np.zeros((deg, deg))
    for a in range(deg):
        for c in range(deg):
            acc = 0.0
            for x in range(deg):
                for y in range(deg):
                    acc += Ni[a, x] * M[x, y] * Ni[y, c]
            C[a, c] = acc
    if deg == 1:
        return sol[0], 0.0, C[0, 0], np.inf, True
    return sol[0], sol[1], C[0, 0], C[1, 1], True


@njit(cache=True)
def _smooth_contact(ts, s, w, ws_s, ws_w, tq, h):
    """Local quadratic smoothing of blade coordinates s(t), w(t) at the query times tq.

    Returns (n_q, 8): s, s', w, w' and their variances."""
    out = np.full((tq.shape[0], 8), np.nan)
    for i in range(tq.shape[0]):
        a0, a1, va0, va1, ok = _local_quadratic_var(ts, s, ws_s, tq[i], h)
        b0, b1, vb0, vb1, ok2 = _local_quadratic_var(ts, w, ws_w, tq[i], h)
        if ok and ok2:
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = a0, a1, b0, b1
            out[i, 4], out[i, 5], out[i, 6], out[i, 7] = va0, va1, vb0, vb1
    return out


@njit(cache=True)
def _rolling_grid(tj, q, qd, g, c_roll, t_lo, t_hi):
    """First and second integrals of the rolling acceleration along the blade axes on a
    2 ms grid over [t_lo, t_hi] [s].

    The in-plane acceleration of a ball rolling on a tilted blade is c_roll times the
    component of gravity along the blade: a_s = -c g a_z, a_w = -c g l_z. Returns
    (grid (m,), I (m, 4) = A1_s, A2_s, A1_w, A2_w), integrals from t_lo by the trapezoid
    rule."""
    h = 0.002
    m = max(int(math.ceil((t_hi - t_lo) / h)), 1) + 1
    grid = np.empty(m)
    acc = np.empty((m, 2))
    for i in range(m):
        tt = t_lo + (t_hi - t_lo) * i / (m - 1)
        grid[i] = tt
        a, lat, _n, _w = frame_at(tj, q, qd, tt)
        acc[i, 0] = -c_roll * g * a[2]
        acc[i, 1] = -c_roll * g * lat[2]
    out = np.zeros((m, 4))
    for i in range(1, m):
        dt = grid[i] - grid[i - 1]
        for c in range(2):
            out[i, 2 * c] = out[i - 1, 2 * c] + 0.5 * dt * (acc[i, c] + acc[i - 1, c])
            out[i, 2 * c + 1] = out[i - 1, 2 * c + 1] + 0.5 * dt * (out[i, 2 * c] + out[i - 1, 2 * c])
    return grid, out


class ContactSmoother:
    """In-plane smoother of the ball on the blade over a contact region (internal).

    The blade coordinates (s, w) of the region's points minus the double integral of the
    rolling acceleration are fitted by a robust local quadratic (tricube kernel, half
    width ``contact_window_s``); the integral is added back."""

    def __init__(self, tr: Track, members, t_lo, t_hi):
        p = tr.p
        self.tr = tr
        mem = np.asarray(sorted(set(int(k) for k in members)), dtype=np.int64)
        self.mem = mem
        self.t_lo, self.t_hi = float(min(t_lo, tr.t[mem].min() if len(mem) else t_lo)), float(
            max(t_hi, tr.t[mem].max() if len(mem) else t_hi))
        ts = np.ascontiguousarray(tr.t[mem])
        self.ts = ts
        I = self._integrals(ts)
        self.ys = np.ascontiguousarray(tr.bs[mem] - I[:, 1])
        self.yw = np.ascontiguousarray(tr.bw[mem] - I[:, 3])
        self.ws_s = 1.0 / tr.sig_s[mem] ** 2
        self.ws_w = 1.0 / tr.sig_w[mem] ** 2
        h = p.contact_window_s
        rob = np.ones(len(mem))
        for _ in range(2):
            first = _smooth_contact(ts, self.ys, self.yw, self.ws_s * rob, self.ws_w * rob, ts, h)
            rs = (self.ys - first[:, 0]) / tr.sig_s[mem]
            rw = (self.yw - first[:, 2]) / tr.sig_w[mem]
            d = np.sqrt(0.5 * (rs ** 2 + rw ** 2)) / p.tukey_c
            rob = np.where(np.isfinite(d) & (d < 1.0), (1.0 - d ** 2) ** 2, 0.0)
        self.rob = rob

    def _integrals(self, tq):
        """(n, 4): A1_s, A2_s, A1_w, A2_w of the rolling acceleration at the times tq [s]
        (interpolated on the 2 ms grid, clamped to the region)."""
        if not hasattr(self, "_grid"):
            tr = self.tr
            self._grid = _rolling_grid(tr.tj, tr.q, tr.qd, tr.g, tr.p.rolling_factor, self.t_lo, self.t_hi)
        grid, I = self._grid
        x = np.clip(np.asarray(tq, dtype=np.float64), grid[0], grid[-1])
        return np.stack([np.interp(x, grid, I[:, c]) for c in range(4)], axis=1)

    def blade_coords(self, tq):
        """(n, 8): s, s', w, w' [m, m/s] and their variances at the times tq [s]."""
        tq = np.ascontiguousarray(tq, dtype=np.float64)
        sm = _smooth_contact(self.ts, self.ys, self.yw, self.ws_s * self.rob, self.ws_w * self.rob, tq,
                             self.tr.p.contact_window_s)
        I = self._integrals(tq)
        sm[:, 0] += I[:, 1]
        sm[:, 1] += I[:, 0]
        sm[:, 2] += I[:, 3]
        sm[:, 3] += I[:, 2]
        return sm

    def states(self, tq):
        """States (n, 6) and their variances (n, 6) on the blade at the times tq [s]."""
        tr = self.tr
        sm = self.blade_coords(tq)
        out = np.full((len(tq), 6), np.nan)
        var = np.full((len(tq), 6), np.nan)
        for i, tk in enumerate(np.asarray(tq, dtype=np.float64)):
            if not np.isfinite(sm[i, 0]):
                continue
            a, lat, n, om = frame_at(tr.tj, tr.q, tr.qd, float(tk))
            pos = sm[i, 0] * a + sm[i, 2] * lat + tr.r * n
            out[i, :3] = pos
            out[i, 3:] = sm[i, 1] * a + sm[i, 3] * lat + np.cross(om, pos)
            var[i, :3] = a ** 2 * sm[i, 4] + lat ** 2 * sm[i, 6]
            var[i, 3:] = a ** 2 * sm[i, 5] + lat ** 2 * sm[i, 7]
        return out, var

    def knot(self, tk):
        """(position (3,) on the blade, information matrix (3, 3)) at time tk [s]."""
        tr = self.tr
        sm = self.blade_coords(np.array([tk]))[0]
        a, lat, n, _om = frame_at(tr.tj, tr.q, tr.qd, float(tk))
        pos = sm[0] * a + sm[2] * lat + tr.r * n
        W = (np.outer(a, a) / max(sm[4], 1e-10) + np.outer(lat, lat) / max(sm[6], 1e-10)
             + np.outer(n, n) / tr.p.knot_sigma_m ** 2)
        return pos, W

