"""``reestimate_episode``: the steps of ``pipeline.reestimate`` run on one episode."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from .. import camera as cam
from .chains import solve_chains
from .doublehits import merge_collapsed_hops, split_double_hits
from .hops import split_hops
from .leadflight import impact_before_first_frame, lead_flight
from .measurements import triangulate_detections
from .params import EstimateError, EstimateConfig
from .restitution import estimate_restitution
from .result import EpisodeEstimate, episode_tables
from .segmentation import assemble, boundaries, fit_epochs, match_mic, segment, spans_between
from .tailflight import tail_flight
from .track import Track


def _check_1d(name, a, dtype):
    arr = np.ascontiguousarray(a, dtype=dtype)
    if arr.ndim != 1:
        raise EstimateError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    return arr


def reestimate_episode(t_ns: np.ndarray, found: np.ndarray, uv: np.ndarray, calib: cam.StereoCalibration,
                       joints_t_ns: np.ndarray, q_rad: np.ndarray, qd_radps: np.ndarray,
                       mic_t_ns: np.ndarray, params: EstimateConfig = EstimateConfig(),
                       prior: tuple[float, float] | None = None) -> EpisodeEstimate:
    """Re-estimate the ball states of one episode.

    t_ns (n,) int64: frame times (ns, strictly increasing); found (n, 2) bool and
    uv (n, 2, 2) px: the detection of each camera (left, right) per frame (from
    ``detect_frames`` or the blob channel; found False where a camera has no frame);
    calib: the recorded stereo calibration; joints_t_ns (m,), q_rad (m, 3),
    qd_radps (m, 3): the measured joint angles [rad] and rates [rad/s]; mic_t_ns (k,):
    microphone event times. prior (value, sigma): the restitution's prior, the run's pooled
    estimate of its earlier episodes (``restitution.RunRestitution``); default the
    configured ``restitution`` and ``restitution_sigma``. Its value is also the restitution
    the segmentation uses (hop settling times, kicks, the leading flight's impact run
    backwards). Raises EstimateError when the inputs are malformed, the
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
    if prior is not None:
        pv, ps = float(prior[0]), float(prior[1])
        if not (0.0 < pv <= 1.0 and math.isfinite(ps) and ps > 0.0):
            raise EstimateError(f"restitution prior: expected a value in (0, 1] and a positive sigma, got {prior!r}")
        prior = (pv, ps)
        params = dataclasses.replace(params, restitution=pv)  # the segmentation's restitution
    meas = triangulate_detections(t_s, found, uv, calib, params)
    if int(meas.ok.sum()) < 4:
        raise EstimateError(f"only {int(meas.ok.sum())} of {n} frames hold a usable stereo detection "
                            "(at least 4 needed)")
    tj = np.ascontiguousarray((joints_t_ns - t0).astype(np.float64) * 1e-9)
    t_mic = np.sort((_check_1d("microphone times", mic_t_ns, np.int64) - t0).astype(np.float64) * 1e-9)

    tr = Track(meas, tj, q_rad, qd_radps, t_mic, params)
    pieces, leftovers = segment(tr)
    epochs = assemble(tr, pieces, leftovers)
    if not epochs:
        raise EstimateError(f"no flight or contact epoch found in {int(meas.ok.sum())} stereo detections")
    fit_epochs(tr, epochs)
    for _ in range(4):
        bnds, spans = boundaries(tr, epochs)
        used = match_mic(tr, bnds)
        spans = spans_between(tr, epochs, bnds)
        if not fit_epochs(tr, epochs, spans):
            break
    epochs, bnds, spans = lead_flight(tr, epochs, bnds, spans, used)
    epochs, bnds, spans = tail_flight(tr, epochs, bnds, spans, used)
    epochs, bnds, spans, points = split_hops(tr, epochs, bnds, spans, used)
    epochs, bnds, spans, points = split_double_hits(tr, epochs, bnds, spans, points, used)
    epochs, bnds, spans, points = impact_before_first_frame(tr, epochs, bnds, spans, points, used)
    # the rig's restitution from the episode's own impacts: the joint fits without any impact law (on copies,
    # which the fits replace fields of; the law must not feed its own value back)
    free_epochs, free_bnds = [copy.copy(e) for e in epochs], [copy.copy(b) for b in bnds]
    solve_chains(tr, free_epochs, free_bnds, spans, None)
    rest = estimate_restitution(tr, free_epochs, free_bnds, prior)
    for _ in range(3):
        solve_chains(tr, epochs, bnds, spans, rest)
        merged = merge_collapsed_hops(tr, epochs, bnds, spans, points, used)
        new_spans = spans_between(tr, epochs, bnds)
        moved = merged or any(_frames_in(tr, s0) != _frames_in(tr, s1) for s0, s1 in zip(spans, new_spans))
        spans = new_spans
        if not moved:
            break
    if merged:  # a hop merged after the last round: fit the flights across the one impact
        solve_chains(tr, epochs, bnds, spans, rest)
        spans = spans_between(tr, epochs, bnds)
    return episode_tables(tr, epochs, bnds + points, spans, used, t_ns, t0, rest)


def _frames_in(tr: Track, span):
    a, b = span
    return tuple(int(k) for k in np.flatnonzero((tr.t >= a) & (tr.t < b)))

