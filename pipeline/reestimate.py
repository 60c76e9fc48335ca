"""Offline re-estimation of the ball states of one episode (DESIGN.md stage 3).

Input: the ball detections of both cameras at the frame times (found again from the
pixels by a whole-frame search, ``detect_frames``, or the recorded blob channel), the
stereo calibration, the measured joint angles (the paddle pose) and the microphone
events. Output (``reestimate_episode``): the ``states`` table, one row per frame time,
and the ``impacts_reestimated`` table. Pure computation: arrays in, frozen dataclasses
and pandas DataFrames out, no files, no clock, nothing random.

Units: metres, seconds, m/s, pixels; table times ``t_ns`` are int64 nanoseconds on the
recording's clock, internal times are float seconds since the episode's first frame.

Method (SCIENCE.md "Ball flight and impacts"):

1. Measurements. Each camera's centroid is undistorted and the pair triangulated
   (``pipeline.camera``); a pair whose reprojection error exceeds ``max_reproj_px``
   is not used. Each point gets the information matrix J^T J / sigma_px^2 of the
   linearised stereo projection J (4x3, px/m) at the point, so fits weigh the depth
   direction (poorly seen) less than the image directions.
2. Segmentation (``_segment``), frame by frame in time order. A flight epoch starts from
   four consistent points (a robust seed) and grows while each new point agrees with
   the ballistic fit (Mahalanobis distance^2 below ``gate_chi2``). It ends
   * at an impact: the fitted trajectory reaches the moving blade (the exact root of the
     ball-surface-to-blade distance along the fit and the measured paddle motion, inside
     the blade rectangle) and the next points do not continue the fit;
   * at a microphone event with the fitted ball within ``mic_gate_m`` of the blade,
     when the next points do not continue the fit;
   * at a break found from the track alone (a poke, a missed impact the fit did not
     foresee): two successive points off the fit. A single point off the fit whose
     successors agree is an outlier.
   Flights shorter than ``min_flight_frames`` frames or lying mostly on the blade, and
   the runs of points on the blade between flights, form contact epochs: the ball rests,
   rolls or hops lower than the measurement noise can resolve.
3. First fits. Each flight epoch is fitted by weighted least squares with known gravity,
   iteratively reweighted (Tukey biweight on the Mahalanobis distance, ``tukey_c``) so
   outlier detections lose their weight; the events between epochs are timed by the
   blade roots of the fits on both sides and the microphone (``_match_mic``: an event and
   a microphone event within ``mic_match_s`` are one impact); frames are reassigned to
   the epochs by those times until nothing moves.
4. Hops (``_split_hops``). After a landing, the microphone events within the settling
   time of the decaying bounces are hops from the blade to the blade, kept where the
   frames do not contradict them (``hop_evidence_chi2``); each becomes a flight epoch.
5. Joint fits (``_solve_chains``). Every run of consecutive flights is fitted together
   with the times of the events between and around them: flights meet at their impacts,
   the ball is on the blade at each impact (not at a break), a heard impact's time is
   pinned within ``mic_sigma_s``; Gauss-Newton over the fits and the times, Tukey
   reweighting of the frames.
6. Contact epochs are smoothed in the blade plane (``_ContactSmoother``): the points in
   blade coordinates (arm distance s, lateral w), minus the double integral of the
   rolling acceleration, are fitted by a robust local quadratic in time (half window
   ``contact_window_s``); the state is s a + w l + r n on the measured blade, its
   velocity s' a + w' l + omega x p.
7. Microphone events are ``mic_confirmed`` (an impact of the track, a hop) or
   ``mic_rejected``; impacts of the track without one are ``track_found``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from . import camera as cam
from . import imaging
from . import support as sup
from .errors import DppError
from .linalg import inv3
from .robot import angular_velocity, blade_axes

EPOCH_FLIGHT, EPOCH_CONTACT, EPOCH_NONE = 0, 1, -1
EPOCH_KIND_NAMES = {EPOCH_FLIGHT: "flight", EPOCH_CONTACT: "contact", EPOCH_NONE: "none"}

#: kinds of the rows of impacts_reestimated
KIND_IMPACT, KIND_CONTACT_BEGINS, KIND_CONTACT_ENDS, KIND_BREAK, KIND_HOP = range(5)
KIND_NAMES = ("impact", "contact_begins", "contact_ends", "break", "hop")

SOURCE_MIC_CONFIRMED, SOURCE_TRACK_FOUND, SOURCE_MIC_REJECTED = "mic_confirmed", "track_found", "mic_rejected"


class EstimateError(DppError):
    """An episode cannot be re-estimated: no detections, no calibration, bad inputs."""


@dataclasses.dataclass(frozen=True)
class EstimateParams:
    """Physical constants and tuning of the re-estimation (units in the names).

    Physics and blade geometry must be those of the rig (``from_config`` takes them from
    a ``pipeline.params.SimConfig``). Tuning: ``threshold_dn``/``min_pixels`` of the
    whole-frame search; ``sigma_px`` the centroid noise per image axis; ``max_reproj_px``
    the largest stereo reprojection error of a usable pair; ``gate_chi2`` the squared
    Mahalanobis distance (3 dof) beyond which a point is off a fit; ``tukey_c`` the
    biweight constant (in Mahalanobis units) of the robust refit; ``min_flight_frames``
    the fewest frames of a resolvable flight; ``contact_gap_sigmas`` how many standard
    deviations of the normal measurement noise (plus ``contact_gap_margin_m``) a point
    may be off the blade surface and still be on it; ``blade_margin_m`` how far outside
    the blade rectangle an impact point may fall (fit error); ``mic_gate_m`` how far
    from the blade the fitted ball may be at a microphone event that is tested as an
    impact; ``mic_match_s`` how close a microphone event must be to an impact of the
    track to confirm it; ``mic_sigma_s`` the microphone's timing noise;
    ``contact_window_s`` the half window of the contact smoother; ``rolling_factor`` the
    rolling acceleration over gravity along the blade (5/7, a solid ball);
    ``knot_sigma_m`` how far from the blade surface the ball may be at an impact (and the
    continuity tolerance of the joint fits); ``hop_evidence_chi2`` how much better (in
    chi^2 of the frames' distances from the blade) the alternative must fit to drop a
    heard hop or to end the hops; ``edge_extrapolate_s`` how far the first and last
    epochs extend beyond their first and last usable frame (to frames seen by one camera
    only); ``support_measured_s`` / ``support_bridge_s`` how far from a used measurement a
    state is still measured / bridged (``pipeline.support``).
    """

    gravity_mps2: float = 9.81
    ball_radius_m: float = 0.02
    restitution: float = 0.7
    rolling_factor: float = 5.0 / 7.0
    blade_s_min_m: float = 0.35
    blade_s_max_m: float = 1.0
    blade_half_width_m: float = 0.1
    threshold_dn: float = 40.0
    min_pixels: int = 3
    sigma_px: float = 0.5
    max_reproj_px: float = 4.0
    gate_chi2: float = 16.0
    tukey_c: float = 4.685
    min_flight_frames: int = 6
    max_on_blade_fraction: float = 0.7
    contact_gap_sigmas: float = 3.0
    contact_gap_margin_m: float = 0.004
    blade_margin_m: float = 0.015
    mic_gate_m: float = 0.04
    mic_match_s: float = 0.006
    mic_sigma_s: float = 0.001
    contact_window_s: float = 0.3
    knot_sigma_m: float = 0.001
    hop_evidence_chi2: float = 9.0
    edge_extrapolate_s: float = 0.05
    support_measured_s: float = 1.5 / 60.0
    support_bridge_s: float = 0.1

    @classmethod
    def from_config(cls, cfg: Any, **overrides: Any) -> "EstimateParams":
        """Parameters for a rig described by a ``pipeline.params.SimConfig``."""
        ph, rb, ob, mic = cfg.physics, cfg.robot, cfg.observer, cfg.microphone
        base = dict(gravity_mps2=ph.gravity_mps2, ball_radius_m=ph.ball_radius_m, restitution=ph.restitution,
                    rolling_factor=ph.rolling_factor,
                    blade_s_min_m=rb.blade_s_min_m, blade_s_max_m=rb.blade_s_max_m,
                    blade_half_width_m=rb.blade_half_width_m, threshold_dn=ob.threshold_dn,
                    sigma_px=max(cfg.cameras.centroid_jitter_px, 0.1), mic_sigma_s=max(mic.jitter_s, 1e-4))
        base.update(overrides)
        return cls(**base)


# --------------------------------------------------------------------------------------
# Small dense linear algebra (numba's np.linalg needs SciPy, which dpp does not depend on)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def _spd_inv(N):
    """Inverse of a symmetric positive definite matrix by Cholesky; (inverse, ok).

    ok is False (and the inverse zero) when N is not numerically positive definite."""
    n = N.shape[0]
    L = np.zeros((n, n))
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(N[i, i]))
    if not scale > 0.0:
        return np.zeros((n, n)), False
    for j in range(n):
        acc = N[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 1e-13 * scale:
            return np.zeros((n, n)), False
        L[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = N[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    # inverse of L (lower triangular), then N^-1 = L^-T L^-1
    Li = np.zeros((n, n))
    for i in range(n):
        Li[i, i] = 1.0 / L[i, i]
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(i, n):
                acc += Li[k, i] * Li[k, j]
            out[i, j] = acc
            out[j, i] = acc
    return out, True



# --------------------------------------------------------------------------------------
# Detection and triangulation
# --------------------------------------------------------------------------------------


@njit(cache=True)
def detect_frames(frames, threshold_dn, min_pixels):
    """Whole-frame ball search in every frame of frames (n, H, W) uint8.

    Uses ``camera.full_search`` (every second row scanned, isolated hot pixels never
    count, the brightest candidate refined). Returns (found (n,) bool, u (n,) px,
    v (n,) px); u, v are NaN where nothing was found.
    """
    n = frames.shape[0]
    found = np.zeros(n, dtype=np.bool_)
    u = np.full(n, np.nan)
    v = np.full(n, np.nan)
    for i in range(n):
        ok, cu, cv = imaging.full_search(frames[i], threshold_dn, min_pixels)
        found[i] = ok
        if ok:
            u[i] = cu
            v[i] = cv
    return found, u, v


@njit(cache=True)
def _triangulate_all(K, D, R, T, found, uv, sigma_px, max_reproj):
    n = found.shape[0]
    X = np.full((n, 3), np.nan)
    W = np.zeros((n, 3, 3))
    reproj = np.full(n, np.nan)
    ok = np.zeros(n, dtype=np.bool_)
    J = np.zeros((4, 3))
    for k in range(n):
        if not (found[k, 0] and found[k, 1]):
            continue
        x0, y0 = cam.undistort_normalized(K[0], D[0], uv[k, 0, 0], uv[k, 0, 1])
        x1, y1 = cam.undistort_normalized(K[1], D[1], uv[k, 1, 0], uv[k, 1, 1])
        P = cam.triangulate(R[0], T[0], R[1], T[1], x0, y0, x1, y1)
        if not np.all(np.isfinite(P)):
            continue
        err = 0.0
        good = True
        for c in range(2):
            pu, pv, depth = cam.project_point(K[c], D[c], R[c], T[c], P)
            if not depth > 0.0:
                good = False
                break
            err = max(err, math.hypot(pu - uv[k, c, 0], pv - uv[k, c, 1]))
            # Jacobian of the pinhole projection (distortion ignored: |k1| r^2 << 1)
            xc = R[c, 0, 0] * P[0] + R[c, 0, 1] * P[1] + R[c, 0, 2] * P[2] + T[c, 0]
            yc = R[c, 1, 0] * P[0] + R[c, 1, 1] * P[1] + R[c, 1, 2] * P[2] + T[c, 1]
            zc = depth
            for j in range(3):
                J[2 * c, j] = K[c, 0, 0] * (R[c, 0, j] * zc - xc * R[c, 2, j]) / (zc * zc)
                J[2 * c + 1, j] = K[c, 1, 1] * (R[c, 1, j] * zc - yc * R[c, 2, j]) / (zc * zc)
        if not good:
            continue
        reproj[k] = err
        X[k] = P
        s2 = sigma_px * sigma_px
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for r in range(4):
                    acc += J[r, a] * J[r, b]
                W[k, a, b] = acc / s2
        ok[k] = err <= max_reproj
    return X, W, reproj, ok


@dataclasses.dataclass(frozen=True, eq=False)
class Measurements:
    """Stereo measurements of one episode at its frame times.

    t_s (n,) s since the first frame; found (n, 2) bool per camera; uv (n, 2, 2) px;
    X (n, 3) m triangulated (NaN without a pair); W (n, 3, 3) information matrices
    (1/m^2); reproj_px (n,) largest reprojection error of the pair; ok (n,) usable pair.
    """

    t_s: np.ndarray
    found: np.ndarray
    uv: np.ndarray
    X: np.ndarray
    W: np.ndarray
    reproj_px: np.ndarray
    ok: np.ndarray


def triangulate_detections(t_s: np.ndarray, found: np.ndarray, uv: np.ndarray, calib: cam.StereoCalibration,
                           params: EstimateParams) -> Measurements:
    """Undistort and triangulate the detections found (n, 2), uv (n, 2, 2) px at t_s (n,) s."""
    if not isinstance(calib, cam.StereoCalibration):
        raise EstimateError(f"calibration: expected a StereoCalibration, got {type(calib).__name__}")
    t_s = np.ascontiguousarray(t_s, dtype=np.float64)
    found = np.ascontiguousarray(found, dtype=np.bool_)
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    n = t_s.shape[0]
    if found.shape != (n, 2) or uv.shape != (n, 2, 2):
        raise EstimateError(f"detections: expected found (n, 2) and uv (n, 2, 2) for n = {n} frames, "
                            f"got {found.shape} and {uv.shape}")
    found = found & np.all(np.isfinite(uv), axis=2)
    X, W, reproj, ok = _triangulate_all(calib.K, calib.D, calib.R, calib.t, found, uv, params.sigma_px,
                                        params.max_reproj_px)
    return Measurements(t_s, found, uv, X, W, reproj, ok)


# --------------------------------------------------------------------------------------
# Paddle motion (measured joints) and geometry kernels
# --------------------------------------------------------------------------------------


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
def _frame_at(tj, q, qd, t):
    """Blade frame (a, l, n) (3,) each and angular velocity w (3,) at time t [s]."""
    qq = np.empty(3)
    qv = np.empty(3)
    _joints_at(tj, q, qd, t, qq, qv)
    a, lat, n = blade_axes(qq[0], qq[1], qq[2])
    w = angular_velocity(qq[0], qq[1], qq[2], qv[0], qv[1], qv[2])
    return a, lat, n, w


@njit(cache=True)
def _ballistic(theta, t_ref, t, g):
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
def _gap_along(theta, t_ref, t, g, r, tj, q, qd):
    """Signed distance [m] of the fitted ball's surface from the blade plane at t, and
    the in-plane coordinates (s, w) [m] of the ball centre."""
    p, _v = _ballistic(theta, t_ref, t, g)
    a, lat, n, _w = _frame_at(tj, q, qd, t)
    return (n[0] * p[0] + n[1] * p[1] + n[2] * p[2] - r, a[0] * p[0] + a[1] * p[1] + a[2] * p[2],
            lat[0] * p[0] + lat[1] * p[1] + lat[2] * p[2])


@njit(cache=True)
def _blade_root(theta, t_ref, ta, tb, g, r, tj, q, qd, s_min, s_max, hw, direction):
    """First time in [ta, tb] [s] where the fitted ball surface meets the moving blade
    inside its rectangle (widened by the margins already in s_min/s_max/hw).

    direction +1: the ball approaches (gap goes from > 0 to <= 0), searched forward from
    ta; -1: searched backward from tb for the latest time the ball was on the blade
    (gap <= 0 before, > 0 after). Returns -1.0 when there is none. Sampled at 1 ms, then
    bisected to 1 us."""
    step = 0.001
    nstep = max(int(math.ceil((tb - ta) / step)), 1)
    h = (tb - ta) / nstep
    if direction > 0:
        t0 = ta
        g0, _s, _w = _gap_along(theta, t_ref, t0, g, r, tj, q, qd)
        for k in range(1, nstep + 1):
            t1 = ta + k * h
            g1, s1, w1 = _gap_along(theta, t_ref, t1, g, r, tj, q, qd)
            if g0 > 0.0 and g1 <= 0.0:
                lo, hi = t0, t1
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    gm, _a, _b = _gap_along(theta, t_ref, mid, g, r, tj, q, qd)
                    if gm > 0.0:
                        lo = mid
                    else:
                        hi = mid
                    if hi - lo < 1e-6:
                        break
                gm, sm, wm = _gap_along(theta, t_ref, hi, g, r, tj, q, qd)
                if s_min <= sm <= s_max and abs(wm) <= hw:
                    return hi
            t0 = t1
            g0 = g1
        return -1.0
    t1 = tb
    g1, _s, _w = _gap_along(theta, t_ref, t1, g, r, tj, q, qd)
    for k in range(1, nstep + 1):
        t0 = tb - k * h
        g0, s0, w0 = _gap_along(theta, t_ref, t0, g, r, tj, q, qd)
        if g0 <= 0.0 and g1 > 0.0:
            lo, hi = t0, t1
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                gm, _a, _b = _gap_along(theta, t_ref, mid, g, r, tj, q, qd)
                if gm > 0.0:
                    hi = mid
                else:
                    lo = mid
                if hi - lo < 1e-6:
                    break
            gm, sm, wm = _gap_along(theta, t_ref, lo, g, r, tj, q, qd)
            if s_min <= sm <= s_max and abs(wm) <= hw:
                return lo
        t1 = t0
        g1 = g0
    return -1.0


# --------------------------------------------------------------------------------------
# Ballistic least squares (known gravity), robust
# --------------------------------------------------------------------------------------


@njit(cache=True)
def _fit_flight(t, X, W, idx, wts, t_ref, g):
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
    cov, good = _spd_inv(N)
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
def _d2(theta, t_ref, tk, Xk, Wk, g):
    """Squared Mahalanobis distance of one point from a fit (information matrix Wk)."""
    p, _v = _ballistic(theta, t_ref, tk, g)
    r0 = Xk[0] - p[0]
    r1 = Xk[1] - p[1]
    r2 = Xk[2] - p[2]
    return (r0 * (Wk[0, 0] * r0 + Wk[0, 1] * r1 + Wk[0, 2] * r2)
            + r1 * (Wk[1, 0] * r0 + Wk[1, 1] * r1 + Wk[1, 2] * r2)
            + r2 * (Wk[2, 0] * r0 + Wk[2, 1] * r1 + Wk[2, 2] * r2))


@njit(cache=True)
def _d2_pred(theta, cov, t_ref, tk, Xk, Wk, g):
    """Squared Mahalanobis distance of a new point from a fit's prediction, counting the
    prediction's own uncertainty (innovation covariance W^-1 + A cov A^T)."""
    p, _v = _ballistic(theta, t_ref, tk, g)
    tau = tk - t_ref
    S = inv3(Wk)
    for a in range(3):
        for c in range(3):
            S[a, c] += cov[a, c] + tau * (cov[a, c + 3] + cov[a + 3, c]) + tau * tau * cov[a + 3, c + 3]
    Si = inv3(S)
    r = np.empty(3)
    for a in range(3):
        r[a] = Xk[a] - p[a]
    acc = 0.0
    for a in range(3):
        for c in range(3):
            acc += r[a] * Si[a, c] * r[c]
    return acc


@njit(cache=True)
def _robust_flight(t, X, W, idx, t_ref, g, c_tukey, iters):
    """IRLS fit of a flight epoch: Tukey biweight on the Mahalanobis distance.

    Starts from the plain LS fit. Returns (theta, cov, weights (m,), ok)."""
    m = idx.shape[0]
    wts = np.ones(m)
    theta, cov, ok = _fit_flight(t, X, W, idx, wts, t_ref, g)
    if not ok:
        return theta, cov, wts, False
    for _ in range(iters):
        changed = 0.0
        for ii in range(m):
            k = idx[ii]
            d = math.sqrt(_d2(theta, t_ref, t[k], X[k], W[k], g) / 3.0)
            u = d / c_tukey
            nw = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
            changed = max(changed, abs(nw - wts[ii]))
            wts[ii] = nw
        th2, cov2, ok2 = _fit_flight(t, X, W, idx, wts, t_ref, g)
        if not ok2:
            break
        theta, cov = th2, cov2
        if changed < 1e-3:
            break
    return theta, cov, wts, True


@njit(cache=True)
def _state_cov(cov, t_ref, t):
    """Diagonal variances (6,) of the fitted state at t [s] (position m^2, velocity (m/s)^2)."""
    tau = t - t_ref
    out = np.empty(6)
    for a in range(3):
        out[a] = cov[a, a] + 2.0 * tau * cov[a, a + 3] + tau * tau * cov[a + 3, a + 3]
        out[a + 3] = cov[a + 3, a + 3]
    return out


@njit(cache=True)
def _gap_var(cov, t_ref, t, n):
    """Variance [m^2] of n . p(t) of a fit."""
    tau = t - t_ref
    acc = 0.0
    for a in range(3):
        for c in range(3):
            pc = cov[a, c] + tau * (cov[a, c + 3] + cov[a + 3, c]) + tau * tau * cov[a + 3, c + 3]
            acc += n[a] * pc * n[c]
    return acc


# --------------------------------------------------------------------------------------
# Contact smoothing (ball on the blade)
# --------------------------------------------------------------------------------------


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
        Ni, good = _spd_inv(N[:deg, :deg].copy())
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


# --------------------------------------------------------------------------------------
# Segmentation into flight and contact epochs
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Epoch:
    """One epoch of the track.

    kind: EPOCH_FLIGHT or EPOCH_CONTACT. t_start_s, t_end_s: its span [s since the first
    frame] (the boundaries are impact / take-off times). members (m,) int64: indices of
    the frames whose measurements it uses; weights (m,) their final robust weights.
    Flight: theta (6,) = position [m] and velocity [m/s] at t_ref_s, cov (6, 6).
    Contact: theta and cov are empty."""

    kind: int
    t_start_s: float
    t_end_s: float
    members: np.ndarray
    weights: np.ndarray
    t_ref_s: float = math.nan
    theta: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    cov: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))


class _Track:
    """Working data of one episode's segmentation (internal)."""

    def __init__(self, meas: Measurements, tj, q, qd, t_mic, p: EstimateParams):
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
            a, lat, nn, _w = _frame_at(tj, q, qd, self.t[k])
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
            theta, cov, wts, ok = _robust_flight(self.t, self.X, self.W, idx, t_ref, self.g, self.p.tukey_c, 10)
        else:
            wts = np.ones(len(idx))
            theta, cov, ok = _fit_flight(self.t, self.X, self.W, idx, wts, t_ref, self.g)
        return t_ref, theta, cov, wts, ok

    def d2(self, fit, k):
        t_ref, theta, cov = fit[0], fit[1], fit[2]
        return _d2_pred(theta, cov, t_ref, self.t[k], self.X[k], self.W[k], self.g)

    def consistent(self, fit, ks):
        return all(self.d2(fit, k) < self.p.gate_chi2 for k in ks)

    def root(self, fit, ta, tb, direction, strict=False):
        p = self.p
        smin, smax, hw = (p.blade_s_min_m, p.blade_s_max_m, p.blade_half_width_m) if strict else self.blade
        if not tb > ta:
            return -1.0
        return _blade_root(fit[1], fit[0], ta, tb, self.g, self.r, self.tj, self.q, self.qd, smin, smax, hw,
                           direction)

    def fitted_gap(self, fit, t):
        gp, s, w = _gap_along(fit[1], fit[0], t, self.g, self.r, self.tj, self.q, self.qd)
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
            if not fit[4]:
                continue
            if not all(_d2(fit[1], fit[0], t[k], self.X[k], self.W[k], self.g) < self.p.gate_chi2 for k in opt):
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


def _segment(tr: _Track):
    """Greedy segmentation: flights (members, end kind, end time) and leftover frames."""
    V = tr.V
    pieces = []   # (kind, members, outliers, end_kind, end_t)
    pos = 0
    leftovers = []
    while pos < len(V):
        opt = tr.seed(pos)
        if opt is None:
            leftovers.append(int(V[pos]))
            pos += 1
            continue
        members, outl, nxt, end_kind, end_t = tr.grow(pos, opt)
        # the frames skipped inside the seed are outliers of this flight
        inside = set(int(x) for x in V[pos:int(np.searchsorted(V, members[-1])) + 1])
        outl = sorted(inside - set(int(x) for x in members))
        pieces.append(([int(x) for x in members], outl, end_kind, end_t))
        pos = nxt
    return pieces, leftovers


def _relative_normal_speed(tr: _Track, fit, t):
    """Normal speed [m/s] of the fitted ball relative to the blade point under it at t
    (negative: approaching), and the blade normal."""
    p, v = _ballistic(fit[1], fit[0], t, tr.g)
    a, lat, n, w = _frame_at(tr.tj, tr.q, tr.qd, t)
    u = np.cross(w, p - tr.r * n)
    return float((v - u) @ n), n


def _root_sigma(tr: _Track, fit, t):
    vn, n = _relative_normal_speed(tr, fit, t)
    var = _gap_var(fit[2], fit[0], t, n)
    return math.sqrt(max(var, 1e-12)) / max(abs(vn), 0.05)


def _boundary_time(tr: _Track, A, B, t_lastA, t_firstB, ta, tb):
    """Time [s], sigma [s] and kind of the event between flights A and B (fits) whose last
    and first frames are at t_lastA and t_firstB; blade roots are searched in [ta, tb]."""
    tA = tr.root(A, ta, tb, 1)
    tB = tr.root(B, ta, tb, -1)
    ests = []
    if tA >= 0.0:
        ests.append((tA, _root_sigma(tr, A, tA)))
    if tB >= 0.0:
        ests.append((tB, _root_sigma(tr, B, tB)))
    if ests:
        w = np.array([1.0 / s ** 2 for _t, s in ests])
        tt = np.array([t for t, _s in ests])
        t_hat = float(np.sum(w * tt) / np.sum(w))
        return t_hat, float(1.0 / math.sqrt(np.sum(w))), KIND_IMPACT
    # no blade contact: the two trajectories meet (gravity cancels: linear in t)
    pA, vA = _ballistic(A[1], A[0], t_lastA, tr.g)
    pB, vB = _ballistic(B[1], B[0], t_lastA, tr.g)
    dv = vA - vB
    dp = pA - pB
    den = float(dv @ dv)
    t_hat = t_lastA - float(dp @ dv) / den if den > 1e-12 else 0.5 * (t_lastA + t_firstB)
    t_hat = min(max(t_hat, t_lastA), t_firstB)
    return t_hat, (t_firstB - t_lastA) / math.sqrt(12.0), KIND_BREAK


def _assemble(tr: _Track, pieces, leftovers):
    """Epochs (dicts) from the greedy pieces: long flights stay flights, the rest of the
    frames form contact epochs where they lie on the blade."""
    p = tr.p
    def resolvable(pc):
        mem = pc[0]
        if len(mem) < p.min_flight_frames:
            return False
        return float(np.mean(tr.on[np.asarray(mem)])) <= p.max_on_blade_fraction

    flights = [pc for pc in pieces if resolvable(pc)]
    rest = set(leftovers)
    for pc in pieces:
        if not resolvable(pc):
            rest.update(pc[0])
            rest.update(pc[1])
    rest = np.array(sorted(rest), dtype=np.int64)
    t = tr.t
    epochs = []
    bounds = [-math.inf] + [t[f[0][-1]] for f in flights]
    starts = [t[f[0][0]] for f in flights] + [math.inf]
    for i in range(len(flights) + 1):
        lo, hi = bounds[i], starts[i]
        gap_frames = rest[(t[rest] > lo) & (t[rest] < hi)] if len(rest) else rest
        on = [int(k) for k in gap_frames if tr.on[k]]
        if len(on) >= 3:
            epochs.append({"kind": EPOCH_CONTACT, "members": on})
        if i < len(flights):
            epochs.append({"kind": EPOCH_FLIGHT, "members": flights[i][0], "end_kind": flights[i][2]})
    return epochs


def _fit_epochs(tr: _Track, epochs, spans=None):
    """Robust fits of the flights (all usable frames inside their span when spans are
    given, else their members). Returns True when some flight's frames changed."""
    t = tr.t
    changed = False
    for i, e in enumerate(epochs):
        if e["kind"] != EPOCH_FLIGHT:
            continue
        if spans is not None:
            a, b = spans[i]
            mem = [int(k) for k in tr.V if a <= t[k] < b or (i == len(epochs) - 1 and t[k] == b)]
            if len(mem) >= 3 and mem != e["members"]:
                e["members"] = mem
                changed = True
            elif "fit" in e:
                continue
        t_ref, theta, cov, wts, good = tr.fit(e["members"], robust=True)
        if not good:
            t_ref, theta, cov, wts, good = tr.fit(e["members"], robust=False)
        e["fit"] = (t_ref, theta, cov)
        e["weights"] = wts
        e["ok"] = good
    return changed


def _spans(tr: _Track, epochs, bnds):
    """Time span [start, end] [s] of each epoch: from the event before it to the event after it;
    at the ends of the episode from its first / last frame, extended by up to
    ``edge_extrapolate_s`` to the frames without a usable stereo pair beyond them."""
    t = tr.t
    ext = tr.p.edge_extrapolate_s
    out = []
    for i, e in enumerate(epochs):
        mem = e["members"]  # a hop heard by the microphone only may hold no frame
        a = bnds[i - 1][0] if i > 0 else (max(t[mem[0]] - ext, t[0]) if len(mem) else t[0])
        b = bnds[i][0] if i < len(epochs) - 1 else (min(t[mem[-1]] + ext, t[-1]) if len(mem) else t[-1])
        out.append((a, b))
    return out


MIN_EVENT_SIGMA_S = 1e-4


def _boundaries(tr: _Track, epochs):
    """Times of the events between consecutive epochs and the spans of the epochs."""
    t = tr.t
    out = []
    for i in range(len(epochs) - 1):
        A, B = epochs[i], epochs[i + 1]
        t_lastA, t_firstB = t[A["members"][-1]], t[B["members"][0]]
        # roots are searched one frame further on each side: a frame next to the event
        # may sit on the wrong side of it until the fits settle
        ta = t[A["members"][-2]] if len(A["members"]) >= 2 else t_lastA
        tb = t[B["members"][1]] if len(B["members"]) >= 2 else t_firstB
        if A["kind"] == EPOCH_FLIGHT and B["kind"] == EPOCH_FLIGHT:
            th, sg, kind = _boundary_time(tr, A["fit"], B["fit"], t_lastA, t_firstB, ta, tb)
        elif A["kind"] == EPOCH_FLIGHT:  # landing on the blade
            th = tr.root(A["fit"], ta, tb, 1)
            kind = KIND_CONTACT_BEGINS
            if th < 0.0:
                th, sg = 0.5 * (t_lastA + t_firstB), (t_firstB - t_lastA) / math.sqrt(12.0)
            else:
                sg = _root_sigma(tr, A["fit"], th)
        else:  # take-off from the blade
            th = tr.root(B["fit"], ta, tb, -1) if B["kind"] == EPOCH_FLIGHT else -1.0
            kind = KIND_CONTACT_ENDS
            if th < 0.0:
                th, sg = 0.5 * (t_lastA + t_firstB), (t_firstB - t_lastA) / math.sqrt(12.0)
            else:
                sg = _root_sigma(tr, B["fit"], th)
        # two epochs that meet at one frame give a zero-width bracket: never claim more
        # precision than a tenth of a millisecond
        out.append([float(th), max(float(sg), MIN_EVENT_SIGMA_S), kind, -1, i, i + 1])
    spans = []
    for i, e in enumerate(epochs):
        a = out[i - 1][0] if i > 0 else t[e["members"][0]]
        b = out[i][0] if i < len(epochs) - 1 else t[e["members"][-1]]
        spans.append((a, b))
    return out, spans


def _match_mic(tr: _Track, bnds):
    """Attach microphone events to the events of the track (in place).

    An event of the track and the nearest unused microphone event within
    ``mic_match_s`` (plus twice the event's sigma) are the same impact: the time becomes
    their inverse-variance mean, a break or a take-off becomes an impact. Returns the
    boolean mask of the microphone events used."""
    p = tr.p
    mic = tr.t_mic
    used = np.zeros(len(mic), dtype=bool)
    if len(mic) == 0:
        return used
    for b in bnds:
        d = np.abs(mic - b[0])
        d[used] = np.inf
        im = int(np.argmin(d))
        if d[im] <= p.mic_match_s + 2.0 * b[1]:
            used[im] = True
            w1, w2 = 1.0 / b[1] ** 2, 1.0 / p.mic_sigma_s ** 2
            b[0] = float((w1 * b[0] + w2 * mic[im]) / (w1 + w2))
            b[1] = float(1.0 / math.sqrt(w1 + w2))
            b[3] = im
            if b[2] in (KIND_BREAK, KIND_CONTACT_ENDS):
                b[2] = KIND_IMPACT
    return used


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
        a, lat, _n, _w = _frame_at(tj, q, qd, tt)
        acc[i, 0] = -c_roll * g * a[2]
        acc[i, 1] = -c_roll * g * lat[2]
    out = np.zeros((m, 4))
    for i in range(1, m):
        dt = grid[i] - grid[i - 1]
        for c in range(2):
            out[i, 2 * c] = out[i - 1, 2 * c] + 0.5 * dt * (acc[i, c] + acc[i - 1, c])
            out[i, 2 * c + 1] = out[i - 1, 2 * c + 1] + 0.5 * dt * (out[i, 2 * c] + out[i - 1, 2 * c])
    return grid, out


class _ContactSmoother:
    """In-plane smoother of the ball on the blade over a contact region (internal).

    The blade coordinates (s, w) of the region's points minus the double integral of the
    rolling acceleration are fitted by a robust local quadratic (tricube kernel, half
    width ``contact_window_s``); the integral is added back."""

    def __init__(self, tr: _Track, members, t_lo, t_hi):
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
            a, lat, n, om = _frame_at(tr.tj, tr.q, tr.qd, float(tk))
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
        a, lat, n, _om = _frame_at(tr.tj, tr.q, tr.qd, float(tk))
        pos = sm[0] * a + sm[2] * lat + tr.r * n
        W = (np.outer(a, a) / max(sm[4], 1e-10) + np.outer(lat, lat) / max(sm[6], 1e-10)
             + np.outer(n, n) / tr.p.knot_sigma_m ** 2)
        return pos, W


def _fit_with_knots(tr: _Track, members, knots):
    """Robust flight fit of the frames ``members`` plus pseudo-points ``knots`` [(t, P, W)]
    that are never down-weighted. Returns (t_ref, theta, cov), weights of the members, ok."""
    mem = np.asarray(members, dtype=np.int64)
    nk = len(knots)
    t = np.concatenate([tr.t[mem], [k[0] for k in knots]])
    X = np.concatenate([tr.X[mem].reshape(-1, 3), np.array([k[1] for k in knots]).reshape(-1, 3)])
    W = np.concatenate([tr.W[mem].reshape(-1, 3, 3), np.array([k[2] for k in knots]).reshape(-1, 3, 3)])
    idx = np.arange(len(t), dtype=np.int64)
    t_ref = float(np.mean(t))
    wts = np.ones(len(t))
    theta, cov, ok = _fit_flight(t, X, W, idx, wts, t_ref, tr.g)
    if not ok:
        return (t_ref, theta, cov), np.zeros(len(mem)), False
    for _ in range(10):
        changed = 0.0
        for i in range(len(mem)):
            d = math.sqrt(_d2(theta, t_ref, t[i], X[i], W[i], tr.g) / 3.0)
            u = d / tr.p.tukey_c
            nw = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
            changed = max(changed, abs(nw - wts[i]))
            wts[i] = nw
        th2, cov2, ok2 = _fit_flight(t, X, W, idx, wts, t_ref, tr.g)
        if not ok2:
            break
        theta, cov = th2, cov2
        if changed < 1e-3:
            break
    del nk
    return (t_ref, theta, cov), wts[:len(mem)], True


def _hop_arc(tr: _Track, sm: "_ContactSmoother", t0: float, t1: float):
    """Fit of the hop from the blade at t0 to the blade at t1 [s]: (fit, weights, ok,
    members, chi2 of the frames' blade distances about the arc, chi2 about the blade)."""
    mem = [int(k) for k in tr.V if t0 < tr.t[k] < t1]
    k0, k1 = sm.knot(t0), sm.knot(t1)
    knots = [(t0, k0[0], k0[1]), (t1, k1[0], k1[1])]
    fit, wts, ok = _fit_with_knots(tr, mem, knots)
    c_arc = c_blade = 0.0
    if mem and ok:
        mm = np.asarray(mem, dtype=np.int64)
        h = np.array([_gap_along(fit[1], fit[0], tr.t[k], tr.g, tr.r, tr.tj, tr.q, tr.qd)[0] for k in mm])
        gk, sk = tr.gap[mm], tr.sig_n[mm]
        c_arc = float(np.sum(((gk - h) / sk) ** 2))
        c_blade = float(np.sum((gk / sk) ** 2))
    return fit, wts, ok, mem, c_arc, c_blade, knots


def _split_hops(tr: _Track, epochs, bnds, spans, used):
    """Replace each contact epoch that follows a landing by its hops and its rest.

    Candidates: the microphone events inside the contact epoch within the settling time
    after the landing, 1.5 * 2 alpha |v_n| / (g (1 - alpha)) + 50 ms for a landing at
    relative normal speed v_n (the sum of the decaying bounce times), and the epoch's end
    when that is a heard impact. Between two hops the ball flies from the blade to the
    blade: each hop is a flight epoch fitted to its frames and to two knots on the blade
    at its ends (in-plane position from the contact smoother, normal position r above the
    blade within ``knot_sigma_m``). Taken in time order, a candidate is
    * dropped (its microphone event rejected) when one arc over it fits the frames'
      distances from the blade better by ``hop_evidence_chi2`` than two arcs split at it;
    * the end of the hops when the frames of its arc lie on the blade better by
      ``hop_evidence_chi2`` than on the arc: the ball rests. The later candidates within
      1.5 alpha / (1 - alpha) times the last hop's duration (the remaining bounce times)
      are hops too small to resolve (``KIND_HOP`` points inside the contact epoch), the
      rest are rejected.
    Returns (epochs, boundaries between consecutive epochs, spans, point hops)."""
    p = tr.p
    mic = tr.t_mic
    alpha = p.restitution
    ratio = alpha / max(1.0 - alpha, 0.05)
    out_e, out_b, out_s, points = [], [], [], []
    for i, e in enumerate(epochs):
        a, b = spans[i]
        if i > 0:
            bd = list(bnds[i - 1])
            bd[4], bd[5] = len(out_e) - 1, len(out_e)
            out_b.append(bd)
        if e["kind"] != EPOCH_CONTACT:
            out_e.append(e)
            out_s.append((a, b))
            continue
        region = [int(k) for k in tr.V if a <= tr.t[k] <= b and tr.on[k]]
        if len(region) < 3:
            region = list(e["members"])
        sm = _ContactSmoother(tr, region, a, b)
        cands = []
        if i > 0 and epochs[i - 1]["kind"] == EPOCH_FLIGHT:
            vn, _n = _relative_normal_speed(tr, epochs[i - 1]["fit"], a)
            settle = 1.5 * 2.0 * ratio * abs(vn) / p.gravity_mps2 + 0.05
            cands = [im for im in range(len(mic)) if not used[im] and a < mic[im] < min(b, a + settle)]
            # a contact epoch that ends at a heard impact (not a quiet take-off) ended in
            # flight: its last hop reaches that impact
            if i < len(epochs) - 1 and bnds[i][2] == KIND_IMPACT and bnds[i][3] >= 0:
                cands.append(-1)
        hop_t = [a]        # accepted hop times (the landing first)
        hop_m = [-2]       # their microphone events (-2 the landing, -1 the epoch's end)
        arcs = []          # (fit, wts, ok, members, c_arc, c_blade, knots) per accepted hop
        rest_from = None
        for ih, im in enumerate(cands):
            th = float(mic[im]) if im >= 0 else float(b)
            arc = _hop_arc(tr, sm, hop_t[-1], th)
            if not arc[2] or arc[5] + p.hop_evidence_chi2 < arc[4]:
                rest_from = ih
                break
            if len(arcs) >= 1 and hop_m[-1] >= 0:
                merged = _hop_arc(tr, sm, hop_t[-2], th)
                if merged[2] and merged[4] + p.hop_evidence_chi2 < arcs[-1][4] + arc[4]:
                    # one arc over the previous candidate explains the frames better
                    hop_t.pop()
                    hop_m.pop()
                    arcs[-1] = merged
                    hop_t.append(th)
                    hop_m.append(im)
                    continue
            arcs.append(arc)
            hop_t.append(th)
            hop_m.append(im)
        if rest_from is not None:
            t_last = hop_t[-1]
            dur = (hop_t[-1] - hop_t[-2]) if len(hop_t) >= 2 else 0.0
            if dur <= 0.0 and i > 0 and epochs[i - 1]["kind"] == EPOCH_FLIGHT:
                vn, _n = _relative_normal_speed(tr, epochs[i - 1]["fit"], a)
                dur = 2.0 * alpha * abs(vn) / p.gravity_mps2
            limit = t_last + 1.5 * ratio * dur + 0.01
            for jm in cands[rest_from:]:
                if jm >= 0 and mic[jm] <= limit:
                    used[jm] = True
                    points.append([float(mic[jm]), p.mic_sigma_s, KIND_HOP, jm, -1, -1])
        closed = len(hop_m) > 1 and hop_m[-1] == -1
        n_arcs = len(arcs)
        for k_arc, arc in enumerate(arcs):
            fit, wts, ok, mem, _c1, _c2, knots = arc
            t0, t1 = hop_t[k_arc], hop_t[k_arc + 1]
            inplane = []
            for kt, kp, kw in knots:
                nk = _frame_at(tr.tj, tr.q, tr.qd, kt)[2]
                inplane.append((kt, kp, kw - np.outer(nk, nk) / p.knot_sigma_m ** 2))
            out_e.append({"kind": EPOCH_FLIGHT, "members": mem, "fit": fit, "weights": wts, "ok": ok,
                          "hop": True, "knots": inplane})
            out_s.append((t0, t1))
            im = hop_m[k_arc + 1]
            if im >= 0:
                used[im] = True
                out_b.append([t1, p.mic_sigma_s, KIND_IMPACT, im, len(out_e) - 1, len(out_e)])
        if n_arcs:
            # the landing that began the region was a bounce
            out_b[-n_arcs if closed else -1 - n_arcs][2] = KIND_IMPACT
        if closed:
            for pt in points:
                if pt[4] == -1:
                    pt[4] = pt[5] = len(out_e) - 1
            continue
        if n_arcs:
            out_b[-1][2] = KIND_CONTACT_BEGINS  # the last hop begins the rest
        ci = len(out_e)
        for pt in points:
            if pt[4] == -1:
                pt[4] = pt[5] = ci
        out_e.append({"kind": EPOCH_CONTACT, "members": [k for k in region if tr.t[k] >= hop_t[-1]],
                      "smoother": sm})
        out_s.append((hop_t[-1], b))
    return out_e, out_b, out_s, points


def _solve_chains(tr: _Track, epochs, bnds, spans):
    """Joint fits (``_chain_solve``) of each run of consecutive flights with the events
    between and around them; updates the fits, the event times and their sigmas in place.

    Every event but a break (an unexplained velocity change off the blade) puts the ball
    on the blade at its time; consecutive flights meet at their event; a matched
    microphone event pins its time within ``mic_sigma_s``. The frames are those of each
    flight's span (hops also get their in-plane knots from the contact smoother);
    Tukey reweighting of the frames, three rounds."""
    p = tr.p
    t = tr.t
    i = 0
    ne = len(epochs)
    while i < ne:
        if epochs[i]["kind"] != EPOCH_FLIGHT:
            i += 1
            continue
        j = i
        while j + 1 < ne and epochs[j + 1]["kind"] == EPOCH_FLIGHT:
            j += 1
        chain = list(range(i, j + 1))
        ev = []  # indices into bnds
        if i > 0:
            ev.append(i - 1)
        ev += list(range(i, j))
        if j < ne - 1:
            ev.append(j)
        pts_t, pts_X, pts_W, pts_e, pts_fixed = [], [], [], [], []
        for ci, e_i in enumerate(chain):
            e = epochs[e_i]
            a, b = spans[e_i]
            last = e_i == ne - 1
            mem = [int(k) for k in tr.V if a <= t[k] < b or (last and t[k] == b)] if e.get("hop") is None else \
                list(e["members"])
            if e.get("hop") is None and len(mem) >= 2:
                e["members"] = mem
            for k in e["members"]:
                pts_t.append(t[k])
                pts_X.append(tr.X[k])
                pts_W.append(tr.W[k])
                pts_e.append(ci)
                pts_fixed.append(False)
            for kt, kp, kw in e.get("knots", []):
                pts_t.append(kt)
                pts_X.append(kp)
                pts_W.append(kw)
                pts_e.append(ci)
                pts_fixed.append(True)
        if not pts_t:
            i = j + 1
            continue
        T = np.array(pts_t, dtype=np.float64)
        Xp = np.array(pts_X, dtype=np.float64).reshape(-1, 3)
        Wp = np.array(pts_W, dtype=np.float64).reshape(-1, 3, 3)
        pe = np.array(pts_e, dtype=np.int64)
        fixed = np.array(pts_fixed, dtype=bool)
        t_ref = np.array([epochs[e_i]["fit"][0] for e_i in chain], dtype=np.float64)
        theta0 = np.array([epochs[e_i]["fit"][1] for e_i in chain], dtype=np.float64).reshape(-1, 6)
        bt = np.array([bnds[k][0] for k in ev], dtype=np.float64)
        bl = np.array([bnds[k][4] - i if bnds[k][4] >= i and bnds[k][4] <= j else -1 for k in ev], dtype=np.int64)
        br = np.array([bnds[k][5] - i if bnds[k][5] >= i and bnds[k][5] <= j else -1 for k in ev], dtype=np.int64)
        bmic = np.array([tr.t_mic[bnds[k][3]] if bnds[k][3] >= 0 else np.nan for k in ev], dtype=np.float64)
        bsm = np.full(len(ev), p.mic_sigma_s)
        bblade = np.array([bnds[k][2] != KIND_BREAK for k in ev], dtype=np.bool_)
        pw = np.ones(len(T))
        res = None
        for _round in range(3):
            res = _chain_solve(T, Xp, Wp, pe, pw, t_ref, theta0, bt, bl, br, bmic, bsm, bblade, tr.g, tr.r,
                               tr.tj, tr.q, tr.qd, p.knot_sigma_m, p.knot_sigma_m, 0.02, 12)
            if not res[4]:
                break
            th_all = res[0]
            for k in range(len(T)):
                if fixed[k]:
                    continue
                d = math.sqrt(_d2(th_all[pe[k]], t_ref[pe[k]], T[k], Xp[k], Wp[k], tr.g) / 3.0)
                u = d / p.tukey_c
                pw[k] = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
        if res is not None and res[4]:
            theta, covs, bt_new, bsig, _ok = res
            for ci, e_i in enumerate(chain):
                e = epochs[e_i]
                e["fit"] = (float(t_ref[ci]), theta[ci].copy(), covs[ci].copy())
                sel = (pe == ci) & ~fixed
                e["weights"] = pw[sel].copy()
            for q_, k in enumerate(ev):
                bnds[k][0] = float(bt_new[q_])
                bnds[k][1] = float(max(bsig[q_], 1e-5))
        i = j + 1


# --------------------------------------------------------------------------------------
# The stage for one episode
# --------------------------------------------------------------------------------------

STATES_COLUMNS = ("t_ns", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps",
                  "var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2",
                  "epoch", "epoch_kind", "support", "support_gap_s", "residual_m", "outlier", "found_left",
                  "found_right", "n_cameras")
IMPACTS_COLUMNS = ("t_ns", "sigma_s", "source", "kind", "rejected", "mic_t_ns", "epoch_before", "epoch_after",
                   "x_m", "y_m", "z_m", "vx_before_mps", "vy_before_mps", "vz_before_mps",
                   "vx_after_mps", "vy_after_mps", "vz_after_mps", "vn_before_mps", "vn_after_mps")


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeEstimate:
    """Result of ``reestimate_episode``.

    states: DataFrame with STATES_COLUMNS, one row per frame time; impacts: DataFrame
    with IMPACTS_COLUMNS; epochs: the fitted epochs (times in s since t0_ns); t0_ns: the
    time origin (the first frame time)."""

    states: pd.DataFrame
    impacts: pd.DataFrame
    epochs: tuple[Epoch, ...]
    t0_ns: int


def _check_1d(name, a, dtype):
    arr = np.ascontiguousarray(a, dtype=dtype)
    if arr.ndim != 1:
        raise EstimateError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    return arr


def reestimate_episode(t_ns: np.ndarray, found: np.ndarray, uv: np.ndarray, calib: cam.StereoCalibration,
                       joints_t_ns: np.ndarray, q_rad: np.ndarray, qd_radps: np.ndarray,
                       mic_t_ns: np.ndarray, params: EstimateParams = EstimateParams()) -> EpisodeEstimate:
    """Re-estimate the ball states of one episode.

    t_ns (n,) int64: frame times (ns, strictly increasing); found (n, 2) bool and
    uv (n, 2, 2) px: the detection of each camera (left, right) per frame (from
    ``detect_frames`` or the blob channel; found False where a camera has no frame);
    calib: the recorded stereo calibration; joints_t_ns (m,), q_rad (m, 3),
    qd_radps (m, 3): the measured joint angles [rad] and rates [rad/s]; mic_t_ns (k,):
    microphone event times. Raises EstimateError when the inputs are malformed, the
    paddle pose is unknown or fewer than 4 frames hold a usable stereo detection.
    """
    t_ns = _check_1d("frame times", t_ns, np.int64)
    n = len(t_ns)
    if n == 0:
        raise EstimateError("no frame times: the episode has neither frames nor blobs")
    if np.any(np.diff(t_ns) <= 0):
        raise EstimateError("frame times must be strictly increasing")
    joints_t_ns = _check_1d("joint times", joints_t_ns, np.int64)
    q_rad = np.ascontiguousarray(q_rad, dtype=np.float64)
    qd_radps = np.ascontiguousarray(qd_radps, dtype=np.float64)
    if len(joints_t_ns) == 0:
        raise EstimateError("no joint samples: the paddle pose is unknown")
    if q_rad.shape != (len(joints_t_ns), 3) or qd_radps.shape != (len(joints_t_ns), 3):
        raise EstimateError(f"joints: expected q and qd of shape ({len(joints_t_ns)}, 3), got {q_rad.shape} "
                            f"and {qd_radps.shape}")
    if not (np.all(np.isfinite(q_rad)) and np.all(np.isfinite(qd_radps))):
        raise EstimateError("joints: non-finite joint angles or rates")
    order = np.argsort(joints_t_ns, kind="stable")
    joints_t_ns, q_rad, qd_radps = joints_t_ns[order], q_rad[order], qd_radps[order]
    keep = np.concatenate([[True], np.diff(joints_t_ns) > 0])
    joints_t_ns = joints_t_ns[keep]
    q_rad, qd_radps = np.ascontiguousarray(q_rad[keep]), np.ascontiguousarray(qd_radps[keep])
    t0 = int(t_ns[0])
    t_s = (t_ns - t0).astype(np.float64) * 1e-9
    meas = triangulate_detections(t_s, found, uv, calib, params)
    if int(meas.ok.sum()) < 4:
        raise EstimateError(f"only {int(meas.ok.sum())} of {n} frames hold a usable stereo detection "
                            "(at least 4 needed)")
    tj = np.ascontiguousarray((joints_t_ns - t0).astype(np.float64) * 1e-9)
    t_mic = np.sort((_check_1d("microphone times", mic_t_ns, np.int64) - t0).astype(np.float64) * 1e-9)
    from .leadflight import lead_flight  # (it builds on this module's kernels)

    tr = _Track(meas, tj, q_rad, qd_radps, t_mic, params)
    pieces, leftovers = _segment(tr)
    epochs = _assemble(tr, pieces, leftovers)
    if not epochs:
        raise EstimateError(f"no flight or contact epoch found in {int(meas.ok.sum())} stereo detections")
    _fit_epochs(tr, epochs)
    for _ in range(4):
        bnds, spans = _boundaries(tr, epochs)
        used = _match_mic(tr, bnds)
        spans = _spans(tr, epochs, bnds)
        if not _fit_epochs(tr, epochs, spans):
            break
    epochs, bnds, spans = lead_flight(tr, epochs, bnds, spans, used)
    epochs, bnds, spans, points = _split_hops(tr, epochs, bnds, spans, used)
    for _ in range(3):
        _solve_chains(tr, epochs, bnds, spans)
        new_spans = _spans(tr, epochs, bnds)
        moved = any(_frames_in(tr, s0) != _frames_in(tr, s1) for s0, s1 in zip(spans, new_spans))
        spans = new_spans
        if not moved:
            break
    return _tables(tr, epochs, bnds + points, spans, used, t_ns, t0)


def _frames_in(tr: _Track, span):
    a, b = span
    return tuple(int(k) for k in np.flatnonzero((tr.t >= a) & (tr.t < b)))


def _state_at(tr: _Track, e, tq):
    """State (6,) of epoch dict e at time tq [s]."""
    if e["kind"] == EPOCH_FLIGHT:
        pp, vv = _ballistic(e["fit"][1], e["fit"][0], tq, tr.g)
        return np.concatenate([pp, vv])
    out, _v = e["smoother"].states(np.array([tq]))
    return out[0]


def _tables(tr: _Track, epochs, bnds, spans, used, t_ns, t0) -> EpisodeEstimate:
    n = len(t_ns)
    t = tr.t
    st = np.full((n, 6), np.nan)
    var = np.full((n, 6), np.nan)
    ep_id = np.full(n, -1, dtype=np.int64)
    kind = np.full(n, EPOCH_NONE, dtype=np.int64)
    outlier = np.zeros(n, dtype=bool)
    frozen = []
    for i, e in enumerate(epochs):
        a, b = spans[i]
        last = i == len(epochs) - 1
        sel = np.flatnonzero((t >= a) & ((t < b) | (last & (t <= b))))
        if e["kind"] == EPOCH_FLIGHT:
            t_ref, theta, cov = e["fit"]
            for k in sel:
                pp, vv = _ballistic(theta, t_ref, t[k], tr.g)
                st[k, :3], st[k, 3:] = pp, vv
                var[k] = _state_cov(cov, t_ref, t[k])
            mem = np.asarray(e["members"], dtype=np.int64)
            wts = np.asarray(e["weights"], dtype=np.float64)
            frozen.append(Epoch(EPOCH_FLIGHT, float(a), float(b), mem, wts, float(t_ref), theta.copy(), cov.copy()))
        else:
            sm = e["smoother"]
            if len(sel):
                st[sel], var[sel] = sm.states(t[sel])
            mem, wts = sm.mem, sm.rob
            frozen.append(Epoch(EPOCH_CONTACT, float(a), float(b), mem, wts))
        ep_id[sel] = i
        kind[sel] = e["kind"]
        w_of = dict(zip(mem.tolist(), wts.tolist()))
        for k in sel:
            if tr.m.ok[k] and w_of.get(int(k), 0.0) < 0.5:
                outlier[k] = True
    used_t = [t[f.members[f.weights >= sup.USED_WEIGHT]] for f in frozen]
    support, gap = sup.classify(t, ep_id, used_t, tr.p.support_measured_s, tr.p.support_bridge_s, outlier)
    resid = np.linalg.norm(tr.X - st[:, :3], axis=1)
    resid[~tr.m.ok] = np.nan
    found = tr.m.found
    names = np.array(["flight", "contact", "none"])
    states = pd.DataFrame({
        "t_ns": t_ns, "x_m": st[:, 0], "y_m": st[:, 1], "z_m": st[:, 2],
        "vx_mps": st[:, 3], "vy_mps": st[:, 4], "vz_mps": st[:, 5],
        "var_x_m2": var[:, 0], "var_y_m2": var[:, 1], "var_z_m2": var[:, 2],
        "var_vx_m2ps2": var[:, 3], "var_vy_m2ps2": var[:, 4], "var_vz_m2ps2": var[:, 5],
        "epoch": ep_id, "epoch_kind": names[np.where(kind == EPOCH_NONE, 2, kind)],
        "support": support, "support_gap_s": gap, "residual_m": resid, "outlier": outlier,
        "found_left": found[:, 0], "found_right": found[:, 1],
        "n_cameras": found.sum(axis=1).astype(np.int64),
    })
    impacts = _impacts_table(tr, epochs, bnds, used, t0)
    return EpisodeEstimate(states, impacts, tuple(frozen), t0)


def _impacts_table(tr: _Track, epochs, bnds, used, t0) -> pd.DataFrame:
    rows = []
    mic = tr.t_mic
    for th, sg, kind, im, ia, ib in bnds:
        sa = _state_at(tr, epochs[ia], th)
        sb = _state_at(tr, epochs[ib], th)
        _a, _l, n, om = _frame_at(tr.tj, tr.q, tr.qd, th)
        pos = sa[:3] if np.all(np.isfinite(sa[:3])) else sb[:3]
        u = np.cross(om, pos - tr.r * n)
        rows.append({
            "t_ns": t0 + int(round(th * 1e9)), "sigma_s": sg,
            "source": SOURCE_MIC_CONFIRMED if im >= 0 else SOURCE_TRACK_FOUND,
            "kind": KIND_NAMES[kind], "rejected": False,
            "mic_t_ns": t0 + int(round(mic[im] * 1e9)) if im >= 0 else -1,
            "epoch_before": ia, "epoch_after": ib,
            "x_m": pos[0], "y_m": pos[1], "z_m": pos[2],
            "vx_before_mps": sa[3], "vy_before_mps": sa[4], "vz_before_mps": sa[5],
            "vx_after_mps": sb[3], "vy_after_mps": sb[4], "vz_after_mps": sb[5],
            "vn_before_mps": float((sa[3:] - u) @ n), "vn_after_mps": float((sb[3:] - u) @ n),
        })
    for im in np.flatnonzero(~used):
        tm = t0 + int(round(float(mic[im]) * 1e9))
        rows.append({"t_ns": tm, "sigma_s": math.nan, "source": SOURCE_MIC_REJECTED, "kind": "none",
                     "rejected": True, "mic_t_ns": tm, "epoch_before": -1, "epoch_after": -1,
                     **{c: math.nan for c in IMPACTS_COLUMNS[8:]}})
    df = pd.DataFrame(rows, columns=list(IMPACTS_COLUMNS))
    if len(df):
        df = df.sort_values(["t_ns", "source"], kind="stable").reset_index(drop=True)
    return df.astype({"t_ns": np.int64, "mic_t_ns": np.int64, "epoch_before": np.int64, "epoch_after": np.int64,
                      "rejected": bool, "sigma_s": np.float64})


# --------------------------------------------------------------------------------------
# Joint fit of a chain of flights linked by impacts (Gauss-Newton over fits and times)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def _vel_at(theta, t_ref, e, tt, g, out):
    """Velocity (3,) of flight e of a chain at time tt [s] into out."""
    out[0] = theta[e, 3]
    out[1] = theta[e, 4]
    out[2] = theta[e, 5] - g * (tt - t_ref[e])


@njit(cache=True)
def _add_row(H, gv, idx, coef, rhs, w):
    """Add the weighted scalar residual row coef . x[idx] = rhs to the normal equations."""
    for u in range(idx.shape[0]):
        gv[idx[u]] += w * coef[u] * rhs
        for v in range(idx.shape[0]):
            H[idx[u], idx[v]] += w * coef[u] * coef[v]


@njit(cache=True)
def _chain_solve(t, X, W, pe, pw, t_ref, theta0, bt, bl, br, bmic, bsig_mic, bblade, g, r, tj, q, qd,
                 sig_cont, sig_blade, sig_dt0, iters):
    """Joint weighted LS of m flights and the times of the nb events between/around them.

    Points: t (N,), X (N, 3), W (N, 3, 3), their flight pe (N,) in 0..m-1 and robust
    weight pw (N,). Flight e: p(t) = theta_e[:3] + theta_e[3:] (t - t_ref[e]) - g/2
    (t - t_ref[e])^2 z, started from theta0 (m, 6) (also a very weak prior: 1 m, 10 m/s).
    Event j at time bt[j] [s] between flights bl[j] and br[j] (-1: none on that side):
      continuity p_bl(bt) = p_br(bt) when both sides exist (std sig_cont [m]);
      on the blade n . p_side(bt) = r for each side when bblade[j] (std sig_blade [m]);
      the microphone time bmic[j] when finite (std bsig_mic[j] [s]);
      a weak prior keeping bt near its start (std sig_dt0 [s]).
    The time offsets enter linearly through the velocities of the previous iterate
    (Gauss-Newton); stops when the times move less than 1 us.
    Returns (theta (m, 6), cov (m, 6, 6) marginal, bt (nb,), bsig (nb,), ok)."""
    m = t_ref.shape[0]
    nb = bt.shape[0]
    n = 6 * m + nb
    theta = theta0.copy()
    covs = np.zeros((m, 6, 6))
    bsig = np.full(nb, np.nan)
    bt = bt.copy()
    bt0 = bt.copy()
    H = np.zeros((n, n))
    gv = np.zeros(n)
    Hi = np.zeros((n, n))
    y = np.empty(3)
    vl = np.empty(3)
    vr = np.empty(3)
    pc = np.empty(3)
    idx5 = np.zeros(5, dtype=np.int64)
    coef5 = np.zeros(5)
    idx7 = np.zeros(7, dtype=np.int64)
    coef7 = np.zeros(7)
    ok = False
    for _it in range(iters):
        H[:, :] = 0.0
        gv[:] = 0.0
        for e in range(m):
            for a in range(6):
                wp = 1.0 if a < 3 else 0.01
                H[6 * e + a, 6 * e + a] += wp
                gv[6 * e + a] += wp * theta0[e, a]
        for k in range(t.shape[0]):
            e = pe[k]
            w = pw[k]
            if w <= 0.0 or e < 0:
                continue
            tau = t[k] - t_ref[e]
            y[0] = X[k, 0]
            y[1] = X[k, 1]
            y[2] = X[k, 2] + 0.5 * g * tau * tau
            o = 6 * e
            for a in range(3):
                wy = 0.0
                for c in range(3):
                    wy += w * W[k, a, c] * y[c]
                gv[o + a] += wy
                gv[o + a + 3] += tau * wy
                for c in range(3):
                    wac = w * W[k, a, c]
                    H[o + a, o + c] += wac
                    H[o + a, o + c + 3] += tau * wac
                    H[o + a + 3, o + c] += tau * wac
                    H[o + a + 3, o + c + 3] += tau * tau * wac
        for j in range(nb):
            col = 6 * m + j
            H[col, col] += 1.0 / (sig_dt0 * sig_dt0)
            gv[col] += (bt0[j] - bt[j]) / (sig_dt0 * sig_dt0)
            if math.isfinite(bmic[j]):
                wm = 1.0 / (bsig_mic[j] * bsig_mic[j])
                H[col, col] += wm
                gv[col] += wm * (bmic[j] - bt[j])
            el, er = bl[j], br[j]
            if el >= 0 and er >= 0:
                tl = bt[j] - t_ref[el]
                tr_ = bt[j] - t_ref[er]
                _vel_at(theta, t_ref, el, bt[j], g, vl)
                _vel_at(theta, t_ref, er, bt[j], g, vr)
                wc = 1.0 / (sig_cont * sig_cont)
                for a in range(3):
                    # p_l(bt + d) - p_r(bt + d) = 0, linearised in d
                    idx5[0], idx5[1], idx5[2], idx5[3], idx5[4] = 6 * el + a, 6 * el + a + 3, 6 * er + a, \
                        6 * er + a + 3, col
                    coef5[0], coef5[1], coef5[2], coef5[3], coef5[4] = 1.0, tl, -1.0, -tr_, vl[a] - vr[a]
                    rhs = 0.5 * g * (tl * tl - tr_ * tr_) if a == 2 else 0.0
                    # the d column multiplies the previous iterate's velocities: keep the
                    # linearisation point consistent (d is the step from bt)
                    _add_row(H, gv, idx5, coef5, rhs, wc)
            if bblade[j]:
                _a, _l, nrm, om = _frame_at(tj, q, qd, bt[j])
                wb = 1.0 / (sig_blade * sig_blade)
                for s in range(2):
                    e = el if s == 0 else er
                    if e < 0:
                        continue
                    te = bt[j] - t_ref[e]
                    for a in range(3):
                        pc[a] = theta[e, a] + theta[e, a + 3] * te
                    pc[2] -= 0.5 * g * te * te
                    _vel_at(theta, t_ref, e, bt[j], g, vl)
                    u0 = om[1] * (pc[2] - r * nrm[2]) - om[2] * (pc[1] - r * nrm[1])
                    u1 = om[2] * (pc[0] - r * nrm[0]) - om[0] * (pc[2] - r * nrm[2])
                    u2 = om[0] * (pc[1] - r * nrm[1]) - om[1] * (pc[0] - r * nrm[0])
                    vrel = (vl[0] - u0) * nrm[0] + (vl[1] - u1) * nrm[1] + (vl[2] - u2) * nrm[2]
                    for a in range(3):
                        idx7[a] = 6 * e + a
                        idx7[a + 3] = 6 * e + a + 3
                        coef7[a] = nrm[a]
                        coef7[a + 3] = te * nrm[a]
                    idx7[6] = col
                    coef7[6] = vrel
                    _add_row(H, gv, idx7, coef7, r + nrm[2] * 0.5 * g * te * te, wb)
        Hi, ok = _spd_inv(H)
        if not ok:
            return theta, covs, bt, bsig, False
        maxstep = 0.0
        for a in range(n):
            acc = 0.0
            for c in range(n):
                acc += Hi[a, c] * gv[c]
            if a < 6 * m:
                theta[a // 6, a % 6] = acc
            else:
                d = min(max(acc, -0.005), 0.005)
                bt[a - 6 * m] += d
                maxstep = max(maxstep, abs(d))
        if maxstep < 1e-6:
            break
    for e in range(m):
        for a in range(6):
            for c in range(6):
                covs[e, a, c] = Hi[6 * e + a, 6 * e + c]
    for j in range(nb):
        bsig[j] = math.sqrt(max(Hi[6 * m + j, 6 * m + j], 0.0))
    return theta, covs, bt, bsig, ok


# --------------------------------------------------------------------------------------
# Reading the states table back: the re-estimated state at any time
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class EpochSpans:
    """Time spans of the epochs of a states table (ns): epoch ids, kinds (EPOCH_*),
    start and end times, the sigma [s] of the event at each start and end (0 at the ends
    of the data), and the state (6,) just after each start event (NaN without one), which
    carries an epoch too short to hold a frame."""

    epoch: np.ndarray
    kind: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray
    start_sigma_s: np.ndarray
    end_sigma_s: np.ndarray
    start_state: np.ndarray


def epoch_spans(states: "pd.DataFrame | StateArrays", impacts: "pd.DataFrame | EventArrays") -> EpochSpans:
    """Spans of the epochs of one episode's ``states`` table (or its ``StateArrays``); an
    epoch starts at the event (row of ``impacts``, or its ``EventArrays``, not rejected)
    whose epoch_after is it and ends at the one whose epoch_before is it, else at its first
    / last row. Epochs without rows (a hop shorter than a frame period) are known from the
    impacts alone."""
    st = states if isinstance(states, StateArrays) else StateArrays.of(states)
    im = impacts if isinstance(impacts, EventArrays) else EventArrays.of(impacts)
    ep, t = st.epoch, st.t_ns
    use = ~im.rejected & (im.epoch_before != im.epoch_after)
    ev_t, ev_sig, ev_b, ev_a, ev_s = (x[use] for x in (im.t_ns, im.sigma_s, im.epoch_before, im.epoch_after,
                                                         im.after_state))
    ids = np.unique(np.concatenate([ep, ev_b, ev_a]))
    ids = ids[ids >= 0].astype(np.int64)
    m = len(ids)
    start = np.zeros(m, dtype=np.int64)
    end = np.zeros(m, dtype=np.int64)
    kind = np.full(m, EPOCH_FLIGHT, dtype=np.int64)
    if len(ep):
        order = np.argsort(ep, kind="stable")
        e_sorted = ep[order]
        lo, hi = np.searchsorted(e_sorted, ids, side="left"), np.searchsorted(e_sorted, ids, side="right")
        for i in np.flatnonzero(hi > lo):
            rows = order[lo[i]:hi[i]]
            start[i], end[i] = t[rows].min(), t[rows].max()
            kind[i] = EPOCH_FLIGHT if st.flight[rows[0]] else EPOCH_CONTACT
    s_sig = np.zeros(m)
    e_sig = np.zeros(m)
    s_state = np.full((m, 6), np.nan)
    pos = {int(e): i for i, e in enumerate(ids)}
    for r in range(len(ev_t)):
        ia, ib = pos.get(int(ev_a[r]), -1), pos.get(int(ev_b[r]), -1)
        if ia >= 0:
            start[ia], s_sig[ia], s_state[ia] = ev_t[r], ev_sig[r], ev_s[r]
        if ib >= 0:
            end[ib], e_sig[ib] = ev_t[r], ev_sig[r]
    return EpochSpans(ids, kind, start, end, s_sig, e_sig, s_state)


STATE_COLUMNS = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
VARIANCE_COLUMNS = ("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")


@dataclasses.dataclass(frozen=True, eq=False)
class StateArrays:
    """The columns of one episode's ``states`` table that ``states_at`` and
    ``epoch_spans`` read, as arrays (taken once, so that repeated queries do not go
    through pandas): t_ns (n,), epoch (n,), flight (n,) bool (epoch_kind is flight), S (n,
    6) the state (m, m/s), V (n, 6) its variances. ``take`` gives a subset of the rows."""

    t_ns: np.ndarray
    epoch: np.ndarray
    flight: np.ndarray
    S: np.ndarray
    V: np.ndarray

    @classmethod
    def of(cls, states: pd.DataFrame) -> "StateArrays":
        return cls(states["t_ns"].to_numpy(dtype=np.int64), states["epoch"].to_numpy(dtype=np.int64),
                   (states["epoch_kind"] == EPOCH_KIND_NAMES[EPOCH_FLIGHT]).to_numpy(dtype=bool),
                   states[list(STATE_COLUMNS)].to_numpy(dtype=np.float64),
                   states[list(VARIANCE_COLUMNS)].to_numpy(dtype=np.float64))

    def take(self, rows) -> "StateArrays":
        return StateArrays(self.t_ns[rows], self.epoch[rows], self.flight[rows], self.S[rows], self.V[rows])


@dataclasses.dataclass(frozen=True, eq=False)
class EventArrays:
    """The columns of one episode's ``impacts_reestimated`` table that ``epoch_spans``
    reads: t_ns, sigma_s, rejected, epoch_before, epoch_after (n,) and the state just
    after each event, after_state (n, 6) (its point and velocity after)."""

    t_ns: np.ndarray
    sigma_s: np.ndarray
    rejected: np.ndarray
    epoch_before: np.ndarray
    epoch_after: np.ndarray
    after_state: np.ndarray

    @classmethod
    def of(cls, impacts: pd.DataFrame) -> "EventArrays":
        cols = ["x_m", "y_m", "z_m", "vx_after_mps", "vy_after_mps", "vz_after_mps"]
        return cls(impacts["t_ns"].to_numpy(dtype=np.int64), impacts["sigma_s"].to_numpy(dtype=np.float64),
                   impacts["rejected"].to_numpy(dtype=bool), impacts["epoch_before"].to_numpy(dtype=np.int64),
                   impacts["epoch_after"].to_numpy(dtype=np.int64),
                   impacts[cols].to_numpy(dtype=np.float64).reshape(len(impacts), 6))

    def take(self, rows) -> "EventArrays":
        return EventArrays(self.t_ns[rows], self.sigma_s[rows], self.rejected[rows], self.epoch_before[rows],
                           self.epoch_after[rows], self.after_state[rows])


def states_at(states: "pd.DataFrame | StateArrays", spans: EpochSpans, t_ns: np.ndarray, gravity_mps2: float,
              epoch: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-estimated states at arbitrary times t_ns (n,) from one episode's states table
    (or its ``StateArrays``).

    In a flight epoch the state is the ballistic propagation (gravity_mps2 [m/s^2]) of
    the epoch's nearest row (exact: the rows are the fit), or of its start state when it
    has no row; in a contact epoch it is interpolated linearly between the bracketing
    rows. The epoch is the one whose span contains t, or ``epoch`` (n,) when given (-1:
    none). Returns (state (n, 6) m and m/s, variances (n, 6), epoch (n,)); NaN and -1
    outside every epoch (variances 0 for a state carried from its start event)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    n = len(t_ns)
    out = np.full((n, 6), np.nan)
    var = np.full((n, 6), np.nan)
    if epoch is None:
        epoch = np.full(n, -1, dtype=np.int64)
        for e, a, b in zip(spans.epoch, spans.start_ns, spans.end_ns):
            epoch[(t_ns >= a) & (t_ns <= b) & (epoch < 0)] = e
    epoch = np.asarray(epoch, dtype=np.int64)
    arr = states if isinstance(states, StateArrays) else StateArrays.of(states)
    S, Vv, T, E = arr.S, arr.V, arr.t_ns, arr.epoch
    where = {int(e): i for i, e in enumerate(spans.epoch)}
    g = gravity_mps2
    for e in np.unique(epoch[epoch >= 0]):
        q = np.flatnonzero(epoch == e)
        rows = np.flatnonzero(E == e)
        tq = t_ns[q]
        i_e = where.get(int(e), -1)
        if len(rows) == 0:
            if i_e < 0 or not np.all(np.isfinite(spans.start_state[i_e])):
                continue
            s0 = spans.start_state[i_e]
            dt = (tq - spans.start_ns[i_e]).astype(np.float64) * 1e-9
            out[q, :3] = s0[:3] + s0[3:] * dt[:, None]
            out[q, 2] -= 0.5 * g * dt ** 2
            out[q, 3:] = s0[3:]
            out[q, 5] -= g * dt
            var[q] = 0.0
            continue
        tr_ = T[rows]
        if i_e < 0 or spans.kind[i_e] == EPOCH_FLIGHT:
            j = np.clip(np.searchsorted(tr_, tq), 0, len(rows) - 1)
            jm = np.clip(j - 1, 0, len(rows) - 1)
            near = np.where(np.abs(tr_[jm] - tq) < np.abs(tr_[j] - tq), jm, j)
            k = rows[near]
            dt = (tq - T[k]).astype(np.float64) * 1e-9
            out[q, :3] = S[k, :3] + S[k, 3:] * dt[:, None]
            out[q, 2] -= 0.5 * g * dt ** 2
            out[q, 3:] = S[k, 3:]
            out[q, 5] -= g * dt
            var[q] = Vv[k]
        else:
            for c in range(6):
                out[q, c] = np.interp(tq, tr_, S[rows, c])
                var[q, c] = np.interp(tq, tr_, Vv[rows, c])
    return out, var, epoch
