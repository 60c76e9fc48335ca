"""Column names that several layers spell, each defined once, and typed column views of
a table (pure data, no computation).

The ball state is six columns in every table that holds one (truth, observer, states,
the invocations' inputs): position [m] and velocity [m/s] in the world frame; the
re-estimate adds the variances of the six. The estimators, the dataset's extractor and
schemas and the reports take the names from here.

A column view (``RowArrays``) is a frozen dataclass whose fields are arrays over the same
rows of one table, each declared with the columns it is read from (``column``): ``of``
reads them from a DataFrame once (repeated queries then need no pandas), ``take`` gives
the view of a subset of the rows, ``columns`` lists the table columns it needs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

POSITION_COLUMNS = ("x_m", "y_m", "z_m")
VELOCITY_COLUMNS = ("vx_mps", "vy_mps", "vz_mps")
#: the ball state (position, velocity), in this order wherever it is an array (n, 6)
STATE_COLUMNS = POSITION_COLUMNS + VELOCITY_COLUMNS
#: the variances of the six state components, in the order of STATE_COLUMNS
VARIANCE_COLUMNS = ("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")


def column(names: str | tuple[str, ...], dtype: Any, equals: str | None = None) -> Any:
    """A field of a ``RowArrays`` view: the column ``names`` as an (n,) array of dtype, or
    the columns of a tuple of names as (n, k); with ``equals``, the (n,) bool array
    ``names == equals``."""
    return dataclasses.field(metadata={"names": names, "dtype": dtype, "equals": equals})


class RowArrays:
    """Base of the column views (see the module docstring); subclasses are frozen
    dataclasses whose every field is a ``column``."""

    @classmethod
    def of(cls, table):
        """The view of a DataFrame (every column of ``columns`` present)."""
        values = []
        for f in dataclasses.fields(cls):
            names, dtype, equals = f.metadata["names"], f.metadata["dtype"], f.metadata["equals"]
            if equals is not None:
                values.append((table[names] == equals).to_numpy(dtype=dtype))
            elif isinstance(names, str):
                values.append(table[names].to_numpy(dtype=dtype))
            else:
                values.append(table[list(names)].to_numpy(dtype=dtype))
        return cls(*values)

    @classmethod
    def columns(cls) -> tuple[str, ...]:
        """The table columns the view reads, in the order of its fields."""
        out: list[str] = []
        for f in dataclasses.fields(cls):
            names = f.metadata["names"]
            out.extend([names] if isinstance(names, str) else names)
        return tuple(out)

    def take(self, rows):
        """The same view of the rows ``rows`` (an index array or a mask)."""
        return type(self)(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))


__all__ = ["POSITION_COLUMNS", "RowArrays", "STATE_COLUMNS", "VARIANCE_COLUMNS", "VELOCITY_COLUMNS", "column"]
