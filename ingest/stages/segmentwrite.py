"""One simulator segment into a recording: the part of ``dpp simulate`` that turns the
simulator's typed segment arrays (``pipeline.segments``) into the recorder's calls, times
offset to the episode's start in integer nanoseconds. ``write_segment`` runs on the
simulate runner's writer thread when there are no frames (``ingest.stages.writethread``).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from pipeline import segments as sg
from pipeline.features import features_table
from pipeline.params import Thresholds
from pipeline.robot import blade_quaternions
from pipeline.simulator import Segment

from ingest.recording import channels as ch
from ingest.recording import events
from ingest.recording.recorder import Recorder
from ingest.recording.rowpack import RowLayout
from ingest.recording.samples import switches
from ingest.recording.segmentchunk import EventSlot, SegmentChunker

_XYZ = {"x_m": ("f8", "pos_m", 0), "y_m": ("f8", "pos_m", 1), "z_m": ("f8", "pos_m", 2),
        "vx_mps": ("f8", "vel_mps", 0), "vy_mps": ("f8", "vel_mps", 1), "vz_mps": ("f8", "vel_mps", 2)}
# the segment streams' rows -> the batch messages, column for column as the add_* calls of
# write_segment(packed=False) build them (ingest.recording.rowpack)
TRUTH_ROWS = RowLayout(ch.TRUTH_STATE, "dpp.BallStateBatch", sg.TRUTH_DTYPE, {
    "t_ns": ("time",), **_XYZ, "var_diag": ("const", 0.0, 6), "valid": ("const", True),
    "contact": ("bool", "contact")})
OBSERVER_ROWS = RowLayout(ch.OBSERVER_STATE, "dpp.BallStateBatch", sg.OBSERVER_STATE_DTYPE, {
    "t_ns": ("time",), **_XYZ, "var_diag": ("f8", "var_diag", None), "valid": ("bool", "valid"),
    "contact": ("const", False)})
MODE_ROWS = RowLayout(ch.CONTROLLER_MODE, "dpp.ModeBatch", sg.MODE_DTYPE, {
    "t_ns": ("time",), "mode": ("enum", "mode", len(ch.MODE_NAMES)), "eta_jpkg": ("f8", "eta_jpkg"),
    "phi_m": ("f8", "phi_m"), "kappa_mps": ("f8", "kappa_mps"), "switched": ("bool", "switched")})
BLOB_ROWS = tuple(RowLayout(ch.blobs_topic(name), "dpp.BlobBatch", sg.BLOB_DTYPE, {
    "t_ns": ("time",), "u_px": ("f8", "uv_px", 0), "v_px": ("f8", "uv_px", 1), "mass": ("f8", "mass"),
    "found": ("bool", "found"), "window_u_px": ("f8", "window_uv_px", 0),
    "window_v_px": ("f8", "window_uv_px", 1), "window_half_px": ("f8", "window_half_px")})
    for name in ch.CAMERAS)
JOINT_ROWS = RowLayout(ch.ROBOT_JOINTS, "dpp.JointBatch", sg.JOINT_DTYPE, {
    "t_ns": ("time",),
    **{f"{j}{suffix}": ("f8", field, i) for field, suffix in (("q_ref_rad", "_ref_rad"), ("q_rad", "_rad"),
                                                              ("qd_ref_radps", "_ref_radps"),
                                                              ("qd_radps", "_radps"))
       for i, j in enumerate(("phi", "theta", "psi"))}})
CONTROL_ROWS = RowLayout(ch.CONTROL_INPUT, "dpp.ControlInputBatch", sg.CONTROL_DTYPE, {
    "t_ns": ("time",), "estimate_t_ns": ("ns", "estimate_t_ns"),
    **{name: ("f8", "state", i) for i, name in enumerate(("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"))},
    "valid": ("bool", "valid")})


def _ns(t0_ns: int, t_s: np.ndarray) -> np.ndarray:
    """t0_ns + round(t_s * 1e9) as int64 (numpy's round to even), with one temporary."""
    x = np.asarray(t_s) * 1e9
    if type(x) is not np.ndarray:  # a scalar time (a poke's)
        return t0_ns + np.round(x).astype(np.int64)
    np.rint(x, out=x)  # what np.round does for 0 decimals
    out = x.astype(np.int64)
    out += t0_ns
    return out


def write_segment(rec: Recorder, ep: int, t0_ns: int, seg: Segment, th: Thresholds, version: str,
                  behaviours: tuple | None = None, packed: bool = True, chunked: bool = True) -> None:
    """Stream one simulator segment into the recording (times offset by t0_ns).
    ``behaviours``: (behaviour table, g [m/s^2]) of a deployment run, whose
    /controller/behaviour samples are written (``behaviour_samples``). ``packed``: the batch
    streams go in as rows (``Recorder.add_rows``, the layouts above), else through the
    ``add_*`` calls; the same calls in the same order, so the same bytes. ``chunked`` (with
    ``packed``): the whole segment in one compiled call where the recorder's state allows
    (ingest.recording.segmentchunk), the same bytes again."""
    if packed:
        _write_packed(rec, ep, t0_ns, seg, th, version, behaviours, chunked)
        return
    tr = seg.truth
    if len(tr):
        rec.add_ball_states(ch.TRUTH_STATE, ep, _ns(t0_ns, tr["t_s"]), tr["pos_m"], tr["vel_mps"],
                            np.zeros((len(tr), 6)), np.ones(len(tr), bool), tr["contact"])
    ob = seg.observer
    if len(ob):
        rec.add_ball_states(ch.OBSERVER_STATE, ep, _ns(t0_ns, ob["t_s"]), ob["pos_m"], ob["vel_mps"],
                            ob["var_diag"], ob["valid"], np.zeros(len(ob), bool))
    md = seg.modes
    if len(md):
        rec.add_modes(ep, _ns(t0_ns, md["t_s"]), md["mode"], md["eta_jpkg"], md["phi_m"], md["kappa_mps"],
                      md["switched"], thresholds_version=version, k1_jpkg=th.k1_jpkg, k2_m=th.k2_m,
                      k3_mps=th.k3_mps, k4_jpkg=th.k4_jpkg)
        if behaviours is not None:
            rec.add_behaviours(ep, _ns(t0_ns, md["t_s"]), *behaviour_samples(md, seg.control, *behaviours))
    for c, name in enumerate(ch.CAMERAS):
        b = seg.blobs[c]
        if len(b):
            rec.add_blobs(name, ep, _ns(t0_ns, b["t_s"]), b["uv_px"], b["mass"], b["found"], b["window_uv_px"],
                          b["window_half_px"])
    c = seg.control
    if len(c):
        rec.add_control_inputs(ep, t0_ns + c["t_ns"], t0_ns + c["estimate_t_ns"], c["state"], c["valid"])
    j = seg.joints
    if len(j):
        rec.add_joints(ep, _ns(t0_ns, j["t_s"]), j["q_ref_rad"], j["q_rad"], j["qd_ref_radps"], j["qd_radps"])
    _write_events(rec, ep, t0_ns, seg)


BEHAVIOUR_DTYPE = np.dtype([("t_s", "f8"), ("mode", "i8"), ("eta_jpkg", "f8"), ("phi_m", "f8"),
                            ("kappa_mps", "f8"), ("switched", "?")])


@functools.lru_cache(maxsize=None)
def behaviour_rows_layout(names: int) -> RowLayout:
    """The /controller/behaviour rows (BEHAVIOUR_DTYPE) of a run of ``names`` behaviours (<= 128)."""
    return RowLayout(ch.CONTROLLER_BEHAVIOUR, "dpp.ModeBatch", BEHAVIOUR_DTYPE, {
        "t_ns": ("time",), "mode": ("enum", "mode", names), "eta_jpkg": ("f8", "eta_jpkg"), "phi_m": ("f8", "phi_m"),
        "kappa_mps": ("f8", "kappa_mps"), "switched": ("bool", "switched")})


def _behaviour_rows(rec: Recorder, ep: int, md: np.ndarray, control: np.ndarray, behaviours: tuple) -> np.ndarray:
    """The segment's /controller/behaviour samples as rows: ``behaviour_samples`` and the
    switches against the episode's previous sample, as ``Recorder.add_behaviours`` takes them."""
    b, eta, phi, kappa = behaviour_samples(md, control, *behaviours)
    rows = np.empty(len(md), BEHAVIOUR_DTYPE)
    rows["t_s"], rows["mode"], rows["eta_jpkg"], rows["phi_m"], rows["kappa_mps"] = md["t_s"], b, eta, phi, kappa
    rows["switched"] = switches(b, rec.last_behaviour(ep))
    return rows


def _chunker(rec: Recorder) -> SegmentChunker:
    names = len(rec.behaviour_names)
    return SegmentChunker(rec, (TRUTH_ROWS, OBSERVER_ROWS, MODE_ROWS, behaviour_rows_layout(min(max(names, 1), 128)),
                                *BLOB_ROWS, CONTROL_ROWS, JOINT_ROWS), EVENT_SLOTS)


EVENT_SLOTS = (
    EventSlot(ch.TRUTH_IMPACTS, ch.IMPACT, sg.IMPACT_DTYPE, {
        "episode": "episode", "t_ns": "time", "amplitude": ("f8", "amplitude"), "x_m": ("f8", "pos_m", 0),
        "y_m": ("f8", "pos_m", 1), "z_m": ("f8", "pos_m", 2), "vn_rel_mps": ("f8", "vn_rel_mps"),
        "kind": ("i8", "kind", 3)}, ordered=True),
    EventSlot(ch.MIC_IMPACTS, ch.IMPACT, sg.MIC_DTYPE, {
        "episode": "episode", "t_ns": "time", "amplitude": ("f8", "amplitude"), "x_m": None, "y_m": None,
        "z_m": None, "vn_rel_mps": None, "kind": None}, ordered=True),
    EventSlot(ch.TRUTH_POKES, ch.POKE, sg.POKE_DTYPE, {
        "episode": "episode", "t_ns": "time", "dvx_mps": ("f8", "dv_mps", 0), "dvy_mps": ("f8", "dv_mps", 1),
        "dvz_mps": ("f8", "dv_mps", 2)}, ordered=False),
    EventSlot(ch.ROBOT_PADDLE, ch.FRAME_TRANSFORM, sg.PADDLE_DTYPE, None, ordered=True),
)


def _mic_rows(mic: np.ndarray) -> np.ndarray:
    """The microphone's events as written: in time order, times and amplitudes clipped at 0."""
    order = np.argsort(mic["t_s"], kind="stable")
    out = np.empty(len(mic), sg.MIC_DTYPE)
    out["t_s"] = np.maximum(mic["t_s"][order], 0.0)
    out["amplitude"] = np.clip(mic["amplitude"][order], 0.0, None)
    return out


_CAMERA_SCALARS = tuple((("camera", name),) for name in ch.CAMERAS)


def _mode_scalars(version: str, th: Thresholds) -> tuple:
    """The /controller/mode batch's scalars, (field, value) pairs, as both paths write them."""
    return (("thresholds_version", version), ("k1_jpkg", float(th.k1_jpkg)), ("k2_m", float(th.k2_m)),
            ("k3_mps", float(th.k3_mps)), ("k4_jpkg", float(th.k4_jpkg)))


def _write_chunked(rec: Recorder, ep: int, t0_ns: int, seg: Segment, th: Thresholds, version: str,
                   behaviours: tuple | None) -> bool:
    """write_segment's calls in one compiled call (ingest.recording.segmentchunk); False
    (nothing written) where the general calls must run."""
    if not isinstance(version, str) or type(ep) is not int or not 0 <= ep <= 0xFFFFFFFF \
            or type(t0_ns) is not int:
        return False
    beh = None
    md = seg.modes
    ck = rec.helper("segmentchunk", _chunker)
    if behaviours is not None and len(md):
        if not 0 < len(rec.behaviour_names) <= 128:
            return False
        beh = (_behaviour_rows(rec, ep, md, seg.control, behaviours), 0, 0,
               ck.stable("behaviour", (rec.metadata,), rec.behaviour_scalars))
    tr, ob, c, j = seg.truth, seg.observer, seg.control, seg.joints
    b0, b1 = seg.blobs
    batch = [
        (tr, 0, 0, ()) if len(tr) else None,
        (ob, 0, 0, ()) if len(ob) else None,
        (md, 0, 0, ck.stable("mode", (version, th), lambda: _mode_scalars(version, th))) if len(md) else None,
        beh,
        (b0, 0, 0, _CAMERA_SCALARS[0]) if len(b0) else None,
        (b1, 0, 0, _CAMERA_SCALARS[1]) if len(b1) else None,
        (c, 1, t0_ns, ()) if len(c) else None,
        (j, 0, 0, ()) if len(j) else None,
    ]
    pad = seg.paddle
    events = [seg.truth_impacts if len(seg.truth_impacts) else None,
              _mic_rows(seg.mic) if len(seg.mic) else None,
              seg.pokes if len(seg.pokes) else None,
              pad if len(pad) else None,
              blade_quaternions(pad["q_rad"]) if len(pad) else None]
    if not ck.write(ep, t0_ns, batch, events):
        return False
    _write_frames(rec, t0_ns, seg)
    return True


def end_episode(rec: Recorder, ep: int, end_ns: int, outcome, time_to_rest_s: float = math.nan,
                obstacle: str = "", chunked: bool = True) -> None:
    """``Recorder.episode_end`` with the pending batches it writes first written in one
    compiled call where the recorder's state allows (``SegmentChunker.end``; the same
    bytes), then the general call for the marker. The outcome is checked first, as the
    general call checks it before it writes anything."""
    if chunked and type(ep) is int and 0 <= ep <= 0xFFFFFFFF and type(end_ns) is int and end_ns >= 0 \
            and ep in rec.episodes_open():
        events.outcome_code(outcome)
        rec.helper("segmentchunk", _chunker).end(ep, end_ns)
    rec.episode_end(ep, end_ns, outcome, time_to_rest_s, obstacle=obstacle)


def _write_packed(rec: Recorder, ep: int, t0_ns: int, seg: Segment, th: Thresholds, version: str,
                  behaviours: tuple | None, chunked: bool = True) -> None:
    """write_segment with the batch streams as rows (the calls and their order as there);
    ``chunked``: all of it in one compiled call where it can (``_write_chunked``)."""
    if chunked and _write_chunked(rec, ep, t0_ns, seg, th, version, behaviours):
        return
    tr = seg.truth
    if len(tr):
        rec.add_rows(TRUTH_ROWS, ep, _ns(t0_ns, tr["t_s"]), tr)
    ob = seg.observer
    if len(ob):
        rec.add_rows(OBSERVER_ROWS, ep, _ns(t0_ns, ob["t_s"]), ob)
    md = seg.modes
    if len(md):
        if not isinstance(version, str):
            raise TypeError(f"thresholds version: expected a str, got {version!r}")
        t_md = _ns(t0_ns, md["t_s"])
        rec.add_rows(MODE_ROWS, ep, t_md, md, scalars=_mode_scalars(version, th))
        if behaviours is not None:
            if 0 < len(rec.behaviour_names) <= 128:
                rec.add_rows(behaviour_rows_layout(len(rec.behaviour_names)), ep, t_md,
                             _behaviour_rows(rec, ep, md, seg.control, behaviours), scalars=rec.behaviour_scalars())
            else:
                rec.add_behaviours(ep, t_md, *behaviour_samples(md, seg.control, *behaviours))
    for c in range(len(ch.CAMERAS)):
        b = seg.blobs[c]
        if len(b):
            lay = BLOB_ROWS[c]
            rec.add_rows(lay, ep, _ns(t0_ns, b["t_s"]), b, scalars=_CAMERA_SCALARS[c])
    c = seg.control
    if len(c):
        rec.add_rows(CONTROL_ROWS, ep, t0_ns + c["t_ns"], c, t0_ns)
    j = seg.joints
    if len(j):
        rec.add_rows(JOINT_ROWS, ep, _ns(t0_ns, j["t_s"]), j)
    _write_events(rec, ep, t0_ns, seg)


def _write_events(rec: Recorder, ep: int, t0_ns: int, seg: Segment) -> None:
    """The events and poses of a segment (write_segment's order)."""
    ti = seg.truth_impacts
    if len(ti):
        rec.add_impacts(ch.TRUTH_IMPACTS, ep, _ns(t0_ns, ti["t_s"]), ti["amplitude"], pos_m=ti["pos_m"],
                        vn_rel_mps=ti["vn_rel_mps"], kind=ti["kind"])
    if len(seg.mic):
        mic = _mic_rows(seg.mic)
        rec.add_impacts(ch.MIC_IMPACTS, ep, _ns(t0_ns, mic["t_s"]), mic["amplitude"])
    for p in seg.pokes:
        rec.poke(ep, int(_ns(t0_ns, p["t_s"])), p["dv_mps"])
    pad = seg.paddle
    if len(pad):
        rec.add_paddle_poses(_ns(t0_ns, pad["t_s"]), blade_quaternions(pad["q_rad"]))
    _write_frames(rec, t0_ns, seg)


def _write_frames(rec: Recorder, t0_ns: int, seg: Segment) -> None:
    """The segment's camera frames (last of write_segment's calls)."""
    if seg.frames is not None:
        times = _ns(t0_ns, seg.frame_times)
        for i in range(len(times)):
            for c, name in enumerate(ch.CAMERAS):
                if not seg.frame_dropped[i, c]:
                    rec.write_frame(name, int(times[i]), seg.frames[i, c])


def behaviour_samples(md: np.ndarray, control: np.ndarray, table: np.ndarray, g: float) -> tuple:
    """The /controller/behaviour columns of a segment's mode samples: the behaviour index
    (its row; hold is the row count, "hold" being last of the run's behaviour names), the
    features of the estimate the control step acted on (the control input of the same
    tick) about that behaviour's own goal (NaN for hold)."""
    n, rows = len(md), len(table)
    b = md["behaviour"]
    feat = np.full((n, 3), np.nan)
    t_ns = np.round(md["t_s"] * 1e9).astype(np.int64)
    at = np.searchsorted(control["t_ns"], t_ns)
    for r in range(rows):
        sel = np.flatnonzero(b == r)
        if sel.size:
            if not np.array_equal(control["t_ns"][at[sel]], t_ns[sel]):
                raise AssertionError("a mode sample without the control input of its tick")
            gx, gy, gz = (float(v) for v in table[r]["goal_m"])
            feat[sel] = features_table(control["state"][at[sel]], gx, gy, gz, g)
    return np.where(b < 0, rows, b), feat[:, 0], feat[:, 1], feat[:, 2]


__all__ = ["behaviour_samples", "end_episode", "write_segment"]
