"""The deployment search's record as the report shows it: the progress of the study
(each candidate and the best so far) and the best candidates beside the base one."""

from __future__ import annotations

import numpy as np
import pandas as pd


def search_progress(candidates: pd.DataFrame) -> pd.DataFrame:
    """trial, value, rate, median_time_s and the best value and its trial so far, by trial."""
    c = candidates.sort_values("trial", kind="stable").reset_index(drop=True)
    v = c["value"].to_numpy(float)
    best_at = np.zeros(len(v), np.int64)
    for i in range(1, len(v)):  # the first of equal values stays the best (optuna's best_trial)
        best_at[i] = i if v[i] > v[best_at[i - 1]] else best_at[i - 1]
    return pd.DataFrame({"trial": c["trial"], "value": v, "rate": c["rate"], "median_time_s": c["median_time_s"],
                         "best_value": v[best_at] if len(v) else v,
                         "best_trial": c["trial"].to_numpy()[best_at] if len(v) else []})


def best_candidates(candidates: pd.DataFrame, k: int = 10, base_trial: int = 0) -> pd.DataFrame:
    """The k best candidates by value (ties: the earlier trial), and the base deployment's
    candidate (trial ``base_trial``, the first of every study) when it is not among them."""
    c = candidates.sort_values(["value", "trial"], ascending=[False, True], kind="stable")
    top = c.head(k)
    if base_trial not in set(top["trial"]) and base_trial in set(c["trial"]):
        top = pd.concat([top, c[c["trial"] == base_trial]])
    return top.reset_index(drop=True)


__all__ = ["best_candidates", "search_progress"]
