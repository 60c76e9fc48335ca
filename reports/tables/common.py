"""What the statistics modules share: the key and state column names, histograms and
quantiles whose size does not grow with the data, row order and episode boundaries."""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from pipeline.columns import POSITION_COLUMNS, VELOCITY_COLUMNS
from pipeline.outcomes import TASK_SUCCESSES

KEYS = ["run_id", "episode"]
STATE = POSITION_COLUMNS
VEL = VELOCITY_COLUMNS


def task_done(outcomes: Iterable[str]) -> np.ndarray:
    """Per episode, whether its outcome is the task done: ``success`` (at rest on the
    paddle at the goal) or, in a workspace with a cup, ``placed`` (a run with a cup never
    ends in ``success``, one without never in ``placed``)."""
    return np.isin(np.asarray(outcomes, dtype=str), TASK_SUCCESSES)


def as_float(x: Any) -> float:
    """float(x), NaN for anything that is not a number."""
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


def sort_by_keys(df: pd.DataFrame, keys: Sequence[str] = ("run_id", "episode", "t_ns")) -> pd.DataFrame:
    """The rows in (run, episode, time) order (stable), index reset."""
    return df.sort_values(list(keys), kind="stable").reset_index(drop=True)


def group_starts(df: pd.DataFrame) -> np.ndarray:
    """Boolean array: row i starts a new (run_id, episode) group (df sorted by the keys)."""
    n = len(df)
    if n == 0:
        return np.zeros(0, bool)
    r = df["run_id"].to_numpy()
    e = df["episode"].to_numpy()
    new = np.ones(n, bool)
    new[1:] = (r[1:] != r[:-1]) | (e[1:] != e[:-1])
    return new


def pick(df: pd.DataFrame, names: Sequence[str]) -> str | None:
    """The first of ``names`` that is a column of ``df`` (None: none is)."""
    for c in names:
        if c in df.columns:
            return c
    return None


__all__ = ["KEYS", "STATE", "VEL", "as_float", "group_starts", "histogram", "integer_histogram", "pick", "quantiles",
           "sort_by_keys"]
