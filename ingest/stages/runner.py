"""What every per-run stage over a dataset shares (``dpp estimate``, ``dpp relabel``).

A stage is a module-level function ``fn(task) -> RunResult`` run once per run of the
dataset on an executor (ingest.executors: in-process, a spawn process pool or Ray), so
tasks and results are small picklable records, never file contents:

- ``RunTask``: the dataset folder, the run and ``force`` (a stage may extend it with its
  own fields, e.g. relabel's thresholds);
- ``RunResult``: the status of the run (``ok``, ``skipped`` when its parts already hold
  the result of the same inputs and parameters, ``failed``), its error, the episodes
  that could not be processed (``EpisodeError``, warnings), counts and times;
- ``guarded(body, task)``: the one per-run wrapper: a fresh result, the body's
  ``StageError``/``DppError``/``OSError`` turned into a failed result naming the run,
  the wall time always set; ``StageSummary`` collects the results of a stage;
- ``run_stage(...)``: the dataset-level driver (select the runs, one task each, run
  them on the executor, summarise).

The helpers the stages share are here too: the run's row and recorded configuration,
the run selection of ``--runs``, the up-to-date test of a derived part.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from typing import Any, Callable, Sequence

from pipeline.errors import ConfigError, DppError
from pipeline.params import SimConfig

from ingest.dataset import Dataset, DatasetError
from ingest.executors import check_executor_args, executor_for
from ingest.folder import remove_dead_derived_temporaries
from ingest.preload import STAGES as STAGES_PRELOAD

OK, SKIPPED, FAILED = "ok", "skipped", "failed"


class StageError(DppError):
    """One run cannot go through a stage (the message names the run and why)."""


@dataclasses.dataclass(frozen=True)
class RunTask:
    """One run of a dataset to put through a stage."""

    dataset: str
    run_id: str
    force: bool = False  # recompute even when the run's parts are up to date
    check_only: bool = False  # only say whether the run is up to date (status skipped) or not (the stage
    # returns right after its up-to-date test: ``up_to_date``)


@dataclasses.dataclass(frozen=True)
class EpisodeError:
    """An episode a stage could not process (a warning: the run goes on)."""

    run_id: str
    episode: int
    error: str


@dataclasses.dataclass(frozen=True)
class RunFailure:
    """A run that failed, with the error line that names it."""

    run_id: str
    error: str


@dataclasses.dataclass
class RunResult:
    """What a stage did with one run (filled in by the stage's body; ``guarded`` sets
    ``status`` failed and ``error`` when the body raises, and ``wall_s`` always)."""

    run_id: str
    status: str = FAILED  # ok | skipped | failed
    error: str = ""
    episodes: int = 0
    frames: int = 0  # frames searched for the ball (estimate from frames)
    episode_errors: list[EpisodeError] = dataclasses.field(default_factory=list)
    simulated_s: float = 0.0  # recorded seconds of the episodes processed
    wall_s: float = 0.0
    source: str = ""  # estimate: where the detections came from (frames, blobs)
    note: str = ""  # one line for the user (e.g. relabel of a run without online modes)

    def skip_episode(self, episode: int, error: str) -> None:
        self.episode_errors.append(EpisodeError(self.run_id, int(episode), error))


def guarded(body: Callable[[Any, RunResult], None], task: RunTask) -> RunResult:
    """Run ``body(task, result)`` for one run; never raises for a bad run. The body sets
    ``result.status`` to ok or skipped when it gets there; a DppError (the message names
    the run) or an OSError (prefixed with the run) leaves it failed with that error."""
    t_start = time.perf_counter()
    res = RunResult(task.run_id)
    try:
        body(task, res)
    except (DppError, OSError) as exc:
        res.status = FAILED
        res.error = str(exc) if isinstance(exc, DppError) else f"run {task.run_id}: {exc}"
    finally:
        res.wall_s = time.perf_counter() - t_start
    return res


@dataclasses.dataclass
class StageSummary:
    """What one ``dpp estimate`` / ``dpp relabel`` did (``to_dict`` is the --json object)."""

    stage: str
    dataset: str
    runs: int = 0
    done: int = 0
    skipped: int = 0
    failed: list[RunFailure] = dataclasses.field(default_factory=list)
    episode_errors: list[EpisodeError] = dataclasses.field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    workers: int = 1
    executor: str = "local"
    results: list[RunResult] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def exit_code(self) -> int:
        """1 when a run failed; an episode that cannot be processed (a ball lost after a
        handful of frames, say) is reported as a warning and does not fail the stage."""
        return 1 if self.failed else 0

    def lines(self) -> list[str]:
        out = [f"run {f.run_id}: error: {f.error}" for f in self.failed]
        out += [f"run {e.run_id} episode {e.episode}: warning: skipped: {e.error}" for e in self.episode_errors]
        out += [f"run {r.run_id}: note: {r.note}" for r in self.results if r.note]
        return out

    def add(self, r: RunResult) -> None:
        self.results.append(r)
        self.runs += 1
        if r.status == OK:
            self.done += 1
            self.simulated_s += r.simulated_s
        elif r.status == SKIPPED:
            self.skipped += 1
        else:
            self.failed.append(RunFailure(r.run_id, r.error))
        self.episode_errors += r.episode_errors
        self.episodes += r.episodes
        self.frames += r.frames


# a stage's own local pool: its workers forked from a forkserver that loaded the stages' kernels once, and
# this process running runs itself while it starts (ingest.executors.LocalExecutor)
PRELOAD = STAGES_PRELOAD


def run_tasks(fn: Callable[[RunTask], RunResult], tasks: Sequence[RunTask], workers: int, executor: Any,
              ray_address: str | None, progress: Callable[[int], None] | None) -> list[RunResult]:
    """``fn`` over ``tasks`` on ``executor`` ("local", "ray", or an executor object of
    ingest.executors, which is then left open for its owner), results in task order; a
    task whose worker died is a failed result saying so."""
    results: list[RunResult | None] = [None] * len(tasks)
    with executor_for(executor, workers, ray_address, starting_help=True, preload=PRELOAD) as ex:
        for i, r in ex.run(fn, tasks):
            if isinstance(r, BaseException):
                r = RunResult(tasks[i].run_id, error=f"run {tasks[i].run_id}: the worker failed "
                              f"({type(r).__name__}: {r})")
            results[i] = r
            if progress:
                progress(1)
    return [r for r in results if r is not None]


def up_to_date(fn: Callable[[RunTask], RunResult], task: RunTask) -> RunResult | None:
    """The stage's skipped result of ``task`` when its run is up to date (``fn`` run with ``check_only``:
    the same test as the task's, the same result), else None (to be run; also for a run whose test
    failed: the task meets the error itself)."""
    if task.force:
        return None
    r = fn(dataclasses.replace(task, check_only=True))
    return r if r.status == SKIPPED else None


def run_stage(stage: str, fn: Callable[[RunTask], RunResult], path: str | os.PathLike, runs: list[str] | None,
              make_task: Callable[[str, str], RunTask], *, workers: int, executor: Any, ray_address: str | None,
              progress: Callable[[int], None] | None) -> StageSummary:
    """Put the runs (default: all) of the dataset at ``path`` through ``fn``:
    ``make_task(dataset, run_id)`` makes each task. executor: "local" (in-process for one
    worker, else a spawn process pool), "ray", or an executor object (ingest.executors) to
    reuse a pool that is already started.

    Without ``force`` the runs are first tested here, in order, until the first that is not up to date
    (``up_to_date``; ``fn`` must return right after its up-to-date test when ``task.check_only``, its
    skipped result or any other, without doing the run's work: else that work is done here and again
    by the executor): those are skipped, and the executor gets the rest, so a stage whose every run is
    up to date makes no executor (no pool, forkserver or Ray is started for nothing). First of all the
    temporary files that dead writers of this host left in the derived tables' folders are removed
    (ingest.folder.remove_dead_derived_temporaries)."""
    if isinstance(executor, str):  # refused whether or not a run needs the executor (review21 S2)
        check_executor_args(executor, workers, ray_address)
    else:
        workers = executor.workers
    ds = Dataset(path)
    # what a writer of this host left when it died mid-write (a kill -9, a pool worker stopped at a Ctrl-C:
    # ingest.executors) is removed before the stage writes (review21 S3)
    remove_dead_derived_temporaries(ds.path)
    tasks = [make_task(ds.path, r) for r in select_runs(ds, runs)]
    t0 = time.perf_counter()
    results: list[RunResult] = []
    for task in tasks:
        r = up_to_date(fn, task)
        if r is None:
            break
        results.append(r)
        if progress:
            progress(1)
    if len(results) < len(tasks):
        results += run_tasks(fn, tasks[len(results):], workers, executor, ray_address, progress)
    s = StageSummary(stage, ds.path, workers=workers,
                     executor=executor if isinstance(executor, str) else type(executor).__name__)
    for r in results:
        s.add(r)
    s.wall_s = time.perf_counter() - t0
    return s


# ---------------------------------------------------------------------------------------
# what the stages read of a run


def digest(obj: Any) -> str:
    """A short stable hash of a JSON-able object (16 hex digits)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_row(ds: Dataset, run_id: str) -> dict:
    """The run's row of the ``runs`` table (that run's file only, not the whole table:
    a stage calls it once per run)."""
    try:
        row = ds.load("runs", runs=run_id)
    except DatasetError:
        raise StageError(f"run {run_id}: not in the dataset") from None
    if len(row) != 1:
        raise StageError(f"run {run_id}: not in the dataset")
    return row.iloc[0].to_dict()


def run_config(row: dict) -> tuple[SimConfig, str]:
    """The run's rig configuration (its recorded config, else the defaults) and a note."""
    text = row.get("config_json") or ""
    if not text:
        return SimConfig(), "no recorded configuration: default physics and blade geometry"
    from ingest.stages.simulate import config_from_json

    try:
        return config_from_json(text, recorded=True), "recorded configuration"
    except (DppError, ValueError) as exc:
        raise StageError(f"run {row['run_id']}: its recorded configuration is unusable ({exc})") from None


def part_current(ds: Dataset, table: str, run_id: str, inputs: dict, parameters: dict) -> bool:
    """Whether the run's part of ``table`` holds the result of these inputs and parameters
    made by this dpp version."""
    if table not in ds.derived_tables():
        return False
    try:
        prov = ds.provenance(table, run_id)
    except DatasetError:
        return False
    from pipeline.version import __version__

    return prov.get("inputs") == json.loads(json.dumps(inputs, default=str)) and \
        prov.get("parameters") == json.loads(json.dumps(parameters, default=str)) and \
        prov.get("dpp_version") == __version__


def select_runs(ds: Dataset, runs: list[str] | None) -> list[str]:
    """The run ids named by ``--runs`` (full ids or unique prefixes; default: all)."""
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


__all__ = ["EpisodeError", "RunFailure", "RunResult", "RunTask", "StageError", "StageSummary", "digest", "guarded",
           "part_current", "run_config", "run_row", "run_stage", "run_tasks", "select_runs", "up_to_date"]
