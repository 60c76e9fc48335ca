"""Reading a ``dpp deploy`` output folder (the search's record) for the report.

The folder holds candidates.parquet (one row per finished candidate: trial, the searched
parameters as ``param.<behaviour>.<field>`` columns, n, successes, rate, median_time_s, value,
wall_s), deployment.json (the chosen deployment with the search's evidence) and
importance.json (each parameter's importance, when the search ended normally). Errors
name the file, what was expected and what came (ConfigError: a usage error of the report).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import ConfigError

STUDY = "study.journal"
CANDIDATES = "candidates.parquet"
CHOSEN = "deployment.json"
IMPORTANCE = "importance.json"
BASE = "base_deployment.json"
"""The files of a dpp deploy folder (ingest/stages/deploy.py writes them)."""
SCORE_COLUMNS = ("trial", "n", "successes", "rate", "median_time_s", "value", "wall_s")


@dataclasses.dataclass(frozen=True)
class DeployStudy:
    path: str
    candidates: pd.DataFrame       # sorted by trial
    parameters: tuple[str, ...]    # the searched parameters (the candidates' param.* columns)
    evidence: dict[str, Any]       # deployment.json's "evidence" (search, seed, throws, best trial, ...)
    importance: dict[str, float]   # {} when importance.json is missing or has none
    importance_note: str           # the method, or why there is no importance


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror})") from None
    except ValueError as exc:
        raise ConfigError(f"{path}: not JSON ({exc})") from None


def read_study(folder: str | os.PathLike) -> DeployStudy:
    """The search record in ``folder`` (a ``dpp deploy --out`` folder)."""
    d = Path(folder)
    if not d.is_dir():
        raise ConfigError(f"--search {d}: expected a dpp deploy output folder, got "
                          f"{'a file' if d.exists() else 'nothing (no such folder)'}")
    cpath = d / CANDIDATES
    if not cpath.is_file():
        raise ConfigError(f"{cpath}: missing; expected the candidates table that dpp deploy writes")
    try:
        cand = pq.read_table(cpath).to_pandas()
    except (OSError, pa.ArrowInvalid) as exc:
        raise ConfigError(f"{cpath}: not a readable Parquet file ({exc})") from None
    missing = [c for c in SCORE_COLUMNS if c not in cand.columns]
    if missing:
        raise ConfigError(f"{cpath}: expected the columns {', '.join(SCORE_COLUMNS)}; missing {', '.join(missing)}")
    params = tuple(c for c in cand.columns if c.startswith("param."))
    bad = [c for c in (*SCORE_COLUMNS, *params) if not pd.api.types.is_numeric_dtype(cand[c])]
    if bad:
        raise ConfigError(f"{cpath}: column {bad[0]}: expected numbers, got {cand[bad[0]].dtype}")
    evidence: dict[str, Any] = {}
    if (d / CHOSEN).is_file():
        doc = _json(d / CHOSEN)
        ev = doc.get("evidence") if isinstance(doc, dict) else None
        evidence = dict(ev) if isinstance(ev, dict) else {}
    importance: dict[str, float] = {}
    note = f"{IMPORTANCE} missing (the search did not finish)"
    if (d / IMPORTANCE).is_file():
        doc = _json(d / IMPORTANCE)
        imp = doc.get("importance") if isinstance(doc, dict) else None
        if not isinstance(imp, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                for v in imp.values()):
            raise ConfigError(f"{d / IMPORTANCE}: importance: expected an object of numbers, got {imp!r:.80}")
        importance = {str(k): float(v) for k, v in imp.items()}
        note = str(doc.get("method", "")) + (f"; none: {doc['why_none']}" if doc.get("why_none") else "")
        if doc.get("warnings"):
            note += "; " + "; ".join(map(str, doc["warnings"]))
    return DeployStudy(str(d), cand.sort_values("trial", kind="stable").reset_index(drop=True), params, evidence,
                       importance, note)


__all__ = ["BASE", "CANDIDATES", "CHOSEN", "DeployStudy", "IMPORTANCE", "SCORE_COLUMNS", "STUDY", "read_study"]
