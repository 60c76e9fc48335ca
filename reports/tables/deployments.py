"""Deployments compared: the closed-loop results of ``dpp evaluate`` (arms A and B with the
paired tests) and ``dpp simulate --json`` summaries, read into one record each."""

from __future__ import annotations

import math
from typing import Any

from pipeline.outcomes import TASK_SUCCESSES
from pipeline.stats import wilson_interval

from .common import as_float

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
    done = [v for o, v in outcomes.items() if o in TASK_SUCCESSES]  # success, or placed with a cup
    k = sum(done) if done and all(isinstance(v, (int, float)) for v in done) else None
    rate = as_float(d.get("success_rate"))
    if not math.isfinite(rate) and n and isinstance(k, (int, float)):
        rate = k / n
    iv = d.get("success_interval") or []
    lo, hi = ((as_float(iv[0]), as_float(iv[1])) if isinstance(iv, (list, tuple)) and len(iv) == 2
              else (math.nan, math.nan))
    if not math.isfinite(lo) and isinstance(k, (int, float)) and n:
        lo, hi = wilson_interval(int(k), int(n))
    q = d.get("time_to_rest_quartiles_s") or []
    return {"label": str(d.get("label", "")), "name": str(d.get("name", "")),
            "thresholds": str(d.get("thresholds", d.get("thresholds_path", ""))),
            "episodes": int(n) if n else 0, "success_rate": rate, "interval_lo": lo, "interval_hi": hi,
            "median_time_to_rest_s": as_float(d.get("median_time_to_rest_s")),
            "ttr_q25_s": as_float(q[0]) if len(q) == 2 else math.nan,
            "ttr_q75_s": as_float(q[1]) if len(q) == 2 else math.nan,
            "switches_per_episode": as_float(d.get("switches_per_episode")),
            "outcomes": {str(a): int(b) for a, b in outcomes.items() if isinstance(b, (int, float))}}


__all__ = ["deployments_from_json"]
