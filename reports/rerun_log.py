"""Logging one run into a Rerun recording stream: the entities listed in
reports/rerun_export.py's docstring, one function per group (static scene, ball states,
paddle pose, modes and features, impacts, events, cameras, frames), all sent with
``send_columns`` on the one timeline ``t`` through a ``Sender``."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import pandas as pd

from ingest.recording.channels import CAMERAS, MODE_NAMES
from pipeline.outcomes import TASK_SUCCESSES
from pipeline.support import supported_mask

from . import tables as T

TIMELINE = "t"
BLUE, RED, BLACK = (31, 119, 180), (214, 39, 40), (0, 0, 0)
SERIES = {"/plots/mode/online": ("online mode", BLUE),
          "/plots/mode/relabelled": ("relabelled mode", RED),
          "/plots/height/online": ("online observer", BLUE),
          "/plots/height/truth": ("truth", BLACK),
          "/plots/height/reestimated": ("re-estimated", RED),
          "/plots/eta/online": ("eta online", BLUE), "/plots/eta/K1": ("K1", (44, 160, 44)),
          "/plots/eta/K4": ("K4", (255, 127, 14)), "/plots/eta/relabelled": ("eta relabelled", RED),
          "/plots/phi/online": ("phi online", BLUE), "/plots/phi/K2": ("K2", (255, 127, 14)),
          "/plots/phi/relabelled": ("phi relabelled", RED),
          "/plots/kappa/online": ("kappa online", BLUE), "/plots/kappa/K3": ("K3", (255, 127, 14)),
          "/plots/kappa/relabelled": ("kappa relabelled", RED)}
"""The line series of the time-series views: entity path -> (name, colour)."""
FEATURES = (("eta", "eta_jpkg"), ("phi", "phi_m"), ("kappa", "kappa_mps"))
THRESHOLD_LINES = (("eta", "K1", "k1_jpkg"), ("eta", "K4", "k4_jpkg"), ("phi", "K2", "k2_m"),
                   ("kappa", "K3", "k3_mps"))
RELABELLED_FEATURES = (("eta", ("eta_jpkg_relabelled", "eta_relabelled_jpkg", "eta_jpkg")),
                       ("phi", ("phi_m_relabelled", "phi_relabelled_m", "phi_m")),
                       ("kappa", ("kappa_mps_relabelled", "kappa_relabelled_mps", "kappa_mps")))
"""The relabel table's feature columns (the first present is used)."""


def secs(t_ns: np.ndarray) -> np.ndarray:
    return np.asarray(t_ns, np.int64) / 1e9


def mode_name(m: int) -> str:
    return MODE_NAMES[m] if 0 <= m < len(MODE_NAMES) else str(m)


def _colors(rgb, n: int) -> np.ndarray:
    return np.tile(np.array(rgb, np.uint8), (n, 1))


class Sender:
    """Sends columns of one entity on the timeline (nothing for no rows), logging a series'
    name and colour once, when it first has data; counts the rows sent per entity."""

    def __init__(self, rec) -> None:
        import rerun as rr

        self.rec = rec
        self.rows: dict[str, int] = {}
        self._styled: set[str] = set()
        self._styles: dict[str, Any] = {p: rr.SeriesLines(names=n, colors=[c]) for p, (n, c) in SERIES.items()}
        self._styles["/plots/impacts/mic"] = rr.SeriesPoints(names="microphone impact amplitude",
                                                             colors=[(148, 103, 189)], markers="up")
        self._styles["/plots/height/truth_impacts"] = rr.SeriesPoints(names="true impacts", colors=[BLACK],
                                                                      markers="cross")

    def __call__(self, path: str, t_s: np.ndarray, columns) -> None:
        import rerun as rr

        if len(t_s) == 0:
            return
        if path in self._styles and path not in self._styled:
            self.rec.log(path, self._styles[path], static=True)
            self._styled.add(path)
        self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t_s, float))],
                              columns=columns)
        self.rows[path] = self.rows.get(path, 0) + len(t_s)

    def scalars(self, path: str, t_s: np.ndarray, values: np.ndarray, finite: bool = True) -> None:
        """A scalar series (its finite values only, unless ``finite`` is False)."""
        import rerun as rr

        ok = np.isfinite(values) if finite else np.ones(len(values), bool)
        self(path, t_s[ok], rr.Scalars.columns(scalars=values[ok]))

    def points(self, path: str, t_s: np.ndarray, xyz: np.ndarray, radius: float, rgb) -> None:
        import rerun as rr

        self(path, t_s, rr.Points3D.columns(positions=xyz, radii=np.full(len(t_s), radius, np.float32),
                                            colors=_colors(rgb, len(t_s))))


def log_scene(rec, run: dict[str, Any], rob, dep) -> None:
    """The static scene: axes, the goal, the blade and arm in the paddle frame, the
    workspace's obstacles (from the run's config_json)."""
    import rerun as rr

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
    boxes = T.workspace_boxes(pd.DataFrame([{"run_id": run.get("run_id", ""),
                                             "config_json": run.get("config_json", "")}]))
    if len(boxes):
        lo = boxes[["min_x_m", "min_y_m", "min_z_m"]].to_numpy(float)
        hi = boxes[["max_x_m", "max_y_m", "max_z_m"]].to_numpy(float)
        rec.log("/world/obstacles", rr.Boxes3D(centers=(lo + hi) / 2, half_sizes=(hi - lo) / 2,
                                               labels=list(boxes["obstacle"]), colors=[(140, 140, 155)] * len(boxes),
                                               fill_mode="solid"), static=True)
    rec.log("/world/paddle/normal", rr.Arrows3D(origins=[[(s0 + s1) / 2, 0, 0]], vectors=[[0, 0, 0.1]],
                                                colors=[(200, 60, 60)]), static=True)


def log_balls(send: Sender, tab: dict[str, pd.DataFrame | None]) -> None:
    """The ball of each estimate (online, re-estimated, truth) in 3-D and its height; invalid
    observer samples and extrapolated re-estimated states are left out."""
    for name, key, color, radius in (("online", "observer", BLUE, 0.02), ("reestimated", "states", RED, 0.018),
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
        t = secs(df["t_ns"].to_numpy())
        send.points(f"/world/ball/{name}", t[ok], xyz[ok], radius, color)
        z = np.where(ok, df["z_m"].to_numpy(float), np.nan) if key == "states" else df["z_m"].to_numpy(float)
        send.scalars(f"/plots/height/{name}", t, z)


def log_paddle(send: Sender, joints: pd.DataFrame | None) -> None:
    """The blade pose from the measured joints."""
    import rerun as rr

    if joints is None:
        return
    from pipeline.robot import blade_quaternions

    jt = joints.sort_values("t_ns", kind="stable")
    q = jt[["phi_rad", "theta_rad", "psi_rad"]].to_numpy(float)
    ok = np.isfinite(q).all(axis=1)
    quat = blade_quaternions(np.ascontiguousarray(q[ok]))
    t = secs(jt["t_ns"].to_numpy())[ok]
    send("/world/paddle", t, rr.Transform3D.columns(translation=np.zeros((len(t), 3)), quaternion=quat))


def log_modes(send: Sender, modes: pd.DataFrame | None, relabel: pd.DataFrame | None) -> None:
    """The online mode, the features that decided it and the thresholds in force; the
    relabelled mode and features."""
    if modes is not None:
        md = modes.sort_values(["t_ns"], kind="stable")
        t = secs(md["t_ns"].to_numpy())
        send.scalars("/plots/mode/online", t, md["mode"].to_numpy(float), finite=False)
        for feat, col in FEATURES:
            send.scalars(f"/plots/{feat}/online", t, md[col].to_numpy(float))
        for feat, k, col in THRESHOLD_LINES:
            if col in md:
                send.scalars(f"/plots/{feat}/{k}", t, md[col].to_numpy(float))
    if relabel is not None:
        rl = relabel.sort_values(["t_ns"], kind="stable")
        col = T.pick(rl, T.RELABEL_COLS)
        t = secs(rl["t_ns"].to_numpy())
        if col:
            m = rl[col].to_numpy(float)
            ok = m >= 0  # -1: no re-estimated state
            send.scalars("/plots/mode/relabelled", t[ok], m[ok], finite=False)
        for feat, names in RELABELLED_FEATURES:
            c = T.pick(rl, names)
            if c:
                send.scalars(f"/plots/{feat}/relabelled", t, rl[c].to_numpy(float))


def log_impacts(send: Sender, tab: dict[str, pd.DataFrame | None]) -> None:
    """Microphone impacts (amplitude), true impacts and re-estimated impacts (not rejected)."""
    im = tab["impacts"]
    if im is not None:
        send.scalars("/plots/impacts/mic", secs(im["t_ns"].to_numpy()), im["amplitude"].to_numpy(float), finite=False)
    ti = tab["truth_impacts"]
    if ti is not None:
        ti = ti.sort_values("t_ns")
        t = secs(ti["t_ns"].to_numpy())
        xyz = ti[list(T.STATE)].to_numpy(float)
        send.points("/world/impacts/truth", t, xyz, 0.015, BLACK)
        send.scalars("/plots/height/truth_impacts", t, xyz[:, 2], finite=False)
    ri = tab["impacts_reestimated"]
    if ri is not None and all(c in ri for c in T.STATE):
        ri = ri.sort_values("t_ns")
        xyz = ri[list(T.STATE)].to_numpy(float)
        ok = np.isfinite(xyz).all(axis=1)
        if "rejected" in ri:
            ok &= ~ri["rejected"].astype(bool).to_numpy()
        send.points("/world/impacts/reestimated", secs(ri["t_ns"].to_numpy())[ok], xyz[ok], 0.015, RED)


def log_events(send: Sender, modes: pd.DataFrame | None, episodes: pd.DataFrame | None, chosen: Sequence[int],
               audit: T.RelabelAudit | None) -> None:
    """The text log: switches (with the features that decided them), episode starts and
    ends, spurious switches; in time order."""
    import rerun as rr

    ev: list[tuple[float, str, str]] = []  # (t_s, text, level)
    if modes is not None and "switched" in modes:
        md = modes.sort_values(["t_ns"], kind="stable")
        mode = md["mode"].to_numpy(np.int64)
        epi = md["episode"].to_numpy()
        tt = md["t_ns"].to_numpy(np.int64)
        eta, phi, kap = (md[c].to_numpy(float) for _, c in FEATURES)
        for i in range(1, len(mode)):
            if mode[i] != mode[i - 1] and epi[i] == epi[i - 1]:
                ev.append((tt[i] / 1e9, f"episode {epi[i]}: switch {mode_name(int(mode[i - 1]))}"
                           f" -> {mode_name(int(mode[i]))} (eta {eta[i]:.3f} J/kg, "
                           f"phi {phi[i]:.3f} m, kappa {kap[i]:.3f} m/s)", "INFO"))
    if episodes is not None:
        for _, e in episodes[episodes["episode"].isin(chosen)].iterrows():
            if pd.notna(e["start_t_ns"]):
                ev.append((float(e["start_t_ns"]) / 1e9, f"episode {int(e['episode'])} starts", "DEBUG"))
            if pd.notna(e["end_t_ns"]):
                ttr = e["time_to_rest_s"]
                ev.append((float(e["end_t_ns"]) / 1e9, f"episode {int(e['episode'])} ends: {e['outcome']}"
                           + (f" (time to rest {float(ttr):.2f} s)" if pd.notna(ttr) else ""),
                           "INFO" if str(e["outcome"]) in TASK_SUCCESSES else "WARN"))
    if audit is not None:
        for _, r in audit.spurious_at.iterrows():
            ev.append((float(r["t_ns"]) / 1e9, f"episode {int(r['episode'])}: spurious switch "
                       f"{mode_name(int(r['from_mode']))} -> {mode_name(int(r['to_mode']))} (the re-estimated "
                       "states do not support it)", "WARN"))
    if ev:
        order = np.argsort([e[0] for e in ev], kind="stable")
        send("/events", np.asarray([e[0] for e in ev])[order],
             rr.TextLog.columns(text=[ev[i][1] for i in order], level=[ev[i][2] for i in order]))


def log_cameras(send: Sender, blobs: pd.DataFrame | None, stereo: dict, cams_present: list[str]) -> None:
    """Each camera's pose and pinhole (static) and its online blob centroids."""
    import rerun as rr

    for cam in cams_present:
        K, R, tvec, w, h = stereo[cam]
        send.rec.log(f"/world/cameras/{cam}", rr.Transform3D(translation=tvec, mat3x3=R,
                                                             relation=rr.TransformRelation.ChildFromParent),
                     static=True)
        send.rec.log(f"/world/cameras/{cam}", rr.Pinhole(image_from_camera=K, resolution=[w, h],
                                                         camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3),
                     static=True)
    if blobs is None:
        return
    for cam in cams_present:
        b = blobs[(blobs["camera"].astype(str) == cam) & blobs["found"].astype(bool)].sort_values("t_ns")
        if len(b):
            send(f"/world/cameras/{cam}/blobs", secs(b["t_ns"].to_numpy()),
                 rr.Points2D.columns(positions=b[["u_px", "v_px"]].to_numpy(float),
                                     radii=np.full(len(b), 3.0, np.float32), colors=_colors((255, 215, 0), len(b))))


class _FrameBuffer:
    """Frames of one camera gathered and sent in batches of ``BATCH``: EncodedImage for
    JPEG/PNG, Image for raw."""

    BATCH = 512

    def __init__(self, send: Sender, path: str) -> None:
        self.send, self.path, self.sent = send, path, 0
        self.t: list[float] = []
        self.blob: list[np.ndarray] = []
        self.media: list[str] = []
        self.fmt: list[Any] = []

    def add(self, t_ns: int, m) -> None:
        import rerun as rr

        self.t.append(t_ns / 1e9)
        self.blob.append(np.frombuffer(m.data, np.uint8))
        if hasattr(m, "format"):  # CompressedImage
            self.media.append("image/png" if "png" in m.format.lower() else "image/jpeg")
            self.fmt.append(None)
        else:
            self.media.append("raw")
            cm = {"mono8": "L", "rgb8": "RGB", "bgr8": "BGR", "rgba8": "RGBA"}.get(m.encoding, "L")
            self.fmt.append(rr.components.ImageFormat(width=m.width, height=m.height, color_model=cm,
                                                      channel_datatype="U8"))
        if len(self.t) >= self.BATCH:
            self.flush()

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        enc = [i for i, m in enumerate(self.media) if m != "raw"]
        raw = [i for i, m in enumerate(self.media) if m == "raw"]
        if enc:
            self.send(self.path, np.asarray(self.t)[enc], rr.EncodedImage.columns(
                blob=[self.blob[i] for i in enc], media_type=[self.media[i] for i in enc]))
        if raw:
            self.send(self.path, np.asarray(self.t)[raw], rr.Image.columns(
                buffer=[self.blob[i] for i in raw], format=[self.fmt[i] for i in raw]))
        self.sent += len(self.t)
        for v in (self.t, self.blob, self.media, self.fmt):
            v.clear()


def log_frames(send: Sender, dataset, run_id: str, cams_present: list[str],
               span: tuple[int, int] | None) -> tuple[dict[str, int], list[str]]:
    """Both cameras' frames of the run (within ``span`` [ns) when given), read through the
    dataset's frame index; (frames per camera, notes)."""
    from ingest.dataset import DatasetError

    bufs = {c: _FrameBuffer(send, f"/world/cameras/{c}/image" if c in cams_present else f"/cameras/{c}/image")
            for c in CAMERAS}
    notes: list[str] = []
    try:
        for cam in CAMERAS:
            for t_ns, m in dataset.iter_frame_messages(run_id, cam, t_range=span):
                bufs[cam].add(t_ns, m)
            bufs[cam].flush()
    except DatasetError as exc:
        notes.append(f"no frames: {exc}")
    return {c: b.sent for c, b in bufs.items()}, notes


__all__ = ["SERIES", "Sender", "TIMELINE", "log_balls", "log_cameras", "log_events", "log_frames", "log_impacts",
           "log_modes", "log_paddle", "log_scene", "mode_name", "secs"]
