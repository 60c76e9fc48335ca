"""What a ROS 2 bag's pass read (``BagContent``) -> the dataset tables of the run.

``write_tables`` sorts each topic's rows by time (a bag's messages are in arrival order),
takes ``t0`` (the earliest time of the file), finds the episodes (``find_episodes``: from
a marker topic, the gaps of one topic, or a table of times in the map), gives each row
the episode whose [start, end] holds its time (-1 outside every episode), builds the
stereo calibration (``ingest.ros2.calibration.stereo``), and writes
every table through ``ingest.rows.TableFiles``, with the columns and units a dpp
recording's tables have. Any disagreement with the map raises ``MapError``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any, Callable

import numpy as np

from ingest import places
from ingest.extraction import Extraction
from ingest.recording import channels as ch
from ingest.ros2.topicmap import TopicMap
from ingest.ros2.bag import BagContent, MapError
from ingest.ros2.calibration import stereo
from ingest.rows import TableFiles
from ingest.tally import COUNT_COLUMNS, EpisodeMarks, episodes_table
from pipeline.columns import STATE_COLUMNS, VARIANCE_COLUMNS

WORLD = ch.PADDLE_PARENT_FRAME  # "world": the parent frame of the camera_transforms rows
_STATE, _VAR = STATE_COLUMNS, VARIANCE_COLUMNS
_BLOB = ("u_px", "v_px", "mass", "found", "window_u_px", "window_v_px", "window_half_px")


def custom_data(metadata: dict[str, dict[str, str]]) -> dict[str, str]:
    """The bag's rosbag2 custom_data (metadata.yaml), {} when it has none."""
    meta = metadata.get("rosbag2", {}).get("serialized_metadata")
    if not meta:
        return {}
    try:
        from ruamel.yaml import YAML

        doc = YAML(typ="safe").load(meta) or {}
        doc = doc.get("rosbag2_bagfile_information", doc)  # metadata.yaml nests it; the MCAP record not
        cd = doc.get("custom_data") or {}
        return {str(k): str(v) for k, v in cd.items()}
    except Exception:
        return {}


def _gap_episodes(bag: BagContent, m: TopicMap) -> list[EpisodeMarks]:
    """Episodes from the gaps (longer than map gap_s) of the topic ``episodes.gaps_on``."""
    role_key = m.roles.get(m.gaps_on, (("", ""),))[0][0]
    role = role_key.split(":")[0]
    if role == "image":
        t = np.array(sorted(r[1] for r in bag.frames if r[0] == role_key.split(":")[1]), np.int64)
    else:
        t = np.array(sorted(r[0] if role not in ("info", "blobs") else r[1] for r in bag.rows.get(role, [])),
                     np.int64)
    out: list[EpisodeMarks] = []
    if t.size:
        cut = np.flatnonzero(np.diff(t) > int(round(m.gap_s * 1e9))) + 1
        bounds = [0, *cut.tolist(), t.size]
        for a, b in zip(bounds[:-1], bounds[1:]):
            start, end = int(t[a]), int(t[b - 1])
            if (end - start) / 1e9 >= m.min_duration_s:
                out.append(EpisodeMarks(len(out), start, end, seed=0))
    return out


def find_episodes(bag: BagContent, m: TopicMap, t0: int, warnings: list[str]) -> list[EpisodeMarks]:
    """The bag's episodes in time order (times as read); raises MapError when they overlap."""
    out: list[EpisodeMarks] = []
    if m.episodes_source == "topic":
        table: dict[int, EpisodeMarks] = {}
        for r in bag.rows.get("episodes", []):
            t, n, kind, outcome, ttr, seed = r[:6]
            e = table.setdefault(n, EpisodeMarks(n, seed=0))
            if kind == ch.EPISODE_MARKER_START:
                e.start, e.seed, e.init = t, seed, tuple(r[6:12])
            elif kind == ch.EPISODE_MARKER_END:
                e.end, e.outcome, e.ttr = t, outcome, ttr
        for n, e in sorted(table.items()):
            if e.start is None:
                warnings.append(f"{m.episodes_topic}: episode {n} has an end marker and no start marker (dropped)")
                continue
            out.append(e)
    elif m.episodes_source == "times":
        for i, (a, b) in enumerate(m.episode_times):
            out.append(EpisodeMarks(i, t0 + int(round(a * 1e9)), t0 + int(round(b * 1e9)), seed=0))
    else:
        out = _gap_episodes(bag, m)
    out.sort(key=lambda e: e.start)
    for a, b in zip(out[:-1], out[1:]):
        if a.end is None or a.end >= b.start:
            raise MapError(f"episodes overlap: episode {a.number} ends at "
                           f"{'-' if a.end is None else a.end - t0} ns after episode {b.number} starts "
                           f"at {b.start - t0} ns (map key episodes.{m.episodes_source})")
    return out


def _interpolated_refs(t: np.ndarray, ref_rows: list | None) -> np.ndarray:
    """(n, 6) joint references at times ``t``: the reference at the same time, else
    linearly interpolated between the neighbouring ones, NaN outside them."""
    ref = np.full((len(t), 6), np.nan)
    if ref_rows:
        rt = np.array([r[0] for r in ref_rows], np.int64)
        ra = np.array([r[1:] for r in ref_rows], np.float64)
        order = np.argsort(rt, kind="stable")
        rt, ra = rt[order], ra[order]
        k = np.searchsorted(rt, t)
        exact = (k < len(rt)) & (rt[np.minimum(k, len(rt) - 1)] == t)
        ref[exact] = ra[k[exact]]
        inside = ~exact & (t >= rt[0]) & (t <= rt[-1])
        if inside.any():  # linear interpolation between the neighbouring references
            tf = (t[inside] - rt[0]).astype(np.float64)
            rtf = (rt - rt[0]).astype(np.float64)
            for j in range(6):
                ref[inside, j] = np.interp(tf, rtf, ra[:, j])
    return ref


class _Writer:
    """Writes the tables of one bag: rows -> columns with episodes and t_ns from t0."""

    def __init__(self, files: TableFiles, run_id: str, t0: int, episodes: list[EpisodeMarks]) -> None:
        self.files, self.run_id, self.t0 = files, run_id, t0
        self.starts = np.array([e.start for e in episodes], np.int64)
        self.ends = np.array([e.end if e.end is not None else np.iinfo(np.int64).max for e in episodes], np.int64)
        self.numbers = np.array([e.number for e in episodes], np.int64)
        self.counts: dict[str, np.ndarray] = {}  # episodes counter column -> episode of each counted row

    def ep_of(self, t: np.ndarray) -> np.ndarray:
        if not len(self.starts):
            return np.full(t.size, -1, np.int64)
        i = np.searchsorted(self.starts, t, side="right") - 1
        ok = (i >= 0) & (t <= self.ends[np.clip(i, 0, None)])
        return np.where(ok, self.numbers[np.clip(i, 0, None)], -1)

    def write(self, name: str, cols: dict[str, Any]) -> None:
        self.files.write_columns(name, cols, self.run_id)

    def timed(self, name: str, rows: list, columns: tuple, count: str | None = None,
              convert: dict[str, Callable] | None = None, t_at: int = 0) -> None:
        """A table whose rows are (t, value of each of ``columns``...) (``t_at``: index of
        t; a camera first when 1), counted per episode in ``count``."""
        t = np.array([r[t_at] for r in rows], np.int64)
        ep = self.ep_of(t)
        if count:
            self.counts[count] = ep
        cols: dict[str, Any] = {"episode": ep, "t_ns": t - self.t0}
        if t_at:
            cols["camera"] = [r[0] for r in rows]
        for j, c in enumerate(columns):
            values = [r[t_at + 1 + j] for r in rows]
            cols[c] = (convert or {}).get(c, lambda v: v)(values)
        self.write(name, cols)


def _ball_states(w: _Writer, rows: list, name: str, count: str) -> None:
    a = np.array([r[:13] for r in rows], np.float64)
    t = np.array([r[0] for r in rows], np.int64) - w.t0
    var = a[:, 7:13].astype(np.float32)
    ep = w.ep_of(t + w.t0)
    w.counts[count] = ep
    cols = {"episode": ep, "t_ns": t, **{c: a[:, 1 + j] for j, c in enumerate(_STATE)},
            "valid": np.array([r[13] for r in rows], bool), "contact": np.array([r[14] for r in rows], bool),
            "finite": np.isfinite(a[:, 1:7]).all(axis=1) & np.isfinite(var).all(axis=1)}
    for j, c in enumerate(_VAR):
        cols[c] = var[:, j]
    w.write(name, cols)


def _joints(w: _Writer, rows: list, ref_rows: list | None) -> None:
    a = np.array([r[1:] for r in rows], np.float64)
    t = np.array([r[0] for r in rows], np.int64)
    ref = _interpolated_refs(t, ref_rows)
    ep = w.ep_of(t)
    w.counts["n_joints"] = ep
    cols = {"episode": ep, "t_ns": t - w.t0}
    for j, joint in enumerate(("phi", "theta", "psi")):
        cols[f"{joint}_rad"] = a[:, j]
        cols[f"{joint}_radps"] = a[:, 3 + j]
        cols[f"{joint}_ref_rad"] = ref[:, j]
        cols[f"{joint}_ref_radps"] = ref[:, 3 + j]
    w.write("joints", cols)


def _frames(w: _Writer, frames: list) -> None:
    cams = [r[0] for r in frames]
    t = np.array([r[1] for r in frames], np.int64)
    index = np.zeros(len(cams), np.int64)
    seen = {"left": 0, "right": 0}
    for i, c in enumerate(cams):
        index[i] = seen[c]
        seen[c] += 1
    ep = w.ep_of(t)
    camarr = np.array(cams)
    w.counts["n_frames_left"] = ep[camarr == "left"]
    w.counts["n_frames_right"] = ep[camarr == "right"]
    w.write("frames", {"episode": ep, "camera": cams, "t_ns": t - w.t0, "frame_index": index,
                       "encoding": [r[5] for r in frames], "chunk_offset": [r[2] for r in frames],
                       "message_offset": [r[3] for r in frames], "size_bytes": [r[4] for r in frames]})


def _calibrations(w: _Writer, cal: list, stereo_json: str) -> None:
    if cal:
        w.write("calibrations", {"camera": [r[0] for r in cal], "t_ns": [r[1] - w.t0 for r in cal],
                                 "frame_id": [r[2] for r in cal], "width_px": [r[3] for r in cal],
                                 "height_px": [r[4] for r in cal], "distortion_model": [r[5] for r in cal],
                                 "D": [r[6] for r in cal], "K_px": [r[7] for r in cal], "R": [r[8] for r in cal],
                                 "P_px": [r[9] for r in cal]})
    if stereo_json:  # the static camera poses (world -> camera_<c>), as a dpp recording holds them at its start
        from pipeline.camera import StereoCalibration

        sc = StereoCalibration.from_dict(json.loads(stereo_json))
        poses = [sc.camera_pose(i) for i in range(2)]
        w.write("camera_transforms", {
            "camera": list(sc.names), "t_ns": [0, 0], "parent_frame_id": [WORLD, WORLD],
            "child_frame_id": [ch.camera_frame_id(n) for n in sc.names],
            **{c: [float(p[0][j]) for p in poses] for j, c in enumerate(("tx_m", "ty_m", "tz_m"))},
            **{c: [float(p[1][j]) for p in poses] for j, c in enumerate(("qx", "qy", "qz", "qw"))}})


def _sample_tables(w: _Writer, bag: BagContent) -> None:
    """Every table of the samples (states, modes, inputs, blobs, joints, impacts, pokes,
    paddle, frames), in the dataset's order of writing."""
    rows = bag.rows
    for role, name, count in (("estimate", "observer", "n_observer"), ("truth_state", "truth", "n_truth")):
        if rows.get(role):
            _ball_states(w, rows[role], name, count)
    if rows.get("mode"):
        mode_rows = rows["mode"]
        w.timed("modes", mode_rows, ("mode", "eta_jpkg", "phi_m", "kappa_mps", "switched", "thresholds_version",
                                     "k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"), "n_modes",
                {"mode": lambda v: np.array(v, np.int64).astype(np.int8), "switched": lambda v: np.array(v, bool)})
        w.counts["n_switches"] = w.counts["n_modes"][np.array([r[5] for r in mode_rows], bool)]
    if rows.get("control_input"):
        r_ = rows["control_input"]
        w.timed("control_inputs", r_, ("estimate_t_ns", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "valid"),
                convert={"estimate_t_ns": lambda v: np.array(v, np.int64) - w.t0,
                         **{c: (lambda v: np.array(v, np.float64)) for c in _STATE}})
    if rows.get("blobs"):
        w.timed("blobs", rows["blobs"], _BLOB, t_at=1)
    if rows.get("joints"):
        _joints(w, rows["joints"], rows.get("joints_ref"))
    if rows.get("mic"):
        w.timed("impacts", rows["mic"], ("amplitude",), "n_mic_impacts")
    if rows.get("truth_impacts"):
        w.timed("truth_impacts", rows["truth_impacts"], ("impulse_mps", "x_m", "y_m", "z_m", "vn_rel_mps", "kind"),
                "n_truth_impacts", {"kind": lambda v: np.array(v, np.int8)})
    if rows.get("truth_pokes"):
        w.timed("pokes", rows["truth_pokes"], ("dvx_mps", "dvy_mps", "dvz_mps"), "n_pokes")
    if rows.get("paddle"):
        w.timed("paddle", rows["paddle"], ("tx_m", "ty_m", "tz_m", "qx", "qy", "qz", "qw"),
                convert={c: (lambda v: np.array(v, np.float64)) for c in ("tx_m", "ty_m", "tz_m", "qx", "qy", "qz",
                                                                          "qw")})
    if bag.frames:
        _frames(w, bag.frames)


def _episode_rows(w: _Writer, res: Extraction, m: TopicMap, episodes: list[EpisodeMarks]) -> None:
    if not episodes:
        res.rows["episodes"] = 0
        res.warnings.append(f"no episodes found (episodes.source = '{m.episodes_source}')")
        return
    t0 = w.t0
    rel = [dataclasses.replace(e, start=e.start - t0, end=None if e.end is None else e.end - t0) for e in episodes]
    counts = [{name: 0 if w.counts.get(name) is None else int(np.count_nonzero(w.counts[name] == e.number))
               for name, _slot in COUNT_COLUMNS} for e in episodes]
    w.files.write_whole("episodes", episodes_table(w.run_id, rel, counts))


def _runs_row(w: _Writer, bag: BagContent, res: Extraction, m: TopicMap, path: str, out_dir: str,
              custom: dict[str, str], run_meta: dict, stereo_json: str, n_episodes: int) -> None:
    source = run_meta.get("source", m.source) if m.from_bag else m.source
    config_json = run_meta.get("config_json", "") if m.from_bag and run_meta else m.config_json
    thresholds_json = run_meta.get("thresholds_json", "") if m.from_bag and run_meta else m.thresholds_json
    if m.from_bag and run_meta:
        config_json = config_json or m.config_json
        thresholds_json = thresholds_json or m.thresholds_json
    th_sha = hashlib.sha256(thresholds_json.encode("utf-8")).hexdigest() if thresholds_json else ""
    meta = {"ros2": {"profile": bag.profile or "", "library": bag.library, "map": m.path,
                     "map_sha256": m.sha256, "custom_data": custom}}
    enc = sorted({r[5] for r in bag.frames})
    duration_s = ((bag.log_max or 0) - (bag.log_min or 0)) / 1e9
    w.write("runs", {"path": [path], "rel_path": [places.relative_path(path, out_dir)], "size_bytes": [res.size_bytes],
                     "sha256": [res.sha256], "status": [res.status], "complete": [res.complete], "source": [source],
                     "seed": [run_meta.get("seed", m.seed) if m.from_bag else m.seed],
                     "software_version": [run_meta.get("software_version", "")],
                     "schema_version": [ch.SCHEMA_VERSION], "frame_encoding": [",".join(enc)],
                     "thresholds_sha256": [th_sha], "config_json": [config_json],
                     "thresholds_json": [thresholds_json],
                     "created_by": [f"ROS 2 bag ({bag.library}) via dpp ingest --map {os.path.basename(m.path)}"],
                     "calibration_json": [stereo_json], "metadata_json": [json.dumps(meta, sort_keys=True)],
                     "start_log_time_ns": [w.t0], "duration_s": [duration_s],
                     "n_episodes": [n_episodes], "n_messages": [res.messages_kept]})


def _start(bag: BagContent) -> int:
    """t0: the earliest time of the file (its first log time, or an earlier corrected stamp)."""
    times = [bag.log_min] if bag.log_min is not None else []
    for role, rows in bag.rows.items():
        if rows:
            times.append(min(r[1] if role == "blobs" else r[0] for r in rows))
    if bag.frames:
        times.append(min(r[1] for r in bag.frames))
    for rows in bag.calib.values():
        if rows:
            times.append(min(r[1] for r in rows))
    if not times:
        raise MapError("the bag holds no messages")
    return min(times)


def write_tables(bag: BagContent, m: TopicMap, res: Extraction, files: TableFiles, path: str, out_dir: str) -> None:
    """Write every table of the run (see the module docstring); fills ``res.rows``,
    ``res.files``, ``res.simulated_s`` and ``res.recording_schema_version``."""
    custom = custom_data(bag.metadata)
    run_meta = {}
    if m.from_bag:
        try:
            run_meta = json.loads(custom.get("dpp.run", "{}"))
        except ValueError:
            run_meta = {}
        if not run_meta:
            res.warnings.append("run.from_bag: the bag has no dpp.run custom data (not written by dpp export "
                                "ros2); source, configuration and thresholds come from the map")
    stereo_json = stereo(bag, m, custom, res.complete)
    # a bag's messages are in arrival (log time) order; the rows go in time order
    for role, rows in bag.rows.items():
        rows.sort(key=(lambda r: r[1]) if role == "blobs" else (lambda r: r[0]))
    bag.frames.sort(key=lambda r: r[1])
    t0 = _start(bag)
    episodes = find_episodes(bag, m, t0, res.warnings)
    w = _Writer(files, res.run_id, t0, episodes)
    _sample_tables(w, bag)
    _calibrations(w, [r for name in ("left", "right") for r in bag.calib[name]], stereo_json)
    _episode_rows(w, res, m, episodes)
    _runs_row(w, bag, res, m, path, out_dir, custom, run_meta, stereo_json, len(episodes))
    res.simulated_s = ((bag.log_max or 0) - (bag.log_min or 0)) / 1e9
    res.recording_schema_version = ch.SCHEMA_VERSION


__all__ = ["custom_data", "find_episodes", "write_tables"]
