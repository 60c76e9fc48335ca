"""One simulator segment into a recording: the part of ``dpp simulate`` that turns the
simulator's typed segment arrays (``pipeline.segments``) into the recorder's calls, times
offset to the episode's start in integer nanoseconds. ``write_segment`` runs on the
simulate runner's writer thread when there are no frames (``ingest.stages.writethread``).
"""

from __future__ import annotations

import numpy as np

from pipeline import segments as sg
from pipeline.features import features_table
from pipeline.params import Thresholds
from pipeline.robot import blade_quaternions
from pipeline.simulator import Segment

from ingest.recording import channels as ch
from ingest.recording.recorder import Recorder
from ingest.recording.rowpack import RowLayout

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
                  behaviours: tuple | None = None, packed: bool = True) -> None:
    """Stream one simulator segment into the recording (times offset by t0_ns).
    ``behaviours``: (behaviour table, g [m/s^2]) of a deployment run, whose
    /controller/behaviour samples are written (``behaviour_samples``). ``packed``: the batch
    streams go in as rows (``Recorder.add_rows``, the layouts above), else through the
    ``add_*`` calls; the same calls in the same order, so the same bytes."""
    if packed:
        _write_packed(rec, ep, t0_ns, seg, th, version, behaviours)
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


def _write_packed(rec: Recorder, ep: int, t0_ns: int, seg: Segment, th: Thresholds, version: str,
                  behaviours: tuple | None) -> None:
    """write_segment with the batch streams as rows (the calls and their order as there)."""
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
        rec.add_rows(MODE_ROWS, ep, t_md, md, scalars=(
            ("thresholds_version", version), ("k1_jpkg", float(th.k1_jpkg)), ("k2_m", float(th.k2_m)),
            ("k3_mps", float(th.k3_mps)), ("k4_jpkg", float(th.k4_jpkg))))
        if behaviours is not None:
            rec.add_behaviours(ep, t_md, *behaviour_samples(md, seg.control, *behaviours))
    for c in range(len(ch.CAMERAS)):
        b = seg.blobs[c]
        if len(b):
            lay = BLOB_ROWS[c]
            rec.add_rows(lay, ep, _ns(t0_ns, b["t_s"]), b, scalars=(("camera", ch.CAMERAS[c]),))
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
    mic = seg.mic
    if len(mic):
        order = np.argsort(mic["t_s"], kind="stable")
        t = np.maximum(mic["t_s"][order], 0.0)
        rec.add_impacts(ch.MIC_IMPACTS, ep, _ns(t0_ns, t), np.clip(mic["amplitude"][order], 0.0, None))
    for p in seg.pokes:
        rec.poke(ep, int(_ns(t0_ns, p["t_s"])), p["dv_mps"])
    pad = seg.paddle
    if len(pad):
        rec.add_paddle_poses(_ns(t0_ns, pad["t_s"]), blade_quaternions(pad["q_rad"]))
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


__all__ = ["behaviour_samples", "write_segment"]
