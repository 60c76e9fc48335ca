"""Standard JSON text (RFC 8259) of dpp's results: NaN and infinities, which strict
parsers such as JavaScript's JSON.parse refuse, become ``null``; numpy scalars and arrays
become plain numbers and lists. Every ``--json`` output and every JSON file dpp writes for
others to read goes through ``dumps``."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def jsonable(x: Any) -> Any:
    """``x`` with non-finite floats as None, numpy values as Python values, tuples as
    lists and mapping keys as strings."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    return x


def dumps(obj: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``obj`` (see ``jsonable``); keyword arguments go to json.dumps."""
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)


__all__ = ["jsonable", "dumps"]
