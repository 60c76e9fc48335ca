"""The workspace section of the configuration: named static box obstacles.

``[[workspace.boxes]]`` tables in the TOML (``name``, corners ``min_m`` and ``max_m``
[m], world frame) become a ``Workspace`` of ``Box`` records, validated with messages that
name the key, the value and what is allowed (pipeline.params holds the rest of the
configuration; pipeline.obstacles the geometry the simulator uses).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

from .errors import ConfigError
from .jsondoc import key_problem


class Box(NamedTuple):
    """A named static axis-aligned box obstacle: corners min_m, max_m (x, y, z) [m], world frame."""

    name: str
    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Static obstacles of the workspace (``[[workspace.boxes]]`` in the config); none by default."""

    boxes: tuple[Box, ...] = ()

    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.boxes)

    def array(self):
        """(n, 6) float64 [m]: min x, y, z, max x, y, z per box (the compiled simulator's form)."""
        import numpy as np

        out = np.zeros((len(self.boxes), 6))
        for i, b in enumerate(self.boxes):
            out[i, :3] = b.min_m
            out[i, 3:] = b.max_m
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"boxes": [{"name": b.name, "min_m": list(b.min_m), "max_m": list(b.max_m)} for b in self.boxes]}


WORKSPACE_MAX_BOXES = 64
_BOX_KEYS = ("name", "min_m", "max_m")
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_-")


def _vec3(where: str, val: Any) -> tuple[float, float, float]:
    if not isinstance(val, list) or len(val) != 3 or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in val):
        raise ConfigError(f"config key {where!r}: expected a list of 3 finite numbers [x, y, z] (m), got {val!r}")
    return (float(val[0]), float(val[1]), float(val[2]))


def workspace_from_dict(data: Any) -> Workspace:
    """Validate the ``[workspace]`` section: ``boxes``, a list of tables with a unique
    ``name`` (lower-case letters, digits, _ and -) and corners ``min_m`` < ``max_m`` [m]."""
    if not isinstance(data, dict):
        raise ConfigError(f"config section [workspace]: expected a table of keys, got {data!r}")
    for key in data:
        if key != "boxes":
            raise ConfigError(f"config key 'workspace.{key}' is unknown; allowed keys in [workspace]: boxes")
    boxes = data.get("boxes", [])
    if not isinstance(boxes, list) or any(not isinstance(b, dict) for b in boxes):
        raise ConfigError(f"config key 'workspace.boxes': expected a list of tables ([[workspace.boxes]]), got {boxes!r}")
    if len(boxes) > WORKSPACE_MAX_BOXES:
        raise ConfigError(f"config key 'workspace.boxes': expected at most {WORKSPACE_MAX_BOXES} boxes, got {len(boxes)}")
    out: list[Box] = []
    for i, b in enumerate(boxes):
        base = f"workspace.boxes[{i}]"
        problem = key_problem(b, _BOX_KEYS, _BOX_KEYS)
        if problem is not None:
            kind, key = problem
            told = "allowed keys in a box:" if kind == "unknown" else "a box needs"
            raise ConfigError(f"config key '{base}.{key}' is {kind}; {told} {', '.join(_BOX_KEYS)}")
        name = b["name"]
        if not isinstance(name, str) or not name or not set(name) <= _NAME_CHARS or len(name) > 64:
            raise ConfigError(f"config key '{base}.name': expected 1-64 characters of a-z, 0-9, _ and -, got {name!r}")
        if name in (o.name for o in out):
            raise ConfigError(f"config key '{base}.name': expected a unique name, got {name!r} twice")
        lo, hi = _vec3(f"{base}.min_m", b["min_m"]), _vec3(f"{base}.max_m", b["max_m"])
        for axis, a, c in zip("xyz", lo, hi):
            if not a < c:
                raise ConfigError(f"config key '{base}.max_m' ({name}): expected max_m.{axis} > min_m.{axis} "
                                  f"({a}), got {c}")
        out.append(Box(name, lo, hi))
    return Workspace(tuple(out))
