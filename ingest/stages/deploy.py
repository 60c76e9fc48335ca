"""``dpp deploy``: search a deployment's set points and gains with the simulator in the loop.

optuna (a well-kept optimisation library; TPE sampler seeded with --seed) proposes points
of pipeline.deploy.search_space(base); each candidate (pipeline.deploy.candidate) is scored
in closed loop on the same --throws default throws (pipeline.deploy.run_throws, the throws
split over --workers local processes, or over Ray tasks: a local Ray, or a cluster) and its
Score.value is maximised (success first, then time to goal: pipeline.deploy.OBJECTIVES). The budget is --trials candidates in all: the study lives in
OUT/study.journal (optuna's JournalStorage, a plain append-only file), so a killed or
finished search re-run with the same OUT resumes and only runs the trials still missing.
Writes OUT/candidates.parquet (one row per finished candidate: trial, its parameters, n,
successes, rate, median time, value, wall time) and OUT/deployment.json (the best candidate,
with the search's evidence) and OUT/base_deployment.json (the base, trial 0, as it was
scored: with its refitted domains under --fit-probes), atomically, after every trial, and at the end
OUT/importance.json (each parameter's importance, optuna's PED-ANOVA evaluator); a re-run of
a finished search writes nothing (the same files are kept). ``dpp report --search OUT`` draws
them (ingest/deploystudy.py reads the folder).
"""

from __future__ import annotations

import dataclasses
import filecmp
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Callable

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.deploy import (OBJECTIVES, DomainRefit, base_point, candidate, fit_domains, run_throws, score,
                             search_space)
from pipeline.deployment import DeploymentSpec, dump_deployment, load_deployment
from pipeline.errors import ConfigError
from pipeline.params import SimConfig
from pipeline.version import __version__

from ingest import atomic
from ingest.deploystudy import BASE, CANDIDATES, CHOSEN, IMPORTANCE, STUDY
from ingest.executors import make_executor

IMPORTANCE_METHOD = "PED-ANOVA (optuna.importance.PedAnovaImportanceEvaluator)"


@dataclasses.dataclass(frozen=True)
class DeployResult:
    out: str
    trials: int           # finished candidates in the study
    ran: int              # ... of them run by this call
    best_trial: int
    best_value: float
    best_rate: float
    best_median_time_s: float
    wall_s: float


def _throws_task(item: tuple) -> list:
    """One worker's share of a candidate's throws: run_throws(cfg, spec, seed, episodes)."""
    return run_throws(*item)


def evaluate_throws(cfg: SimConfig, spec: DeploymentSpec, seed: int, throws: int, pool) -> list:
    """(episode, outcome, duration) of throws 0..throws-1 under spec, split over ``pool``'s
    workers (an executor of ingest.executors: LocalExecutor, RayExecutor; in this process
    without one), in episode order."""
    eps = list(range(throws))
    if pool is None:
        return run_throws(cfg, spec, seed, eps)
    n = pool.workers
    parts = []
    for _i, part in pool.run(_throws_task, [(cfg, spec, seed, eps[i::n]) for i in range(n)]):
        if isinstance(part, BaseException):  # a worker process died
            raise part
        parts.append(part)
    return sorted(r for part in parts for r in part)


def _same_file(old: str, new: str) -> bool:
    return filecmp.cmp(old, new, shallow=False)


def _domains_note(refit: DomainRefit | None, trial) -> str:
    """How a trial's domains came to be: the base's, or fitted (behaviour -> fitted / kept: why)."""
    if refit is None:
        return "the base deployment's"
    return (f"fitted for every candidate from {refit.probes} probes per behaviour (seed {refit.seed}, target "
            f"{refit.target}): {trial.user_attrs.get('domains', {})}")


def _write(out: Path, study, base: DeploymentSpec, seed: int, throws: int, refit: DomainRefit | None) -> None:
    rows = []
    for t in study.trials:
        if t.state.name != "COMPLETE":
            continue
        rows.append({"trial": t.number, **{f"param.{k}": v for k, v in sorted(t.params.items())},
                     "n": t.user_attrs["n"], "successes": t.user_attrs["successes"],
                     "rate": t.user_attrs["rate"], "median_time_s": t.user_attrs["median_time_s"],
                     "value": t.value, "wall_s": t.user_attrs["wall_s"],
                     **({"domains_fitted": int(t.user_attrs.get("domains_fitted", 0))} if refit else {})})
    with atomic.replacing(out / CANDIDATES, same=_same_file) as tmp:  # the same candidates: nothing written
        pq.write_table(pa.Table.from_pandas(pd.DataFrame(rows), preserve_index=False), tmp, compression="zstd")
    best = study.best_trial
    base_trial = 0 if study.trials and "fixed_params" in study.trials[0].system_attrs else None
    evidence = {"search": "optuna TPE", "seed": seed, "throws": throws, "trials": len(rows), "base_trial": base_trial,
                "best_trial": best.number, "rate": best.user_attrs["rate"],
                "median_time_s": best.user_attrs["median_time_s"], "value": best.value,
                "domains": _domains_note(refit, best)}
    chosen = (load_deployment(best.user_attrs["spec_json"])[0] if "spec_json" in best.user_attrs
              else candidate(base, best.params))
    text = dump_deployment(chosen, {"note": "chosen by dpp deploy", "evidence": evidence, "dpp_version": __version__})
    atomic.update_text(out / CHOSEN, text)
    first = study.trials[0] if base_trial == 0 and study.trials[0].state.name == "COMPLETE" else None
    if first is not None and "spec_json" in first.user_attrs:  # the base as scored (its domains refitted with refit)
        atomic.update_text(out / BASE, dump_deployment(load_deployment(first.user_attrs["spec_json"])[0], {
            "note": "the base deployment as dpp deploy scored it (trial 0)", "evidence": {
                "trial": 0, "rate": first.user_attrs["rate"], "median_time_s": first.user_attrs["median_time_s"],
                "domains": _domains_note(refit, first)},
            "dpp_version": __version__}))


def _write_importance(out: Path, study) -> None:
    """OUT/importance.json: the importance of each searched parameter for the value over the
    finished candidates (optuna's PED-ANOVA, deterministic, no extra dependency; optuna
    reports them equal when the trials are too few), or why there is none."""
    import warnings

    import optuna

    done = [t for t in study.trials if t.state.name == "COMPLETE"]
    doc: dict = {"method": IMPORTANCE_METHOD, "trials": len(done), "importance": {}}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            imp = optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.PedAnovaImportanceEvaluator())
        doc["importance"] = {k: float(v) for k, v in sorted(imp.items())}
        doc["warnings"] = sorted({str(w.message) for w in caught})
    except (ValueError, RuntimeError) as exc:  # e.g. a single candidate, or parameters that never varied
        doc["why_none"] = str(exc)
    atomic.update_text(out / IMPORTANCE, json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n")


def deploy(cfg: SimConfig, base: DeploymentSpec, out_dir: str | os.PathLike, trials: int, throws: int,
           seed: int, workers: int = 1, progress: Callable[[int], None] | None = None,
           refit: DomainRefit | None = None, objective: str = OBJECTIVES[0], executor: str = "local",
           ray_address: str | None = None, keys: tuple[str, ...] | None = None) -> DeployResult:
    """Run (or resume) the search of the module docstring until the study in out_dir has
    ``trials`` finished candidates; returns what it did and the best candidate. ``refit``:
    each candidate's domains fitted from probes before it is scored (pipeline.deploy
    .fit_domains, in this process), else every candidate keeps the base's domains.
    ``objective``: the Score.value maximised (pipeline.deploy.OBJECTIVES). ``executor``
    "local" (in this process for one worker, else a spawn process pool) or "ray" (a local
    Ray with ``workers`` CPUs, or the cluster at ``ray_address`` / RAY_ADDRESS): the same
    throws, so the same candidates either way. A study is resumed only with the base,
    throws, seed, refit, objective and search space (pipeline.deploy.SEARCH) it was
    started with (ConfigError naming the setting otherwise: its candidates would not be
    comparable). ``keys``: search only these keys of search_space(base) (the rest keep the
    base's values; ConfigError naming any other key)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    storage = JournalStorage(JournalFileBackend(str(out / STUDY)))
    study = optuna.create_study(study_name="dpp-deploy", storage=storage, direction="maximize",
                                sampler=optuna.samplers.TPESampler(seed=seed), load_if_exists=True)
    space = search_space(base, cfg.robot)  # (holding the base's own values)
    if keys is not None:
        unknown = sorted(set(keys) - set(space))
        if unknown or not keys:
            raise ConfigError(f"--keys: {unknown or 'none given'}: expected some of {', '.join(sorted(space))}")
        space = {k: v for k, v in space.items() if k in keys}
    settings = {"base_sha256": hashlib.sha256(dump_deployment(base).encode()).hexdigest(), "throws": throws,
                "seed": seed, "refit": dataclasses.asdict(refit) if refit is not None else None,
                "space": {k: list(v) for k, v in space.items()}}
    if objective != OBJECTIVES[0]:  # studies begun before objectives existed resume as they were
        settings["objective"] = objective
    kept = study.user_attrs.get("settings")
    if kept is None and not study.trials:
        study.set_user_attr("settings", settings)
    elif kept is not None and kept != settings:
        key = next(k for k in (*settings, *kept) if kept.get(k) != settings.get(k))
        raise ConfigError(f"{out / STUDY}: the study was started with {key} = {kept.get(key)!r}, not "
                          f"{settings.get(key)!r}; resume it with the same settings or choose a new --out")
    if not study.trials:  # the base deployment is the first candidate (the space holds its values)
        study.enqueue_trial({k: v for k, v in base_point(base, cfg.robot).items() if k in space})
    t0 = time.perf_counter()
    ran = 0
    # spawn processes, as every dpp pool, or Ray tasks; one local worker: this process
    pool = make_executor(executor, workers, ray_address)
    try:
        while sum(t.state.name == "COMPLETE" for t in study.trials) < trials:
            trial = study.ask()
            point = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in space.items()}
            t1 = time.perf_counter()
            spec = candidate(base, point)
            if refit is not None:
                spec, what = fit_domains(spec, cfg, refit)
                trial.set_user_attr("domains", what)
                trial.set_user_attr("domains_fitted", sum(v == "fitted" for v in what.values()))
            trial.set_user_attr("spec_json", dump_deployment(spec))
            sc = score(cfg, evaluate_throws(cfg, spec, seed, throws, pool), objective)
            for key, v in (("n", sc.n), ("successes", sc.successes), ("rate", sc.rate),
                           ("median_time_s", sc.median_time_s), ("wall_s", time.perf_counter() - t1)):
                trial.set_user_attr(key, v)
            study.tell(trial, sc.value)
            ran += 1
            _write(out, study, base, seed, throws, refit)
            if progress is not None:
                progress(1)
    finally:
        pool.close()
    if ran == 0 and study.trials:
        _write(out, study, base, seed, throws, refit)
    _write_importance(out, study)
    best = study.best_trial
    return DeployResult(str(out), sum(t.state.name == "COMPLETE" for t in study.trials), ran, best.number,
                        float(best.value), float(best.user_attrs["rate"]), float(best.user_attrs["median_time_s"]),
                        time.perf_counter() - t0)
