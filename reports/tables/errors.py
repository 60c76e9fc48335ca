"""Estimation error against the simulator's truth: each estimator's states compared with
the truth interpolated at their times, on the samples every estimator has."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pandas as pd

from pipeline.support import supported_mask

from .common import KEYS, STATE, VEL

AFTER_IMPACT_S = 0.1  # "within 100 ms after an impact"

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


def align_truth(est: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Estimate rows with the truth interpolated linearly at their times, within their own
    run and episode (rows outside the span of their episode's truth, or of an episode with
    fewer than two truth rows, are left out). Vectorised: both tables get one integer code
    per (run, episode) and are searched together, in the estimate's row order."""
    if not len(est) or not len(truth):
        return pd.DataFrame()
    both = pd.concat([est[KEYS], truth[KEYS]], ignore_index=True)
    run_code = pd.factorize(both["run_id"])[0].astype(np.int64)
    episode = both["episode"].to_numpy(np.int64)
    episode = episode - episode.min()
    code = pd.factorize(run_code * (int(episode.max()) + 1) + episode)[0]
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


def _root_mean(sum_sq: float, n: int) -> float:
    return float(np.sqrt(sum_sq / n)) if n else math.nan


@dataclass
class _Sums:
    """Running counts and sums of squared errors (position, velocity; all samples and those
    within ``AFTER_IMPACT_S`` after an impact)."""

    n: int = 0
    pos: float = 0.0
    vel: float = 0.0
    n_after: int = 0
    pos_after: float = 0.0
    vel_after: float = 0.0

    def add(self, dp: np.ndarray, dv: np.ndarray, after: np.ndarray) -> None:
        self.n += int(dp.size)
        self.pos += float(np.sum(dp * dp))
        self.vel += float(np.sum(dv * dv))
        self.n_after += int(after.sum())
        self.pos_after += float(np.sum(dp[after] ** 2))
        self.vel_after += float(np.sum(dv[after] ** 2))

    def rmse(self) -> dict[str, float]:
        return {"pos_rmse_m": _root_mean(self.pos, self.n), "vel_rmse_mps": _root_mean(self.vel, self.n),
                "pos_rmse_after_impact_m": _root_mean(self.pos_after, self.n_after),
                "vel_rmse_after_impact_mps": _root_mean(self.vel_after, self.n_after)}


@dataclass
class _Estimator:
    """What one estimator has gathered over the batches added so far."""

    curve_n: np.ndarray  # samples per time-since-impact bin
    curve_pos: np.ndarray  # sums of squared errors per bin
    curve_vel: np.ndarray
    own: int = 0
    runs: int = 0
    sums: _Sums = field(default_factory=_Sums)
    groups: dict[tuple[str, str], _Sums] = field(default_factory=dict)  # (by, group) -> sums
    dp: list[np.ndarray] = field(default_factory=list)  # float32 errors, for the quantiles
    dv: list[np.ndarray] = field(default_factory=list)


class ErrorAccumulator:
    """``estimate_errors`` over a dataset added in batches of whole runs (``add``), so that
    no table is ever loaded whole: counts and sums of squares are kept per estimator,
    group and time-since-impact bin, and each sample's position and velocity error as
    float32 for the quantiles (8 bytes a sample, against the ~100 of the state rows they
    come from). ``estimators``: the names every compared sample must have a usable row of
    (a batch whose runs lack one of them adds its own rows but no compared sample, as a
    single pass over all runs would find no common key there); None: the estimators with
    usable rows in the batch. ``result()`` gives the ``ErrorStats`` of everything added,
    whatever the batches, up to the rounding of sums taken in another order (quantiles of
    float32 errors: relative rounding 6e-8)."""

    def __init__(self, impact_source: str = "truth impacts", bin_s: float = 0.01, max_s: float = 0.5,
                 estimators: Sequence[str] | None = None) -> None:
        self.edges = np.arange(0.0, max_s + bin_s / 2, bin_s)
        self.impact_source = impact_source
        self.required = None if estimators is None else list(estimators)
        self.n_runs = 0
        self._est: dict[str, _Estimator] = {}

    def add(self, truth: pd.DataFrame, estimates: dict[str, pd.DataFrame | None], impacts: pd.DataFrame | None,
            run_kinds: dict[str, str] | None = None) -> None:
        """One batch: the truth, estimator tables and impacts of the same runs (no run may
        come again in a later batch)."""
        key_cols = KEYS + ["t_ns"]
        self.n_runs += int(truth["run_id"].nunique()) if len(truth) else 0
        usable = {name: _usable(est) for name, est in estimates.items() if est is not None and len(est)}
        usable = {name: e for name, e in usable.items() if len(e)}
        for name, e in usable.items():
            if name not in self._est:
                n = len(self.edges) - 1
                self._est[name] = _Estimator(np.zeros(n, np.int64), np.zeros(n), np.zeros(n))
            self._est[name].own += int(len(e))
        if self.required is not None and any(name not in usable for name in self.required):
            return
        common = None
        for e in usable.values():
            k = e[key_cols].drop_duplicates()
            common = k if common is None else common.merge(k, on=key_cols)
        if common is None or not len(common):
            return
        common = common.sort_values(key_cols, kind="stable").reset_index(drop=True)
        labels = common[key_cols].copy()
        labels["run kind"] = [run_kinds.get(str(r), "other") for r in labels["run_id"]] if run_kinds else "all runs"
        for e in usable.values():
            if "epoch_kind" in e.columns:
                labels = labels.merge(e[key_cols + ["epoch_kind"]].drop_duplicates(key_cols), on=key_cols, how="left")
                labels = labels.rename(columns={"epoch_kind": "epoch kind"})
                break
        n_bins = len(self.edges) - 1
        for name, e in usable.items():
            al = align_truth(common.merge(e.drop_duplicates(key_cols), on=key_cols, how="left"), truth)
            if not len(al):
                continue
            acc = self._est[name]
            lab = al[key_cols].merge(labels, on=key_cols, how="left")
            dp = np.sqrt(sum((al[c] - al["true_" + c]) ** 2 for c in STATE)).to_numpy()
            dv = np.sqrt(sum((al[c] - al["true_" + c]) ** 2 for c in VEL)).to_numpy()
            since = _since_impact(al, impacts)
            after = since <= AFTER_IMPACT_S
            acc.runs += int(al["run_id"].nunique())
            acc.sums.add(dp, dv, after)
            for by in ("run kind", "epoch kind"):
                if by not in lab.columns:
                    continue
                g = lab[by].fillna("none").astype(str).to_numpy()
                for val in sorted(set(g)):
                    sel = g == val
                    acc.groups.setdefault((by, val), _Sums()).add(dp[sel], dv[sel], after[sel])
            b = np.digitize(since, self.edges) - 1
            ok = (b >= 0) & (b < n_bins)
            cnt = np.bincount(b[ok], minlength=n_bins)
            sp = np.bincount(b[ok], weights=dp[ok] ** 2, minlength=n_bins)
            sv = np.bincount(b[ok], weights=dv[ok] ** 2, minlength=n_bins)
            acc.curve_n, acc.curve_pos, acc.curve_vel = acc.curve_n + cnt, acc.curve_pos + sp, acc.curve_vel + sv
            acc.dp.append(dp.astype(np.float32))
            acc.dv.append(dv.astype(np.float32))

    def result(self) -> ErrorStats:
        summary, curve, ecdf, rows = [], {}, {}, []
        probs = np.linspace(0, 1, 101)
        own = {name: acc.own for name, acc in self._est.items()}
        for name, acc in self._est.items():
            if not acc.sums.n:
                continue
            dp, dv = np.concatenate(acc.dp).astype(np.float64), np.concatenate(acc.dv).astype(np.float64)
            summary.append({"estimator": name, "samples": acc.sums.n, "own_samples": acc.own, "runs": acc.runs,
                            **acc.sums.rmse(),
                            "pos_p95_m": float(np.quantile(dp, 0.95)), "vel_p95_mps": float(np.quantile(dv, 0.95))})
            for by in ("run kind", "epoch kind"):
                for (b, val), sums in sorted(acc.groups.items()):
                    if b == by:
                        rows.append({"by": by, "group": val, "estimator": name, "samples": sums.n, **sums.rmse()})
            with np.errstate(invalid="ignore", divide="ignore"):
                curve[name] = {"pos": [float(v) for v in np.sqrt(acc.curve_pos / acc.curve_n)],
                               "vel": [float(v) for v in np.sqrt(acc.curve_vel / acc.curve_n)],
                               "n": [int(c) for c in acc.curve_n]}
            ecdf[name] = {"pos_m": [float(v) for v in np.quantile(dp, probs)],
                          "vel_mps": [float(v) for v in np.quantile(dv, probs)], "p": [float(p) for p in probs]}
        return ErrorStats([s_["estimator"] for s_ in summary], pd.DataFrame(summary),
                          [float(x) for x in self.edges], curve, ecdf, self.n_runs, self.impact_source,
                          pd.DataFrame(rows), own)


def estimate_errors(truth: pd.DataFrame, estimates: dict[str, pd.DataFrame], impacts: pd.DataFrame | None,
                    impact_source: str = "truth impacts", bin_s: float = 0.01, max_s: float = 0.5,
                    run_kinds: dict[str, str] | None = None) -> ErrorStats:
    """Position and velocity error of each estimator (name -> states table) against the
    truth interpolated at its times, on the same samples for all: the (run, episode, time)
    keys where every estimator has a usable row (``_usable``). RMSE overall and within
    100 ms after impacts, the error against the time since the last impact (RMSE per
    ``bin_s`` bin), quantiles of the errors, and a breakdown of the RMSEs by kind of run
    (``run_kinds``: run_id -> label, e.g. ``run_kind``) and by epoch kind (the
    ``epoch_kind`` of the estimator that has one: the re-estimate's flight / contact).
    One batch of ``ErrorAccumulator``, which the report feeds run by run."""
    acc = ErrorAccumulator(impact_source, bin_s, max_s)
    acc.add(truth, estimates, impacts, run_kinds)
    return acc.result()


__all__ = ["AFTER_IMPACT_S", "ErrorAccumulator", "ErrorStats", "align_truth", "estimate_errors"]
