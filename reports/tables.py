"""Statistics of a dpp dataset as pandas tables and small dicts: what the report shows.

Every function takes DataFrames with the dataset's column names (ingest/tables.py, and
the derived tables ``states``, ``impacts_reestimated``, ``relabel`` and ``invocations``)
and returns new values; nothing here opens files or draws. Sizes of the outputs do not
grow with the number of samples (histograms, quantiles, binned curves), so a report of a
million episodes stays as small as one of a thousand; only the per-episode table grows,
and ``episode_table`` caps it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from ingest.recording.channels import MODE_NAMES, OUTCOME_NAMES
from pipeline.columns import POSITION_COLUMNS, VELOCITY_COLUMNS
from pipeline.outcomes import WORKSPACE_OUTCOMES
from pipeline.stats import wilson_interval
from pipeline.support import supported_mask

KEYS = ["run_id", "episode"]
STATE = POSITION_COLUMNS
VEL = VELOCITY_COLUMNS
AFTER_IMPACT_S = 0.1  # "within 100 ms after an impact"


def _f(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def quantiles(x: Iterable[float], qs: Sequence[float] = (0.1, 0.25, 0.5, 0.75, 0.9)) -> list[float]:
    a = np.asarray([v for v in x if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return [math.nan] * len(qs)
    return [float(v) for v in np.quantile(a, qs)]


def histogram(x: Iterable[float], bins: int | None = None, lo: float | None = None,
              hi: float | None = None, max_bins: int = 60) -> dict[str, list[float]]:
    """Pre-binned histogram {edges, counts} of the finite values (Freedman-Diaconis bins)."""
    a = np.asarray(list(x) if not isinstance(x, np.ndarray) else x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"edges": [], "counts": []}
    lo = float(np.min(a)) if lo is None else lo
    hi = float(np.max(a)) if hi is None else hi
    if hi <= lo:
        hi = lo + 1.0
    if bins is None:
        q75, q25 = np.quantile(a, [0.75, 0.25])
        width = 2 * (q75 - q25) / max(a.size, 1) ** (1 / 3)
        bins = int(np.clip(math.ceil((hi - lo) / width) if width > 0 else 10, 5, max_bins))
    counts, edges = np.histogram(a, bins=bins, range=(lo, hi))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def integer_histogram(x: Iterable[int], max_value: int = 60) -> dict[str, list]:
    """Counts of each integer value 0..max (values above max pooled into the last)."""
    a = np.asarray(list(x) if not isinstance(x, np.ndarray) else x, dtype=float)
    a = a[np.isfinite(a)].astype(np.int64)
    if a.size == 0:
        return {"values": [], "counts": [], "pooled_above": None}
    top = int(min(a.max(), max_value))
    counts = np.bincount(np.minimum(a, top), minlength=top + 1)
    return {"values": list(range(top + 1)), "counts": [int(c) for c in counts],
            "pooled_above": max_value if a.max() > max_value else None}


# --------------------------------------------------------------------------------------
# overview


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


def run_kind(config_json: Any, source: Any = "sim") -> str:
    """'throws' for ordinary runs, 'probe <behaviour>' for probe experiments (from the run's
    configuration), 'rig' prefix for rig runs."""
    import json

    try:
        b = (json.loads(str(config_json or "{}")) or {}).get("probe_behaviour") or ""
    except (ValueError, AttributeError):
        b = ""
    kind = f"probe {b}" if b else "throws"
    return kind if str(source) != "rig" else f"rig {kind}"


def outcome_order(values: Iterable[str]) -> list[str]:
    present = set(values)
    known = [o for o in OUTCOME_NAMES if o in present or o not in ("none", *WORKSPACE_OUTCOMES)]
    return known + sorted(present - set(known))


def workspace_boxes(runs: pd.DataFrame) -> pd.DataFrame:
    """The workspace obstacles of each run (from runs.config_json, where dpp simulate records
    its [workspace]): run_id, obstacle, min_x_m .. max_z_m; no rows without obstacles."""
    import json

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


def episode_obstacles(runs: pd.DataFrame) -> dict[tuple[str, int], str]:
    """(run_id, episode) -> the workspace box of an episode that ended on an obstacle (the
    recording's "dpp.obstacles" metadata record, kept in runs.metadata_json)."""
    import json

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
        if o == "success":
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
        n, k = int(m.sum()), int((out[m] == "success").sum())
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
    k = int((outcomes_s == "success").sum())
    ttr = ep.loc[outcomes_s == "success", "time_to_rest_s"].to_numpy(dtype=float) if n else np.zeros(0)
    q = quantiles(ttr, (0.25, 0.5, 0.75))
    tstats = {"n": int(np.isfinite(ttr).sum()), "q25_s": q[0], "median_s": q[1], "q75_s": q[2],
              "mean_s": float(np.nanmean(ttr)) if np.isfinite(ttr).any() else math.nan,
              "max_s": float(np.nanmax(ttr)) if np.isfinite(ttr).any() else math.nan}
    src = runs["source"].astype(str).value_counts() if len(runs) else pd.Series([], dtype=int)
    # per run
    rows = []
    ep_by_run = {rid: g for rid, g in all_ep.groupby("run_id", sort=False)} if len(all_ep) else {}
    for _, r in runs.iterrows():
        g = ep_by_run.get(r["run_id"])
        ne = 0 if g is None else len(g)
        ks = 0 if g is None else int((g["outcome"].astype(str) == "success").sum())
        lo, hi = wilson_interval(ks, ne)
        med = math.nan
        if g is not None and ks:
            med = float(np.nanmedian(g.loc[g["outcome"].astype(str) == "success", "time_to_rest_s"].to_numpy(float)))
        rows.append({"run_id": r["run_id"], "path": r.get("path", ""), "source": r.get("source", ""),
                     "kind": run_kind(r.get("config_json", ""), r.get("source", "")),
                     "episodes": ne, "successes": ks, "success_rate": ks / ne if ne else math.nan,
                     "interval_lo": lo, "interval_hi": hi, "median_time_to_rest_s": med,
                     "duration_s": _f(r.get("duration_s")), "status": r.get("status", ""),
                     "frame_encoding": r.get("frame_encoding", ""), "seed": r.get("seed", ""),
                     "software_version": r.get("software_version", ""), "created_by": r.get("created_by", ""),
                     "thresholds_sha256": str(r.get("thresholds_sha256", ""))[:12]})
    per_run = pd.DataFrame(rows)
    kinds = []
    if len(per_run):
        for kind, g in per_run.groupby("kind", sort=True):
            ne, ks = int(g["episodes"].sum()), int(g["successes"].sum())
            lo, hi = wilson_interval(ks, ne)
            sel = (all_ep["run_id"].isin(set(g["run_id"])) & (all_ep["outcome"].astype(str) == "success")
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
    df["_fail"] = df["outcome"].astype(str) != "success"
    df["_probe"] = df["kind"].astype(str).str.contains("probe") if "kind" in df else False
    df = df.sort_values(["_probe", "_fail", "run_id", "episode"], ascending=[True, False, True, True], kind="stable")
    total = len(df)
    return df.drop(columns=["_fail", "_probe"]).head(max_rows).reset_index(drop=True), total


# --------------------------------------------------------------------------------------
# mode switches


@dataclass
class SwitchStats:
    n_samples: int
    n_switches: int
    transitions: list[list[int]]  # [from][to] counts, MODE_NAMES order
    per_episode: dict[str, list]  # integer histogram of switches per episode
    time_share_s: dict[str, float]
    dwell: pd.DataFrame  # per mode: n, quantiles of the dwell time (s), short dwells
    short_dwell_s: float


def _sorted(df: pd.DataFrame, keys: Sequence[str] = ("run_id", "episode", "t_ns")) -> pd.DataFrame:
    return df.sort_values(list(keys), kind="stable").reset_index(drop=True)


def _group_starts(df: pd.DataFrame) -> np.ndarray:
    """Boolean array: row i starts a new (run_id, episode) group (df sorted by the keys)."""
    n = len(df)
    if n == 0:
        return np.zeros(0, bool)
    r = df["run_id"].to_numpy()
    e = df["episode"].to_numpy()
    new = np.ones(n, bool)
    new[1:] = (r[1:] != r[:-1]) | (e[1:] != e[:-1])
    return new


def switch_stats(modes: pd.DataFrame, short_dwell_s: float = 0.1) -> SwitchStats:
    """Transitions between modes, switches per episode, time in each mode and dwell times
    (the time a mode is held between switches; a short dwell is chattering)."""
    m = _sorted(modes[["run_id", "episode", "t_ns", "mode"]])
    n = len(m)
    k = len(MODE_NAMES)
    if n == 0:
        return SwitchStats(0, 0, [[0] * k for _ in range(k)], integer_histogram([]), {}, pd.DataFrame(), short_dwell_s)
    mode = m["mode"].to_numpy(np.int64)
    t = m["t_ns"].to_numpy(np.int64)
    first = _group_starts(m)
    change = np.zeros(n, bool)
    change[1:] = (mode[1:] != mode[:-1]) & ~first[1:]
    prev = np.roll(mode, 1)
    T = np.zeros((k, k), np.int64)
    np.add.at(T, (np.clip(prev[change], 0, k - 1), np.clip(mode[change], 0, k - 1)), 1)
    gid = np.cumsum(first) - 1
    per_ep = np.bincount(gid, weights=change.astype(float)).astype(np.int64)
    # sample durations: until the next sample of the same episode (last: the median step)
    dt = np.zeros(n)
    dt[:-1] = (t[1:] - t[:-1]) / 1e9
    last = np.zeros(n, bool)
    last[:-1] = first[1:]
    last[-1] = True
    step = float(np.median(dt[~last])) if (~last).any() else 0.0
    dt[last] = step
    share = {MODE_NAMES[i]: float(dt[mode == i].sum()) for i in range(k) if (mode == i).any()}
    # dwell intervals: runs of one mode inside one episode
    start = first | change
    rid = np.cumsum(start) - 1
    dur = np.bincount(rid, weights=dt)
    run_mode = mode[start]
    ends_episode = np.r_[first[1:], True][np.r_[start[1:], True]]  # run ends where its episode ends
    rows = []
    for i in range(k):
        sel = run_mode == i
        if not sel.any():
            continue
        d = dur[sel]
        inner = d[~ends_episode[sel]]  # interrupted by a switch, not by the episode's end
        q = quantiles(d, (0.1, 0.25, 0.5, 0.75, 0.9))
        rows.append({"mode": MODE_NAMES[i], "intervals": int(sel.sum()), "q10_s": q[0], "q25_s": q[1],
                     "median_s": q[2], "q75_s": q[3], "q90_s": q[4],
                     f"short_lt_{short_dwell_s:g}s": int((inner < short_dwell_s).sum())})
    return SwitchStats(n, int(change.sum()), T.tolist(), integer_histogram(per_ep), share, pd.DataFrame(rows),
                       short_dwell_s)


def mode_segments(t_ns: np.ndarray, mode: np.ndarray) -> list[tuple[float, float, int]]:
    """(start_s, end_s, mode) runs of a mode trace (for drawing)."""
    if len(t_ns) == 0:
        return []
    t = np.asarray(t_ns, np.int64) / 1e9
    mode = np.asarray(mode, np.int64)
    cut = np.flatnonzero(mode[1:] != mode[:-1]) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, len(t) - 1]
    return [(float(t[a]), float(t[b]), int(mode[a])) for a, b in zip(starts, ends)]


# --------------------------------------------------------------------------------------
# relabel audit

ONLINE_COLS = ("online_mode", "mode_online", "online", "mode")
RELABEL_COLS = ("relabel_mode", "mode_relabelled", "relabelled_mode", "mode_relabel", "relabelled", "mode_offline")
SPURIOUS_COLS = ("spurious",)
SWITCH_COLS = ("online_switch",)
NO_MODE = -1  # relabelled mode where there is no re-estimated state
AGREE_COLS = ("agree", "agreement", "agrees")
CAUSE_COLS = ("cause", "disagreement_cause", "reason")


def pick(df: pd.DataFrame, names: Sequence[str]) -> str | None:
    for c in names:
        if c in df.columns:
            return c
    return None


@dataclass
class RelabelAudit:
    n_samples: int
    agreement: float
    confusion: list[list[int]]  # [online][relabelled]; last column: no re-estimated state
    by_cause: pd.DataFrame  # cause, samples, share of disagreements, time (s)
    spurious_per_episode: pd.DataFrame  # run_id, episode, online_switches, spurious_switches
    spurious_hist: dict[str, list]
    n_online_switches: int
    n_spurious: int
    tolerance_s: float
    columns: dict[str, str]
    spurious_at: pd.DataFrame  # run_id, episode, t_ns, from_mode, to_mode of each spurious switch


def relabel_audit(relabel: pd.DataFrame, tolerance_s: float = 2.0 / 60.0 + 0.001) -> RelabelAudit:
    """Agreement of the online and relabelled modes, disagreements by cause, and per episode
    the spurious switches. The relabel stage's own columns are used when present (``agree``:
    the online mode is supported by the re-estimate; ``spurious`` per online switch, see
    pipeline/relabel.py); otherwise agree is online == relabelled and a spurious switch is an
    online switch between behaviours (not to or from hold) to a mode that the relabelled
    trace does not take within ``tolerance_s``. Relabelled mode -1: no re-estimated state."""
    on, off = pick(relabel, ONLINE_COLS), pick(relabel, RELABEL_COLS)
    if on is None or off is None:
        raise KeyError(f"relabel table: expected an online and a relabelled mode column, got {list(relabel.columns)}")
    ag, cause = pick(relabel, AGREE_COLS), pick(relabel, CAUSE_COLS)
    sp_col, sw_col = pick(relabel, SPURIOUS_COLS), pick(relabel, SWITCH_COLS)
    r = _sorted(relabel)
    n = len(r)
    a = r[on].to_numpy(np.int64)
    b = r[off].to_numpy(np.int64)
    agree = r[ag].to_numpy(bool) if ag else (a == b)
    k = len(MODE_NAMES)
    C = np.zeros((k, k + 1), np.int64)
    np.add.at(C, (np.clip(a, 0, k - 1), np.where(b < 0, k, np.clip(b, 0, k - 1))), 1)
    t = r["t_ns"].to_numpy(np.int64)
    first = _group_starts(r)
    dt = np.zeros(n)
    if n > 1:
        dt[:-1] = np.where(first[1:], 0, (t[1:] - t[:-1]) / 1e9)
    dis = ~agree
    if cause:
        cs = r[cause].astype(str).where(r[cause].notna() & (r[cause].astype(str) != ""), "unattributed").to_numpy()
    else:
        cs = np.full(n, "unattributed", dtype=object)
    rows = []
    if dis.any():
        dfc = pd.DataFrame({"cause": cs[dis], "dt": dt[dis]})
        g = dfc.groupby("cause", sort=False).agg(samples=("dt", "size"), time_s=("dt", "sum"))
        g = g.sort_values("samples", ascending=False)
        for c, row in g.iterrows():
            rows.append({"cause": str(c), "samples": int(row.samples), "share": row.samples / dis.sum(),
                         "time_s": float(row.time_s)})
    by_cause = pd.DataFrame(rows, columns=["cause", "samples", "share", "time_s"])
    gid = np.cumsum(first) - 1
    if sw_col:
        change = r[sw_col].to_numpy(bool) & ~first
    else:
        change = np.zeros(n, bool)
        if n > 1:
            change[1:] = (a[1:] != a[:-1]) & ~first[1:]
    if sp_col:
        spurious = r[sp_col].to_numpy(bool)
    else:
        starts = np.flatnonzero(first)
        ends = np.r_[starts[1:], n]
        spurious = np.zeros(n, bool)
        tol = int(round(tolerance_s * 1e9))
        hold = MODE_NAMES.index("hold")
        for i in np.flatnonzero(change):
            if a[i] == hold or a[i - 1] == hold:
                continue
            g0, g1 = starts[gid[i]], ends[gid[i]]
            tg = t[g0:g1]  # sorted within the episode
            lo = g0 + np.searchsorted(tg, t[i] - tol, "left")
            hi = g0 + np.searchsorted(tg, t[i] + tol, "right")
            if not np.any(b[lo:hi] == a[i]):
                spurious[i] = True
    keys = r.loc[first, KEYS].reset_index(drop=True)
    keys["online_switches"] = np.bincount(gid, weights=change.astype(float), minlength=len(keys)).astype(np.int64)
    keys["spurious_switches"] = np.bincount(gid, weights=spurious.astype(float), minlength=len(keys)).astype(np.int64)
    cols = {"online": on, "relabelled": off, "agree": ag or "(online == relabelled)", "cause": cause or "(none)",
            "spurious": sp_col or f"(computed, ±{tolerance_s * 1000:.0f} ms)"}
    idx = np.flatnonzero(spurious)
    at = r.loc[idx, ["run_id", "episode", "t_ns"]].reset_index(drop=True)
    at["from_mode"] = a[np.maximum(idx - 1, 0)]
    at["to_mode"] = a[idx]
    return RelabelAudit(n, float(agree.mean()) if n else math.nan, C.tolist(), by_cause, keys,
                        integer_histogram(keys["spurious_switches"].to_numpy()), int(change.sum()),
                        int(spurious.sum()), tolerance_s, cols, at)


# --------------------------------------------------------------------------------------
# estimation error against truth


@dataclass
class ErrorStats:
    estimators: list[str]
    summary: pd.DataFrame  # estimator, samples (the common ones), own_samples, RMSE pos/vel overall and after impacts, p95
    curve_edges_s: list[float]  # bins of time since the last impact
    curve: dict[str, dict[str, list[float]]]  # estimator -> {"pos": rmse per bin, "vel": ...}
    ecdf: dict[str, dict[str, list[float]]]  # estimator -> {"pos_m": quantile values, "p": probabilities}
    n_runs: int
    impact_source: str
    breakdown: pd.DataFrame = field(default_factory=pd.DataFrame)  # by, group, estimator, samples, RMSEs
    own_samples: dict[str, int] = field(default_factory=dict)  # estimator -> usable rows of its own


def _align_truth(est: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Estimate rows with the truth interpolated linearly at their times, within their own
    run and episode (rows outside the span of their episode's truth, or of an episode with
    fewer than two truth rows, are left out). Vectorised: both tables get one integer code
    per (run, episode) and are searched together, in the estimate's row order."""
    if not len(est) or not len(truth):
        return pd.DataFrame()
    both = pd.concat([est[KEYS], truth[KEYS]], ignore_index=True)
    code = pd.MultiIndex.from_frame(both).factorize()[0] if len(KEYS) > 1 else pd.factorize(both[KEYS[0]])[0]
    ge, gt = code[:len(est)].astype(np.int64), code[len(est):].astype(np.int64)
    te, tt = est["t_ns"].to_numpy(np.int64), truth["t_ns"].to_numpy(np.int64)
    order = np.lexsort((tt, gt))
    gt, tt = gt[order], tt[order]
    n_groups = int(code.max()) + 1
    first = np.searchsorted(gt, np.arange(n_groups), side="left")
    last = np.searchsorted(gt, np.arange(n_groups), side="right") - 1
    lo_g, hi_g = first[ge], last[ge]
    ok = hi_g > lo_g  # at least two truth rows
    ok &= (te >= tt[np.minimum(lo_g, len(tt) - 1)]) & (te <= tt[np.maximum(hi_g, 0)])
    rows = np.flatnonzero(ok)
    g, t = ge[rows], te[rows]
    # one sorted key for all groups: each group's times shifted into a range of its own
    # (offsets in code order, as the truth is sorted), then one search for every row
    f0 = np.minimum(first, len(tt) - 1)
    span = np.where(last >= first, tt[np.maximum(last, 0)] - tt[f0], 0)
    offset = np.concatenate([[0], np.cumsum(span + 1)[:-1]])
    key_t = tt - tt[f0][gt] + offset[gt]
    j = np.searchsorted(key_t, t - tt[f0][g] + offset[g], side="left")
    hi = np.clip(j, first[g] + 1, last[g])
    lo = hi - 1
    dt = (tt[hi] - tt[lo]).astype(np.float64)
    w = np.divide(t - tt[lo], dt, out=np.zeros(len(t)), where=dt > 0)
    sub = est.iloc[rows]
    res = {"run_id": sub["run_id"].to_numpy(), "episode": sub["episode"].to_numpy(), "t_ns": t}
    for c in STATE + VEL:
        v = truth[c].to_numpy(float)[order]
        res[c] = sub[c].to_numpy(float)
        res["true_" + c] = v[lo] + w * (v[hi] - v[lo])
    return pd.DataFrame(res)


def _since_impact(df: pd.DataFrame, impacts: pd.DataFrame) -> np.ndarray:
    """Seconds since the last impact of the same episode (inf before the first)."""
    out = np.full(len(df), np.inf)
    if impacts is None or not len(impacts) or not len(df):
        return out
    ig = {k: np.sort(g["t_ns"].to_numpy(np.int64)) for k, g in impacts.groupby(KEYS, sort=False)}
    idx = {k: v for k, v in df.groupby(KEYS, sort=False).indices.items()}
    t = df["t_ns"].to_numpy(np.int64)
    for key, rows in idx.items():
        it = ig.get(key)
        if it is None or not len(it):
            continue
        j = np.searchsorted(it, t[rows], side="right") - 1
        ok = j >= 0
        s = np.full(len(rows), np.inf)
        s[ok] = (t[rows][ok] - it[j[ok]]) / 1e9
        out[rows] = s
    return out


def _usable(est: pd.DataFrame) -> pd.DataFrame:
    """The rows of an estimator's table that count: valid (observer), measured or bridged
    (re-estimated states, ``pipeline.support``), finite."""
    e = est
    if "valid" in e.columns:
        e = e[e["valid"].astype(bool)]
    if "support" in e.columns:
        e = e[supported_mask(e)]
    return e[np.isfinite(e[list(STATE + VEL)].to_numpy(float)).all(axis=1)]


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def estimate_errors(truth: pd.DataFrame, estimates: dict[str, pd.DataFrame], impacts: pd.DataFrame | None,
                    impact_source: str = "truth impacts", bin_s: float = 0.01, max_s: float = 0.5,
                    run_kinds: dict[str, str] | None = None) -> ErrorStats:
    """Position and velocity error of each estimator (name -> states table) against the
    truth interpolated at its times, on the same samples for all: the (run, episode, time)
    keys where every estimator has a usable row (``_usable``). RMSE overall and within
    100 ms after impacts, the error against the time since the last impact (RMSE per
    ``bin_s`` bin), quantiles of the errors, and a breakdown of the RMSEs by kind of run
    (``run_kinds``: run_id -> label, e.g. ``run_kind``) and by epoch kind (the
    ``epoch_kind`` of the estimator that has one: the re-estimate's flight / contact)."""
    edges = np.arange(0.0, max_s + bin_s / 2, bin_s)
    summary, curve, ecdf, rows = [], {}, {}, []
    probs = np.linspace(0, 1, 101)
    key_cols = KEYS + ["t_ns"]
    usable = {name: _usable(est) for name, est in estimates.items() if est is not None and len(est)}
    usable = {name: e for name, e in usable.items() if len(e)}
    own = {name: int(len(e)) for name, e in usable.items()}
    common = None
    for e in usable.values():
        k = e[key_cols].drop_duplicates()
        common = k if common is None else common.merge(k, on=key_cols)
    n_runs = int(truth["run_id"].nunique()) if len(truth) else 0
    if common is None or not len(common):
        return ErrorStats([], pd.DataFrame(summary), [float(x) for x in edges], curve, ecdf, n_runs, impact_source,
                          pd.DataFrame(rows), own)
    common = common.sort_values(key_cols, kind="stable").reset_index(drop=True)
    labels = common[key_cols].copy()
    labels["run kind"] = [run_kinds.get(str(r), "other") for r in labels["run_id"]] if run_kinds else "all runs"
    for e in usable.values():
        if "epoch_kind" in e.columns:
            labels = labels.merge(e[key_cols + ["epoch_kind"]].drop_duplicates(key_cols), on=key_cols, how="left")
            labels = labels.rename(columns={"epoch_kind": "epoch kind"})
            break
    for name, e in usable.items():
        al = _align_truth(common.merge(e.drop_duplicates(key_cols), on=key_cols, how="left"), truth)
        if not len(al):
            continue
        lab = al[key_cols].merge(labels, on=key_cols, how="left")
        dp = np.sqrt(sum((al[c] - al["true_" + c]) ** 2 for c in STATE)).to_numpy()
        dv = np.sqrt(sum((al[c] - al["true_" + c]) ** 2 for c in VEL)).to_numpy()
        since = _since_impact(al, impacts)
        after = since <= AFTER_IMPACT_S
        summary.append({"estimator": name, "samples": int(len(al)), "own_samples": own[name],
                        "runs": int(al["run_id"].nunique()),
                        "pos_rmse_m": _rmse(dp), "vel_rmse_mps": _rmse(dv),
                        "pos_rmse_after_impact_m": _rmse(dp[after]), "vel_rmse_after_impact_mps": _rmse(dv[after]),
                        "pos_p95_m": float(np.quantile(dp, 0.95)), "vel_p95_mps": float(np.quantile(dv, 0.95))})
        for by in ("run kind", "epoch kind"):
            if by not in lab.columns:
                continue
            g = lab[by].fillna("none").astype(str).to_numpy()
            for val in sorted(set(g)):
                sel = g == val
                rows.append({"by": by, "group": val, "estimator": name, "samples": int(sel.sum()),
                             "pos_rmse_m": _rmse(dp[sel]), "vel_rmse_mps": _rmse(dv[sel]),
                             "pos_rmse_after_impact_m": _rmse(dp[sel & after]),
                             "vel_rmse_after_impact_mps": _rmse(dv[sel & after])})
        b = np.digitize(since, edges) - 1
        ok = (b >= 0) & (b < len(edges) - 1)
        cnt = np.bincount(b[ok], minlength=len(edges) - 1)
        sp = np.bincount(b[ok], weights=dp[ok] ** 2, minlength=len(edges) - 1)
        sv = np.bincount(b[ok], weights=dv[ok] ** 2, minlength=len(edges) - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            curve[name] = {"pos": [float(v) for v in np.sqrt(sp / cnt)], "vel": [float(v) for v in np.sqrt(sv / cnt)],
                           "n": [int(c) for c in cnt]}
        ecdf[name] = {"pos_m": [float(v) for v in np.quantile(dp, probs)],
                      "vel_mps": [float(v) for v in np.quantile(dv, probs)], "p": [float(p) for p in probs]}
    return ErrorStats([s_["estimator"] for s_ in summary], pd.DataFrame(summary), [float(x) for x in edges], curve,
                      ecdf, n_runs, impact_source, pd.DataFrame(rows), own)


# --------------------------------------------------------------------------------------
# threshold fits

THRESHOLD_KEYS = ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")
THRESHOLD_FEATURE = {"k1_jpkg": ("palm", "eta_jpkg", "J/kg", "K1"), "k2_m": ("catch", "phi_m", "m", "K2"),
                     "k3_mps": ("catch", "kappa_mps", "m/s", "K3"), "k4_jpkg": ("catch", "eta_jpkg", "J/kg", "K4")}


def wilson_band(k: np.ndarray, n: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    lo = np.empty(len(n))
    hi = np.empty(len(n))
    for i, (kk, nn) in enumerate(zip(k, n)):
        lo[i], hi[i] = wilson_interval(int(kk), int(nn), confidence) if nn > 0 else (math.nan, math.nan)
    return lo, hi


def fit_curves(invocations: pd.DataFrame, thresholds: dict[str, float], points: int = 60,
               confidence: float = 0.95) -> dict[str, dict[str, list[float]]]:
    """Success rate of the invocations inside the domain against each threshold, the others
    held at their chosen values: for K1 the palm domain {eta < K}; for K2, K3, K4 the catch
    box with that one bound varied. Each curve: threshold values, n, rate, Wilson band,
    and the success rate of the outer shell (the invocations within 20 % below K).
    The invocations are the fit's evidence (``pipeline.invocations.evidence``): those that
    started already inside their target say nothing of the behaviour and are left out."""
    out: dict[str, dict[str, list[float]]] = {}
    inv = invocations
    if "starts_in_target" in inv:
        inv = inv[~inv["starts_in_target"].to_numpy(bool)]
    for key in THRESHOLD_KEYS:
        beh, feat, unit, label = THRESHOLD_FEATURE[key]
        d = inv[inv["behaviour"].astype(str) == beh]
        if not len(d) or key not in thresholds:
            continue
        mask = np.ones(len(d), bool)
        for other in THRESHOLD_KEYS:
            if other == key or THRESHOLD_FEATURE[other][0] != beh or other not in thresholds:
                continue
            mask &= d[THRESHOLD_FEATURE[other][1]].to_numpy(float) < thresholds[other]
        x = d[feat].to_numpy(float)[mask]
        s = d["success"].to_numpy(bool)[mask]
        fin = np.isfinite(x)
        x, s = x[fin], s[fin]
        if not x.size:
            continue
        order = np.argsort(x)
        x, s = x[order], s[order]
        kchosen = float(thresholds[key])
        hi = max(float(np.quantile(x, 0.99)), kchosen * 1.5)
        grid = np.linspace(hi / points, hi, points)
        n = np.searchsorted(x, grid, side="left")
        cs = np.r_[0, np.cumsum(s)]
        k = cs[n]
        inner = np.searchsorted(x, 0.8 * grid, side="left")
        n_sh, k_sh = n - inner, k - cs[inner]
        lo, up = wilson_band(k, n, confidence)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(n > 0, k / np.maximum(n, 1), np.nan)
            rate_sh = np.where(n_sh > 0, k_sh / np.maximum(n_sh, 1), np.nan)
        out[key] = {"x": grid.tolist(), "n": n.tolist(), "rate": rate.tolist(), "lo": lo.tolist(),
                    "hi": up.tolist(), "shell_rate": rate_sh.tolist(), "n_shell": n_sh.tolist(),
                    "chosen": kchosen, "behaviour": beh, "feature": feat, "unit": unit, "label": label,
                    "invocations": int(x.size)}
    return out


def invocation_summary(invocations: pd.DataFrame) -> pd.DataFrame:
    """Per behaviour: invocations, successes, success rate with its 95 % interval, median duration."""
    rows = []
    for beh, g in invocations.groupby(invocations["behaviour"].astype(str), sort=True):
        n, k = len(g), int(g["success"].astype(bool).sum())
        lo, hi = wilson_interval(k, n)
        rows.append({"behaviour": beh, "invocations": n, "successes": k, "success_rate": k / n if n else math.nan,
                     "interval_lo": lo, "interval_hi": hi,
                     "median_duration_s": float(np.nanmedian(g["duration_s"].to_numpy(float)))
                     if "duration_s" in g else math.nan})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------
# comparison of deployments


def deployments_from_json(doc: Any, label: str) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """Deployments described by one JSON document: a ``dpp evaluate`` result (arms A and B
    plus the paired test), a ``dpp simulate --json`` summary (one deployment), or a list
    of either. Returns (deployments, paired test or None)."""
    if isinstance(doc, list):
        deps: list[dict[str, Any]] = []
        for i, d in enumerate(doc):
            deps.extend(deployments_from_json(d, f"{label}[{i}]")[0])
        return deps, None
    if not isinstance(doc, dict):
        raise ValueError(f"{label}: expected a JSON object (a dpp evaluate or simulate result), got "
                         f"{type(doc).__name__}")
    if "A" in doc and "B" in doc and isinstance(doc["A"], dict):
        deps = []
        for arm in ("A", "B"):
            d = dict(doc[arm])
            d["label"] = f"{label} {arm}"
            deps.append(_deployment(d))
        paired = dict(doc.get("paired") or {})
        paired["label"] = label
        return deps, paired
    if "success_rate" in doc or "outcomes" in doc:
        d = dict(doc)
        d["label"] = label
        return [_deployment(d)], None
    raise ValueError(f"{label}: not a dpp evaluate or simulate result (no 'A'/'B' arms, no 'success_rate')")


def _deployment(d: dict[str, Any]) -> dict[str, Any]:
    outcomes = d.get("outcomes") or {}
    n = d.get("episodes")
    if not isinstance(n, (int, float)) or isinstance(n, bool):
        n = sum(v for v in outcomes.values() if isinstance(v, (int, float)))
    k = outcomes.get("success")
    rate = _f(d.get("success_rate"))
    if not math.isfinite(rate) and n and isinstance(k, (int, float)):
        rate = k / n
    iv = d.get("success_interval") or []
    lo, hi = (_f(iv[0]), _f(iv[1])) if isinstance(iv, (list, tuple)) and len(iv) == 2 else (math.nan, math.nan)
    if not math.isfinite(lo) and isinstance(k, (int, float)) and n:
        lo, hi = wilson_interval(int(k), int(n))
    q = d.get("time_to_rest_quartiles_s") or []
    return {"label": str(d.get("label", "")), "name": str(d.get("name", "")),
            "thresholds": str(d.get("thresholds", d.get("thresholds_path", ""))),
            "episodes": int(n) if n else 0, "success_rate": rate, "interval_lo": lo, "interval_hi": hi,
            "median_time_to_rest_s": _f(d.get("median_time_to_rest_s")),
            "ttr_q25_s": _f(q[0]) if len(q) == 2 else math.nan, "ttr_q75_s": _f(q[1]) if len(q) == 2 else math.nan,
            "switches_per_episode": _f(d.get("switches_per_episode")),
            "outcomes": {str(a): int(b) for a, b in outcomes.items() if isinstance(b, (int, float))}}


__all__ = [
    "ErrorStats", "Overview", "RelabelAudit", "SwitchStats", "deployments_from_json", "episode_table",
    "estimate_errors", "fit_curves", "histogram", "integer_histogram", "invocation_summary", "mode_segments",
    "overview", "quantiles", "relabel_audit", "switch_stats",
]
