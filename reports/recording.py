"""One MCAP recording read straight into pandas tables shaped like the dataset's.

``recording_tables(path)`` decodes a recording with ``ingest.reader.iter_decoded`` and
returns ``{table: DataFrame}`` with exactly the columns of ``ingest.tables`` (runs,
episodes, observer, truth, modes, impacts, truth_impacts, pokes, joints, blobs, paddle,
calibrations; the frame index is left out: ``iter_frames`` reads the pixels). It lets
``dpp view FILE.mcap`` and ``dpp report`` work on recordings that were never ingested;
the dataset (``dpp ingest``) remains the reference for everything else (it reconciles
counts, salvages damaged files and adds the derived tables).

Times ``t_ns`` are ns since the recording's first message, as in the dataset.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Any, Iterator, NamedTuple

import numpy as np
import pandas as pd

from ingest import channels as ch
from ingest import tables as tb
from ingest.reader import iter_decoded, read_info

RUN_ID_HEX = 16

_STATE_COLS = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
_VAR_COLS = ("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")
_JOINT_COLS = tuple(c for c in tb.columns("joints") if c not in ("run_id", "episode", "t_ns"))


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def empty_table(name: str) -> pd.DataFrame:
    """A DataFrame with no rows and the dataset columns (and dtypes) of ``name``."""
    return tb.schema(name).empty_table().to_pandas()


def _frame(name: str, cols: dict[str, Any], n: int | None = None) -> pd.DataFrame:
    """DataFrame with the columns of table ``name`` in order; missing columns NA."""
    want = tb.columns(name)
    if n is None:
        n = max((len(v) for v in cols.values() if isinstance(v, (np.ndarray, list))), default=0)
    if n == 0:
        return empty_table(name)
    data = {}
    for c in want:
        v = cols.get(c)
        data[c] = v if v is not None else [None] * n
    df = pd.DataFrame(data, columns=list(want))
    return df


def _concat(name: str, parts: list[pd.DataFrame]) -> pd.DataFrame:
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty_table(name)
    return pd.concat(parts, ignore_index=True)


def _episode_of(t_ns: np.ndarray, spans: list[tuple[int, int, int]]) -> np.ndarray:
    """Episode number of each time by the episodes' [start, end] spans; -1 outside."""
    out = np.full(len(t_ns), -1, dtype=np.int64)
    for ep, a, b in spans:
        out[(t_ns >= a) & (t_ns <= b)] = ep
    return out


def recording_tables(path: str | os.PathLike, *, run_id: str | None = None) -> dict[str, pd.DataFrame]:
    """Decode a recording into dataset-shaped tables (module docstring)."""
    path = os.fspath(path)
    info = read_info(path)
    sha = file_sha256(path)
    rid = run_id or sha[:RUN_ID_HEX]
    t0 = int(info.start_time_ns or 0)
    run_md = dict(info.metadata.get(ch.METADATA_RUN, {}))

    states: dict[str, list[pd.DataFrame]] = {"observer": [], "truth": []}
    modes, joints, blobs, impacts, timpacts, pokes, paddle, calib = [], [], [], [], [], [], [], []
    markers: list[dict[str, Any]] = []
    frame_times: dict[str, list[int]] = {c: [] for c in ch.CAMERAS}
    skip = {ch.LEFT_IMAGE, ch.RIGHT_IMAGE}
    topics = [c.topic for c in info.channels if c.topic not in skip]
    for msg in iter_decoded(path, topics, log_time_order=True, salvage=not info.complete):
        topic, sc, data = msg.topic, msg.scalars, msg.data
        if topic in ch.BALL_STATE_TOPICS:
            n = data["t_ns"].size
            cols = {"run_id": [rid] * n, "episode": np.full(n, sc["episode"], np.int64),
                    "t_ns": data["t_ns"].astype(np.int64) - t0}
            xyzv = np.column_stack([data[c] for c in _STATE_COLS]) if n else np.zeros((0, 6))
            for i, c in enumerate(_STATE_COLS):
                cols[c] = xyzv[:, i]
            var = data.get("var_diag")
            for i, c in enumerate(_VAR_COLS):
                cols[c] = (var[:, i] if var is not None and var.size else np.full(n, np.nan)).astype(np.float32)
            cols["valid"] = data["valid"].astype(bool) if data["valid"].size else np.ones(n, bool)
            cols["contact"] = data["contact"].astype(bool) if data["contact"].size else np.zeros(n, bool)
            cols["finite"] = np.isfinite(xyzv).all(axis=1)
            states["observer" if topic == ch.OBSERVER_STATE else "truth"].append(_frame("observer", cols, n))
        elif topic == ch.CONTROLLER_MODE:
            n = data["t_ns"].size
            cols = {"run_id": [rid] * n, "episode": np.full(n, sc["episode"], np.int64),
                    "t_ns": data["t_ns"].astype(np.int64) - t0, "mode": data["mode"].astype(np.int8),
                    "eta_jpkg": data["eta_jpkg"], "phi_m": data["phi_m"], "kappa_mps": data["kappa_mps"],
                    "switched": data["switched"].astype(bool) if data["switched"].size else np.zeros(n, bool),
                    "thresholds_version": [sc["thresholds_version"]] * n}
            for k in ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"):
                cols[k] = np.full(n, sc[k], float)
            modes.append(_frame("modes", cols, n))
        elif topic == ch.ROBOT_JOINTS:
            n = data["t_ns"].size
            cols = {"run_id": [rid] * n, "episode": np.full(n, sc["episode"], np.int64),
                    "t_ns": data["t_ns"].astype(np.int64) - t0}
            cols.update({c: data[c] for c in _JOINT_COLS})
            joints.append(_frame("joints", cols, n))
        elif topic in (ch.LEFT_BLOBS, ch.RIGHT_BLOBS):
            n = data["t_ns"].size
            cam = "left" if topic == ch.LEFT_BLOBS else "right"
            cols = {"run_id": [rid] * n, "episode": np.full(n, sc["episode"], np.int64), "camera": [cam] * n,
                    "t_ns": data["t_ns"].astype(np.int64) - t0}
            for c in ("u_px", "v_px", "mass", "window_u_px", "window_v_px", "window_half_px"):
                cols[c] = data[c].astype(np.float32)
            cols["found"] = data["found"].astype(bool)
            blobs.append(_frame("blobs", cols, n))
        elif topic == ch.MIC_IMPACTS:
            impacts.append({"run_id": rid, "episode": sc["episode"], "t_ns": sc["t_ns"] - t0,
                            "amplitude": sc["amplitude"]})
        elif topic == ch.TRUTH_IMPACTS:
            timpacts.append({"run_id": rid, "episode": sc["episode"], "t_ns": sc["t_ns"] - t0,
                             "impulse_mps": sc["amplitude"], "x_m": sc["x_m"], "y_m": sc["y_m"], "z_m": sc["z_m"],
                             "vn_rel_mps": sc["vn_rel_mps"], "kind": sc["kind"]})
        elif topic == ch.TRUTH_POKES:
            pokes.append({"run_id": rid, "episode": sc["episode"], "t_ns": sc["t_ns"] - t0,
                          "dvx_mps": sc["dvx_mps"], "dvy_mps": sc["dvy_mps"], "dvz_mps": sc["dvz_mps"]})
        elif topic == ch.EPISODE:
            markers.append(dict(sc))
        elif topic == ch.ROBOT_PADDLE:
            tr, q = data.translation, data.rotation
            paddle.append({"run_id": rid, "t_ns": msg.log_time_ns - t0, "tx_m": tr.x, "ty_m": tr.y, "tz_m": tr.z,
                           "qx": q.x, "qy": q.y, "qz": q.z, "qw": q.w})
        elif topic in (ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION):
            cam = "left" if topic == ch.LEFT_CALIBRATION else "right"
            calib.append({"run_id": rid, "camera": cam, "t_ns": msg.log_time_ns - t0, "frame_id": data.frame_id,
                          "width_px": int(data.width), "height_px": int(data.height),
                          "distortion_model": data.distortion_model, "D": list(data.D), "K_px": list(data.K),
                          "R": list(data.R), "P_px": list(data.P)})

    # frames: times only (pixels are read by iter_frames)
    img_topics = [c.topic for c in info.channels if c.topic in skip]
    if img_topics:
        for msg in iter_decoded(path, img_topics, log_time_order=False, salvage=not info.complete):
            cam = "left" if msg.topic == ch.LEFT_IMAGE else "right"
            frame_times[cam].append(msg.log_time_ns - t0)

    # episodes
    eps: dict[int, dict[str, Any]] = {}
    for m in markers:
        e = eps.setdefault(int(m["episode"]), {})
        if m["kind"] == ch.EPISODE_MARKER_START:
            e.update(start=m["t_ns"] - t0, seed=m["seed"], x0=[m[c] for c in ("x_m", "y_m", "z_m")],
                     v0=[m[c] for c in ("vx_mps", "vy_mps", "vz_mps")])
        elif m["kind"] == ch.EPISODE_MARKER_END:
            e.update(end=m["t_ns"] - t0, outcome=int(m["outcome"]), ttr=m["time_to_rest_s"])
    t_end = int(info.end_time_ns or t0) - t0
    spans = [(ep, e.get("start", 0), e.get("end", t_end)) for ep, e in sorted(eps.items())]

    out: dict[str, pd.DataFrame] = {}
    out["observer"] = _concat("observer", states["observer"])
    out["truth"] = _concat("truth", states["truth"])
    out["modes"] = _concat("modes", modes)
    out["joints"] = _concat("joints", joints)
    out["blobs"] = _concat("blobs", blobs)
    out["impacts"] = pd.DataFrame(impacts, columns=list(tb.columns("impacts"))) if impacts else empty_table("impacts")
    out["truth_impacts"] = (pd.DataFrame(timpacts, columns=list(tb.columns("truth_impacts")))
                            if timpacts else empty_table("truth_impacts"))
    out["pokes"] = pd.DataFrame(pokes, columns=list(tb.columns("pokes"))) if pokes else empty_table("pokes")
    if paddle:
        p = pd.DataFrame(paddle)
        p["episode"] = _episode_of(p["t_ns"].to_numpy(), spans)
        out["paddle"] = p[list(tb.columns("paddle"))]
    else:
        out["paddle"] = empty_table("paddle")
    out["calibrations"] = (pd.DataFrame(calib, columns=list(tb.columns("calibrations")))
                           if calib else empty_table("calibrations"))
    for name in ("observer", "truth", "modes", "joints", "blobs", "impacts", "truth_impacts", "pokes", "paddle"):
        out[name] = out[name].sort_values(["episode", "t_ns"], kind="stable").reset_index(drop=True)

    def count(df: pd.DataFrame, ep: int) -> int:
        return int((df["episode"] == ep).sum()) if len(df) else 0

    rows = []
    for ep, e in sorted(eps.items()):
        code = e.get("outcome", 0)
        start, end = e.get("start"), e.get("end")
        md = out["modes"]
        n_sw = int(md.loc[md["episode"] == ep, "switched"].sum()) if len(md) else 0
        fl = np.asarray(frame_times["left"])
        fr = np.asarray(frame_times["right"])
        a, b = (start if start is not None else 0), (end if end is not None else t_end)
        rows.append({
            "run_id": rid, "episode": ep, "seed": e.get("seed"), "start_t_ns": start, "end_t_ns": end,
            "duration_s": (b - a) / 1e9, "outcome": ch.OUTCOME_NAMES[code] if code < len(ch.OUTCOME_NAMES) else
            f"unknown({code})", "outcome_code": code, "time_to_rest_s": e.get("ttr", math.nan),
            "complete": start is not None and end is not None,
            "x0_m": e.get("x0", [math.nan] * 3)[0], "y0_m": e.get("x0", [math.nan] * 3)[1],
            "z0_m": e.get("x0", [math.nan] * 3)[2], "vx0_mps": e.get("v0", [math.nan] * 3)[0],
            "vy0_mps": e.get("v0", [math.nan] * 3)[1], "vz0_mps": e.get("v0", [math.nan] * 3)[2],
            "n_observer": count(out["observer"], ep), "n_modes": count(out["modes"], ep), "n_switches": n_sw,
            "n_joints": count(out["joints"], ep), "n_mic_impacts": count(out["impacts"], ep),
            "n_truth_impacts": count(out["truth_impacts"], ep), "n_pokes": count(out["pokes"], ep),
            "n_frames_left": int(((fl >= a) & (fl <= b)).sum()), "n_frames_right": int(((fr >= a) & (fr <= b)).sum()),
        })
    out["episodes"] = pd.DataFrame(rows, columns=list(tb.columns("episodes"))) if rows else empty_table("episodes")

    calib_md = info.metadata.get(ch.METADATA_CALIBRATION, {})
    run = {
        "run_id": rid, "path": path, "size_bytes": info.size_bytes, "sha256": sha,
        "status": "ingested" if info.complete else "partial", "complete": info.complete,
        "source": run_md.get("source", ""), "seed": run_md.get("seed", ""),
        "software_version": run_md.get("software_version", ""), "schema_version": run_md.get("schema_version", ""),
        "frame_encoding": run_md.get("frame_encoding", ""), "thresholds_sha256": run_md.get("thresholds_sha256", ""),
        "config_json": run_md.get("config_json", ""), "thresholds_json": run_md.get("thresholds_json", ""),
        "created_by": run_md.get("created_by", ""), "calibration_json": calib_md.get("stereo_json", ""),
        "metadata_json": json.dumps(info.metadata, sort_keys=True), "start_log_time_ns": t0,
        "duration_s": info.duration_s, "n_episodes": len(eps), "n_messages": info.message_count,
    }
    out["runs"] = pd.DataFrame([run], columns=list(tb.columns("runs")))
    return out


def concat_tables(parts: list[dict[str, pd.DataFrame]]) -> dict[str, pd.DataFrame]:
    """Union of several recordings' tables (``recording_tables`` outputs)."""
    names = sorted({k for p in parts for k in p})
    return {n: _concat(n, [p[n] for p in parts if n in p]) for n in names}


class Frame(NamedTuple):
    camera: str
    t_ns: int  # ns since the recording start
    media_type: str  # "image/jpeg", "image/png" or "raw"
    data: bytes  # encoded bytes, or the raw pixel rows
    width: int
    height: int
    encoding: str  # raw: foxglove encoding ("mono8", "rgb8", ...); else the format


def iter_frames(path: str | os.PathLike, cameras: tuple[str, ...] = ch.CAMERAS, *,
                start_log_time_ns: int = 0, t_range_ns: tuple[int, int] | None = None) -> Iterator[Frame]:
    """The camera frames of a recording in log-time order (encoded bytes as stored)."""
    topics = [ch.image_topic(c) for c in cameras]
    for msg in iter_decoded(path, topics, log_time_order=True):
        t = msg.log_time_ns - start_log_time_ns
        if t_range_ns is not None and not (t_range_ns[0] <= t <= t_range_ns[1]):
            continue
        cam = "left" if msg.topic == ch.LEFT_IMAGE else "right"
        m = msg.data
        if hasattr(m, "format"):  # CompressedImage
            fmt = m.format.lower()
            media = "image/png" if "png" in fmt else "image/jpeg"
            yield Frame(cam, t, media, bytes(m.data), 0, 0, fmt)
        else:
            yield Frame(cam, t, "raw", bytes(m.data), int(m.width), int(m.height), m.encoding)


__all__ = ["Frame", "concat_tables", "empty_table", "file_sha256", "iter_frames", "recording_tables"]
