"""The working data of one episode's segmentation (``pipeline.reestimate``, step 2):
the usable measurements, their blade coordinates and contact flags, the fits, and the
seeding and growing of flight epochs frame by frame."""

from __future__ import annotations

import math

import numpy as np

from .blade import blade_root, frame_at, gap_along
from .flights import d2_point, d2_pred, fit_flight, robust_flight
from .measurements import Measurements
from .params import KIND_BREAK, KIND_IMPACT, EstimateConfig
from .records import TrackFit


class Track:
    """Working data of one episode's segmentation (internal)."""

    def __init__(self, meas: Measurements, tj, q, qd, t_mic, p: EstimateConfig):
        self.m, self.p = meas, p
        self.tj, self.q, self.qd = tj, q, qd
        self.t_mic = t_mic
        self.t, self.X, self.W = meas.t_s, meas.X, meas.W
        self.V = np.flatnonzero(meas.ok).astype(np.int64)
        self.g, self.r = p.gravity_mps2, p.ball_radius_m
        mg = p.blade_margin_m
        self.blade = (p.blade_s_min_m - mg, p.blade_s_max_m + mg, p.blade_half_width_m + mg)
        n = len(meas.t_s)
        self.gap = np.full(n, np.nan)
        self.sig_n = np.full(n, np.nan)
        self.bs = np.full(n, np.nan)
        self.bw = np.full(n, np.nan)
        self.sig_s = np.full(n, np.nan)
        self.sig_w = np.full(n, np.nan)
        self.on = np.zeros(n, dtype=bool)
        for k in self.V:
            a, lat, nn, _w = frame_at(tj, q, qd, self.t[k])
            C = np.linalg.inv(self.W[k])
            x = self.X[k]
            self.gap[k] = float(nn @ x) - self.r
            self.bs[k], self.bw[k] = float(a @ x), float(lat @ x)
            self.sig_n[k] = math.sqrt(max(float(nn @ C @ nn), 1e-12))
            self.sig_s[k] = math.sqrt(max(float(a @ C @ a), 1e-12))
            self.sig_w[k] = math.sqrt(max(float(lat @ C @ lat), 1e-12))
            smin, smax, hw = self.blade
            inside = smin <= self.bs[k] <= smax and abs(self.bw[k]) <= hw
            tol = p.contact_gap_sigmas * self.sig_n[k] + p.contact_gap_margin_m
            self.on[k] = inside and abs(self.gap[k]) <= tol

    # -- fits --------------------------------------------------------------------------
    def fit(self, members, robust=False):
        idx = np.asarray(members, dtype=np.int64)
        t_ref = float(np.mean(self.t[idx]))
        if robust:
            theta, cov, wts, ok = robust_flight(self.t, self.X, self.W, idx, t_ref, self.g, self.p.tukey_c, 10)
        else:
            wts = np.ones(len(idx))
            theta, cov, ok = fit_flight(self.t, self.X, self.W, idx, wts, t_ref, self.g)
        return TrackFit(t_ref, theta, cov, wts, ok)

    def d2(self, fit, k):
        t_ref, theta, cov = fit.t_ref, fit.theta, fit.cov
        return d2_pred(theta, cov, t_ref, self.t[k], self.X[k], self.W[k], self.g)

    def consistent(self, fit, ks):
        return all(self.d2(fit, k) < self.p.gate_chi2 for k in ks)

    def root(self, fit, ta, tb, direction, strict=False):
        p = self.p
        smin, smax, hw = (p.blade_s_min_m, p.blade_s_max_m, p.blade_half_width_m) if strict else self.blade
        if not tb > ta:
            return -1.0
        return blade_root(fit.theta, fit.t_ref, ta, tb, self.g, self.r, self.tj, self.q, self.qd, smin, smax, hw,
                           direction)

    def fitted_gap(self, fit, t):
        gp, s, w = gap_along(fit.theta, fit.t_ref, t, self.g, self.r, self.tj, self.q, self.qd)
        smin, smax, hw = self.blade
        return gp, (smin <= s <= smax and abs(w) <= hw)

    # -- seeding and growth -------------------------------------------------------------
    def seed(self, pos):
        """A flight seed of 4 consistent points starting with V[pos] (one of the next four
        may be skipped as an outlier); None when V[pos] cannot start a flight."""
        V, t = self.V, self.t
        span_max = 10.0 / 60.0 + 1e-9
        cands = V[pos:pos + 5]
        if len(cands) < 4:
            return None
        options = [list(cands[:4])]
        if len(cands) == 5:
            options += [[cands[0]] + [c for i, c in enumerate(cands[1:]) if i != skip] for skip in range(3)]
        for opt in options:
            if t[opt[-1]] - t[opt[0]] > span_max:
                continue
            fit = self.fit(opt)
            if not fit.ok:
                continue
            th, t_ref = fit.theta, fit.t_ref
            if not all(d2_point(th, t_ref, t[k], self.X[k], self.W[k], self.g) < self.p.gate_chi2 for k in opt):
                continue
            if self.root(fit, t[opt[0]], t[opt[-1]], 1) >= 0.0:
                continue  # the seed would pass through the blade
            return opt
        return None

    def grow(self, pos, members):
        """Grow a flight from its seed; returns (members, outliers, next pos, end kind, end time)."""
        V, t, p = self.V, self.t, self.p
        members = list(members)
        outliers = []
        j = int(np.searchsorted(V, members[-1])) + 1
        fit = self.fit(members)
        mic = self.t_mic
        while j < len(V):
            k = V[j]
            t_prev = t[members[-1]]
            ahead = list(V[j:j + 2])
            tc = self.root(fit, t_prev, t[k], 1)
            if tc >= 0.0:
                # the fitted ball reaches the blade: it cannot pass through the blade itself,
                # only beside it (the margin zone) when the next points continue the fit
                strict = self.root(fit, t_prev, t[k], 1, strict=True) >= 0.0
                heard = len(mic) > 0 and float(np.min(np.abs(mic - tc))) <= p.mic_match_s
                if not (strict or heard) and len(ahead) == 2 and self.consistent(fit, ahead):
                    members.append(k)
                    fit = self.fit(members)
                    j += 1
                    continue
                return members, outliers, j, KIND_IMPACT, tc
            lo, hi = np.searchsorted(mic, t_prev, side="right"), np.searchsorted(mic, t[k], side="right")
            for im in range(lo, hi):
                gp, inside = self.fitted_gap(fit, mic[im])
                if inside and abs(gp) < p.mic_gate_m and not self.consistent(fit, ahead):
                    return members, outliers, j, KIND_IMPACT, float(mic[im])
            if self.d2(fit, k) < p.gate_chi2:
                members.append(k)
                fit = self.fit(members)
                j += 1
                continue
            nxt = list(V[j + 1:j + 3])
            if nxt and self.consistent(fit, nxt):
                outliers.append(k)
                j += 1
                continue
            return members, outliers, j, KIND_BREAK, math.nan
        return members, outliers, j, -1, math.nan

