"""``dpp estimate`` and ``dpp relabel``: thin per-run wrappers of pipeline.reestimate and
pipeline.relabel over a dataset (read and written through ingest.dataset only).

``estimate_dataset`` runs one task per run (in-process, a spawn process pool or Ray, as
``dpp ingest``): read the run's stereo calibration (the recording's ``dpp.calibration``
metadata, kept in ``runs.calibration_json``) and configuration, find the ball again in
every frame of both cameras (decoded one at a time from the recording, raw, PNG or JPEG;
the whole-frame search ``reestimate.detect_frames``) or, for a run recorded without
frames, take the blob channel, then re-estimate each episode and write the derived
tables ``states`` and ``impacts_reestimated`` (one part per run, columns ``run_id``,
``episode`` and those of ``reestimate.STATES_COLUMNS`` / ``IMPACTS_COLUMNS``).

``relabel_dataset`` replays the switching rule on those states for every run that has
them and writes ``relabel`` (one row per mode sample, ``relabel.RELABEL_COLUMNS``) and
``relabel_episodes`` (one row per episode: agreement, disagreements per cause, online
and spurious switches).

Both are idempotent: a run whose part already holds the result of the same inputs
(recording hash, upstream provenance) and parameters is skipped (``--force`` recomputes
it, with identical content); both record their provenance (inputs, parameters, detection
source) with the part. A bad run (no frames and no blobs, no calibration for a camera,
frames that do not decode, no joints) gets one error line naming the run and the
problem; the other runs are processed and the exit code is 1.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import json
import os
import time
from typing import Any, Callable

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline import reestimate as rx
from pipeline import relabel as rl
from pipeline.camera import StereoCalibration
from pipeline.errors import ConfigError, DppError
from pipeline.modes import BEHAVIOURS
from pipeline.params import SimConfig
from pipeline.support import supported_mask

from ingest import tables as tb
from ingest.dataset import Dataset, DatasetError
from ingest.executors import make_executor

ESTIMATE_VERSION = "2"  # 2: the support of every state (pipeline.support)
RELABEL_VERSION = "2"  # 2: supported states only
BATCH = 256  # frames decoded before one call of the whole-frame search
CAMERAS = ("left", "right")


class StageError(DppError):
    """One run cannot go through a stage (the message names the run and why)."""


@dataclasses.dataclass
class StageSummary:
    """What one ``dpp estimate`` / ``dpp relabel`` did (``to_dict`` is the --json object)."""

    stage: str
    dataset: str
    runs: int = 0
    done: int = 0
    skipped: int = 0
    failed: list[dict] = dataclasses.field(default_factory=list)     # {run_id, error}
    episode_errors: list[dict] = dataclasses.field(default_factory=list)  # {run_id, episode, error}
    episodes: int = 0
    frames: int = 0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    workers: int = 1
    executor: str = "local"
    results: list[dict] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def exit_code(self) -> int:
        """1 when a run failed; an episode that cannot be re-estimated (a ball lost after a
        handful of frames, say) is reported as a warning and does not fail the stage."""
        return 1 if self.failed else 0

    def lines(self) -> list[str]:
        out = [f"run {f['run_id']}: error: {f['error']}" for f in self.failed]
        out += [f"run {e['run_id']} episode {e['episode']}: warning: skipped: {e['error']}"
                for e in self.episode_errors]
        out += [f"run {r['run_id']}: note: {r['note']}" for r in self.results if r.get("note")]
        return out


# ---------------------------------------------------------------------------------------
# helpers


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _run_row(ds: Dataset, run_id: str) -> dict:
    runs = ds.runs()
    row = runs[runs["run_id"] == run_id]
    if len(row) != 1:
        raise StageError(f"run {run_id}: not in the dataset")
    return row.iloc[0].to_dict()


def _config(row: dict) -> tuple[SimConfig, str]:
    """The run's rig configuration (its recorded config, else the defaults) and a note."""
    text = row.get("config_json") or ""
    if not text:
        return SimConfig(), "no recorded configuration: default physics and blade geometry"
    from ingest.stages.simulate import config_from_json

    try:
        return config_from_json(text), "recorded configuration"
    except (DppError, ValueError) as exc:
        raise StageError(f"run {row['run_id']}: its recorded configuration is unusable ({exc})") from None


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


def _part_current(ds: Dataset, table: str, run_id: str, inputs: dict, parameters: dict) -> bool:
    if table not in ds.derived_tables():
        return False
    try:
        prov = ds.provenance(table, run_id)
    except DatasetError:
        return False
    return prov.get("inputs") == json.loads(json.dumps(inputs, default=str)) and \
        prov.get("parameters") == json.loads(json.dumps(parameters, default=str)) and \
        prov.get("dpp_version") == _version()


def _version() -> str:
    from dpp import __version__

    return __version__


def _select_runs(ds: Dataset, runs: list[str] | None) -> list[str]:
    if not runs:
        return ds.run_ids
    out = []
    for r in runs:
        hits = [x for x in ds.run_ids if x == r] or [x for x in ds.run_ids if x.startswith(r)]
        if len(hits) != 1:
            raise ConfigError(f"--runs {r}: {'no' if not hits else 'more than one'} run of {ds.path} matches "
                              f"({len(ds.run_ids)} runs)")
        out.append(hits[0])
    return list(dict.fromkeys(out))


# ---------------------------------------------------------------------------------------
# detections


def _detect_run(ds: Dataset, run_id: str, threshold_dn: float, min_pixels: int) -> dict[str, pd.DataFrame]:
    """Whole-frame search in every frame of both cameras: per camera a DataFrame
    (episode, t_ns, found, u_px, v_px)."""
    out = {}
    for cam_name in CAMERAS:
        idx = ds.frame_index(run_id, cam_name)
        idx = idx.sort_values("frame_index", kind="stable")
        n = len(idx)
        found = np.zeros(n, dtype=bool)
        u = np.full(n, np.nan)
        v = np.full(n, np.nan)
        times = np.zeros(n, dtype=np.int64)
        batch: list[np.ndarray] = []
        pos = 0
        i = 0
        try:
            for t_ns, img in ds.iter_frames(run_id, cam_name):
                times[i] = t_ns
                i += 1
                batch.append(img)
                if len(batch) == BATCH:
                    f, uu, vv = rx.detect_frames(np.stack(batch), threshold_dn, min_pixels)
                    found[pos:pos + len(batch)], u[pos:pos + len(batch)], v[pos:pos + len(batch)] = f, uu, vv
                    pos += len(batch)
                    batch = []
        except DatasetError as exc:
            raise StageError(f"run {run_id}: camera {cam_name!r}: frame {i} does not decode ({exc})") from None
        if batch:
            f, uu, vv = rx.detect_frames(np.stack(batch), threshold_dn, min_pixels)
            found[pos:pos + len(batch)], u[pos:pos + len(batch)], v[pos:pos + len(batch)] = f, uu, vv
        by_t = pd.DataFrame({"t_ns": times[:i], "found": found[:i], "u_px": u[:i], "v_px": v[:i]})
        ep = idx[["t_ns", "episode"]].drop_duplicates("t_ns")
        out[cam_name] = by_t.merge(ep, on="t_ns", how="left")
    return out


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
# dpp estimate


def estimate_run(task: dict) -> dict:
    """Re-estimate one run of the dataset (task: dataset, run_id, force). Returns a dict
    {run_id, status ok|skipped|failed, error, episodes, frames, episode_errors,
    simulated_s, wall_s, source}. Never raises for a bad run."""
    t_start = time.perf_counter()
    run_id = task["run_id"]
    res: dict[str, Any] = {"run_id": run_id, "status": "failed", "error": "", "episodes": 0, "frames": 0,
                           "episode_errors": [], "simulated_s": 0.0, "wall_s": 0.0, "source": ""}
    try:
        ds = Dataset(task["dataset"])
        row = _run_row(ds, run_id)
        cfg, cfg_note = _config(row)
        params = rx.EstimateParams.from_config(cfg)
        calib = _calibration(ds, row)
        eps = ds.episodes(runs=run_id, columns=["episode", "duration_s"])
        n_frames = {c: len(ds.frame_index(run_id, c)) for c in CAMERAS}
        source = "frames" if sum(n_frames.values()) else "blobs"
        inputs = {"run_id": run_id, "recording_sha256": row["sha256"], "detections": source,
                  "tables": ["runs", "calibrations", "episodes", "joints", "impacts",
                             "frames" if source == "frames" else "blobs"]}
        parameters = {"estimate_version": ESTIMATE_VERSION, **dataclasses.asdict(params), "config": cfg_note}
        res["source"] = source
        if not task.get("force") and _part_current(ds, "states", run_id, inputs, parameters) and \
                _part_current(ds, "impacts_reestimated", run_id, inputs, parameters):
            res.update(status="skipped", episodes=len(eps))
            return res
        if source == "frames":
            det = _detect_run(ds, run_id, params.threshold_dn, params.min_pixels)
            res["frames"] = int(sum(len(d) for d in det.values()))
        else:
            det = _blob_detections(ds, run_id)
            if not any(len(d) for d in det.values()):
                raise StageError(f"run {run_id}: no frames and no blobs: nothing to find the ball in")
        joints = ds.load("joints", runs=run_id, columns=["episode", "t_ns", "phi_rad", "theta_rad", "psi_rad",
                                                          "phi_radps", "theta_radps", "psi_radps"])
        if len(joints) == 0:
            raise StageError(f"run {run_id}: no joint samples: the paddle pose is unknown")
        mic = ds.load("impacts", runs=run_id, columns=["episode", "t_ns"])
        states, impacts = [], []
        for ep in eps["episode"].to_numpy(np.int64):
            t, found, uv = _episode_detections(det, int(ep))
            j = joints[joints["episode"] == ep]
            m = mic[mic["episode"] == ep]
            try:
                est = rx.reestimate_episode(
                    t, found, uv, calib, j["t_ns"].to_numpy(np.int64),
                    j[["phi_rad", "theta_rad", "psi_rad"]].to_numpy(np.float64),
                    j[["phi_radps", "theta_radps", "psi_radps"]].to_numpy(np.float64),
                    m["t_ns"].to_numpy(np.int64), params)
            except rx.EstimateError as exc:
                res["episode_errors"].append({"run_id": run_id, "episode": int(ep), "error": str(exc)})
                continue
            except (ArithmeticError, IndexError, ValueError) as exc:  # a defect on odd data: say so, go on
                res["episode_errors"].append({"run_id": run_id, "episode": int(ep),
                                              "error": f"internal error of the re-estimation "
                                                       f"({type(exc).__name__}: {exc}); please report it"})
                continue
            for df, acc in ((est.states, states), (est.impacts, impacts)):
                df = df.copy()
                df.insert(0, "episode", np.int64(ep))
                df.insert(0, "run_id", run_id)
                acc.append(df)
        if not states and res["episode_errors"]:
            errs = "; ".join(f"episode {e['episode']}: {e['error']}" for e in res["episode_errors"][:3])
            res["episode_errors"] = []
            raise StageError(f"run {run_id}: no episode could be re-estimated ({errs})")
        res["episodes"] = len(states)
        res["simulated_s"] = float(eps["duration_s"].sum())
        prov = {"inputs": inputs, "parameters": parameters}
        st = pd.concat(states, ignore_index=True) if states else _empty(["run_id", "episode", *rx.STATES_COLUMNS])
        im = pd.concat(impacts, ignore_index=True) if impacts else _empty(["run_id", "episode",
                                                                            *rx.IMPACTS_COLUMNS])
        st = _typed_states(st)
        im = _typed_impacts(im)
        ds.write_derived("states", st, prov, part=run_id)
        ds.write_derived("impacts_reestimated", im, prov, part=run_id)
        res["status"] = "ok"
    except (DppError, OSError) as exc:
        res["error"] = str(exc) if isinstance(exc, DppError) else f"run {run_id}: {exc}"
    finally:
        res["wall_s"] = time.perf_counter() - t_start
    return res


def _empty(cols: list[str]) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=object if c in ("run_id", "epoch_kind", "source", "kind", "cause")
                                      else np.float64) for c in cols})


def _typed_states(st: pd.DataFrame) -> pa.Table:
    """The states rows as an Arrow table of the registered schema (ingest.tables)."""
    schema = tb.derived_schema("states")
    return pa.Table.from_pandas(st[list(schema.names)], schema=schema, preserve_index=False)


def _typed_impacts(im: pd.DataFrame) -> pd.DataFrame:
    types = {"run_id": str, "episode": np.int64, "t_ns": np.int64, "source": str, "kind": str, "rejected": bool,
             "mic_t_ns": np.int64, "epoch_before": np.int64, "epoch_after": np.int64}
    return im.astype({k: v for k, v in types.items() if k in im.columns})


def warm_up(_item: Any = None) -> int:
    """Load the compiled kernels of the stage in this process (a small synthetic episode:
    a ball thrown over a level paddle and its stereo detections); returns the pid. Run one
    per worker before timing a pool."""
    calib = StereoCalibration.from_dict(_default_calibration())
    t = np.arange(40) / 60.0
    p = np.stack([0.6 + 0.1 * t, 0.01 * t, 0.6 + 1.0 * t - 4.905 * t ** 2], axis=1)
    from pipeline.camera import project_point

    uv = np.array([[project_point(calib.K[c], calib.D[c], calib.R[c], calib.t[c], x)[:2] for c in range(2)]
                   for x in p])
    joints_t = np.arange(0, 0.7, 0.005)
    rx.reestimate_episode(np.round(t * 1e9).astype(np.int64), np.ones((len(t), 2), bool), uv, calib,
                          np.round(joints_t * 1e9).astype(np.int64), np.zeros((len(joints_t), 3)),
                          np.zeros((len(joints_t), 3)), np.zeros(0, np.int64))
    rx.detect_frames(np.zeros((1, 8, 8), np.uint8), 40.0, 3)
    return os.getpid()


def _default_calibration() -> dict:
    from pipeline.camera import default_stereo

    return default_stereo(SimConfig().cameras).to_dict()


def _run_tasks(fn: Callable[[dict], dict], tasks: list[dict], workers: int, executor: Any,
               ray_address: str | None, progress: Callable[[int], None] | None) -> list[dict]:
    """Run the tasks on ``executor`` ("local", "ray", or an executor object of
    ingest.executors, which is then left open for its owner)."""
    owned = isinstance(executor, str)
    ex = make_executor(executor, workers, ray_address) if owned else executor
    results: list[dict | None] = [None] * len(tasks)
    try:
        for i, r in ex.run(fn, tasks):
            if isinstance(r, BaseException):
                r = {"run_id": tasks[i]["run_id"], "status": "failed", "error": f"run {tasks[i]['run_id']}: "
                     f"the worker failed ({type(r).__name__}: {r})", "episodes": 0, "frames": 0,
                     "episode_errors": [], "simulated_s": 0.0, "wall_s": 0.0}
            results[i] = r
            if progress:
                progress(1)
    finally:
        if owned:
            ex.close()
    return [r for r in results if r is not None]


def _summary(stage: str, ds: Dataset, results: list[dict], wall_s: float, workers: int,
             executor: str) -> StageSummary:
    s = StageSummary(stage, ds.path, runs=len(results), workers=workers,
                     executor=executor if isinstance(executor, str) else type(executor).__name__, wall_s=wall_s)
    for r in results:
        s.results.append(r)
        if r["status"] == "ok":
            s.done += 1
        elif r["status"] == "skipped":
            s.skipped += 1
        else:
            s.failed.append({"run_id": r["run_id"], "error": r["error"]})
        s.episode_errors += r.get("episode_errors", [])
        s.episodes += int(r.get("episodes", 0))
        s.frames += int(r.get("frames", 0))
        s.simulated_s += float(r.get("simulated_s", 0.0)) if r["status"] == "ok" else 0.0
    return s


def estimate_dataset(path: str | os.PathLike, runs: list[str] | None = None, *, workers: int = 1,
                     executor: Any = "local", ray_address: str | None = None, force: bool = False,
                     progress: Callable[[int], None] | None = None) -> StageSummary:
    """``dpp estimate``: re-estimate the runs (default: all) of the dataset at ``path``.

    executor: "local" (in-process for one worker, else a spawn process pool), "ray", or
    an executor object (ingest.executors) to reuse a pool that is already started."""
    ds = Dataset(path)
    if not isinstance(executor, str):
        workers = executor.workers
    chosen = _select_runs(ds, runs)
    tasks = [{"dataset": ds.path, "run_id": r, "force": force} for r in chosen]
    t0 = time.perf_counter()
    results = _run_tasks(estimate_run, tasks, workers, executor, ray_address, progress)
    return _summary("estimate", ds, results, time.perf_counter() - t0, workers, executor)


# ---------------------------------------------------------------------------------------
# dpp relabel


def _positions_by_episode(df: pd.DataFrame) -> dict[int, np.ndarray]:
    """The row positions of each episode of ``df``, grouped once."""
    if not len(df):
        return {}
    return {int(k): v for k, v in df.groupby("episode", sort=True).indices.items()}


def relabel_run(task: dict) -> dict:
    """Relabel one run (task: dataset, run_id, force, thresholds (K1..K4 list) or None, thresholds_sha256)."""
    t_start = time.perf_counter()
    run_id = task["run_id"]
    res: dict[str, Any] = {"run_id": run_id, "status": "failed", "error": "", "episodes": 0, "frames": 0,
                           "episode_errors": [], "simulated_s": 0.0, "wall_s": 0.0}
    try:
        ds = Dataset(task["dataset"])
        row = _run_row(ds, run_id)
        cfg, cfg_note = _config(row)
        thresholds = None
        th_sha = "recorded"
        if task.get("thresholds") is not None:
            from pipeline.params import Thresholds

            thresholds, th_sha = Thresholds(*task["thresholds"]), task["thresholds_sha256"]
        if "states" not in ds.derived_tables():
            raise StageError(f"run {run_id}: no re-estimated states (run dpp estimate first)")
        try:
            st_prov = ds.provenance("states", run_id)
        except DatasetError:
            raise StageError(f"run {run_id}: no re-estimated states (run dpp estimate first)") from None
        params = rl.RelabelParams()
        rule = None
        if cfg.probe_behaviour:
            # a probe run ran one behaviour everywhere: that is the rule to replay
            from pipeline.composition import switching_rule
            from pipeline.params import Thresholds

            rule = switching_rule(Thresholds(), cfg.deployment, cfg.physics, cfg.probe_behaviour)
            cfg_note += f"; probe run: {cfg.probe_behaviour} everywhere"
        inputs = {"run_id": run_id, "recording_sha256": row["sha256"],
                  "states": _digest({k: st_prov.get(k) for k in ("inputs", "parameters", "created_unix_ns")}),
                  "tables": ["modes", "states", "impacts_reestimated"]}
        parameters = {"relabel_version": RELABEL_VERSION, **dataclasses.asdict(params), "thresholds": th_sha,
                      "config": cfg_note}
        if not task.get("force") and _part_current(ds, "relabel", run_id, inputs, parameters) and \
                _part_current(ds, "relabel_episodes", run_id, inputs, parameters):
            res["status"] = "skipped"
            return res
        states = ds.load("states", runs=run_id)
        impacts = ds.load("impacts_reestimated", runs=run_id)
        modes = ds.load("modes", runs=run_id)
        rule_only = len(modes) == 0
        if rule_only:  # no online modes (a ROS 2 rig without a mode topic): the rule's choice only
            modes, note = _rule_only_modes(states, thresholds, row)
            res["note"] = note
        tables, summaries = [], []
        # the columns are taken once per run and sliced per episode (no pandas per episode)
        rl.check_tables(modes, states, impacts)
        M, S, E = rl.ModeSamples.of(modes), rx.StateArrays.of(states), rx.EventArrays.of(impacts)
        supported = supported_mask(states, params.extrapolated)
        m_by, s_by, i_by = (_positions_by_episode(df) for df in (modes, states, impacts))
        none = np.zeros(0, dtype=np.int64)
        for ep in sorted(set(m_by) & set(s_by)):
            rows = s_by[ep]
            try:
                cols, summary = rl.relabel_arrays(M.take(m_by[ep]), S.take(rows), supported[rows],
                                                  E.take(i_by.get(ep, none)), cfg.deployment, cfg.physics,
                                                  thresholds, params, rule)
            except rl.RelabelError as exc:
                res["episode_errors"].append({"run_id": run_id, "episode": ep, "error": str(exc)})
                continue
            r = rl.EpisodeRelabel(pd.DataFrame(cols), summary)
            t = r.table
            summary = r.summary
            if rule_only:
                t, summary = _without_online(t, summary)
            t.insert(0, "episode", np.int64(ep))
            t.insert(0, "run_id", run_id)
            tables.append(t)
            summaries.append({"run_id": run_id, "episode": ep, **summary})
        prov = {"inputs": inputs, "parameters": parameters}
        tab = pd.concat(tables, ignore_index=True) if tables else _empty(["run_id", "episode", *rl.RELABEL_COLUMNS])
        ds.write_derived("relabel", tab, prov, part=run_id)
        ds.write_derived("relabel_episodes", pd.DataFrame(summaries), prov, part=run_id)
        res["episodes"] = len(tables)
        if rule_only and tables:
            chosen = pd.concat(tables)["relabel_mode"].to_numpy()
            names = BEHAVIOURS
            counts = ", ".join(f"{n} {int(np.count_nonzero(chosen == i))}" for i, n in enumerate(names))
            res["note"] += f"; the rule chooses: {counts}, none {int(np.count_nonzero(chosen < 0))} of {chosen.size} states"
        dur = ds.episodes(runs=run_id, columns=["episode", "duration_s"])
        res["simulated_s"] = float(dur[dur["episode"].isin([s_["episode"] for s_ in summaries])]["duration_s"].sum())
        res["status"] = "ok"
    except (DppError, OSError) as exc:
        res["error"] = str(exc) if isinstance(exc, DppError) else f"run {run_id}: {exc}"
    finally:
        res["wall_s"] = time.perf_counter() - t_start
    return res


def _rule_only_modes(states: pd.DataFrame, thresholds, row: dict) -> tuple[pd.DataFrame, str]:
    """Mode samples to replay the rule at, for a run without online modes: one per state
    time, online mode HOLD and no online features, the thresholds given (--thresholds),
    else the run's recorded thresholds file, else the hand-tuned defaults."""
    from pipeline.features import HOLD
    from pipeline.params import Thresholds

    if thresholds is not None:
        th, where = thresholds, "--thresholds"
    elif row.get("thresholds_json"):
        from pipeline.controller import load_thresholds

        try:
            th = load_thresholds(row["thresholds_json"])[0]
        except DppError as exc:
            raise StageError(f"run {row['run_id']}: its recorded thresholds are unusable ({exc})") from None
        where = "the run's thresholds file"
    else:
        th, where = Thresholds(), "the hand-tuned defaults (no thresholds recorded; give --thresholds)"
    n = len(states)
    modes = pd.DataFrame({"episode": states["episode"].to_numpy(np.int64), "t_ns": states["t_ns"].to_numpy(np.int64),
                          "mode": np.full(n, HOLD, np.int64), "eta_jpkg": np.full(n, np.nan),
                          "phi_m": np.full(n, np.nan), "kappa_mps": np.full(n, np.nan), "switched": np.zeros(n, bool),
                          "thresholds_version": "", "k1_jpkg": th.k1_jpkg, "k2_m": th.k2_m, "k3_mps": th.k3_mps,
                          "k4_jpkg": th.k4_jpkg})
    note = (f"no online modes (the recording has no controller mode channel): relabel gives the switching rule's "
            f"choice at every re-estimated state with {where}; agreement, causes and switches are not available")
    return modes, note


def _without_online(t: pd.DataFrame, summary: dict) -> tuple[pd.DataFrame, dict]:
    """A rule-only relabel: the columns and counts that compare with the online mode blanked."""
    t = t.copy()
    t["online_mode"] = -1
    t["agree"] = False
    t["exact"] = False
    t["cause"] = "no_online_mode"
    t["online_switch"] = False
    t["spurious"] = False
    summary = {k: (v if k in ("samples", "relabel_switches") else math.nan) for k, v in summary.items()}
    summary["online_modes"] = False
    return t, summary


def relabel_dataset(path: str | os.PathLike, runs: list[str] | None = None, *, thresholds_path: str | None = None,
                    workers: int = 1, executor: Any = "local", ray_address: str | None = None, force: bool = False,
                    progress: Callable[[int], None] | None = None) -> StageSummary:
    """``dpp relabel``: relabel the runs (default: all that have re-estimated states);
    executor as for ``estimate_dataset``."""
    ds = Dataset(path)
    if not isinstance(executor, str):
        workers = executor.workers
    th, sha = None, None
    if thresholds_path:
        from ingest.thresholds import read_thresholds

        doc = read_thresholds(thresholds_path)  # read and parsed once; a bad file is a usage error
        th, sha = list(doc.thresholds), doc.sha256
    chosen = _select_runs(ds, runs)
    tasks = [{"dataset": ds.path, "run_id": r, "force": force, "thresholds": th, "thresholds_sha256": sha}
             for r in chosen]
    t0 = time.perf_counter()
    results = _run_tasks(relabel_run, tasks, workers, executor, ray_address, progress)
    return _summary("relabel", ds, results, time.perf_counter() - t0, workers, executor)


__all__ = ["StageError", "StageSummary", "estimate_dataset", "estimate_run", "relabel_dataset", "relabel_run",
           "warm_up"]
