"""Statistics of runs and episodes: the overview (outcomes, success rate with its Wilson
interval, time to rest, per run and per kind of run), the kind of a run, the workspace
obstacles and failures by cause, success per cell, and the per-episode table."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from ingest.recording.channels import OUTCOME_NAMES
from ingest.tables import run_kind
from pipeline.outcomes import CUP_OUTCOMES, TASK_SUCCESSES, WORKSPACE_OUTCOMES
from pipeline.stats import wilson_interval

from .common import KEYS, as_float, histogram, quantiles, task_done

@dataclass
class Overview:
    n_runs: int
    n_episodes: int
    n_complete: int
    sources: dict[str, int]
    outcomes: dict[str, int]
    successes: int
    success_rate: float
    success_interval: tuple[float, float]
    time_to_rest: dict[str, float]
    duration_s: float
    per_run: pd.DataFrame
    time_to_rest_hist: dict[str, list[float]] = field(default_factory=dict)
    by_kind: pd.DataFrame = field(default_factory=pd.DataFrame)


def outcome_order(values: Iterable[str]) -> list[str]:
    present = set(values)
    known = [o for o in OUTCOME_NAMES if o in present or o not in ("none", *WORKSPACE_OUTCOMES, *CUP_OUTCOMES)]
    return known + sorted(present - set(known))


def workspace_boxes(runs: pd.DataFrame) -> pd.DataFrame:
    """The workspace obstacles of each run (from runs.config_json, where dpp simulate records
    its [workspace]): run_id, obstacle, min_x_m .. max_z_m; no rows without obstacles."""
    rows = []
    for run_id, cj in zip(runs["run_id"], runs.get("config_json", pd.Series([""] * len(runs)))):
        try:
            ws = (json.loads(str(cj or "{}")) or {}).get("workspace") or {}
        except (ValueError, AttributeError):
            ws = {}
        for b in ws.get("boxes", []) if isinstance(ws, dict) else []:
            try:
                lo, hi = [float(x) for x in b["min_m"]], [float(x) for x in b["max_m"]]
                rows.append({"run_id": run_id, "obstacle": str(b["name"]),
                             **{f"{k}_{a}_m": v for k, vals in (("min", lo), ("max", hi)) for a, v in zip("xyz", vals)}})
            except (KeyError, TypeError, ValueError):
                continue
    cols = ["run_id", "obstacle"] + [f"{k}_{a}_m" for k in ("min", "max") for a in "xyz"]
    return pd.DataFrame(rows, columns=cols)


def obstacle_spans(t_s: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, boxes: pd.DataFrame, radius_m: float
                   ) -> list[tuple[str, float, float, float, float]]:
    """When the ball was over each box: (obstacle, t start [s], t end [s], min z, max z [m])
    for every stretch of samples whose horizontal position (x_m, y_m at t_s) lies within the
    box's footprint inflated by radius_m; boxes: rows of ``workspace_boxes`` (one run's)."""
    out = []
    for _, b in boxes.iterrows():
        over = ((x_m >= b["min_x_m"] - radius_m) & (x_m <= b["max_x_m"] + radius_m)
                & (y_m >= b["min_y_m"] - radius_m) & (y_m <= b["max_y_m"] + radius_m))
        edges = np.flatnonzero(np.diff(np.r_[0, over.astype(np.int8), 0]))
        for a, e in zip(edges[::2], edges[1::2]):
            out.append((str(b["obstacle"]), float(t_s[a]), float(t_s[e - 1]), float(b["min_z_m"]),
                        float(b["max_z_m"])))
    return out


def episode_obstacles(runs: pd.DataFrame) -> dict[tuple[str, int], str]:
    """(run_id, episode) -> the workspace box of an episode that ended on an obstacle (the
    recording's "dpp.obstacles" metadata record, kept in runs.metadata_json)."""
    out: dict[tuple[str, int], str] = {}
    for run_id, mj in zip(runs["run_id"], runs.get("metadata_json", pd.Series([""] * len(runs)))):
        try:
            rec = (json.loads(str(mj or "{}")) or {}).get("dpp.obstacles") or {}
        except (ValueError, AttributeError):
            rec = {}
        if isinstance(rec, dict):
            for ep, name in rec.items():
                try:
                    out[(str(run_id), int(ep))] = str(name)
                except ValueError:
                    continue
    return out


def failures_by_cause(runs: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Episodes that did not succeed, by cause: each failure outcome, and hit_obstacle /
    paddle_collision per obstacle (``cause`` "hit_obstacle: beam"); columns cause, episodes,
    share (of all episodes)."""
    n = len(episodes)
    if not n:
        return pd.DataFrame(columns=["cause", "episodes", "share"])
    names = episode_obstacles(runs)
    causes = []
    for run_id, e, o in zip(episodes["run_id"], episodes["episode"], episodes["outcome"].astype(str)):
        if o in TASK_SUCCESSES:
            continue
        box = names.get((str(run_id), int(e)), "") if o in WORKSPACE_OUTCOMES else ""
        causes.append(f"{o}: {box}" if box else o)
    counts = pd.Series(causes, dtype=str).value_counts()
    order = {o: i for i, o in enumerate(outcome_order(set(c.split(":")[0] for c in counts.index)))}
    keys = sorted(counts.index, key=lambda c: (order.get(c.split(":")[0], len(order)), c))
    return pd.DataFrame({"cause": keys, "episodes": [int(counts[c]) for c in keys],
                         "share": [counts[c] / n for c in keys]})


def success_by_cell(episodes: pd.DataFrame, cell_m: float = 0.1) -> pd.DataFrame:
    """Success per cell of the workspace: episodes binned by the throw's start position
    (x0_m, y0_m) on a grid of cell_m [m]; per cell the episodes, successes, success rate
    with its 95 % Wilson interval and the episodes that ended on an obstacle
    (hit_obstacle or paddle_collision)."""
    cols = ["x_lo_m", "y_lo_m", "episodes", "successes", "success_rate", "interval_lo", "interval_hi",
            "on_obstacle"]
    if not len(episodes):
        return pd.DataFrame(columns=cols)
    x = np.floor(episodes["x0_m"].to_numpy(float) / cell_m).astype(np.int64)
    y = np.floor(episodes["y0_m"].to_numpy(float) / cell_m).astype(np.int64)
    out = episodes["outcome"].astype(str).to_numpy()
    rows = []
    for (i, j) in sorted(set(zip(x.tolist(), y.tolist()))):
        m = (x == i) & (y == j)
        n, k = int(m.sum()), int(task_done(out[m]).sum())
        lo, hi = wilson_interval(k, n)
        rows.append([round(i * cell_m, 6), round(j * cell_m, 6), n, k, k / n, lo, hi,
                     int(np.isin(out[m], WORKSPACE_OUTCOMES).sum())])
    return pd.DataFrame(rows, columns=cols)


def primary_runs(runs: pd.DataFrame) -> tuple[list[str], str]:
    """The runs whose outcomes the headline numbers describe: the ordinary throws when there
    are any (probe experiments are reported apart), else every run; and a label for them."""
    if not len(runs):
        return [], "all runs"
    kinds = [run_kind(c, s) for c, s in zip(runs.get("config_json", [""] * len(runs)), runs["source"])]
    ordinary = [r for r, k in zip(runs["run_id"], kinds) if "probe" not in k]
    if ordinary and len(ordinary) < len(runs):
        return list(ordinary), "ordinary throws (probe experiments apart)"
    return list(runs["run_id"]), "all runs"


def overview(runs: pd.DataFrame, episodes: pd.DataFrame, primary: Sequence[str] | None = None) -> Overview:
    """Runs, episodes, sources, outcomes, success rate (95 % Wilson) and time to rest; the
    headline numbers over the episodes of the ``primary`` runs (default all), the per-run
    and per-kind tables over all."""
    all_ep = episodes
    ep = episodes if primary is None else episodes[episodes["run_id"].isin(list(primary))]
    n = len(ep)
    outcomes_s = ep["outcome"].astype(str) if n else pd.Series([], dtype=str)
    counts = outcomes_s.value_counts()
    outcomes = {o: int(counts.get(o, 0)) for o in outcome_order(counts.index)}
    done = task_done(outcomes_s)
    k = int(done.sum())
    ttr = ep.loc[done, "time_to_rest_s"].to_numpy(dtype=float) if n else np.zeros(0)
    q = quantiles(ttr, (0.25, 0.5, 0.75))
    tstats = {"n": int(np.isfinite(ttr).sum()), "q25_s": q[0], "median_s": q[1], "q75_s": q[2],
              "mean_s": float(np.nanmean(ttr)) if np.isfinite(ttr).any() else math.nan,
              "max_s": float(np.nanmax(ttr)) if np.isfinite(ttr).any() else math.nan}
    src = runs["source"].astype(str).value_counts() if len(runs) else pd.Series([], dtype=int)
    # per run: episodes, task successes and the median time to rest of the successes (one groupby)
    rows = []
    n_of, ks_of, med_of = {}, {}, {}
    if len(all_ep):
        done_all = np.asarray(task_done(all_ep["outcome"].astype(str)), bool)
        per = pd.DataFrame({"run_id": all_ep["run_id"].astype(str).to_numpy(), "done": done_all,
                            "ttr": np.where(done_all, all_ep["time_to_rest_s"].to_numpy(float), np.nan)})
        g = per.groupby("run_id", sort=False)
        n_of, ks_of, med_of = g.size().to_dict(), g["done"].sum().to_dict(), g["ttr"].median().to_dict()
    for r in runs.to_dict("records"):
        rid = str(r["run_id"])
        ne, ks = int(n_of.get(rid, 0)), int(ks_of.get(rid, 0))
        lo, hi = wilson_interval(ks, ne)
        med = float(med_of[rid]) if ks else math.nan
        rows.append({"run_id": r["run_id"], "path": r.get("path", ""), "source": r.get("source", ""),
                     "kind": run_kind(r.get("config_json", ""), r.get("source", "")),
                     "episodes": ne, "successes": ks, "success_rate": ks / ne if ne else math.nan,
                     "interval_lo": lo, "interval_hi": hi, "median_time_to_rest_s": med,
                     "duration_s": as_float(r.get("duration_s")), "status": r.get("status", ""),
                     "frame_encoding": r.get("frame_encoding", ""), "seed": r.get("seed", ""),
                     "software_version": r.get("software_version", ""), "created_by": r.get("created_by", ""),
                     "thresholds_sha256": str(r.get("thresholds_sha256", ""))[:12]})
    per_run = pd.DataFrame(rows)
    kinds = []
    if len(per_run):
        for kind, g in per_run.groupby("kind", sort=True):
            ne, ks = int(g["episodes"].sum()), int(g["successes"].sum())
            lo, hi = wilson_interval(ks, ne)
            sel = (all_ep["run_id"].isin(set(g["run_id"])) & task_done(all_ep["outcome"].astype(str))
                   if len(all_ep) else pd.Series([], dtype=bool))
            med = (float(np.nanmedian(all_ep.loc[sel, "time_to_rest_s"].to_numpy(float)))
                   if len(all_ep) and sel.any() else math.nan)
            kinds.append({"kind": kind, "runs": len(g), "episodes": ne, "successes": ks,
                          "success_rate": ks / ne if ne else math.nan, "interval_lo": lo, "interval_hi": hi,
                          "median_time_to_rest_s": med})
    complete = int(ep["complete"].astype(bool).sum()) if n and "complete" in ep else n
    runs = runs if primary is None else runs[runs["run_id"].isin(list(primary))]
    return Overview(
        n_runs=len(runs), n_episodes=n, n_complete=complete,
        sources={str(s): int(c) for s, c in src.items()}, outcomes=outcomes, successes=k,
        success_rate=k / n if n else math.nan, success_interval=wilson_interval(k, n),
        time_to_rest=tstats, duration_s=float(np.nansum(runs["duration_s"].to_numpy(float))) if len(runs) else 0.0,
        per_run=per_run, time_to_rest_hist=histogram(ttr, lo=0.0), by_kind=pd.DataFrame(kinds),
    )


def episode_table(episodes: pd.DataFrame, extra: pd.DataFrame | None = None, max_rows: int = 1000
                  ) -> tuple[pd.DataFrame, int]:
    """(per-episode table, number of episodes in all) capped at ``max_rows`` rows: ordinary
    runs before probe runs (column ``kind`` when given), failures first (they are what an
    audit looks at), then in (run, episode) order."""
    cols = ["run_id", "kind", "episode", "outcome", "duration_s", "time_to_rest_s", "n_switches", "n_mic_impacts",
            "n_truth_impacts", "n_pokes"]
    df = episodes[[c for c in cols if c in episodes]].copy()
    if extra is not None and len(extra):
        df = df.merge(extra, on=KEYS, how="left")
    df["_fail"] = ~task_done(df["outcome"].astype(str))
    df["_probe"] = df["kind"].astype(str).str.contains("probe") if "kind" in df else False
    df = df.sort_values(["_probe", "_fail", "run_id", "episode"], ascending=[True, False, True, True], kind="stable")
    total = len(df)
    return df.drop(columns=["_fail", "_probe"]).head(max_rows).reset_index(drop=True), total


__all__ = ["Overview", "episode_obstacles", "episode_table", "failures_by_cause", "outcome_order", "overview",
           "primary_runs", "run_kind", "success_by_cell", "workspace_boxes"]
