"""``dpp relabel``: the per-run wrapper of pipeline.relabel over a dataset (read and
written through ingest.dataset only; the runner is ingest.stages.runner).

``relabel_dataset`` replays the switching rule on the re-estimated states (``dpp
estimate``) of every run that has them and writes ``relabel`` (one row per mode sample)
and ``relabel_episodes`` (one row per episode: agreement, disagreements per cause, online
and spurious switches), one part per run, the schemas registered in ingest.tables.

Idempotent like ``dpp estimate``: a run whose parts hold the result of the same inputs
(recording hash, the provenance of its states) and parameters (thresholds) is skipped
(``--force`` recomputes it). A run without online modes (a ROS 2 rig without a mode
topic) gets the rule's choice at every state and a note saying so.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable

import numpy as np
import pandas as pd

from pipeline import reestimate as rx
from pipeline import relabel as rl
from pipeline.errors import DppError
from pipeline.modes import BEHAVIOURS
from pipeline.params import Thresholds
from pipeline.support import supported_mask

from ingest import tables as tb
from ingest.dataset import Dataset, DatasetError
from ingest.stages.runner import (OK, SKIPPED, RunResult, RunTask, StageError, StageSummary, digest, guarded,
                                  part_current, run_config, run_row, run_stage)
from ingest.thresholds import ThresholdsFile, read_thresholds

RELABEL_VERSION = "2"  # 2: supported states only


@dataclasses.dataclass(frozen=True)
class RelabelTask(RunTask):
    """A run to relabel; ``thresholds``: the thresholds to replay (``--thresholds``, read
    once by the driver), None for the recorded ones."""

    thresholds: ThresholdsFile | None = None


def _positions_by_episode(df: pd.DataFrame) -> dict[int, np.ndarray]:
    """The row positions of each episode of ``df``, grouped once."""
    if not len(df):
        return {}
    return {int(k): v for k, v in df.groupby("episode", sort=True).indices.items()}


def relabel_run(task: RelabelTask) -> RunResult:
    """Relabel one run; never raises for a bad run."""
    return guarded(_relabel, task)


def _states_provenance(ds: Dataset, run_id: str) -> dict:
    missing = StageError(f"run {run_id}: no re-estimated states (run dpp estimate first)")
    if "states" not in ds.derived_tables():
        raise missing
    try:
        return ds.provenance("states", run_id)
    except DatasetError:
        raise missing from None


def _relabel(task: RelabelTask, res: RunResult) -> None:
    ds = Dataset(task.dataset)
    run_id = task.run_id
    row = run_row(ds, run_id)
    if tb.run_deployment(row.get("metadata_json")):
        raise StageError("it ran a deployment file of N behaviours (dpp simulate --deployment); "
                         "relabel replays the thresholds' palm/catch/juggle only, not a deployment's behaviours "
                         "(not done yet): the run is not relabelled")
    cfg, cfg_note = run_config(row)
    thresholds = task.thresholds.thresholds if task.thresholds is not None else None
    th_sha = task.thresholds.sha256 if task.thresholds is not None else "recorded"
    st_prov = _states_provenance(ds, run_id)
    params = rl.RelabelConfig()
    rule = None
    if cfg.probe_behaviour:
        # a probe run ran one behaviour everywhere: that is the rule to replay
        from pipeline.composition import switching_rule

        rule = switching_rule(Thresholds(), cfg.deployment, cfg.physics, cfg.probe_behaviour)
        cfg_note += f"; probe run: {cfg.probe_behaviour} everywhere"
    inputs = {"run_id": run_id, "recording_sha256": row["sha256"],
              "states": digest({k: st_prov.get(k) for k in ("inputs", "parameters", "created_unix_ns")}),
              "tables": ["modes", "states", "impacts_reestimated"]}
    parameters = {"relabel_version": RELABEL_VERSION, **dataclasses.asdict(params), "thresholds": th_sha,
                  "config": cfg_note}
    if not task.force and part_current(ds, "relabel", run_id, inputs, parameters) and \
            part_current(ds, "relabel_episodes", run_id, inputs, parameters):
        res.status = SKIPPED
        return
    states = ds.load("states", runs=run_id)
    impacts = ds.load("impacts_reestimated", runs=run_id)
    modes = ds.load("modes", runs=run_id)
    rule_only = len(modes) == 0
    if rule_only:  # no online modes (a ROS 2 rig without a mode topic): the rule's choice only
        modes, res.note = _rule_only_modes(states, thresholds, row)
    # the columns are taken once per run and sliced per episode (no pandas per episode)
    rl.check_tables(modes, states, impacts)
    M, S, E = rl.ModeSamples.of(modes), rx.StateArrays.of(states), rx.EventArrays.of(impacts)
    supported = supported_mask(states, params.extrapolated)
    m_by, s_by, i_by = (_positions_by_episode(df) for df in (modes, states, impacts))
    none = np.zeros(0, dtype=np.int64)
    tables, summaries = [], []
    for ep in sorted(set(m_by) & set(s_by)):
        rows = s_by[ep]
        try:
            cols, summary = rl.relabel_arrays(M.take(m_by[ep]), S.take(rows), supported[rows],
                                              E.take(i_by.get(ep, none)), cfg.deployment, cfg.physics,
                                              thresholds, params, rule)
        except rl.RelabelError as exc:
            res.skip_episode(ep, str(exc))
            continue
        t = pd.DataFrame(cols)
        if rule_only:
            t, summary = _without_online(t, summary)
        t.insert(0, "episode", np.int64(ep))
        t.insert(0, "run_id", run_id)
        tables.append(t)
        summaries.append({"run_id": run_id, "episode": ep, **summary})
    prov = {"inputs": inputs, "parameters": parameters}
    ds.write_derived("relabel", tb.derived_table("relabel", tables), prov, part=run_id)
    ds.write_derived("relabel_episodes", tb.derived_table("relabel_episodes", [pd.DataFrame(summaries)]), prov,
                     part=run_id)
    res.episodes = len(tables)
    if rule_only and tables:
        chosen = pd.concat(tables)["relabel_mode"].to_numpy()
        counts = ", ".join(f"{n} {int(np.count_nonzero(chosen == i))}" for i, n in enumerate(BEHAVIOURS))
        res.note += f"; the rule chooses: {counts}, none {int(np.count_nonzero(chosen < 0))} of {chosen.size} states"
    dur = ds.episodes(runs=run_id, columns=["episode", "duration_s"])
    res.simulated_s = float(dur[dur["episode"].isin([s_["episode"] for s_ in summaries])]["duration_s"].sum())
    res.status = OK


def _rule_only_modes(states: pd.DataFrame, thresholds: Thresholds | None, row: dict) -> tuple[pd.DataFrame, str]:
    """Mode samples to replay the rule at, for a run without online modes: one per state
    time, online mode HOLD and no online features, the thresholds given (--thresholds),
    else the run's recorded thresholds file, else the hand-tuned defaults."""
    from pipeline.features import HOLD

    if thresholds is not None:
        th, where = thresholds, "--thresholds"
    elif row.get("thresholds_json"):
        try:
            th = ThresholdsFile.from_text(row["thresholds_json"]).thresholds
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
    """A rule-only relabel: the columns that compare with the online mode blanked, the
    counts that do null (not available)."""
    t = t.copy()
    t["online_mode"] = -1
    t["agree"] = False
    t["exact"] = False
    t["cause"] = "no_online_mode"
    t["online_switch"] = False
    t["spurious"] = False
    summary = {k: (v if k in ("samples", "relabel_switches") else None) for k, v in summary.items()}
    return t, summary


def relabel_dataset(path: str | os.PathLike, runs: list[str] | None = None, *, thresholds_path: str | None = None,
                    workers: int = 1, executor: Any = "local", ray_address: str | None = None, force: bool = False,
                    progress: Callable[[int], None] | None = None) -> StageSummary:
    """``dpp relabel``: relabel the runs (default: all that have re-estimated states);
    executor as for ``estimate_dataset``. ``thresholds_path``: replay these thresholds
    instead of the recorded ones (read and parsed once; a bad file is a usage error)."""
    doc = read_thresholds(thresholds_path) if thresholds_path else None
    return run_stage("relabel", relabel_run, path, runs, lambda ds, r: RelabelTask(ds, r, force, doc),
                     workers=workers, executor=executor, ray_address=ray_address, progress=progress)


__all__ = ["RELABEL_VERSION", "RelabelTask", "relabel_dataset", "relabel_run"]
