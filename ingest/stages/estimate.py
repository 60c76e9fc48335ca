"""``dpp estimate``: the per-run wrapper of pipeline.reestimate over a dataset (read and
written through ingest.dataset only; the runner is ingest.stages.runner).

``estimate_dataset`` runs one task per run (in-process, a spawn process pool or Ray, as
``dpp ingest``): read the run's stereo calibration (the recording's ``dpp.calibration``
metadata, kept in ``runs.calibration_json``) and configuration, find the ball again in
every frame of both cameras (decoded one at a time from the recording, raw, PNG or JPEG;
the whole-frame search ``reestimate.detect_frames``) or, for a run recorded without
frames, take the blob channel, then re-estimate each episode and write the derived
tables ``states`` and ``impacts_reestimated`` (one part per run, the schemas registered
in ingest.tables).

Idempotent: a run whose parts already hold the result of the same inputs (recording
hash, detection source) and parameters is skipped (``--force`` recomputes it, with
identical content); the provenance (inputs, parameters, detection source) is recorded
with the part. A bad run (no frames and no blobs, no calibration for a camera, frames
that do not decode, no joints) gets one error line naming the run and the problem; the
other runs are processed and the exit code is 1.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline import reestimate as rx
from pipeline.camera import StereoCalibration
from pipeline.errors import DppError
from pipeline.params import SimConfig

from ingest import tables as tb
from ingest.dataset import Dataset, DatasetError
from ingest.stages.runner import (OK, SKIPPED, RunResult, RunTask, StageError, StageSummary, guarded,
                                  part_current, run_config, run_row, run_stage)

ESTIMATE_VERSION = "4"  # 2: the support of every state (pipeline.support); 3: the restitution estimate (its columns);
# 4: the restitution pooled over a run (its prior columns)
BATCH = 256  # frames decoded before one call of the whole-frame search
CAMERAS = ("left", "right")
JOINT_COLUMNS = ["episode", "t_ns", "phi_rad", "theta_rad", "psi_rad", "phi_radps", "theta_radps", "psi_radps"]


def _calibration(ds: Dataset, row: dict) -> StereoCalibration:
    run_id = row["run_id"]
    text = row.get("calibration_json") or ""
    if not text:
        raise StageError(f"run {run_id}: no stereo calibration (the recording has no dpp.calibration "
                         "metadata with the cameras' extrinsics)")
    try:
        calib = StereoCalibration.from_dict(json.loads(text))
    except (DppError, ValueError) as exc:
        raise StageError(f"run {run_id}: stereo calibration unusable ({exc})") from None
    cal = ds.load("calibrations", runs=run_id, columns=["camera"])
    have = set(cal["camera"])
    for cam_name in calib.names:
        if cam_name not in have:
            raise StageError(f"run {run_id}: camera {cam_name!r} has no calibration message "
                             f"(calibrated cameras: {', '.join(sorted(have)) or 'none'})")
    return calib


# ---------------------------------------------------------------------------------------
# detections


def _detect_camera(ds: Dataset, run_id: str, cam_name: str, threshold_dn: float, min_pixels: int) -> pd.DataFrame:
    """Whole-frame search in every frame of one camera: (t_ns, found, u_px, v_px, episode)."""
    idx = ds.frame_index(run_id, cam_name).sort_values("frame_index", kind="stable")
    n = len(idx)
    found = np.zeros(n, dtype=bool)
    u = np.full(n, np.nan)
    v = np.full(n, np.nan)
    times = np.zeros(n, dtype=np.int64)
    batch: list[np.ndarray] = []
    pos = i = 0

    def search() -> None:
        nonlocal pos, batch
        f, uu, vv = rx.detect_frames(np.stack(batch), threshold_dn, min_pixels)
        found[pos:pos + len(batch)], u[pos:pos + len(batch)], v[pos:pos + len(batch)] = f, uu, vv
        pos += len(batch)
        batch = []

    try:
        for t_ns, img in ds.iter_frames(run_id, cam_name):
            times[i] = t_ns
            i += 1
            batch.append(img)
            if len(batch) == BATCH:
                search()
    except DatasetError as exc:
        raise StageError(f"run {run_id}: camera {cam_name!r}: frame {i} does not decode ({exc})") from None
    if batch:
        search()
    by_t = pd.DataFrame({"t_ns": times[:i], "found": found[:i], "u_px": u[:i], "v_px": v[:i]})
    ep = idx[["t_ns", "episode"]].drop_duplicates("t_ns")
    return by_t.merge(ep, on="t_ns", how="left")


def _blob_detections(ds: Dataset, run_id: str) -> dict[str, pd.DataFrame]:
    b = ds.load("blobs", runs=run_id, columns=["episode", "camera", "t_ns", "u_px", "v_px", "found"])
    out = {}
    for cam_name in CAMERAS:
        d = b[b["camera"] == cam_name][["episode", "t_ns", "found", "u_px", "v_px"]]
        out[cam_name] = d.astype({"u_px": np.float64, "v_px": np.float64}).drop_duplicates("t_ns")
    return out


def _episode_detections(det: dict[str, pd.DataFrame], episode: int):
    """(t_ns (n,), found (n, 2), uv (n, 2, 2)) of one episode on the union of both cameras' times."""
    parts = [det[c][det[c]["episode"] == episode] for c in CAMERAS]
    t = np.union1d(parts[0]["t_ns"].to_numpy(np.int64), parts[1]["t_ns"].to_numpy(np.int64))
    n = len(t)
    found = np.zeros((n, 2), dtype=bool)
    uv = np.full((n, 2, 2), np.nan)
    for c, d in enumerate(parts):
        k = np.searchsorted(t, d["t_ns"].to_numpy(np.int64))
        found[k, c] = d["found"].to_numpy(bool)
        uv[k, c, 0] = d["u_px"].to_numpy(np.float64)
        uv[k, c, 1] = d["v_px"].to_numpy(np.float64)
    return t, found, uv


# ---------------------------------------------------------------------------------------
# one run


def estimate_run(task: RunTask) -> RunResult:
    """Re-estimate one run of the dataset; never raises for a bad run."""
    return guarded(_estimate, task)


def _estimate(task: RunTask, res: RunResult) -> None:
    ds = Dataset(task.dataset)
    run_id = task.run_id
    row = run_row(ds, run_id)
    cfg, cfg_note = run_config(row)
    params = rx.EstimateConfig.from_config(cfg)
    calib = _calibration(ds, row)
    eps = ds.episodes(runs=run_id, columns=["episode", "duration_s"])
    n_frames = {c: len(ds.frame_index(run_id, c)) for c in CAMERAS}
    source = "frames" if sum(n_frames.values()) else "blobs"
    inputs = {"run_id": run_id, "recording_sha256": row["sha256"], "detections": source,
              "tables": ["runs", "calibrations", "episodes", "joints", "impacts",
                         "frames" if source == "frames" else "blobs"]}
    parameters = {"estimate_version": ESTIMATE_VERSION, **dataclasses.asdict(params), "config": cfg_note}
    res.source = source
    if not task.force and part_current(ds, "states", run_id, inputs, parameters) and \
            part_current(ds, "impacts_reestimated", run_id, inputs, parameters):
        res.status, res.episodes = SKIPPED, len(eps)
        return
    if task.check_only:  # not up to date (ingest.stages.runner.up_to_date)
        return
    if source == "frames":
        det = {c: _detect_camera(ds, run_id, c, params.threshold_dn, params.min_pixels) for c in CAMERAS}
        res.frames = int(sum(len(d) for d in det.values()))
    else:
        det = _blob_detections(ds, run_id)
        if not any(len(d) for d in det.values()):
            raise StageError(f"run {run_id}: no frames and no blobs: nothing to find the ball in")
    joints = ds.load("joints", runs=run_id, columns=JOINT_COLUMNS)
    if len(joints) == 0:
        raise StageError(f"run {run_id}: no joint samples: the paddle pose is unknown")
    mic = ds.load("impacts", runs=run_id, columns=["episode", "t_ns"])
    states, impacts = [], []
    # the run's episodes share the ball and the blade: the restitution is pooled over them in episode order,
    # each episode's prior the estimate from the earlier ones (pipeline.reestimate.RunRestitution)
    pool = rx.RunRestitution.from_params(params)
    for ep in eps["episode"].to_numpy(np.int64):
        est = _estimate_episode(det, joints, mic, int(ep), calib, params, res, pool.prior())
        if est is None:
            continue
        pool.add(est.restitution)
        for df, acc in ((est.states, states), (est.impacts, impacts)):
            df = df.copy()
            df.insert(0, "episode", np.int64(ep))
            df.insert(0, "run_id", run_id)
            acc.append(df)
    if not states and res.episode_errors:
        errs = "; ".join(f"episode {e.episode}: {e.error}" for e in res.episode_errors[:3])
        res.episode_errors = []
        raise StageError(f"run {run_id}: no episode could be re-estimated ({errs})")
    res.episodes = len(states)
    res.simulated_s = float(eps["duration_s"].sum())
    prov = {"inputs": inputs, "parameters": parameters}
    ds.write_derived("states", tb.derived_table("states", states), prov, part=run_id)
    ds.write_derived("impacts_reestimated", tb.derived_table("impacts_reestimated", impacts), prov, part=run_id)
    res.status = OK


def _estimate_episode(det: dict[str, pd.DataFrame], joints: pd.DataFrame, mic: pd.DataFrame, ep: int,
                      calib: StereoCalibration, params: rx.EstimateConfig, res: RunResult,
                      prior: tuple[float, float] | None = None):
    """The episode's ``EpisodeEstimate``, or None (and a warning in ``res``) when it cannot
    be re-estimated."""
    t, found, uv = _episode_detections(det, ep)
    j = joints[joints["episode"] == ep]
    m = mic[mic["episode"] == ep]
    try:
        return rx.reestimate_episode(
            t, found, uv, calib, j["t_ns"].to_numpy(np.int64),
            j[["phi_rad", "theta_rad", "psi_rad"]].to_numpy(np.float64),
            j[["phi_radps", "theta_radps", "psi_radps"]].to_numpy(np.float64),
            m["t_ns"].to_numpy(np.int64), params, prior)
    except rx.EstimateError as exc:
        res.skip_episode(ep, str(exc))
    except (ArithmeticError, IndexError, ValueError) as exc:  # a defect on odd data: say so, go on
        res.skip_episode(ep, f"internal error of the re-estimation ({type(exc).__name__}: {exc}); please report it")
    return None


def warm_up(_item: Any = None) -> int:
    """Load the compiled kernels of the stage in this process (a small synthetic episode:
    a ball thrown over a level paddle and its stereo detections); returns the pid. Run one
    per worker before timing a pool."""
    from pipeline.camera import default_stereo, project_point

    calib = StereoCalibration.from_dict(default_stereo(SimConfig().cameras).to_dict())
    t = np.arange(40) / 60.0
    p = np.stack([0.6 + 0.1 * t, 0.01 * t, 0.6 + 1.0 * t - 4.905 * t ** 2], axis=1)
    uv = np.array([[project_point(calib.K[c], calib.D[c], calib.R[c], calib.t[c], x)[:2] for c in range(2)]
                   for x in p])
    joints_t = np.arange(0, 0.7, 0.005)
    rx.reestimate_episode(np.round(t * 1e9).astype(np.int64), np.ones((len(t), 2), bool), uv, calib,
                          np.round(joints_t * 1e9).astype(np.int64), np.zeros((len(joints_t), 3)),
                          np.zeros((len(joints_t), 3)), np.zeros(0, np.int64))
    rx.detect_frames(np.zeros((1, 8, 8), np.uint8), 40.0, 3)
    return os.getpid()


def estimate_dataset(path: str | os.PathLike, runs: list[str] | None = None, *, workers: int = 1,
                     executor: Any = "local", ray_address: str | None = None, force: bool = False,
                     progress: Callable[[int], None] | None = None) -> StageSummary:
    """``dpp estimate``: re-estimate the runs (default: all) of the dataset at ``path``.

    executor: "local" (in-process for one worker, else a spawn process pool), "ray", or
    an executor object (ingest.executors) to reuse a pool that is already started."""
    return run_stage("estimate", estimate_run, path, runs, lambda ds, r: RunTask(ds, r, force), workers=workers,
                     executor=executor, ray_address=ray_address, progress=progress)


__all__ = ["ESTIMATE_VERSION", "estimate_dataset", "estimate_run", "warm_up"]


def restitution_summary(path: str | os.PathLike, runs: list[str] | None = None) -> dict[str, Any] | None:
    """The restitution the impact law used, over the episodes of ``runs`` (default every run) in
    the derived impacts_reestimated table (``pipeline.reestimate.restitution``): the configured
    prior (the runs' ``physics.restitution``; per episode the same unless the runs' configs differ),
    how many episodes estimated it from their own impacts (at least one sample kept) and the median
    and the 10th-90th percentiles of those estimates and of their sigmas, the impacts measured and
    kept; ``prior_only``: the values of the other episodes, their prior (the run's estimate pooled
    over its earlier episodes, or the configured value in a run's first: ``RunRestitution``). None
    when the table has no such rows."""
    ds = Dataset(path)
    try:
        im = ds.load("impacts_reestimated", runs=runs, columns=["run_id", "episode", "restitution",
                                                                "restitution_sigma", "restitution_sample",
                                                                "restitution_sample_weight"])
    except (DatasetError, KeyError):
        return None
    im = im[np.isfinite(im["restitution"].to_numpy(np.float64))]
    if not len(im):
        return None
    per = im.groupby(["run_id", "episode"], sort=False).agg(
        value=("restitution", "first"), sigma=("restitution_sigma", "first"),
        samples=("restitution_sample", lambda x: int(np.isfinite(x.to_numpy(np.float64)).sum())),
        kept=("restitution_sample_weight", lambda x: int((x.to_numpy(np.float64) >= 0.5).sum())))
    est = per[per["kept"] > 0]
    out: dict[str, Any] = {"episodes": int(len(per)), "estimated": int(len(est)),
                           "samples": int(per["samples"].sum()), "kept": int(per["kept"].sum())}
    if len(est):
        v, s = est["value"].to_numpy(np.float64), est["sigma"].to_numpy(np.float64)
        out.update(median=float(np.median(v)), p10=float(np.percentile(v, 10)), p90=float(np.percentile(v, 90)),
                   sigma_median=float(np.median(s)))
    prior = per[per["kept"] == 0]
    if len(prior):
        out["prior_only"] = sorted({round(float(x), 6) for x in prior["value"]})
    return out
