"""Offline re-estimation (pipeline.reestimate) against the simulator's truth.

Episodes come straight from ``EpisodeRunner`` segments (no recording, no dataset): the
frames go through the default JPEG q90 encoding and back before the whole-frame search,
frames the camera dropped are missing, the blob channel stands in for the detections of
a run without frames. Fixed seeds; the statistics are over 16 episodes of the default
throw distribution (and 24 with the harsher microphone), so each threshold below has a
margin over the value measured (quoted in each test).

Accuracy is measured on the same samples for both estimators: the frame times at which
the online observer had a valid estimate and the re-estimate a supported (measured or
bridged, ``pipeline.support``) state.
"After an impact": frames 2..100 ms after a true impact (kind impact); the first 2 ms are
judged apart (see test_accuracy_against_truth_beats_the_observer).
A *resolvable* impact is a true impact whose neighbouring true events (impacts, contact
transitions, the episode's start and end) are all at least 100 ms away: the flights on
both of its sides last six frames or more. Smaller bounces (the settling hops before
the ball rests) are found from the microphone alone, and reported as such.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pandas as pd
import pytest

from ingest.recording.frames import decode_frame, encode_frame
from ingest.stages.simulate import hot_pixels
from pipeline import camera as cam
from pipeline import imaging
from pipeline import reestimate as rx
from pipeline.errors import DppError
from pipeline.params import SimConfig, Thresholds, config_from_dict
from pipeline.segments import IMPACT_BOUNCE
from pipeline.simulator import EpisodeRunner
from pipeline.support import supported_mask

SEED = 11
CFG = SimConfig()
HARSH = config_from_dict({"microphone": {"miss_prob": 0.05, "false_alarm_rate_hz": 0.5}})


@dataclasses.dataclass
class SimEpisode:
    """One simulated episode's streams (pipeline.segments dtypes; times in s since its start)."""

    cfg: SimConfig
    calib: cam.StereoCalibration
    truth: np.ndarray          # at the frame times
    observer: np.ndarray
    modes: np.ndarray
    joints: np.ndarray
    truth_impacts: np.ndarray
    mic: np.ndarray
    blobs: tuple[np.ndarray, np.ndarray]
    detections: np.ndarray | None   # (n, 2, 3): found, u, v from the JPEG frames
    dropped: np.ndarray        # (n, 2)
    duration_s: float


def _detect_jpeg(frames: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Whole-frame search on the JPEG-encoded and decoded frames (n, 2, H, W)."""
    n, _, h, w = frames.shape
    out = np.zeros((n, 2, 3))
    dec = np.empty((n, h, w), dtype=np.uint8)
    for c in range(2):
        for i in range(n):
            dec[i] = decode_frame(encode_frame(frames[i, c], "jpeg", cfg.jpeg_quality), "jpeg", w, h)
        ok, u, v = rx.detect_frames(dec, cfg.observer.threshold_dn, 3)
        out[:, c, 0], out[:, c, 1], out[:, c, 2] = ok, u, v
    return out


@functools.lru_cache(maxsize=None)
def simulate(episode: int, cfg: SimConfig = CFG, perfect: bool = False, seed: int = SEED,
             poke_time_s: float | None = None) -> SimEpisode:
    """Simulate one episode of the default batch layout (``default_rng([seed, episode])``)."""
    calib = cam.default_stereo(cfg.cameras)
    rng = np.random.default_rng([seed, episode])
    pokes = None if poke_time_s is None else np.array([[poke_time_s, 0.5, -0.3, 0.4]])
    runner = EpisodeRunner(cfg, calib, Thresholds(), rng, episode=episode, hot_pixels=hot_pixels(cfg, seed),
                           perfect_sensing=perfect, poke_schedule=pokes)
    parts: dict[str, list] = {k: [] for k in ("truth", "observer", "modes", "joints", "truth_impacts", "mic",
                                              "frame_dropped", "b0", "b1", "det")}
    for seg in runner.segments():
        for k in ("truth", "observer", "modes", "joints", "truth_impacts", "mic", "frame_dropped"):
            parts[k].append(getattr(seg, k))
        parts["b0"].append(seg.blobs[0])
        parts["b1"].append(seg.blobs[1])
        if seg.frames is not None:
            parts["det"].append(_detect_jpeg(seg.frames, cfg))
    cat = {k: np.concatenate(v) if v else None for k, v in parts.items()}
    return SimEpisode(cfg, calib, cat["truth"], cat["observer"], cat["modes"], cat["joints"], cat["truth_impacts"],
                      cat["mic"], (cat["b0"], cat["b1"]), cat["det"], cat["frame_dropped"],
                      runner.result().duration_s)


def ns(t_s) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def estimate_inputs(ep: SimEpisode, use_blobs: bool = False, **overrides) -> dict:
    """Keyword arguments of reestimate_episode for a simulated episode; ``overrides``
    replace fields of the estimator's EstimateConfig (e.g. a restitution other than the
    simulator's: the simulation is unchanged)."""
    if use_blobs or ep.detections is None:
        found = np.stack([ep.blobs[0]["found"], ep.blobs[1]["found"]], axis=1)
        uv = np.stack([ep.blobs[0]["uv_px"], ep.blobs[1]["uv_px"]], axis=1)
    else:
        found = (ep.detections[:, :, 0] > 0) & ~ep.dropped
        uv = ep.detections[:, :, 1:3]
    j = ep.joints
    return dict(t_ns=ns(ep.truth["t_s"]), found=found, uv=uv, calib=ep.calib, joints_t_ns=ns(j["t_s"]),
                q_rad=j["q_rad"], qd_radps=j["qd_radps"], mic_t_ns=ns(ep.mic["t_s"]),
                params=rx.EstimateConfig.from_config(ep.cfg, **overrides))


@functools.lru_cache(maxsize=None)
def estimate(episode: int, cfg: SimConfig = CFG, perfect: bool = False, use_blobs: bool = False,
             poke_time_s: float | None = None) -> rx.EpisodeEstimate:
    ep = simulate(episode, cfg, perfect, poke_time_s=poke_time_s)
    return rx.reestimate_episode(**estimate_inputs(ep, use_blobs))


def same_samples(ep: SimEpisode, est: rx.EpisodeEstimate) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the truth (and of ``est.states``) at the observer's sample times, and
    the mask of the samples both estimators have: the observer valid and the re-estimated
    state supported (measured or bridged)."""
    idx = np.searchsorted(ep.truth["t_s"], ep.observer["t_s"] - 1e-9)
    has = np.isfinite(est.states["x_m"].to_numpy()[idx]) & supported_mask(est.states)[idx]
    return idx, has & ep.observer["valid"]


def errors(ep: SimEpisode, est: rx.EpisodeEstimate):
    """Position and velocity errors [m, m/s] of the re-estimate and of the observer on the
    same samples: the observer's valid sample times where the re-estimate has a supported
    (measured or bridged) state; the time since the last true impact there [s] (inf
    before the first), the velocity jump of that impact [m/s], and the fraction of the
    observer's valid samples with a supported re-estimated state."""
    T, ob = ep.truth, ep.observer
    idx, ok = same_samples(ep, est)
    E = est.states[["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]].to_numpy()[idx]
    has = np.isfinite(E[:, 0]) & supported_mask(est.states)[idx]
    valid = ob["valid"]
    imp = ep.truth_impacts[ep.truth_impacts["kind"] == IMPACT_BOUNCE]
    t = T["t_s"][idx]
    since = np.full(len(t), np.inf)
    jump = np.zeros(len(t))
    if len(imp):
        j = np.searchsorted(imp["t_s"], t, side="right") - 1
        seen = j >= 0
        since[seen] = t[seen] - imp["t_s"][j[seen]]
        jump[seen] = (1.0 + CFG.physics.restitution) * np.abs(imp["vn_rel_mps"][j[seen]])
    pe = np.linalg.norm(E[:, :3] - T["pos_m"][idx], axis=1)
    ve = np.linalg.norm(E[:, 3:] - T["vel_mps"][idx], axis=1)
    ope = np.linalg.norm(ob["pos_m"] - T["pos_m"][idx], axis=1)
    ove = np.linalg.norm(ob["vel_mps"] - T["vel_mps"][idx], axis=1)
    return pe[ok], ve[ok], ope[ok], ove[ok], since[ok], jump[ok], has[valid].mean() if valid.any() else 1.0


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def accuracy(episodes, cfg=CFG, use_blobs=False) -> dict[str, float]:
    """RMSE ratios re-estimate / observer: overall, in the window 2..100 ms after a true
    impact, and in 0..100 ms; and, for the samples 0..2 ms after an impact, the
    fractions with the velocity on the wrong side of the impact (error above half the
    jump) for both estimators."""
    parts = [errors(simulate(e, cfg), estimate(e, cfg, use_blobs=use_blobs)) for e in episodes]
    pe, ve, ope, ove, since, jump = (np.concatenate([p[i] for p in parts]) for i in range(6))
    after = (since >= 0.002) & (since < 0.1)
    after0 = since < 0.1
    close = since < 0.002
    return {"pos": rms(pe) / rms(ope), "vel": rms(ve) / rms(ove),
            "pos_after": rms(pe[after]) / rms(ope[after]), "vel_after": rms(ve[after]) / rms(ove[after]),
            "pos_after0": rms(pe[after0]) / rms(ope[after0]), "vel_after0": rms(ve[after0]) / rms(ove[after0]),
            "flips": float(np.mean(ve[close] > 0.5 * jump[close])) if close.any() else 0.0,
            "obs_flips": float(np.mean(ove[close] > 0.5 * jump[close])) if close.any() else 0.0,
            "n_close": int(close.sum()),
            "coverage": float(np.mean([p[6] for p in parts])), "n_after": int(after.sum())}


def impact_matches(episodes, cfg=CFG):
    """(time error [s] of the nearest re-estimated impact, resolvable, relative normal
    speed) for every true impact of the episodes."""
    out = []
    for e in episodes:
        ep, est = simulate(e, cfg), estimate(e, cfg)
        imp = est.impacts[~est.impacts["rejected"]]
        te = imp["t_ns"].to_numpy() * 1e-9
        ti = ep.truth_impacts
        events = np.sort(np.concatenate([ti["t_s"], [0.0, ep.duration_s]]))
        bounces = ti[ti["kind"] == IMPACT_BOUNCE]
        for t, vn in zip(bounces["t_s"], bounces["vn_rel_mps"]):
            err = float(te[np.argmin(np.abs(te - t))] - t) if len(te) else np.inf
            i = int(np.searchsorted(events, t))
            resolvable = min(t - events[i - 1], events[i + 1] - t) >= 0.1 if 0 < i < len(events) - 1 else False
            out.append((err, resolvable, vn))
    return np.array(out, dtype=float).reshape(-1, 3)


EPISODES = tuple(range(16))


# ---------------------------------------------------------------------------------------
# detection


def _frame_with_ball(u, v, visible, rng, hot):
    c = CFG.cameras
    img = np.zeros((int(c.height_px), int(c.width_px)), dtype=np.uint8)
    imaging.render_frame(img, u, v, 1.8, visible, c, hot[0], hot[1], rng)
    return img


def test_whole_frame_search_finds_the_ball_and_never_a_hot_pixel():
    """Raw and JPEG q90 frames with 5x the default hot pixels: the ball within 0.3 px of
    where it was drawn (1 px when a hot pixel touches the disc: it joins the centroid);
    no ball drawn -> nothing found (hot pixels are isolated)."""
    rng = np.random.default_rng(3)
    c = CFG.cameras
    hot = imaging.make_hot_pixels(rng, int(c.width_px), int(c.height_px), 5 * c.hot_pixel_fraction)
    frames, truth = [], []
    for k in range(200):
        u, v = rng.uniform(10, 310), rng.uniform(10, 230)
        frames.append(_frame_with_ball(u, v, k % 4 != 0, rng, hot))
        truth.append((u, v, k % 4 != 0))
    for enc in ("raw", "jpeg"):
        dec = np.array([decode_frame(encode_frame(f, enc), enc, f.shape[1], f.shape[0]) for f in frames])
        found, u, v = rx.detect_frames(dec, CFG.observer.threshold_dn, 3)
        vis = np.array([t[2] for t in truth])
        assert (found == vis).all()
        err = np.hypot(u - [t[0] for t in truth], v - [t[1] for t in truth])[vis]
        assert np.median(err) < 0.15 and np.mean(err < 0.3) > 0.97 and err.max() < 1.0, (enc, np.sort(err)[-5:])


def test_triangulation_and_information_matrix():
    """Projected points triangulate back exactly; the information matrix predicts the
    scatter of points triangulated from centroids with 0.5 px noise (within 15 %)."""
    calib = cam.default_stereo(CFG.cameras)
    rng = np.random.default_rng(4)
    X = np.array([0.62, 0.05, 0.4])
    uv = np.array([[cam.project_point(calib.K[c], calib.D[c], calib.R[c], calib.t[c], X)[:2] for c in range(2)]])
    m = rx.triangulate_detections(np.zeros(1), np.ones((1, 2), bool), uv, calib, rx.EstimateConfig())
    assert m.ok[0] and np.allclose(m.X[0], X, atol=1e-9) and m.reproj_px[0] < 1e-6
    noisy = uv + 0.5 * rng.standard_normal((4000, 2, 2))
    mm = rx.triangulate_detections(np.zeros(4000), np.ones((4000, 2), bool), noisy, calib, rx.EstimateConfig())
    cov = np.cov((mm.X - X).T)
    pred = np.linalg.inv(m.W[0])
    assert np.allclose(np.sqrt(np.diag(cov)), np.sqrt(np.diag(pred)), rtol=0.15)


# ---------------------------------------------------------------------------------------
# accuracy against the truth


def test_accuracy_against_truth_beats_the_observer():
    """16 default episodes, frames (JPEG q90): position RMSE <= 1/2 and velocity RMSE <= 1/3
    of the online observer's, overall and 2..100 ms after impacts (measured: 0.33 / 0.05
    overall, 0.29 / 0.18 after impacts; absolute, re-estimate vs observer: 2.9 vs 8.8 mm,
    0.03 vs 0.66 m/s overall, 2.8 vs 9.7 mm after impacts).

    The first 2 ms after an impact are apart: a frame that close to an impact is on one
    side of it or the other by less than the impact-time error (~0.35 ms RMS), so either
    estimator then gets the velocity of the other side, a 4-8 m/s error that dominates any
    RMSE (0..100 ms: position 0.30, velocity 0.19 here). There the re-estimate takes the
    wrong side at most 30 % of the time (measured 2 of 23 samples; the observer 4).

    (This figure caught a closed-loop regression: when the observer widened its velocity on
    every gate failure and the paddle was no longer frozen then, single triangulation
    outliers flung resting balls off the palm; the low hops that followed are below what
    the frames resolve (12 mm noise normal to the blade), the re-estimate treats them as
    contact, and its position error after impacts rose from 2.7 to 5.5 mm: ratio 0.58.)"""
    a = accuracy(EPISODES)
    assert a["coverage"] > 0.99
    assert a["n_after"] > 300
    assert a["pos"] <= 0.5 and a["vel"] <= 1 / 3, a
    assert a["pos_after"] <= 0.5 and a["vel_after"] <= 1 / 3, a
    assert a["pos_after0"] <= 0.5, a
    assert a["flips"] <= 0.3, a


def test_accuracy_from_the_blob_channel():
    """A run without frames: the window manager's blobs are the detections; same bounds
    (measured: 0.29 / 0.05 overall, 0.30 / 0.18 2..100 ms after impacts)."""
    cfg = dataclasses.replace(CFG, frames=False)
    a = accuracy(EPISODES, cfg, use_blobs=True)
    assert a["pos"] <= 0.5 and a["vel"] <= 1 / 3, a
    assert a["pos_after"] <= 0.5 and a["vel_after"] <= 1 / 3, a
    assert a["flips"] <= 0.35, a


def test_impacts_found_and_timed_with_a_poor_microphone():
    """5 % microphone misses and 0.5 false alarms per second, 24 episodes: at least 99 % of
    the resolvable true impacts found (a re-estimated impact within 10 ms), at least 97 %
    of them within 2 ms of the truth and the RMS error under 1 ms (measured: 94 of 94, 94 of 94,
    ~0.6 ms); every resolvable true impact of relative normal speed above 1 m/s found, and
    all but one of the others (measured: 80 of 80 resolvable, 5 of 6 unresolvable). The goal
    "every impact above 1 m/s" is not met for one: in episode 2 a 1.05 m/s hit is
    followed 50 ms later by a 3.8 m/s one; the 3-frame flight between them cannot be an
    epoch (``min_flight_frames``) and there is no contact epoch there, so the first
    microphone event has no event of the track to confirm and is rejected. At least 80 %
    of the false alarms rejected (measured 47 of 51; the rest fall among the settling
    hops, where a hop of a few millimetres cannot be told from none)."""
    eps = tuple(range(24))
    m = impact_matches(eps, HARSH)
    err, res, vn = m[:, 0], m[:, 1] > 0, m[:, 2]
    found = np.abs(err) < 0.01
    assert res.sum() > 80
    assert found[res].mean() >= 0.99, found[res].mean()
    assert (np.abs(err[res & found]) <= 0.002).mean() >= 0.97
    assert rms(err[res & found]) < 0.001
    assert found[(vn < -1.0) & res].all()
    assert (~found[(vn < -1.0) & ~res]).sum() <= 1
    n_fa = n_rejected = 0
    for e in eps:
        ep, est = simulate(e, HARSH), estimate(e, HARSH)
        ti = ep.truth_impacts["t_s"]
        for tm in ep.mic["t_s"]:
            if len(ti) and np.min(np.abs(ti - tm)) <= 0.005:
                continue
            n_fa += 1
            row = est.impacts[est.impacts["mic_t_ns"] == ns(tm)]
            n_rejected += int(len(row) == 1 and bool(row["rejected"].iloc[0]))
    assert n_fa > 30
    assert n_rejected / n_fa >= 0.8, (n_rejected, n_fa)


def test_impact_rows_carry_velocities_before_and_after():
    """Each confirmed bounce reverses the ball's normal velocity relative to the blade,
    with a rebound close to the restitution law (|v_n+| ~ alpha |v_n-| within 0.15 m/s
    plus 20 %) for the fast ones."""
    est = estimate(1)
    imp = est.impacts
    fast = imp[(imp["kind"] == "impact") & (imp["vn_before_mps"] < -2.0)]
    assert len(fast) >= 2
    assert (fast["vn_after_mps"] > 0).all()
    rebound = fast["vn_after_mps"].to_numpy()
    expect = -CFG.physics.restitution * fast["vn_before_mps"].to_numpy()
    assert np.all(np.abs(rebound - expect) <= 0.15 + 0.2 * expect)
    assert set(imp["source"]) <= {rx.SOURCE_MIC_CONFIRMED, rx.SOURCE_TRACK_FOUND, rx.SOURCE_MIC_REJECTED}
    assert (imp["rejected"] == (imp["source"] == rx.SOURCE_MIC_REJECTED)).all()


def test_a_poke_is_a_break_found_from_the_track():
    """A scheduled poke in flight (no microphone event, far from the blade) ends a flight
    epoch: a track_found break within 10 ms of it, and the states stay accurate."""
    ep = simulate(2, poke_time_s=0.15)
    est = estimate(2, poke_time_s=0.15)
    brk = est.impacts[(est.impacts["kind"] == "break")]
    assert len(brk) >= 1
    assert np.min(np.abs(brk["t_ns"].to_numpy() * 1e-9 - 0.15)) < 0.01
    pe, ve, ope, ove, _since, _jump, _cov = errors(ep, est)
    assert rms(pe) < 0.5 * rms(ope) and rms(ve) < rms(ove) / 3


def test_states_table_layout():
    est = estimate(0)
    st = est.states
    ep = simulate(0)
    assert tuple(st.columns) == rx.STATES_COLUMNS
    assert len(st) == len(ep.truth) and (np.diff(st["t_ns"]) > 0).all()
    assert set(st["epoch_kind"]) <= {"flight", "contact", "none"}
    assert ((st["epoch"] >= 0) == (st["epoch_kind"] != "none")).all()
    assert (st["n_cameras"] == st["found_left"].astype(int) + st["found_right"].astype(int)).all()
    assert (st.loc[st["epoch"] >= 0, ["var_x_m2", "var_vz_m2ps2"]] >= 0).all().all()
    assert tuple(est.impacts.columns) == rx.IMPACTS_COLUMNS
    # both kinds occur in an episode that ends at rest
    assert {"flight", "contact"} <= set(st["epoch_kind"])


def test_states_at_reproduces_the_rows():
    """states_at at the frame times returns the rows and their epochs."""
    est = estimate(0)
    st = est.states
    spans = rx.epoch_spans(st, est.impacts)
    S, _V, e = rx.states_at(st, spans, st["t_ns"].to_numpy(), CFG.physics.gravity_mps2)
    ok = st["epoch"].to_numpy() >= 0
    assert np.allclose(S[ok], st[["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]].to_numpy()[ok], atol=1e-9)
    assert (e[ok] == st["epoch"].to_numpy()[ok]).all()


def test_deterministic():
    a = rx.reestimate_episode(**estimate_inputs(simulate(3)))
    b = rx.reestimate_episode(**estimate_inputs(simulate(3)))
    pd.testing.assert_frame_equal(a.states, b.states)
    pd.testing.assert_frame_equal(a.impacts, b.impacts)


# ---------------------------------------------------------------------------------------
# bad input


def test_bad_inputs_raise_a_clear_error():
    kw = estimate_inputs(simulate(0))
    none_found = dict(kw, found=np.zeros_like(kw["found"]))
    with pytest.raises(rx.EstimateError, match="usable stereo detection"):
        rx.reestimate_episode(**none_found)
    with pytest.raises(rx.EstimateError, match="no frame times"):
        rx.reestimate_episode(**dict(kw, t_ns=np.zeros(0, np.int64), found=np.zeros((0, 2), bool),
                                     uv=np.zeros((0, 2, 2))))
    with pytest.raises(rx.EstimateError, match="calibration"):
        rx.reestimate_episode(**dict(kw, calib=None))
    with pytest.raises(rx.EstimateError, match="paddle pose"):
        rx.reestimate_episode(**dict(kw, joints_t_ns=np.zeros(0, np.int64), q_rad=np.zeros((0, 3)),
                                     qd_radps=np.zeros((0, 3))))
    with pytest.raises(rx.EstimateError, match="strictly increasing"):
        rx.reestimate_episode(**dict(kw, t_ns=kw["t_ns"][::-1].copy()))
    with pytest.raises(rx.EstimateError, match="found"):
        rx.reestimate_episode(**dict(kw, found=kw["found"][:, :1]))
    assert issubclass(rx.EstimateError, DppError)


# ---------------------------------------------------------------------------------------
# the stage wrappers: dpp estimate / dpp relabel on a dataset


def record(path, variant: str, episodes: int = 2, seed: int = 21) -> None:
    """Write a simulated recording like ``dpp simulate``, with a defect by ``variant``:
    "good" (JPEG frames), "blobs" (no frames), "empty" (no frames, and blobs that never
    found the ball), "no_stereo" (no dpp.calibration metadata: no extrinsics), "bad_frames"
    (JPEG payloads that do not decode). (A recording without a camera's calibration channel,
    or without image and blob channels, is refused by dpp ingest already.)"""
    import json

    from pipeline.version import __version__
    from ingest.recording import channels as ch
    from ingest.recording.recorder import Recorder, RunMetadata
    from ingest.stages.simulate import config_json, write_segment
    from pipeline.controller import load_thresholds
    from dpp.resources import HAND_TUNED, default_text

    cfg = dataclasses.replace(CFG, frames=variant not in ("blobs", "empty"))
    text = default_text(HAND_TUNED)
    th, version, _sha = load_thresholds(text)
    calib = cam.default_stereo(cfg.cameras)
    meta = RunMetadata(source="sim", software_version=__version__, seed=str(seed), config_json=config_json(cfg),
                       thresholds_json=text, frame_encoding="jpeg" if cfg.frames else "raw", created_by="test")
    cal = {name: calib.foxglove_fields(i) for i, name in enumerate(calib.names)}
    extra = {} if variant == "no_stereo" else {
        ch.METADATA_CALIBRATION: {"stereo_json": json.dumps(calib.to_dict(), sort_keys=True)}}
    rec = Recorder.open(str(path), meta, cal, frame_encoding=meta.frame_encoding, jpeg_quality=90,
                        extra_metadata=extra)
    t0 = 0
    hot = hot_pixels(cfg, seed)
    try:
        for e in range(episodes):
            runner = EpisodeRunner(cfg, calib, th, np.random.default_rng([seed, e]), episode=e,
                                   hot_pixels=hot)
            rec.episode_start(e, t0, seed=seed, pos_m=runner.initial[:3], vel_mps=runner.initial[3:])
            for seg in runner.segments():
                if variant == "empty":
                    blobs = tuple(b.copy() for b in seg.blobs)
                    for b in blobs:
                        b["found"] = False
                        b["uv_px"] = np.nan
                    seg = dataclasses.replace(seg, blobs=blobs)
                if variant == "bad_frames":
                    times = ns(seg.frame_times) + t0
                    for i in range(len(times)):
                        for name in ch.CAMERAS:
                            rec.write_frame(name, int(times[i]), b"\xff\xd8 not a jpeg image", "jpeg")
                    seg = dataclasses.replace(seg, frames=None)
                write_segment(rec, e, t0, seg, th, version)
            res = runner.result()
            end = t0 + int(round(res.duration_s * 1e9))
            rec.episode_end(e, end, res.outcome, res.time_to_rest_s)
            t0 = end + int(round(cfg.episode.gap_s * 1e9))
    finally:
        rec.close()


VARIANTS = ("good", "blobs", "empty", "no_stereo", "bad_frames")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A dataset with one recording per variant; returns (path, {variant: run_id})."""
    from ingest.dataset import Dataset
    from ingest.ingest import ingest

    root = tmp_path_factory.mktemp("stages")
    (root / "runs").mkdir()
    for v in VARIANTS:
        record(root / "runs" / f"{v}.mcap", v)
    summary = ingest([str(root / "runs")], str(root / "ds"))
    assert not summary.failed, summary.failed
    ds = Dataset(root / "ds")
    runs = ds.runs(columns=["run_id", "path"])
    ids = {v: runs[runs["path"].str.endswith(f"{v}.mcap")]["run_id"].iloc[0] for v in VARIANTS}
    return str(root / "ds"), ids


def _mtimes(path) -> dict:
    import os

    out = {}
    for dirpath, _d, files in os.walk(os.path.join(path, "derived")):
        for f in files:
            out[os.path.join(dirpath, f)] = os.stat(os.path.join(dirpath, f)).st_mtime_ns
    return out


def test_estimate_stage_processes_good_runs_and_names_bad_ones(dataset):
    """dpp estimate on the dataset: the good runs (frames, blobs) give states and impacts
    close to the truth; each bad run gets one clear error naming it; exit code 1.
    A second run changes nothing (every good run skipped, no file touched); --force
    recomputes the same content."""
    from ingest.dataset import Dataset
    from ingest.stages.estimate import estimate_dataset

    path, ids = dataset
    s = estimate_dataset(path)
    assert s.exit_code == 1
    failed = {f.run_id: f.error for f in s.failed}
    assert set(failed) == {ids[v] for v in ("empty", "no_stereo", "bad_frames")}
    assert "no episode could be re-estimated" in failed[ids["empty"]]
    assert "usable stereo detection" in failed[ids["empty"]]
    assert "no stereo calibration" in failed[ids["no_stereo"]]
    assert "does not decode" in failed[ids["bad_frames"]] and ids["bad_frames"] in failed[ids["bad_frames"]]
    assert s.done == 2 and s.frames > 0
    ds = Dataset(path)
    st = ds.load("states")
    assert set(st["run_id"]) == {ids["good"], ids["blobs"]}
    truth = ds.load("truth", runs=[ids["good"], ids["blobs"]], columns=["run_id", "t_ns", "x_m", "y_m", "z_m"])
    m = st.merge(truth, on=["run_id", "t_ns"], suffixes=("", "_true"))
    err = np.linalg.norm(m[["x_m", "y_m", "z_m"]].to_numpy() - m[["x_m_true", "y_m_true", "z_m_true"]].to_numpy(),
                         axis=1)
    assert len(m) > 0.95 * len(st) and rms(err[np.isfinite(err)]) < 0.006
    prov = ds.provenance("states", ids["good"])
    assert prov["inputs"]["detections"] == "frames" and ds.provenance("states", ids["blobs"])["inputs"][
        "detections"] == "blobs"
    assert prov["parameters"]["gravity_mps2"] == CFG.physics.gravity_mps2
    before = _mtimes(path)
    again = estimate_dataset(path)
    assert again.skipped == 2 and again.done == 0 and _mtimes(path) == before
    forced = estimate_dataset(path, [ids["good"]], force=True)
    assert forced.done == 1
    pd.testing.assert_frame_equal(Dataset(path).load("states"), st)


def test_relabel_stage_and_cli(dataset, capsys, tmp_path):
    """dpp relabel after dpp estimate: relabel and relabel_episodes for the runs with
    states, an error for those without; twice: skipped; --thresholds recomputes with the
    given thresholds. The CLI maps failures to exit code 1 and prints one line per bad run."""
    import json

    from dpp.cli import main
    from ingest.dataset import Dataset
    from ingest.stages.estimate import estimate_dataset
    from ingest.stages.relabel import relabel_dataset

    path, ids = dataset
    estimate_dataset(path)
    s = relabel_dataset(path)
    assert s.done == 2 and s.exit_code == 1
    assert all("run dpp estimate first" in f.error for f in s.failed)
    ds = Dataset(path)
    rel = ds.load("relabel")
    assert set(rel["run_id"]) == {ids["good"], ids["blobs"]}
    assert (rel.loc[~rel["agree"], "cause"] != "").all() and (rel.loc[rel["agree"], "cause"] == "").all()
    eps = ds.load("relabel_episodes")
    assert len(eps) == 4 and (eps["samples"] > 0).all()
    assert int(eps["spurious_switches"].sum()) == int(rel["spurious"].sum())
    before = _mtimes(path)
    assert relabel_dataset(path).skipped == 2 and _mtimes(path) == before
    th = tmp_path / "th.json"
    th.write_text(json.dumps({"format": "dpp.thresholds", "version": 1, "thresholds": {
        "k1_jpkg": 1.2, "k2_m": 0.05, "k3_mps": 0.2, "k4_jpkg": 9.5}}))
    capsys.readouterr()
    rc = main(["relabel", path, "--thresholds", str(th), "--runs", ids["good"][:8], "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["done"] == 1
    assert (Dataset(path).load("relabel", runs=ids["good"])["k1_jpkg"] == 1.2).all()
    rc = main(["estimate", path])
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 1
    # the restitution the impact law used, summed up (up-to-date runs included: read from the table)
    assert "restitution of the impact law: estimated from their own impacts in " in cap.out
    for v in ("empty", "no_stereo", "bad_frames"):
        assert f"run {ids[v]}: error:" in err
    assert main(["relabel", path, "--runs", "nosuchrun"]) == 2


def test_estimate_with_two_workers_is_the_same(dataset):
    from ingest.dataset import Dataset
    from ingest.stages.estimate import estimate_dataset

    path, ids = dataset
    estimate_dataset(path)
    one = Dataset(path).load("states")
    im_one = Dataset(path).load("impacts_reestimated")
    s = estimate_dataset(path, [ids["good"], ids["blobs"]], workers=2, force=True)
    assert s.done == 2 and s.workers == 2
    pd.testing.assert_frame_equal(Dataset(path).load("states"), one)
    # the restitution pooled over a run's episodes (review17c): the same whichever worker count
    pd.testing.assert_frame_equal(Dataset(path).load("impacts_reestimated"), im_one)
    # every run in a worker forked from the stages' forkserver (dpp estimate's own pool starts so, the
    # caller helping while it starts), and in a spawned one
    from ingest.executors import LocalExecutor
    from ingest.stages.runner import PRELOAD

    for pool in (LocalExecutor(2, preload=PRELOAD), LocalExecutor(2)):
        try:
            s = estimate_dataset(path, [ids["good"], ids["blobs"]], executor=pool, force=True)
        finally:
            pool.close()
        assert s.done == 2 and pool.ran_here == 0
        pd.testing.assert_frame_equal(Dataset(path).load("states"), one)
        pd.testing.assert_frame_equal(Dataset(path).load("impacts_reestimated"), im_one)


def test_the_estimate_stage_pools_the_restitution_over_a_run_in_episode_order(dataset):
    """review17c: each run's first episode starts from the configured prior; each later one from the
    robust estimate of every sample the run's earlier episodes kept in impacts_reestimated (their
    restitution_sample / _sigma columns), with that configured prior."""
    from ingest.dataset import Dataset
    from ingest.stages.estimate import estimate_dataset
    from pipeline.reestimate.params import EstimateConfig
    from pipeline.reestimate.restitution import combine

    path, ids = dataset
    estimate_dataset(path)
    im = Dataset(path).load("impacts_reestimated")
    p = EstimateConfig()
    pooled_somewhere = False
    for run in (ids["good"], ids["blobs"]):
        rows = im[im["run_id"] == run]
        eps = sorted(rows["episode"].unique())
        assert len(eps) >= 2, run
        seen = np.zeros((0, 3))
        for ep in eps:
            r = rows[rows["episode"] == ep]
            want = combine(seen, p.restitution, p.restitution_sigma, p.tukey_c)
            has = np.isfinite(r["restitution_prior"].to_numpy(np.float64))  # (rows of no impact law: NaN)
            assert has.any(), (run, ep)
            assert np.allclose(r["restitution_prior"][has], want.value, rtol=0, atol=1e-12), (run, ep)
            assert np.allclose(r["restitution_prior_sigma"][has], want.sigma, rtol=0, atol=1e-12), (run, ep)
            pooled_somewhere |= len(seen) > 0
            ok = np.isfinite(r["restitution_sample"].to_numpy(np.float64))
            smp = np.column_stack([np.zeros(int(ok.sum())), r["restitution_sample"][ok], r["restitution_sample_sigma"][ok]])
            seen = np.concatenate([seen, smp])
    assert pooled_somewhere  # some later episode's prior came from samples, not the configured value alone
