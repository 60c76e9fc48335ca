"""``dpp simulate``: run batches of simulated episodes and record them as MCAP files.

The simulator (pipeline.simulator) produces plain arrays; this module owns the files.
Episodes are grouped ``episodes_per_file`` to a recording named
``sim-s<seed>-e<first episode>.mcap``; each file is written under a ``.partial`` name and
renamed when complete, so a crashed run never leaves a half file that looks finished.
Every episode draws from its own generator ``default_rng([seed, episode])``, and the
fixed hot-pixel pattern of the two cameras from ``default_rng([seed, 2**32 - 1])``, so
the files are bit-identical whatever the number of workers or the file grouping order.

``resume=True`` finishes an interrupted batch: the planned recordings already complete
in the folder (renamed from ``.partial``, and recorded with the same seed, episodes,
configuration and thresholds) are kept and their episodes' results read back from them;
``.partial`` leftovers are removed and only the missing recordings are simulated, so the
folder ends byte-identical to an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.version import __version__
from pipeline import camera as cam
from pipeline.errors import ConfigError, DppError
from pipeline.params import SimConfig
from pipeline.controller import ControlLaw, deployment_law
from pipeline.outcomes import task_outcome
from pipeline.simulator import EpisodeResult, EpisodeRunner, hot_pixels, sim_control_law
from pipeline.stats import wilson_interval

from ingest.recording import channels as ch
from ingest.recording.mcapout import SIM_ZSTD_LEVEL
from ingest.executors import executor_for
from ingest.recording.recorder import Recorder, RunMetadata
from ingest.deployment import DeploymentFile
from ingest.stages.segmentwrite import end_episode, write_segment
from ingest.stages.writethread import WriteThread
from ingest.thresholds import ThresholdsFile

@dataclasses.dataclass(frozen=True)
class SimJob:
    """One recording to produce: episodes [first, first + count) of a seeded batch."""

    path: str
    seed: int
    first: int
    count: int
    config_json: str
    thresholds: ThresholdsFile  # parsed once by the command; its text goes into the recording
    deployment: DeploymentFile | None = None  # --deployment: the controller runs it (its text is recorded too)


@dataclasses.dataclass(frozen=True)
class EpisodeRecord:
    """What the batch keeps of one simulated episode (the summary counts them; ``dpp
    evaluate`` pairs them by episode)."""

    episode: int
    outcome: str  # a name of pipeline.outcomes.OUTCOMES
    duration_s: float
    time_to_rest_s: float  # NaN when the ball never came to rest
    n_impacts: int
    n_switches: int
    obstacle: str = ""  # the box of a hit_obstacle / paddle_collision end, else ""

    @classmethod
    def of(cls, res: EpisodeResult) -> "EpisodeRecord":
        return cls(res.episode, res.outcome, res.duration_s, res.time_to_rest_s, res.n_impacts, res.n_switches,
                   res.obstacle or "")


@dataclasses.dataclass(frozen=True)
class SimSummary:
    """What a batch produced (the fields of ``dpp simulate --json``)."""

    out_dir: str
    files: list[str]
    episodes: int
    outcomes: dict[str, int]
    success_rate: float
    success_interval: list[float]
    median_time_to_rest_s: float
    simulated_s: float
    wall_s: float
    throw_preset: str
    frames: bool
    probe: str
    resumed_files: int = 0  # recordings kept from an interrupted run (--resume)
    results: list[EpisodeRecord] = dataclasses.field(default_factory=list)  # per episode, sorted
    # "hit_obstacle:<box>" / "paddle_collision:<box>" -> episodes; only with a workspace
    by_obstacle: dict[str, int] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        """The JSON summary (without the per-episode results; by_obstacle only when there is one)."""
        d = dataclasses.asdict(self)
        d.pop("results")
        if not d["by_obstacle"]:
            d.pop("by_obstacle")
        return d


def config_json(cfg: SimConfig) -> str:
    """Stable JSON text of a SimConfig (stored in the run metadata)."""
    return json.dumps(cfg.to_dict(), sort_keys=True)


def config_from_json(text: str, recorded: bool = False) -> SimConfig:
    """Inverse of ``config_json``; recorded=True for a run's recorded configuration read back
    (values once allowed are taken: pipeline.params.config_from_dict)."""
    from pipeline.params import config_from_dict

    return config_from_dict(json.loads(text), recorded=recorded)


def check_batch_args(episodes: int, seed: int, workers: int, per_file: int) -> None:
    """ConfigError naming the flag when a batch argument is out of range."""
    if episodes < 1:
        raise ConfigError(f"--episodes: expected at least 1, got {episodes}")
    if workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {workers}")
    if per_file < 1:
        raise ConfigError(f"--per-file: expected at least 1, got {per_file}")
    if seed < 0 or seed >= 2**32 - 1:
        raise ConfigError(f"--seed: expected an integer in [0, 2**32 - 1), got {seed}")


def plan_jobs(out_dir: Path, episodes: int, seed: int, per_file: int, cfg: SimConfig,
              thresholds: ThresholdsFile, workers: int = 1, resume: bool = False,
              deployment: DeploymentFile | None = None) -> list[SimJob]:
    """The recordings of a batch, refusing a folder that already holds recordings (with
    ``resume``: recordings that are not part of this batch)."""
    check_batch_args(episodes, seed, workers, per_file)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: expected a folder, got an existing file")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create the folder ({exc.strerror})") from None
    cj = config_json(cfg)
    jobs = []
    for first in range(0, episodes, per_file):
        kind = f"probe-{cfg.probe_behaviour}" if cfg.probe_behaviour else "sim"
        name = f"{kind}-s{seed}-e{first:06d}.mcap"
        jobs.append(SimJob(str(out_dir / name), seed, first, min(per_file, episodes - first), cj, thresholds,
                           deployment))
    existing = sorted(p.name for p in out_dir.glob("*.mcap"))
    if existing and not resume:
        raise ConfigError(f"{out_dir}: already holds {len(existing)} recording(s) (e.g. {existing[0]}); "
                          "refusing to overwrite: choose an empty --out folder (or --resume an interrupted "
                          "run with the same arguments)")
    planned = {os.path.basename(j.path) for j in jobs}
    foreign = [n for n in existing if n not in planned]
    if foreign:
        raise ConfigError(f"{out_dir}: --resume: {len(foreign)} recording(s) are not part of this batch "
                          f"(e.g. {foreign[0]}: other --episodes, --per-file, --seed or --probe?); "
                          "resume with the arguments of the interrupted run, or choose an empty --out folder")
    return jobs


def job_law(job: SimJob, cfg: SimConfig) -> ControlLaw:
    """The control law of a job: its deployment file's behaviours (with the workspace boxes
    of the safe rule) when it has one, else the thresholds' palm/catch/juggle."""
    if job.deployment is None:
        return sim_control_law(job.thresholds.thresholds, cfg)
    return deployment_law(job.deployment.spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())


def _metadata(job: SimJob, cfg: SimConfig) -> RunMetadata:
    dep = {}
    if job.deployment is not None:
        dep = {"deployment_json": job.deployment.text, "deployment_sha256": job.deployment.sha256,
               "behaviour_names": json.dumps([*job_law(job, cfg).behaviour_names, "hold"])}
    return RunMetadata(source="sim", software_version=__version__, seed=str(job.seed),
                       config_json=job.config_json, thresholds_json=job.thresholds.text,
                       thresholds_sha256=job.thresholds.sha256,
                       frame_encoding=cfg.frame_encoding if cfg.frames else "raw",
                       created_by=f"dpp simulate{' --probe ' + cfg.probe_behaviour if cfg.probe_behaviour else ''}"
                                  f"{' --deployment' if job.deployment is not None else ''}"
                                  f" (episodes {job.first}..{job.first + job.count - 1})", **dep)


def completed_results(job: SimJob) -> list[EpisodeRecord]:
    """The episodes' results of a recording a previous run completed for ``job``;
    ConfigError when it was recorded with other arguments or cannot be read."""
    from ingest.recording.reader import iter_decoded, read_info

    try:
        info = read_info(job.path)
    except DppError as exc:
        raise ConfigError(f"--resume: {exc}; remove it to simulate it again") from None
    want = dataclasses.asdict(_metadata(job, config_from_json(job.config_json)))
    have = info.metadata.get(ch.METADATA_RUN, {})
    for key in ("software_version", "seed", "config_json", "thresholds_json", "frame_encoding", "created_by",
                "deployment_json"):
        if have.get(key, "") != want[key]:
            raise ConfigError(f"--resume: {job.path} was recorded with another {key.replace('_json', '')} "
                              f"(metadata dpp.run.{key} differs from this run's); resume with the arguments "
                              "of the interrupted run, or choose an empty --out folder")
    eps = {e.episode: e for e in info.episodes}
    if not info.complete or sorted(eps) != list(range(job.first, job.first + job.count)) \
            or any(e.outcome is None or e.start_t_ns is None for e in eps.values()):
        raise ConfigError(f"--resume: {job.path} does not hold episodes {job.first}..{job.first + job.count - 1} "
                          "complete; remove it to simulate it again")
    impacts = dict.fromkeys(eps, 0)
    switches = dict.fromkeys(eps, 0)
    for m in iter_decoded(job.path, [ch.TRUTH_IMPACTS, ch.CONTROLLER_MODE], log_time_order=False):
        if m.topic == ch.CONTROLLER_MODE:
            switches[m.scalars["episode"]] += int(np.count_nonzero(m.data["switched"]))
        elif m.scalars["kind"] == 0:
            impacts[m.scalars["episode"]] += 1
    return [EpisodeRecord(k, e.outcome, (e.end_t_ns - e.start_t_ns) / 1e9, e.time_to_rest_s, impacts[k],
                          switches[k]) for k, e in sorted(eps.items())]


def run_job(job: SimJob, on_episode: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeRecord]:
    """Simulate and record one file; returns the episodes' records."""
    cfg = config_from_json(job.config_json)
    th, version = job.thresholds.thresholds, job.thresholds.version
    law = job_law(job, cfg)
    behaviours = None if job.deployment is None else (law.rule.table, cfg.physics.gravity_mps2)
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, job.seed)
    meta = _metadata(job, cfg)
    partial = job.path + ".partial"
    if os.path.exists(partial):
        os.remove(partial)
    calibration = {name: calib.foxglove_fields(i) for i, name in enumerate(calib.names)}
    results = []
    poses = {name: calib.camera_pose(i) for i, name in enumerate(calib.names)}
    boxes = [(b.name, b.min_m, b.max_m) for b in cfg.workspace.boxes]
    c = cfg.workspace.cup
    rec = Recorder.open(partial, meta, calibration, camera_poses=poses, obstacles=boxes,
                        cup=None if c is None else (c.centre_m, c.inner_radius_m, c.wall_m, c.rim_height_m),
                        frame_encoding=meta.frame_encoding,
                        jpeg_quality=cfg.jpeg_quality,
                        zstd_level=None if cfg.frames else SIM_ZSTD_LEVEL,
                        extra_metadata={ch.METADATA_CALIBRATION: {"stereo_json": json.dumps(calib.to_dict(),
                                                                                            sort_keys=True)}})
    # without frames the recording is written on a thread while the next segment is
    # simulated; with frames a segment's images are a view into the runner's buffer, which
    # the next segment overwrites, so each is written before the loop goes on
    writer = None if cfg.frames else WriteThread()
    put = writer.submit if writer is not None else _call
    try:
        t0_ns = 0
        for ep in range(job.first, job.first + job.count):
            rng = np.random.default_rng([job.seed, ep])
            runner = EpisodeRunner(cfg, calib, law, rng, episode=ep, hot_pixels=hot)
            init = runner.initial
            put(rec.episode_start, ep, t0_ns, seed=job.seed, pos_m=init[:3], vel_mps=init[3:])
            for seg in runner.segments():
                put(write_segment, rec, ep, t0_ns, seg, th, version, behaviours)
            res = runner.result()
            end_ns = t0_ns + int(round(res.duration_s * 1e9))
            put(end_episode, rec, ep, end_ns, res.outcome, res.time_to_rest_s, obstacle=res.obstacle)
            results.append(EpisodeRecord.of(res))
            if on_episode is not None:
                on_episode(res)
            t0_ns = end_ns + int(round(cfg.episode.gap_s * 1e9))
    finally:
        try:
            if writer is not None:
                writer.close()
        finally:
            rec.close()
    os.replace(partial, job.path)
    return results


def _call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
    fn(*args, **kwargs)


def _run_job_worker(job: SimJob) -> list[EpisodeRecord]:
    return run_job(job)


def simulate_batch(out_dir: str | os.PathLike, episodes: int, seed: int, cfg: SimConfig,
                   thresholds: ThresholdsFile | str, *, workers: int = 1, per_file: int = 10,
                   progress: Callable[[int], None] | None = None, resume: bool = False,
                   executor: Any = "local", ray_address: str | None = None,
                   deployment: DeploymentFile | None = None) -> SimSummary:
    """Simulate ``episodes`` episodes into ``out_dir``; ``progress(n)`` is called with the
    number of newly finished episodes. ``resume``: keep the complete recordings of an
    interrupted run of the same batch and simulate only the missing ones. ``deployment``:
    the controller runs this deployment file of N behaviours (recorded in dpp.run, with the
    behaviour that ran on /controller/behaviour) instead of the thresholds' palm/catch/
    juggle; the thresholds file is still recorded (the K's of /controller/mode).

    executor: "local" (in-process for one worker, else a spawn process pool), "ray" (a
    local Ray, or the cluster at ``ray_address`` / RAY_ADDRESS: every node then needs dpp
    and a shared ``out_dir``), or an executor object of ``ingest.executors``. Each file is
    one task whose content depends only on the batch arguments, so the recordings are
    byte-identical whichever executor ran them."""
    if deployment is not None and cfg.probe_behaviour:
        raise ConfigError("--deployment with --probe: a probe runs one behaviour of the thresholds' "
                          "palm/catch/juggle; probe a deployment's behaviours with benchmarks/bench_domainfit.py")
    if not isinstance(thresholds, ThresholdsFile):
        thresholds = ThresholdsFile.from_text(thresholds)  # fail early, before any file is made
    all_jobs = plan_jobs(Path(out_dir), episodes, seed, per_file, cfg, thresholds, workers, resume, deployment)
    t_start = time.perf_counter()
    results: list[EpisodeRecord] = []
    jobs = []
    for job in all_jobs:
        if resume and os.path.exists(job.path):
            kept = completed_results(job)
            results += kept
            if progress:
                progress(len(kept))
        else:
            jobs.append(job)
    if isinstance(executor, str) and executor == "local" and workers <= 1:
        for job in jobs:  # in this process, with progress per episode
            results += run_job(job, (lambda _r: progress(1)) if progress else None)
    elif jobs:
        with executor_for(executor, workers, ray_address) as ex:
            for _i, out in ex.run(_run_job_worker, jobs):
                if isinstance(out, BaseException):
                    raise out  # as the task raised it (a worker that died: the pool's error)
                results += out
                if progress:
                    progress(len(out))
    wall = time.perf_counter() - t_start
    summary = summarize(str(out_dir), [j.path for j in all_jobs], results, wall, cfg)
    return dataclasses.replace(summary, resumed_files=len(all_jobs) - len(jobs))


def summarize(out_dir: str, files: list[str], results: list[EpisodeRecord], wall_s: float,
              cfg: SimConfig) -> SimSummary:
    """Outcome counts, success rate with its 95 % Wilson interval, median time to rest; with
    a cup in the workspace the task's success is placed (pipeline.outcomes.task_outcome)."""
    results = sorted(results, key=lambda r: r.episode)
    goal = task_outcome(cfg.workspace.cup is not None)
    outcomes = {name: 0 for name in ("success", "dropped", "out_of_reach", "timeout")}
    by_obstacle: dict[str, int] = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
        if r.obstacle:
            key = f"{r.outcome}:{r.obstacle}"
            by_obstacle[key] = by_obstacle.get(key, 0) + 1
    n = len(results)
    k = outcomes.get(goal, 0)
    lo, hi = wilson_interval(k, n)
    rests = [r.time_to_rest_s for r in results if r.outcome == goal]
    return SimSummary(out_dir=out_dir, files=files, episodes=n, outcomes=outcomes,
                      success_rate=k / n if n else math.nan, success_interval=[lo, hi],
                      median_time_to_rest_s=float(np.median(rests)) if rests else math.nan,
                      simulated_s=float(sum(r.duration_s for r in results)), wall_s=wall_s,
                      throw_preset=cfg.throw_preset, frames=cfg.frames, probe=cfg.probe_behaviour,
                      results=results, by_obstacle=dict(sorted(by_obstacle.items())))


__all__ = ["EpisodeRecord", "SimJob", "SimSummary", "check_batch_args", "completed_results", "simulate_batch", "run_job",
           "write_segment", "sim_control_law", "job_law"]
