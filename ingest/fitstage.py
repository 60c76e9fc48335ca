"""``dpp fit``: K1-K4 from a dataset, written as a thresholds file the live controller loads.

Reads the dataset through ingest.dataset only: the online mode trace (``modes``), the ball
states (the re-estimated ``states`` table when ``dpp estimate`` has run, else the online
``observer`` estimates, valid rows only; truth is never used, a rig has none) and the
``episodes``. Labels the invocations (pipeline.invocations) — first palm, whose fit gives
K1; then catch, whose success ("reached the palm domain near the goal") uses that K1 —
writes them as the derived table ``invocations``, fits (pipeline.fit: among the valid
catch boxes the largest one that keeps juggle's goal inside it, so that the prepares chain
holds; the unconstrained largest one, with the broken link reported, when none does),
checks the prepares chain (pipeline.composition) and writes ``thresholds.json`` atomically. With too
little evidence, no probe data for a behaviour, all invocations failed or non-finite
features it refuses with a clear error and writes no thresholds file.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pandas as pd

from dpp import __version__
from pipeline.composition import default_behaviours, switching_rule
from pipeline.controller import dump_thresholds
from pipeline.fit import FitConfig, FitError, bootstrap_intervals, fit_catch_box, fit_palm
from pipeline.invocations import LabelConfig, label_invocations
from pipeline.params import Deployment, Physics, Thresholds

from .dataset import Dataset

STATE_COLS = ["run_id", "episode", "t_ns", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]


def dataset_sha256(ds: Dataset) -> str:
    """Content hash of a dataset: its runs' recording hashes, sorted."""
    runs = ds.runs(columns=["run_id", "sha256"])
    text = "\n".join(f"{r}:{s}" for r, s in sorted(zip(runs.run_id, runs.sha256)))
    return hashlib.sha256(text.encode()).hexdigest()


def _states(ds: Dataset) -> tuple[pd.DataFrame, str]:
    if "states" in ds.derived_tables():
        st = ds.load("states")
        return st[[c for c in STATE_COLS if c in st.columns]], "states"
    ob = ds.load("observer", columns=STATE_COLS + ["valid", "finite"])
    ob = ob[ob["valid"] & ob["finite"]]
    return ob[STATE_COLS], "observer"


def fit_dataset(path: str | os.PathLike, out: str | os.PathLike, cfg: FitConfig = FitConfig(),
                near_goal_m: float = 0.05, seed: int = 0, allow_broken_chain: bool = False) -> dict:
    """Fit thresholds from the dataset at ``path`` into the file ``out``; returns a summary.

    Thresholds that break the prepares chain (juggle would never hand the ball on) are
    refused with FitError naming the broken link, unless ``allow_broken_chain``."""
    ds = Dataset(path)
    if not ds.run_ids:
        raise FitError(f"{ds.path}: the dataset holds no runs; ingest recordings first (dpp ingest)")
    dep, phys = Deployment(), Physics()
    modes = ds.load("modes", columns=["run_id", "episode", "t_ns", "mode"])
    episodes = ds.episodes()
    states, source = _states(ds)
    if len(states) == 0:
        raise FitError(f"{ds.path}: no usable ball states (table {source} is empty)")
    label = LabelConfig(near_goal_m=near_goal_m)
    base = Thresholds()
    inv0 = label_invocations(modes, states, episodes, base, dep, phys, label)
    palm = inv0[inv0.behaviour == "palm"]
    if len(palm) == 0:
        raise FitError(f"{ds.path}: no palm invocations: record palm probes (dpp simulate --probe palm) "
                       "or ordinary runs that reach the palm behaviour")
    fp = fit_palm(palm.eta_jpkg.to_numpy(), palm.success.to_numpy(), cfg)
    k1 = fp.bounds["k1_jpkg"]
    inv = label_invocations(modes, states, episodes, base._replace(k1_jpkg=k1), dep, phys, label)
    catch = inv[inv.behaviour == "catch"]
    if len(catch) == 0:
        raise FitError(f"{ds.path}: no catch invocations: record catch probes (dpp simulate --probe catch)")
    cols = (catch.phi_m.to_numpy(), catch.kappa_mps.to_numpy(), catch.eta_jpkg.to_numpy(), catch.success.to_numpy())
    # prefer the largest valid box that keeps the chain (juggle's goal inside the catch box);
    # when none exists, fit without it and report the broken link
    juggle_goal = next(b for b in default_behaviours(base, dep, phys) if b.name == "juggle").goal
    chain_kept = True
    try:
        fc = fit_catch_box(*cols, cfg, min_bounds=(0.0, 0.0, juggle_goal.eta_jpkg))
    except FitError:
        fc = fit_catch_box(*cols, cfg)
        chain_kept = False
    th = Thresholds(k1, fc.bounds["k2_m"], fc.bounds["k3_mps"], fc.bounds["k4_jpkg"])
    intervals = bootstrap_intervals(
        {"eta_jpkg": palm.eta_jpkg.to_numpy(), "success": palm.success.to_numpy()},
        {k: catch[k].to_numpy() for k in ("phi_m", "kappa_mps", "eta_jpkg", "success")}, cfg,
        np.random.default_rng(seed), (0.0, 0.0, juggle_goal.eta_jpkg) if chain_kept else (0.0, 0.0, 0.0))
    chain = list(switching_rule(th, dep, phys).problems)
    if chain and not allow_broken_chain:
        raise FitError(f"the fitted thresholds K1={th.k1_jpkg:.4g} K2={th.k2_m:.4g} K3={th.k3_mps:.4g} "
                       f"K4={th.k4_jpkg:.4g} break the prepares chain: {'; '.join(chain)}. No valid catch box "
                       f"contains juggle's goal; deploying them would leave the ball juggling. Probe more "
                       f"(catch states near eta {juggle_goal.eta_jpkg:.2f} J/kg) or pass --allow-broken-chain")
    digest = dataset_sha256(ds)
    evidence = {
        "states_from": source,
        "palm": {"invocations": int(len(palm)), "inside": fp.n, "successes": fp.successes,
                 "lower_bound": fp.lcb, "shell": fp.n_shell, "shell_successes": fp.successes_shell,
                 "shell_lower_bound": fp.lcb_shell},
        "catch": {"invocations": int(len(catch)), "inside": fc.n, "successes": fc.successes,
                  "lower_bound": fc.lcb, "shell": fc.n_shell, "shell_successes": fc.successes_shell,
                  "shell_lower_bound": fc.lcb_shell},
        "target": cfg.target, "confidence": cfg.confidence, "shell_fraction": cfg.shell,
        "runs": len(ds.run_ids), "prepares_chain_problems": chain, "catch_box_constrained_by_chain": chain_kept,
    }
    text = dump_thresholds(th, {"intervals": intervals, "evidence": evidence, "dataset_sha256": digest,
                                "dpp_version": __version__,
                                "note": f"fitted by dpp fit from {len(ds.run_ids)} runs"})
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, out)
    ds.write_derived("invocations", inv.assign(fitted_k1_jpkg=k1),
                     {"inputs": {"tables": ["modes", "episodes", source], "dataset_sha256": digest},
                      "parameters": {"near_goal_m": near_goal_m, "k1_for_catch_labels": k1}})
    return {"thresholds": th._asdict(), "intervals": intervals, "evidence": evidence, "path": str(out),
            "dataset_sha256": digest, "chain_problems": chain}


__all__ = ["fit_dataset", "dataset_sha256"]
