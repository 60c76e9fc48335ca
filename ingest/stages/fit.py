"""``dpp fit``: K1-K4 from a dataset, written as a thresholds file the live controller loads.

Loading and saving only; the fit itself is pipeline.fit.fit_deployment (pure). Reads the
dataset through ingest.dataset: the online mode trace (``modes``), the ball states (the
re-estimated ``states`` table when ``dpp estimate`` has run, else the online ``observer``
estimates, valid rows only; truth is never used, a rig has none), the ``episodes`` and
the runs (to count the balls lost during the observer's lock-on per kind of run). Writes
the labelled invocations as the derived table ``invocations`` and ``thresholds.json``
atomically, with the evidence, the route from juggle to the task goal and the chain of
the fitted composition. Thresholds whose chain is broken (a behaviour never reached) are
refused unless ``allow_broken_chain``; with too little evidence, no probe data for a
behaviour, all invocations failed or non-finite features it refuses with a clear error
and writes no thresholds file.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from pipeline.version import __version__
from pipeline.columns import STATE_COLUMNS
from pipeline.controller import dump_thresholds
from pipeline.fit import FitConfig, FitError, fit_deployment
from pipeline.invocations import LabelConfig
from pipeline.params import Deployment, Physics
from pipeline.support import supported_states

from ingest import atomic
from ingest import tables as tb
from ingest.dataset import Dataset
from ingest.stages.runner import digest as digest_of
from ingest.stages.runner import part_current

STATE_COLS = ["run_id", "episode", "t_ns", *STATE_COLUMNS]


def dataset_sha256(ds: Dataset) -> str:
    """Content hash of a dataset: its runs' recording hashes, sorted."""
    runs = ds.runs(columns=["run_id", "sha256"])
    text = "\n".join(f"{r}:{s}" for r, s in sorted(zip(runs.run_id, runs.sha256)))
    return hashlib.sha256(text.encode()).hexdigest()


def _states(ds: Dataset) -> tuple[pd.DataFrame, str]:
    if "states" in ds.derived_tables():
        st = supported_states(ds.load("states"))  # measured or bridged, never extrapolated
        return st[[c for c in STATE_COLS if c in st.columns]], "states"
    ob = ds.load("observer", columns=STATE_COLS + ["valid", "finite"])
    ob = ob[ob["valid"] & ob["finite"]]
    return ob[STATE_COLS], "observer"


def _run_kinds(ds: Dataset) -> dict[str, str]:
    from ingest.tables import run_kinds

    return run_kinds(ds.runs(columns=["run_id", "config_json", "source"]))


FIT_STEPS = 3
"""Steps ``fit_dataset`` reports to ``progress``: tables loaded, thresholds fitted, files written."""


def fit_dataset(path: str | os.PathLike, out: str | os.PathLike, cfg: FitConfig = FitConfig(),
                near_goal_m: float = 0.05, seed: int = 0, allow_broken_chain: bool = False,
                progress: Callable[[int], None] | None = None) -> dict:
    """Fit thresholds from the dataset at ``path`` into the file ``out``; returns a summary.

    Thresholds that break the prepares chain (a behaviour is never reached) are refused
    with FitError naming the broken link, unless ``allow_broken_chain``. ``progress(1)`` is
    called after each of the ``FIT_STEPS`` steps."""
    tick = progress or (lambda _n: None)
    label = LabelConfig(near_goal_m=near_goal_m)
    ds = Dataset(path)
    if not ds.run_ids:
        raise FitError(f"{ds.path}: the dataset holds no runs; ingest recordings first (dpp ingest)")
    dep, phys = Deployment(), Physics()
    runs = ds.runs(columns=["run_id", "metadata_json"])
    left_out = {str(r) for r, m in zip(runs["run_id"], runs["metadata_json"]) if tb.run_deployment(m)}
    if left_out and len(left_out) == len(runs):
        raise FitError(f"{ds.path}: every run ran a deployment file of N behaviours (dpp simulate --deployment); "
                       "dpp fit fits the thresholds' palm/catch/juggle from runs of a thresholds file (fit a "
                       "deployment's domains: benchmarks/bench_domainfit.py)")
    modes = ds.load("modes", columns=["run_id", "episode", "t_ns", "mode"])
    episodes = ds.episodes()
    modes, episodes = (df[~df["run_id"].isin(left_out)] for df in (modes, episodes))  # their modes are N behaviours'
    states, source = _states(ds)
    if len(states) == 0:
        raise FitError(f"{ds.path}: no usable ball states (table {source} is empty)")
    tick(1)
    try:
        fit = fit_deployment(modes, states, episodes, cfg, label, dep, phys, np.random.default_rng(seed),
                             _run_kinds(ds))
    except FitError as exc:
        raise FitError(f"{ds.path}: {exc}") from None
    tick(1)
    th = fit.thresholds
    chain = list(fit.chain.problems)
    if chain and not allow_broken_chain:
        raise FitError(f"the fitted thresholds K1={th.k1_jpkg:.4g} K2={th.k2_m:.4g} K3={th.k3_mps:.4g} "
                       f"K4={th.k4_jpkg:.4g} break the prepares chain: {'; '.join(chain)}. No valid catch box "
                       f"contains juggle's goal; deploying them would leave the ball juggling. Probe more "
                       f"(catch states near juggle's goal energy) or pass --allow-broken-chain")
    digest = dataset_sha256(ds)
    evidence = {"states_from": source, **fit.evidence_summary(), "runs": len(ds.run_ids) - len(left_out)}
    if left_out:
        evidence["deployment_runs_left_out"] = len(left_out)
    text = dump_thresholds(th, {"intervals": fit.intervals, "evidence": evidence, "dataset_sha256": digest,
                                "dpp_version": __version__,
                                "note": f"fitted by dpp fit from {len(ds.run_ids)} runs"})
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    inputs = {"tables": ["modes", "episodes", source], "dataset_sha256": digest}
    if source == "states":  # the re-estimate the labels rest on (its parts' provenance)
        inputs["states"] = digest_of(ds.provenance("states"))
    prov = {"inputs": inputs, "parameters": {"near_goal_m": near_goal_m, "k1_for_catch_labels": th.k1_jpkg}}
    # idempotent: the same fit again (same thresholds document, invocations of the same
    # inputs) writes nothing
    wrote = atomic.update_text(out, text)
    if wrote or not part_current(ds, "invocations", "all", prov["inputs"], prov["parameters"]):
        labelled = fit.invocations.assign(fitted_k1_jpkg=th.k1_jpkg)
        ds.write_derived("invocations", tb.derived_table("invocations", [labelled]), prov)
    tick(1)
    return {"thresholds": th._asdict(), "intervals": fit.intervals, "evidence": evidence, "path": str(out),
            "dataset_sha256": digest, "chain_problems": chain, "chain": fit.chain.sentences(),
            "route": fit.route, "notes": list(fit.notes) + ([f"{len(left_out)} run(s) of a deployment file left out "
                                                          "(their modes are a deployment's behaviours)"]
                                                         if left_out else [])}


__all__ = ["FIT_STEPS", "fit_dataset", "dataset_sha256"]
