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
    if task.check_only:  # not up to date (ingest.stages.runner.up_to_date)
        return
    # only the columns relabelling reads (pipeline.relabel.check_tables names any missing)
    states = ds.load("states", runs=run_id,
                     columns=_present("states", ("episode", "support") + rx.StateArrays.columns()))
    impacts = ds.load("impacts_reestimated", runs=run_id,
                      columns=_present("impacts_reestimated", ("episode",) + rx.EventArrays.columns()))
    modes = ds.load("modes", runs=run_id, columns=("episode",) + rl.REQUIRED_MODES_COLUMNS)
    rule_only = len(modes) == 0
    if rule_only:  # no online modes (a ROS 2 rig without a mode topic): the rule's choice only
        modes, res.note = _rule_only_modes(states, thresholds, row)
    # the whole run in one pass (pipeline.relabel.relabel_run): the episodes with both
    # mode samples and re-estimated states
    rl.check_tables(modes, states, impacts)
    m_ep, s_ep, i_ep = (df["episode"].to_numpy(np.int64) for df in (modes, states, impacts))
    use = np.isin(m_ep, s_ep)
    M, S, E = rl.ModeSamples.of(modes).take(use), rx.StateArrays.of(states), rx.EventArrays.of(impacts)
    supported = supported_mask(states, params.extrapolated)
    cols: dict = {"episode": np.zeros(0, np.int64)}
    counts: dict = {"episode": np.zeros(0, np.int64)}
    if use.any():
        cols, counts = rl.relabel_run(M, m_ep[use], S, s_ep, supported, E, i_ep, cfg.deployment, cfg.physics,
                                      thresholds, params, rule)
        if rule_only:
            cols, counts = _without_online(cols, counts)
    done = counts["episode"]
    prov = {"inputs": inputs, "parameters": parameters}
    for name, c in (("relabel", cols), ("relabel_episodes", counts)):
        n = len(c["episode"])
        table = tb.derived_arrays(name, {"run_id": run_id, **c}, n) if n else tb.derived_table(name, [])
        ds.write_derived(name, table, prov, part=run_id)
    res.episodes = len(done)
    if rule_only and len(done):
        chosen = cols["relabel_mode"]
        chose = ", ".join(f"{n} {int(np.count_nonzero(chosen == i))}" for i, n in enumerate(BEHAVIOURS))
        res.note += f"; the rule chooses: {chose}, none {int(np.count_nonzero(chosen < 0))} of {chosen.size} states"
    dur = ds.episodes(runs=run_id, columns=["episode", "duration_s"])
    res.simulated_s = float(dur[dur["episode"].isin(done)]["duration_s"].sum())
    res.status = OK


def _present(table: str, wanted: tuple[str, ...]) -> list[str]:
    """The columns of ``wanted`` that the derived table's registered schema has (the
    check of the tables names any other that relabelling needs)."""
    names = set(tb.derived_schema(table).names)
    return [c for c in wanted if c in names]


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


def _without_online(cols: dict, counts: dict) -> tuple[dict, dict]:
    """A rule-only relabel: the columns that compare with the online mode blanked, the
    counts that do null (not available)."""
    n = len(cols["episode"])
    cols = {**cols, "online_mode": np.full(n, -1, np.int64), "agree": np.zeros(n, bool), "exact": np.zeros(n, bool),
            "cause": "no_online_mode", "online_switch": np.zeros(n, bool), "spurious": np.zeros(n, bool)}
    k = len(counts["episode"])
    counts = {c: (v if c in ("episode", "samples", "relabel_switches") else np.full(k, None, dtype=object))
              for c, v in counts.items()}
    return cols, counts


def relabel_dataset(path: str | os.PathLike, runs: list[str] | None = None, *, thresholds_path: str | None = None,
                    workers: int = 1, executor: Any = "local", ray_address: str | None = None, force: bool = False,
                    progress: Callable[[int], None] | None = None) -> StageSummary:
    """``dpp relabel``: relabel the runs (default: all that have re-estimated states);
    executor as for ``estimate_dataset``. ``thresholds_path``: replay these thresholds
    instead of the recorded ones (read and parsed once; a bad file is a usage error)."""
    doc = read_thresholds(thresholds_path) if thresholds_path else None
    return run_stage("relabel", relabel_run, path, runs, lambda ds, r: RelabelTask(ds, r, force, thresholds=doc),
                     workers=workers, executor=executor, ray_address=ray_address, progress=progress)


__all__ = ["RELABEL_VERSION", "RelabelTask", "relabel_dataset", "relabel_run"]
