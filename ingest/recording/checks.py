"""Argument checks of the recorder: times, episodes, columns and vectors.

Each checker takes the value as given by the caller (a Python number, a list, a numpy
array of any dtype), returns it in the form the wire codec writes (int ns, int64 or
float arrays, lists of floats) and raises ``RecordingError`` naming the channel
(``what``), the argument (``name``), what was expected and what came.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.errors import RecordingError

_INT64 = np.dtype(np.int64)


def t_scalar(t_ns: Any, what: str) -> int:
    """``t_ns`` as integer nanoseconds >= 0 (bools and floats refused)."""
    if isinstance(t_ns, (bool, np.bool_)) or not isinstance(t_ns, (int, np.integer)):
        raise RecordingError(f"{what}: expected t_ns as integer nanoseconds, got {type(t_ns).__name__} {t_ns!r}")
    t = int(t_ns)
    if t < 0:
        raise RecordingError(f"{what}: expected t_ns >= 0, got {t}")
    return t


def t_array(t_ns: Any, what: str) -> np.ndarray:
    """A copy of ``t_ns`` as int64 ns, checked to be 1-D, non-negative and non-decreasing."""
    t = t_ns if type(t_ns) is np.ndarray else np.asarray(t_ns)
    if t.ndim != 1:
        raise RecordingError(f"{what}: expected t_ns of shape (n,), got shape {t.shape}")
    if t.dtype == _INT64:
        t = t.copy()
    else:
        if t.dtype.kind not in "iu":
            raise RecordingError(f"{what}: expected t_ns as integer nanoseconds, got dtype {t.dtype}")
        if t.dtype.kind == "u" and t.size and t.max() > np.iinfo(np.int64).max:
            raise RecordingError(f"{what}: expected t_ns < 2**63, got {t.max()}")
        t = t.astype(np.int64)
    n = t.size
    if n:
        if t[0] < 0:
            raise RecordingError(f"{what}: expected t_ns >= 0, got {t[0]}")
        if n > 1:
            back = t[1:] < t[:-1]
            if back.any():
                i = int(back.argmax())
                raise RecordingError(
                    f"{what}: expected non-decreasing t_ns, got t_ns[{i + 1}]={t[i + 1]} < t_ns[{i}]={t[i]}"
                )
    return t


def int_array(value: Any, n: int, what: str, name: str, unit: str = "integers") -> np.ndarray:
    """``value`` checked to be an (n,) array of integers (any int/uint dtype), returned as
    given (callers convert); ``unit`` names what the integers are in the error."""
    a = value if type(value) is np.ndarray else np.asarray(value)
    if a.shape != (n,) or a.dtype.kind not in "iu":
        raise RecordingError(f"{what}: expected {name} as (n,)={n} {unit}, got shape {a.shape} dtype {a.dtype}")
    return a


def col(value: Any, n: int, width: int | None, dtype: Any, what: str, name: str) -> np.ndarray:
    """A copy of ``value`` as a (n,) or (n, width) array of ``dtype`` (bool or a numeric type)."""
    a = value if type(value) is np.ndarray else np.asarray(value)
    shape = (n,) if width is None else (n, width)
    if a.shape != shape:
        raise RecordingError(f"{what}: expected {name} of shape {shape}, got shape {a.shape}")
    kind = a.dtype.kind
    if dtype is bool:
        if kind not in "biu":
            raise RecordingError(f"{what}: expected {name} as bools, got dtype {a.dtype}")
        return a.astype(np.bool_)
    if kind not in "fiub":
        raise RecordingError(f"{what}: expected {name} as numbers, got dtype {a.dtype}")
    return a.astype(dtype)  # a copy: the caller may reuse its arrays


def episode(value: Any, what: str) -> int:
    """An episode number: an integer in [0, 2**32)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RecordingError(f"{what}: expected episode as an integer, got {type(value).__name__} {value!r}")
    e = int(value)
    if not 0 <= e <= 0xFFFFFFFF:
        raise RecordingError(f"{what}: expected episode in [0, 2**32), got {e}")
    return e


def vec(value: Any, n: int, what: str, name: str) -> list[float]:
    """``value`` as a list of ``n`` floats (any shape with n entries)."""
    a = np.asarray(value, dtype=float).ravel()
    if a.shape != (n,):
        raise RecordingError(f"{what}: expected {name} of {n} numbers, got shape {np.shape(value)}")
    return [float(x) for x in a]


def unit_quaternion(quaternion_xyzw: Any, what: str) -> list[float]:
    """``quaternion_xyzw`` as [x, y, z, w], checked to have norm 1 within 1e-5."""
    x, y, z, w = q = vec(quaternion_xyzw, 4, what, "quaternion_xyzw")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not abs(norm - 1.0) < 1e-5:
        raise RecordingError(f"{what}: expected a unit quaternion (x, y, z, w), got norm {norm!r}")
    return q
