"""The fit seen from its invocations: the success rate against each threshold (with its
Wilson band and the outer shell's rate) and the invocations per behaviour."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.stats import wilson_interval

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


__all__ = ["THRESHOLD_FEATURE", "THRESHOLD_KEYS", "fit_curves", "invocation_summary", "wilson_band"]
