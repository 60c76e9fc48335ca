"""Event-exact sampling: every sample the simulator takes reflects every event before its
time, inside the 1 ms servo tick too (DESIGN.md; issue 9).

Property test over more than 10,000 simulated impacts (catch probes and throws with pokes,
no frames, noiseless centroids): no truth sample below the blade surface by more than
1e-6 m; the truth between consecutive recorded events (impacts, contact ends, pokes) fits
one ballistic arc to 1e-6 m; the blob of every frame is the projection of the truth at the
frame's time. A small batch with frames checks the rendered centroid the same way.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.camera import default_stereo, project_point
from pipeline.params import config_from_dict, with_probe
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LANDING, concat
from pipeline.simulator import EpisodeRunner
from pipeline.params import Thresholds

BASE = {"frames": False, "cameras": {"centroid_jitter_px": 0.0}}
G = 9.81


def run_batch(cfg, seed: int, episodes: int):
    calib = default_stereo(cfg.cameras)
    out = []
    for ep in range(episodes):
        run = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([seed, ep]), episode=ep)
        segs = list(run.segments())
        out.append(dict(truth=concat(segs, "truth"), impacts=concat(segs, "truth_impacts"), pokes=concat(segs, "pokes"),
                        blobs=[concat(segs, "blobs", c) for c in range(2)], calib=calib))
    return out


@pytest.fixture(scope="module")
def episodes():
    probes = with_probe(config_from_dict(BASE), "catch")
    throws = config_from_dict({**BASE, "pokes": {"rate_hz": 0.5}})
    return run_batch(probes, 91, 400) + run_batch(throws, 92, 150)


def blade_gap(truth: np.ndarray, r: float = 0.02, margin: float = 0.03):
    """(gap [m] of the ball surface above the blade plane at each truth sample, from the
    joints at the same time (SCIENCE.md's blade frame, written out here independently);
    mask of samples whose centre lies over the blade, margin [m] inside its edges)."""
    ph, th, ps = truth["q_rad"].T
    a = np.stack([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), np.sin(th)], axis=1)
    n0 = np.stack([-np.sin(th) * np.cos(ph), -np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
    n = np.cos(ps)[:, None] * n0 + np.sin(ps)[:, None] * np.cross(a, n0)
    p = truth["pos_m"]
    gaps = np.sum(n * p, axis=1) - r
    s, w = np.sum(a * p, axis=1), np.sum(np.cross(n, a) * p, axis=1)
    over = (s >= 0.35 + margin) & (s <= 1.0 - margin) & (np.abs(w) <= 0.1 - margin)
    return gaps, over


def after_impacts(truth: np.ndarray, impacts: np.ndarray, within_s: float,
                  kinds=(IMPACT_BOUNCE, IMPACT_LANDING)) -> np.ndarray:
    """Mask of truth samples taken less than within_s [s] after an impact of the given kinds."""
    hits = impacts["t_s"][np.isin(impacts["kind"], kinds)]
    if not len(hits):
        return np.zeros(len(truth), bool)
    k = np.searchsorted(hits, truth["t_s"], side="right") - 1
    return (k >= 0) & (truth["t_s"] - hits[np.maximum(k, 0)] < within_s)


def test_enough_impacts(episodes):
    n = sum(int(np.sum(e["impacts"]["kind"] == IMPACT_BOUNCE)) for e in episodes)
    assert n >= 10_000, n


def test_no_truth_sample_below_the_blade(episodes):
    """Over the blade (its centre at least 3 cm inside the edges) and within 4 cm of its
    plane, following a sample that was over the blade and not below it (a ball that fell
    past an edge and moved under the blade does not count), the ball surface is never below
    the blade by more than 1e-6 m. Among those samples are frames taken in the same tick
    as, and after, an impact (where the tick-start flight carried the ball through the
    blade before the sampling was event-exact)."""
    worst, n_checked, n_same_tick = 0.0, 0, 0
    for e in episodes:
        tr = e["truth"]
        gap, over = blade_gap(tr)
        near = over & (gap > -0.04)
        # a ball that passed an edge and moved under the blade was below it or off it at the
        # sample before: only samples following one above the blade count
        near[1:] &= over[:-1] & (gap[:-1] > -1e-6)
        near[0] = False
        worst = min(worst, float(gap[near].min()) if near.any() else 0.0)
        n_checked += int(near.sum())
        n_same_tick += int(np.sum(near & after_impacts(tr, e["impacts"], 0.001)))
    assert worst >= -1e-6, worst
    assert n_same_tick > 300 and n_checked > 10_000, (n_same_tick, n_checked)


def test_truth_between_events_is_one_ballistic_arc(episodes):
    """Between consecutive recorded events (impacts, contact starts and ends, pokes) the
    in-flight truth samples fit one parabola p0 + v0 t - g t^2 / 2 e_z to 1e-6 m, and their
    velocities are its derivative to 1e-6 m/s."""
    worst_p, worst_v, n_arcs, n_short = 0.0, 0.0, 0, 0
    for e in episodes:
        tr = e["truth"]
        ev = np.sort(np.concatenate([[0.0], e["impacts"]["t_s"], e["pokes"]["t_s"]]))
        # a poke applied at a tick start acts on a frame at the same instant (1 ulp apart)
        k = np.searchsorted(ev, tr["t_s"] + 1e-9, side="right") - 1
        for j in np.unique(k):
            rows = tr[(k == j) & ~tr["contact"]]
            if len(rows) < 3:
                continue
            t = rows["t_s"] - ev[j]
            A = np.stack([np.ones_like(t), t], axis=1)
            target = rows["pos_m"].copy()
            target[:, 2] += 0.5 * G * t * t
            coef, *_ = np.linalg.lstsq(A, target, rcond=None)
            worst_p = max(worst_p, float(np.abs(A @ coef - target).max()))
            vel = rows["vel_mps"].copy()
            vel[:, 2] += G * t
            worst_v = max(worst_v, float(np.abs(vel - coef[1]).max()))
            n_arcs += 1
            n_short += bool(t[0] < 0.001)
    assert n_arcs > 5_000 and n_short > 100, (n_arcs, n_short)
    assert worst_p < 1e-6, worst_p
    assert worst_v < 1e-6, worst_v


def test_blob_is_the_projection_of_the_truth_at_the_frame_time(episodes):
    """Noiseless centroids without frames: each found blob is the projection of the truth
    sample of the same frame time (so truth, blobs and the triangulated measurement come
    from one state)."""
    n = 0
    for e in episodes:
        tr, cal = e["truth"], e["calib"]
        # every sample just after an impact, and a twentieth of the others
        pick = after_impacts(tr, e["impacts"], 0.002)
        pick[::20] = True
        for c in range(2):
            b = e["blobs"][c]
            assert np.array_equal(b["t_s"], tr["t_s"])
            for i in np.flatnonzero(pick & b["found"]):
                u, v, _d = project_point(cal.K[c], cal.D[c], cal.R[c], cal.t[c], tr["pos_m"][i])
                assert abs(b["uv_px"][i, 0] - u) < 1e-9 and abs(b["uv_px"][i, 1] - v) < 1e-9
                n += 1
    assert n > 10_000


def test_rendered_centroid_follows_the_truth_after_impacts():
    """With frames, the window centroid of the rendered disc in frames taken within 2 ms
    after an impact is within 0.25 px of the projected truth (the pre-impact flight carried
    2 ms past a 3 m/s impact is off by about 0.5 px)."""
    cfg = dataclasses_replace_timeout(with_probe(config_from_dict({"cameras": {"centroid_jitter_px": 0.0}}),
                                                 "catch"), 2.5)
    errs = []
    calib = default_stereo(cfg.cameras)
    for ep in range(6):
        run = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([93, ep]), episode=ep)
        segs = list(run.segments())
        tr = concat(segs, "truth")
        after = after_impacts(tr, concat(segs, "truth_impacts"), 0.002, kinds=(IMPACT_BOUNCE,))
        for c in range(2):
            b = concat(segs, "blobs", c)
            for i in np.flatnonzero(after & b["found"]):
                u, v, _d = project_point(calib.K[c], calib.D[c], calib.R[c], calib.t[c], tr["pos_m"][i])
                errs.append(np.hypot(b["uv_px"][i, 0] - u, b["uv_px"][i, 1] - v))
    errs = np.array(errs)
    assert len(errs) >= 10, len(errs)
    assert errs.max() < 0.25, np.sort(errs)[-5:]


def dataclasses_replace_timeout(cfg, timeout_s: float):
    import dataclasses

    return dataclasses.replace(cfg, probe=cfg.probe._replace(timeout_s=timeout_s))
