"""The error of reading a dataset, and the small argument helpers its readers share."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from pipeline.errors import DppError


class DatasetError(DppError):
    """A dataset cannot be opened or read as asked."""


def as_format(table: pa.Table, as_: str):
    """``table`` as asked: "arrow" (as it is) or "pandas" (a DataFrame)."""
    if as_ == "arrow":
        return table
    if as_ == "pandas":
        return table.to_pandas()
    raise DatasetError(f"as_: expected 'pandas' or 'arrow', got {as_!r}")


def listify(value, what: str) -> list | None:
    """None, a list of one value, or the values given (``what`` names the argument)."""
    if value is None:
        return None
    if isinstance(value, (str, int, np.integer, tuple)):
        return [value]
    try:
        return list(value)
    except TypeError:
        raise DatasetError(f"{what}: expected a value or a list of values, got {type(value).__name__}") from None


__all__ = ["DatasetError", "as_format", "listify"]
