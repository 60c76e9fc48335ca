"""The workspace section of the configuration: named static box obstacles and a receptacle.

``[[workspace.boxes]]`` tables in the TOML (``name``, corners ``min_m`` and ``max_m``
[m], world frame) become a ``Workspace`` of ``Box`` records; an optional ``[workspace.cup]``
table (``centre_m`` = [x, y, z of the floor's upper face], ``inner_radius_m``, ``wall_m``,
``rim_height_m``, ``restitution``) becomes its ``Cup``, the destination of the place task
(pipeline.receptacle holds its contact geometry). Everything is validated with messages
that name the key, the value and what is allowed (pipeline.params holds the rest of the
configuration and checks the cup against the ball radius; pipeline.obstacles the boxes'
geometry).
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


class Cup(NamedTuple):
    """The receptacle: floor centre (x, y, z of the floor's upper face) [m], inner radius,
    wall thickness and rim height above the floor [m], and the restitution of a bounce on it."""

    centre_m: tuple[float, float, float]
    inner_radius_m: float = 0.08
    wall_m: float = 0.005
    rim_height_m: float = 0.10
    restitution: float = 0.3

    def array(self):
        """(6,) float64: x, y, z_floor, inner radius, wall, rim height [m] (pipeline.receptacle.CUP_FIELDS)."""
        import numpy as np

        return np.array([*self.centre_m, self.inner_radius_m, self.wall_m, self.rim_height_m], dtype=np.float64)


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Static obstacles of the workspace (``[[workspace.boxes]]`` in the config; none by
    default) and the receptacle (``[workspace.cup]``; None: no cup, no place task)."""

    boxes: tuple[Box, ...] = ()
    cup: Cup | None = None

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

    def cup_array(self):
        """The compiled loop's form of the cup: pipeline.receptacle's (6,) row then the
        restitution, (7,); a (0,) array without a cup."""
        import numpy as np

        return np.append(self.cup.array(), self.cup.restitution) if self.cup is not None else np.zeros(0)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"boxes": [{"name": b.name, "min_m": list(b.min_m), "max_m": list(b.max_m)}
                                         for b in self.boxes]}
        if self.cup is not None:
            c = self.cup
            out["cup"] = {"centre_m": list(c.centre_m), "inner_radius_m": c.inner_radius_m, "wall_m": c.wall_m,
                          "rim_height_m": c.rim_height_m, "restitution": c.restitution}
        return out


WORKSPACE_MAX_BOXES = 64
_BOX_KEYS = ("name", "min_m", "max_m")
_CUP_KEYS = ("centre_m", "inner_radius_m", "wall_m", "rim_height_m", "restitution")
# (low, high) of the cup's scalar keys, both exclusive of nothing: low <= value <= high
_CUP_RANGES = {"inner_radius_m": (0.0, 1.0), "wall_m": (1e-4, 0.2), "rim_height_m": (0.0, 2.0),
               "restitution": (0.0, 1.0)}
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_-")


def _vec3(where: str, val: Any) -> tuple[float, float, float]:
    if not isinstance(val, list) or len(val) != 3 or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in val):
        raise ConfigError(f"config key {where!r}: expected a list of 3 finite numbers [x, y, z] (m), got {val!r}")
    return (float(val[0]), float(val[1]), float(val[2]))


def workspace_from_dict(data: Any) -> Workspace:
    """Validate the ``[workspace]`` section: ``boxes``, a list of tables with a unique
    ``name`` (lower-case letters, digits, _ and -) and corners ``min_m`` < ``max_m`` [m];
    ``cup``, the receptacle (``cup_from_dict``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"config section [workspace]: expected a table of keys, got {data!r}")
    for key in data:
        if key not in ("boxes", "cup"):
            raise ConfigError(f"config key 'workspace.{key}' is unknown; allowed keys in [workspace]: boxes, cup")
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
    return Workspace(tuple(out), cup_from_dict(data["cup"]) if "cup" in data else None)


def cup_from_dict(c: Any) -> Cup:
    """Validate ``[workspace.cup]``: ``centre_m`` required, the scalars optional (Cup's
    defaults) within _CUP_RANGES. The cup against the ball radius (pipeline.receptacle.
    check_cup) is checked with the physics, in pipeline.params.validate_config."""
    if not isinstance(c, dict):
        raise ConfigError(f"config key 'workspace.cup': expected a table ([workspace.cup]), got {c!r}")
    problem = key_problem(c, ("centre_m",), _CUP_KEYS)
    if problem is not None:
        kind, key = problem
        told = f"allowed keys in the cup: {', '.join(_CUP_KEYS)}" if kind == "unknown" else \
            "a cup needs its floor centre [x, y, z] (m)"
        raise ConfigError(f"config key 'workspace.cup.{key}' is {kind}; {told}")
    kw: dict[str, float] = {}
    for key, (lo, hi) in _CUP_RANGES.items():
        if key in c:
            v = c[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"config key 'workspace.cup.{key}': expected a finite number, got {v!r}")
            if not lo <= v <= hi:
                raise ConfigError(f"config key 'workspace.cup.{key}': value {v!r} out of range, allowed [{lo}, {hi}]")
            kw[key] = float(v)
    return Cup(_vec3("workspace.cup.centre_m", c["centre_m"]), **kw)
