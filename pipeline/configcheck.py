"""Declarative validation of the stage configurations (the fit, the invocation labels,
the re-estimation, the relabelling), in the manner of ``pipeline.params``' ranges table.

A configuration is a frozen dataclass whose fields are numbers (or flags) with units in
their names; it declares the allowed range of each field once, in a class attribute
``RANGES`` (field -> ``Range``), and calls ``check(self)`` from ``__post_init__``. Every
numeric field must be a finite number (not a bool); a field listed in ``RANGES`` must
also lie in its range and, when the range says so, be an integer. The error names the
configuration, the field, what was expected and what came.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from .errors import ConfigError, DppError


class Range(NamedTuple):
    """Allowed values of one field: ``lo`` .. ``hi`` (open at an end when ``open_lo`` /
    ``open_hi``), integers only when ``integer``."""

    lo: float = -math.inf
    hi: float = math.inf
    open_lo: bool = False
    open_hi: bool = False
    integer: bool = False

    def text(self) -> str:
        kind = "an integer" if self.integer else "a number"
        if self.hi == math.inf:
            return f"{kind} {'>' if self.open_lo else '>='} {self.lo:g}"
        return f"{kind} in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}{')' if self.open_hi else ']'}"

    def holds(self, v: float) -> bool:
        above = v > self.lo if self.open_lo else v >= self.lo
        below = v < self.hi if self.open_hi else v <= self.hi
        return above and below


def positive(hi: float = math.inf, integer: bool = False) -> Range:
    """(0, hi]: a positive number (or integer) up to ``hi``."""
    return Range(0.0, hi, open_lo=True, integer=integer)


def at_least(lo: float, integer: bool = True) -> Range:
    """[lo, inf): by default a count."""
    return Range(lo, math.inf, integer=integer)


def check(cfg: Any, what: str | None = None, error: type[DppError] = ConfigError) -> None:
    """Validate the dataclass ``cfg`` against its ``RANGES``: ``error`` naming
    ``what`` (default: the class name), the field, expected and actual value."""
    what = what or type(cfg).__name__
    ranges: dict[str, Range] = getattr(cfg, "RANGES", {})
    names = {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(ranges) - names)
    if unknown:
        raise TypeError(f"{type(cfg).__name__}.RANGES names no field: {', '.join(unknown)}")
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.type in ("bool", bool):
            if not isinstance(v, (bool, np.bool_)):
                raise error(f"{what} {f.name}: expected true or false, got {v!r}")
            continue
        r = ranges.get(f.name, Range())
        is_int = isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
        is_num = is_int or (isinstance(v, (float, np.floating)) and math.isfinite(v))
        if not is_num or (r.integer and not is_int) or not r.holds(float(v)):
            raise error(f"{what} {f.name}: expected {r.text() if f.name in ranges else 'a finite number'}, "
                        f"got {v!r}")


__all__ = ["Range", "at_least", "check", "positive"]
