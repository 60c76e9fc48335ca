"""A Rerun recording (.rrd) of one run, for frame-by-frame auditing (``dpp view``).

``load_run_from_source`` / ``load_run_from_file`` gather the tables of one run, from the
dataset (with the derived tables ``states``, ``relabel``, ``impacts_reestimated`` when
present) or from an MCAP file read through a temporary dataset (frames are always read
through a dataset's frame index: one CRC-checked chunk at a time); ``export_rrd(run,
out)`` writes them with ``send_columns`` (bulk, one call per entity and component set) on
one timeline ``t`` (seconds since the recording start; reports/rerun_log.py logs each
group of entities):

  /world                       3-D scene, z up (metres)
  /world/ball/online           online observer estimate (valid samples)
  /world/ball/reestimated      offline re-estimated states (dpp estimate), if any
  /world/ball/truth            simulator truth (sim runs)
  /world/goal                  the goal point
  /world/paddle                blade pose (Transform3D from the measured joints via
                               pipeline.robot.blade_quaternion); /blade and /arm are the
                               blade rectangle and the arm in the paddle frame
  /world/impacts/{truth,reestimated}  impact positions at their times
  /world/cameras/{left,right}  camera pose and pinhole; .../image the frames (EncodedImage
                               for JPEG/PNG, Image for raw), .../blobs the online blob centroids
  /plots/mode/{online,relabelled}, /plots/height/*, /plots/eta|phi|kappa/* (with the
  thresholds in force), /plots/impacts/mic  time series
  /events                      switches (with the features that decided them), episode
                               starts and ends, spurious switches

The default blueprint is laid out for auditing a switch: the 3-D view with a 0.5 s trail,
both cameras, and the mode above the three features with their thresholds, all on one
time cursor, and the time selection set around the switch of interest (the first
spurious switch if the relabel table exists, else the first switch).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ingest import atomic
from ingest.recording.channels import CAMERAS
from pipeline.errors import ConfigError, DppError

from . import tables as T
from .rerun_log import (TIMELINE, Sender, log_balls, log_cameras, log_events, log_frames, log_impacts, log_modes,
                        log_paddle, log_scene, mode_name)

_NEEDED = ("episodes", "observer", "truth", "states", "modes", "relabel", "impacts", "truth_impacts",
           "impacts_reestimated", "joints", "blobs", "calibrations")


class ViewError(DppError):
    """The run cannot be exported."""


@dataclasses.dataclass
class RunData:
    run: dict[str, Any]
    tables: dict[str, pd.DataFrame]
    recording_path: str  # the MCAP file (as the runs table names it)
    dataset: Any = None  # the ingest.dataset.Dataset whose frame index reads the frames (None: no frames)
    problems: list[str] = dataclasses.field(default_factory=list)  # one line per salvaged/refused input
    owner: Any = None  # keeps a temporary dataset (reports.source.RecordingsSource) alive

    def t(self, name: str) -> pd.DataFrame | None:
        df = self.tables.get(name)
        return df if df is not None and len(df) else None


@dataclasses.dataclass
class ExportResult:
    path: str
    run_id: str
    episodes: list[int]
    rows: dict[str, int]  # entity path -> rows sent
    frames: dict[str, int]
    seconds: float
    size_bytes: int
    focus: tuple[float, float] | None
    focus_reason: str
    notes: list[str] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------------------
# loading


def load_run_from_source(source, run: str) -> RunData:
    """One run (run_id or a unique prefix of it) of a Source (dataset or recordings)."""
    runs = source.table("runs")
    hits = runs[runs["run_id"].astype(str).str.startswith(run)]
    if len(hits) != 1:
        known = ", ".join(runs["run_id"].astype(str).head(10))
        raise ConfigError(f"run {run!r}: {'no' if not len(hits) else 'more than one'} run id starts with it "
                          f"(runs: {known}{' ...' if len(runs) > 10 else ''})")
    row = hits.iloc[0].to_dict()
    rid = str(row["run_id"])
    tabs = {}
    for name in _NEEDED:
        if source.has(name):
            tabs[name] = source.table(name, runs=[rid])
    return RunData(row, tabs, str(row.get("path", "")), dataset=getattr(source, "ds", None),
                   problems=list(getattr(source, "problems", ())))


def load_run_from_file(path: str, dataset=None) -> RunData:
    """A run straight from its MCAP file, read through a temporary dataset made by ingest's
    own code (``reports.source.RecordingsSource``: a damaged file is salvaged or refused as
    ``dpp ingest`` does it, raising RecordingError); with ``dataset`` (a Source), the
    derived tables of the same recording (matched by content hash) are added."""
    from .source import RecordingsSource

    src = RecordingsSource([os.fspath(path)], label=os.path.basename(os.fspath(path)), path=os.fspath(path))
    data = load_run_from_source(src, src.ds.run_ids[0])
    data.owner = src
    row = data.run
    if dataset is not None:
        rid = str(row["run_id"])
        runs = dataset.table("runs")
        if runs is not None and rid in set(runs["run_id"].astype(str)):
            for name in ("states", "relabel", "impacts_reestimated"):
                if dataset.has(name):
                    data.tables[name] = dataset.table(name, runs=[rid])
    return data


# --------------------------------------------------------------------------------------
# export helpers


def _robot(config_json: str):
    from pipeline.params import Deployment, Robot

    try:
        doc = json.loads(config_json or "{}")
    except ValueError:
        doc = {}
    try:
        rob = Robot(**{k: float(v) for k, v in (doc.get("robot") or {}).items() if k in Robot._fields})
        dep = Deployment(**{k: float(v) for k, v in (doc.get("deployment") or {}).items() if k in Deployment._fields})
    except (TypeError, ValueError):
        rob, dep = Robot(), Deployment()
    return rob, dep


def _stereo(calibration_json: str):
    try:
        c = json.loads(calibration_json or "")
        return {name: (np.asarray(c["K"][i], float), np.asarray(c["R"][i], float), np.asarray(c["t"][i], float),
                       int(c["width"]), int(c["height"])) for i, name in enumerate(c["names"])}
    except (ValueError, KeyError, TypeError, IndexError):
        return {}


def _episode_filter(df: pd.DataFrame | None, episodes: Sequence[int] | None) -> pd.DataFrame | None:
    if df is None or episodes is None or "episode" not in df:
        return df
    out = df[df["episode"].isin(list(episodes))]
    return out if len(out) else None


def _audit(data: RunData, episodes: Sequence[int] | None) -> T.RelabelAudit | None:
    rel = _episode_filter(data.t("relabel"), episodes)
    if rel is None:
        return None
    try:
        return T.relabel_audit(rel)
    except KeyError:
        return None


def _focus(data: RunData, episodes: Sequence[int] | None, audit: T.RelabelAudit | None
           ) -> tuple[tuple[float, float] | None, str]:
    if audit is not None and len(audit.spurious_at):
        r = audit.spurious_at.iloc[0]
        c = float(r["t_ns"]) / 1e9
        return (c - 1.0, c + 1.0), (f"first spurious switch, {mode_name(int(r['from_mode']))} -> "
                                    f"{mode_name(int(r['to_mode']))} at t = {c:.3f} s (episode {int(r['episode'])})")
    md = _episode_filter(data.t("modes"), episodes)
    if md is not None:
        sw = md[md["switched"].astype(bool)] if "switched" in md else md.iloc[0:0]
        if len(sw):
            c = float(sw["t_ns"].iloc[0]) / 1e9
            return (c - 1.0, c + 1.0), f"first switch at t = {c:.3f} s (episode {int(sw['episode'].iloc[0])})"
    return None, "no switch"


def _blueprint(focus: tuple[float, float] | None, cameras: list[str], have_relabel: bool):
    import rerun.blueprint as rrb

    trail = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-0.5),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    scene = rrb.Spatial3DView(origin="/world", name="scene (0.5 s trail)", time_ranges=trail)
    cams = [rrb.Spatial2DView(origin=f"/world/cameras/{c}", name=f"camera {c}") for c in cameras]
    series = [
        rrb.TimeSeriesView(origin="/plots/mode", name="mode (0 juggle, 1 catch, 2 palm, 3 hold)"
                           + (": online vs relabelled" if have_relabel else "")),
        rrb.TimeSeriesView(origin="/plots/height", name="ball height z (m)"),
        rrb.TimeSeriesView(origin="/plots/eta", name="eta (J/kg) with K1, K4"),
        rrb.TimeSeriesView(origin="/plots/phi", name="phi (m) with K2"),
        rrb.TimeSeriesView(origin="/plots/kappa", name="kappa (m/s) with K3"),
    ]
    left = rrb.Vertical(scene, rrb.TextLogView(origin="/events", name="events"), row_shares=[3, 1])
    right_parts = ([rrb.Horizontal(*cams)] if cams else []) + series
    right = rrb.Vertical(*right_parts, row_shares=([2] if cams else []) + [1.2, 1, 1, 1, 1])
    panel = rrb.TimePanel(timeline=TIMELINE)
    if focus is not None:
        from rerun.encodings import AbsoluteTimeRange

        panel = rrb.TimePanel(timeline=TIMELINE, time_selection=AbsoluteTimeRange(
            min=int(max(focus[0], 0.0) * 1e9), max=int(focus[1] * 1e9)))
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[2, 3]), panel, collapse_panels=False)


def export_rrd(data: RunData, out: str | os.PathLike, *, episodes: Sequence[int] | None = None, frames: bool = True,
               spawn: bool = False, application_id: str = "dpp") -> ExportResult:
    """Write the run as an .rrd (module docstring); ``episodes`` restricts to those episodes."""
    import rerun as rr

    t_start = time.perf_counter()
    out = os.fspath(out)
    if not out.endswith(".rrd"):
        raise ConfigError(f"--out {out}: expected a file name ending in .rrd")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise ConfigError(f"--out {out}: the folder {parent} does not exist")
    rid = str(data.run["run_id"])
    eps_df = data.t("episodes")
    all_eps = sorted(int(e) for e in eps_df["episode"]) if eps_df is not None else []
    if episodes is not None:
        bad = [e for e in episodes if e not in all_eps]
        if bad:
            raise ConfigError(f"--episodes {', '.join(map(str, bad))}: run {rid} has episodes "
                              f"{', '.join(map(str, all_eps)) or 'none'}")
    chosen = list(episodes) if episodes is not None else all_eps
    tab = {k: _episode_filter(data.t(k), episodes) for k in _NEEDED}
    rob, dep = _robot(str(data.run.get("config_json", "")))
    stereo = _stereo(str(data.run.get("calibration_json", "")))

    # chunks cut only where this code cuts them (every send_columns, and one flush at the end), never by the
    # batcher's clock (its default flushes every 200 ms): else a slow export splits an entity's logged rows
    # into other chunks and the same run gives another content digest (rrd_content_digest hashes chunks)
    rec = rr.RecordingStream(application_id, recording_id=f"dpp-{rid}", batcher_config=rr.ChunkBatcherConfig.NEVER())
    audit = _audit(data, episodes)
    focus, why = _focus(data, episodes, audit)
    cams_present = [c for c in CAMERAS if c in stereo]
    bp = _blueprint(focus, cams_present, tab["relabel"] is not None)
    with atomic.replacing(out, same=same_recording) as tmp:
        rec.save(tmp, default_blueprint=bp)
        try:
            rows, nframes, notes = _write(rec, data, tab, eps_df, chosen, episodes, frames, rob, dep, stereo,
                                          cams_present, audit)
            rec.flush()
        finally:
            rec.disconnect()
    if spawn:
        import subprocess
        import sys

        exe = os.path.join(os.path.dirname(sys.executable), "rerun")
        subprocess.Popen([exe if os.path.exists(exe) else "rerun", out], start_new_session=True)
    return ExportResult(out, rid, chosen, rows, {k: v for k, v in nframes.items() if v}, time.perf_counter() - t_start,
                        os.path.getsize(out), focus, why, notes)


def rrd_content_digest(path: str | os.PathLike) -> str:
    """The content of a Rerun recording: its chunks (entity, static or not, every column)
    and its blueprints' count, without the row ids and the recording's start time, which
    are the wall clock's. Two exports of the same run and options have the same digest."""
    import hashlib

    import pyarrow as pa
    from rerun.chunk import RrdReader

    h = hashlib.sha256()
    reader = RrdReader(os.fspath(path))
    for chunk in reader.store().stream():
        batch = chunk.to_record_batch()
        keep = [i for i, n in enumerate(batch.schema.names)
                if n != "rerun.controls.RowId" and not n.startswith("RecordingInfo:start_time")]
        plain = pa.RecordBatch.from_arrays([batch.column(i) for i in keep], names=[batch.schema.names[i] for i in keep])
        h.update(chunk.entity_path.encode() + (b"S" if chunk.is_static else b"T"))
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, plain.schema) as w:
            w.write_batch(plain)
        h.update(sink.getvalue().to_pybytes())
    h.update(str(len(reader.blueprints())).encode())
    return h.hexdigest()


def same_recording(old: str, new: str) -> bool:
    """Whether two .rrd files hold the same content (``rrd_content_digest``); a file that
    cannot be read as a recording is not the same."""
    try:
        return rrd_content_digest(old) == rrd_content_digest(new)
    except Exception:  # a damaged or foreign file at the output path: replace it
        return False


def _write(rec, data: RunData, tab: dict, eps_df, chosen: list[int], episodes, frames: bool, rob, dep, stereo,
           cams_present: list[str], audit) -> tuple[dict[str, int], dict[str, int], list[str]]:
    """Log everything of the run into ``rec`` (see the module docstring, and reports/rerun_log.py
    for each group); (rows per entity, frames per camera, notes)."""
    send = Sender(rec)
    log_scene(rec, data.run, rob, dep)
    log_balls(send, tab)
    log_paddle(send, tab["joints"])
    log_modes(send, tab["modes"], tab["relabel"])
    log_impacts(send, tab)
    log_events(send, tab["modes"], eps_df, chosen, audit)
    log_cameras(send, tab["blobs"], stereo, cams_present)
    nframes = {c: 0 for c in CAMERAS}
    notes: list[str] = []
    if frames and data.dataset is not None:
        span = None
        if episodes is not None and eps_df is not None:
            sel = eps_df[eps_df["episode"].isin(chosen)]
            span = (int(sel["start_t_ns"].min()), int(sel["end_t_ns"].max()) + 1)
        nframes, notes = log_frames(send, data.dataset, str(data.run["run_id"]), cams_present, span)
    elif frames:
        notes.append(f"no frames: no dataset indexes the frames of the recording {data.recording_path or '(unknown)'}")
    return send.rows, nframes, notes


__all__ = ["ExportResult", "RunData", "ViewError", "export_rrd", "load_run_from_file", "load_run_from_source"]
