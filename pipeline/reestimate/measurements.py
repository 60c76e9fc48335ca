"""Step 1, measurements: the whole-frame ball search and the stereo triangulation with
the information matrix of each point (``pipeline.reestimate``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from .. import camera as cam
from .. import imaging
from .params import EstimateError, EstimateConfig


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
                           params: EstimateConfig) -> Measurements:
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

