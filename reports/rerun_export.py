"""A Rerun recording (.rrd) of one run, for frame-by-frame auditing (``dpp view``).

``load_run_from_source`` / ``load_run_from_file`` gather the tables of one run, from the
dataset (with the derived tables ``states``, ``relabel``, ``impacts_reestimated`` when
present) or from an MCAP file read through a temporary dataset (frames are always read
through a dataset's frame index: one CRC-checked chunk at a time); ``export_rrd(run,
out)`` writes them with ``send_columns`` (bulk, one call per entity and component set) on
one timeline ``t`` (seconds since the recording start):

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
from ingest.recording.channels import CAMERAS, MODE_NAMES
from pipeline.errors import ConfigError, DppError
from pipeline.support import supported_mask

from . import tables as T

TIMELINE = "t"
MODE_RGB = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (127, 127, 127))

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


def _secs(t_ns: np.ndarray) -> np.ndarray:
    return np.asarray(t_ns, np.int64) / 1e9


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


def _mode_name(m: int) -> str:
    return MODE_NAMES[m] if 0 <= m < len(MODE_NAMES) else str(m)


def _focus(data: RunData, episodes: Sequence[int] | None, audit: T.RelabelAudit | None
           ) -> tuple[tuple[float, float] | None, str]:
    if audit is not None and len(audit.spurious_at):
        r = audit.spurious_at.iloc[0]
        c = float(r["t_ns"]) / 1e9
        return (c - 1.0, c + 1.0), (f"first spurious switch, {_mode_name(int(r['from_mode']))} -> "
                                    f"{_mode_name(int(r['to_mode']))} at t = {c:.3f} s (episode {int(r['episode'])})")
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

    rec = rr.RecordingStream(application_id, recording_id=f"dpp-{rid}")
    audit = _audit(data, episodes)
    focus, why = _focus(data, episodes, audit)
    cams_present = [c for c in CAMERAS if c in stereo]
    bp = _blueprint(focus, cams_present, tab["relabel"] is not None)
    with atomic.replacing(out) as tmp:
        rec.save(tmp, default_blueprint=bp)
        try:
            rows, nframes, notes = _write(rec, data, tab, eps_df, chosen, episodes, frames, rob, dep, stereo,
                                          cams_present, audit, focus, why)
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


def _write(rec, data: RunData, tab: dict, eps_df, chosen: list[int], episodes, frames: bool, rob, dep, stereo,
           cams_present: list[str], audit, focus, why) -> tuple[dict[str, int], dict[str, int], list[str]]:
    """Log everything of the run into ``rec`` (see the module docstring)."""
    import rerun as rr

    notes: list[str] = []
    rows: dict[str, int] = {}

    styled: set[str] = set()

    def send(path: str, t_s: np.ndarray, columns) -> None:
        if len(t_s) == 0:
            return
        if path in styles and path not in styled:  # a series' name and colour, once it has data
            rec.log(path, styles[path], static=True)
            styled.add(path)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t_s, float))], columns=columns)
        rows[path] = rows.get(path, 0) + len(t_s)

    # static scene
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("/world/goal", rr.Points3D([[dep.goal_x_m, dep.goal_y_m, dep.goal_z_m]], radii=0.01,
                                       colors=[(44, 160, 44)], labels=["goal"]), static=True)
    s0, s1, hw = rob.blade_s_min_m, rob.blade_s_max_m, rob.blade_half_width_m
    rec.log("/world/paddle/blade", rr.Boxes3D(centers=[[(s0 + s1) / 2, 0.0, -0.004]],
                                              half_sizes=[[(s1 - s0) / 2, hw, 0.004]],
                                              colors=[(160, 160, 160)], fill_mode="solid"), static=True)
    rec.log("/world/paddle/outline", rr.LineStrips3D([[[s0, -hw, 0], [s1, -hw, 0], [s1, hw, 0], [s0, hw, 0],
                                                        [s0, -hw, 0]]], colors=[(60, 60, 60)], radii=0.002),
            static=True)
    rec.log("/world/paddle/arm", rr.LineStrips3D([[[0, 0, 0], [s0, 0, 0]]], colors=[(90, 90, 90)], radii=0.01),
            static=True)
    boxes = T.workspace_boxes(pd.DataFrame([{"run_id": data.run.get("run_id", ""),
                                             "config_json": data.run.get("config_json", "")}]))
    if len(boxes):  # the workspace's static obstacles (dpp.run's config_json)
        lo = boxes[["min_x_m", "min_y_m", "min_z_m"]].to_numpy(float)
        hi = boxes[["max_x_m", "max_y_m", "max_z_m"]].to_numpy(float)
        rec.log("/world/obstacles", rr.Boxes3D(centers=(lo + hi) / 2, half_sizes=(hi - lo) / 2,
                                               labels=list(boxes["obstacle"]), colors=[(140, 140, 155)] * len(boxes),
                                               fill_mode="solid"), static=True)
    rec.log("/world/paddle/normal", rr.Arrows3D(origins=[[(s0 + s1) / 2, 0, 0]], vectors=[[0, 0, 0.1]],
                                                colors=[(200, 60, 60)]), static=True)
    series = {"/plots/mode/online": ("online mode", (31, 119, 180)),
              "/plots/mode/relabelled": ("relabelled mode", (214, 39, 40)),
              "/plots/height/online": ("online observer", (31, 119, 180)),
              "/plots/height/truth": ("truth", (0, 0, 0)),
              "/plots/height/reestimated": ("re-estimated", (214, 39, 40)),
              "/plots/eta/online": ("eta online", (31, 119, 180)), "/plots/eta/K1": ("K1", (44, 160, 44)),
              "/plots/eta/K4": ("K4", (255, 127, 14)), "/plots/eta/relabelled": ("eta relabelled", (214, 39, 40)),
              "/plots/phi/online": ("phi online", (31, 119, 180)), "/plots/phi/K2": ("K2", (255, 127, 14)),
              "/plots/phi/relabelled": ("phi relabelled", (214, 39, 40)),
              "/plots/kappa/online": ("kappa online", (31, 119, 180)), "/plots/kappa/K3": ("K3", (255, 127, 14)),
              "/plots/kappa/relabelled": ("kappa relabelled", (214, 39, 40))}
    styles: dict[str, Any] = {p: rr.SeriesLines(names=n, colors=[c]) for p, (n, c) in series.items()}
    styles["/plots/impacts/mic"] = rr.SeriesPoints(names="microphone impact amplitude", colors=[(148, 103, 189)],
                                                   markers="up")
    styles["/plots/height/truth_impacts"] = rr.SeriesPoints(names="true impacts", colors=[(0, 0, 0)],
                                                            markers="cross")

    # ball states
    for name, key, color, radius in (("online", "observer", (31, 119, 180), 0.02),
                                     ("reestimated", "states", (214, 39, 40), 0.018),
                                     ("truth", "truth", (30, 30, 30), 0.012)):
        df = tab[key]
        if df is None:
            continue
        df = df.sort_values(["t_ns"], kind="stable")
        xyz = df[list(T.STATE)].to_numpy(float)
        ok = np.isfinite(xyz).all(axis=1)
        if "valid" in df:
            ok &= df["valid"].to_numpy(bool)
        if key == "states" and "support" in df:
            ok &= supported_mask(df)  # extrapolated states are not shown as the ball
        t = _secs(df["t_ns"].to_numpy())
        send(f"/world/ball/{name}", t[ok], rr.Points3D.columns(positions=xyz[ok], radii=np.full(int(ok.sum()), radius,
                                                                                              np.float32),
                                                           colors=np.tile(np.array(color, np.uint8), (int(ok.sum()), 1))))
        z = np.where(ok, df["z_m"].to_numpy(float), np.nan) if key == "states" else df["z_m"].to_numpy(float)
        send(f"/plots/height/{name}", t[np.isfinite(z)], rr.Scalars.columns(scalars=z[np.isfinite(z)]))

    # paddle pose from the measured joints
    jt = tab["joints"]
    if jt is not None:
        from pipeline.robot import blade_quaternions

        jt = jt.sort_values("t_ns", kind="stable")
        q = jt[["phi_rad", "theta_rad", "psi_rad"]].to_numpy(float)
        ok = np.isfinite(q).all(axis=1)
        quat = blade_quaternions(np.ascontiguousarray(q[ok]))
        t = _secs(jt["t_ns"].to_numpy())[ok]
        send("/world/paddle", t, rr.Transform3D.columns(translation=np.zeros((len(t), 3)), quaternion=quat))

    # modes and features
    md = tab["modes"]
    if md is not None:
        md = md.sort_values(["t_ns"], kind="stable")
        t = _secs(md["t_ns"].to_numpy())
        send("/plots/mode/online", t, rr.Scalars.columns(scalars=md["mode"].to_numpy(float)))
        for feat, col in (("eta", "eta_jpkg"), ("phi", "phi_m"), ("kappa", "kappa_mps")):
            v = md[col].to_numpy(float)
            ok = np.isfinite(v)
            send(f"/plots/{feat}/online", t[ok], rr.Scalars.columns(scalars=v[ok]))
        for feat, k, col in (("eta", "K1", "k1_jpkg"), ("eta", "K4", "k4_jpkg"), ("phi", "K2", "k2_m"),
                             ("kappa", "K3", "k3_mps")):
            if col in md:
                v = md[col].to_numpy(float)
                ok = np.isfinite(v)
                send(f"/plots/{feat}/{k}", t[ok], rr.Scalars.columns(scalars=v[ok]))
    rl = tab["relabel"]
    if rl is not None:
        rl = rl.sort_values(["t_ns"], kind="stable")
        col = T.pick(rl, T.RELABEL_COLS)
        t = _secs(rl["t_ns"].to_numpy())
        if col:
            m = rl[col].to_numpy(float)
            ok = m >= 0  # -1: no re-estimated state
            send("/plots/mode/relabelled", t[ok], rr.Scalars.columns(scalars=m[ok]))
        for feat, names in (("eta", ("eta_jpkg_relabelled", "eta_relabelled_jpkg", "eta_jpkg")),
                            ("phi", ("phi_m_relabelled", "phi_relabelled_m", "phi_m")),
                            ("kappa", ("kappa_mps_relabelled", "kappa_relabelled_mps", "kappa_mps"))):
            c = T.pick(rl, names)
            if c:
                v = rl[c].to_numpy(float)
                ok = np.isfinite(v)
                send(f"/plots/{feat}/relabelled", t[ok], rr.Scalars.columns(scalars=v[ok]))

    # impacts
    im = tab["impacts"]
    if im is not None:
        send("/plots/impacts/mic", _secs(im["t_ns"].to_numpy()),
             rr.Scalars.columns(scalars=im["amplitude"].to_numpy(float)))
    ti = tab["truth_impacts"]
    if ti is not None:
        ti = ti.sort_values("t_ns")
        t = _secs(ti["t_ns"].to_numpy())
        xyz = ti[list(T.STATE)].to_numpy(float)
        send("/world/impacts/truth", t, rr.Points3D.columns(positions=xyz, radii=np.full(len(t), 0.015, np.float32),
                                                            colors=np.tile(np.array([0, 0, 0], np.uint8), (len(t), 1))))
        send("/plots/height/truth_impacts", t, rr.Scalars.columns(scalars=xyz[:, 2]))
    ri = tab["impacts_reestimated"]
    if ri is not None and all(c in ri for c in T.STATE):
        ri = ri.sort_values("t_ns")
        xyz = ri[list(T.STATE)].to_numpy(float)
        ok = np.isfinite(xyz).all(axis=1)
        if "rejected" in ri:
            ok &= ~ri["rejected"].astype(bool).to_numpy()
        t = _secs(ri["t_ns"].to_numpy())[ok]
        send("/world/impacts/reestimated", t, rr.Points3D.columns(
            positions=xyz[ok], radii=np.full(len(t), 0.015, np.float32),
            colors=np.tile(np.array([214, 39, 40], np.uint8), (len(t), 1))))

    # events: switches, episode markers, spurious switches
    ev_t, ev_text, ev_level = [], [], []
    if md is not None and "switched" in md:
        mode = md["mode"].to_numpy(np.int64)
        epi = md["episode"].to_numpy()
        tt = md["t_ns"].to_numpy(np.int64)
        eta, phi, kap = (md[c].to_numpy(float) for c in ("eta_jpkg", "phi_m", "kappa_mps"))
        for i in range(1, len(mode)):
            if mode[i] != mode[i - 1] and epi[i] == epi[i - 1]:
                ev_t.append(tt[i] / 1e9)
                ev_text.append(f"episode {epi[i]}: switch {_mode_name(int(mode[i - 1]))}"
                               f" -> {_mode_name(int(mode[i]))} (eta {eta[i]:.3f} J/kg, "
                               f"phi {phi[i]:.3f} m, kappa {kap[i]:.3f} m/s)")
                ev_level.append("INFO")
    if eps_df is not None:
        for _, e in eps_df[eps_df["episode"].isin(chosen)].iterrows():
            if pd.notna(e["start_t_ns"]):
                ev_t.append(float(e["start_t_ns"]) / 1e9)
                ev_text.append(f"episode {int(e['episode'])} starts")
                ev_level.append("DEBUG")
            if pd.notna(e["end_t_ns"]):
                ttr = e["time_to_rest_s"]
                ev_t.append(float(e["end_t_ns"]) / 1e9)
                ev_text.append(f"episode {int(e['episode'])} ends: {e['outcome']}"
                               + (f" (time to rest {float(ttr):.2f} s)" if pd.notna(ttr) else ""))
                ev_level.append("INFO" if str(e["outcome"]) == "success" else "WARN")
    if audit is not None:
        for _, r in audit.spurious_at.iterrows():
            ev_t.append(float(r["t_ns"]) / 1e9)
            ev_text.append(f"episode {int(r['episode'])}: spurious switch {_mode_name(int(r['from_mode']))} -> "
                           f"{_mode_name(int(r['to_mode']))} (the re-estimated states do not support it)")
            ev_level.append("WARN")
    if ev_t:
        order = np.argsort(ev_t, kind="stable")
        send("/events", np.asarray(ev_t)[order], rr.TextLog.columns(text=[ev_text[i] for i in order],
                                                                     level=[ev_level[i] for i in order]))

    # cameras: pose, pinhole, blobs, frames
    for cam in cams_present:
        K, R, tvec, w, h = stereo[cam]
        rec.log(f"/world/cameras/{cam}", rr.Transform3D(translation=tvec, mat3x3=R,
                                                        relation=rr.TransformRelation.ChildFromParent), static=True)
        rec.log(f"/world/cameras/{cam}", rr.Pinhole(image_from_camera=K, resolution=[w, h],
                                                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3),
                static=True)
    bl = tab["blobs"]
    if bl is not None:
        for cam in cams_present:
            b = bl[(bl["camera"].astype(str) == cam) & bl["found"].astype(bool)].sort_values("t_ns")
            if len(b):
                uv = b[["u_px", "v_px"]].to_numpy(float)
                send(f"/world/cameras/{cam}/blobs", _secs(b["t_ns"].to_numpy()),
                     rr.Points2D.columns(positions=uv, radii=np.full(len(b), 3.0, np.float32),
                                         colors=np.tile(np.array([255, 215, 0], np.uint8), (len(b), 1))))
    nframes = {c: 0 for c in CAMERAS}
    if frames and data.dataset is not None:
        span = None
        if episodes is not None and eps_df is not None:
            sel = eps_df[eps_df["episode"].isin(chosen)]
            span = (int(sel["start_t_ns"].min()), int(sel["end_t_ns"].max()) + 1)
        buf: dict[str, dict[str, list]] = {c: {"t": [], "blob": [], "media": [], "fmt": []} for c in CAMERAS}

        def flush(cam: str) -> None:
            bb = buf[cam]
            if not bb["t"]:
                return
            enc = [i for i, m in enumerate(bb["media"]) if m != "raw"]
            raw = [i for i, m in enumerate(bb["media"]) if m == "raw"]
            path = f"/world/cameras/{cam}/image" if cam in cams_present else f"/cameras/{cam}/image"
            if enc:
                send(path, np.asarray(bb["t"])[enc], rr.EncodedImage.columns(
                    blob=[bb["blob"][i] for i in enc], media_type=[bb["media"][i] for i in enc]))
            if raw:
                send(path, np.asarray(bb["t"])[raw], rr.Image.columns(
                    buffer=[bb["blob"][i] for i in raw], format=[bb["fmt"][i] for i in raw]))
            nframes[cam] += len(bb["t"])
            for v in bb.values():
                v.clear()

        from ingest.dataset import DatasetError

        rid = str(data.run["run_id"])
        try:
            for cam in CAMERAS:
                bb = buf[cam]
                for t_ns, m in data.dataset.iter_frame_messages(rid, cam, t_range=span):
                    bb["t"].append(t_ns / 1e9)
                    bb["blob"].append(np.frombuffer(m.data, np.uint8))
                    if hasattr(m, "format"):  # CompressedImage
                        bb["media"].append("image/png" if "png" in m.format.lower() else "image/jpeg")
                        bb["fmt"].append(None)
                    else:
                        bb["media"].append("raw")
                        cm = {"mono8": "L", "rgb8": "RGB", "bgr8": "BGR", "rgba8": "RGBA"}.get(m.encoding, "L")
                        bb["fmt"].append(rr.components.ImageFormat(width=m.width, height=m.height, color_model=cm,
                                                                   channel_datatype="U8"))
                    if len(bb["t"]) >= 512:
                        flush(cam)
                flush(cam)
        except DatasetError as exc:
            notes.append(f"no frames: {exc}")
    elif frames:
        notes.append(f"no frames: no dataset indexes the frames of the recording {data.recording_path or '(unknown)'}")
    return rows, nframes, notes


__all__ = ["ExportResult", "RunData", "ViewError", "export_rrd", "load_run_from_file", "load_run_from_source"]
