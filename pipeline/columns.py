"""Column names that several layers spell, each defined once, and the base of the typed
column views of a table (pure data, no computation).

The ball state is six columns in every table that holds one (truth, observer, states,
the invocations' inputs): position [m] and velocity [m/s] in the world frame; the
re-estimate adds the variances of the six. ingest/tables.py declares the schemas with
these names, and the estimators, the dataset reader and the reports read them from here.
"""

from __future__ import annotations

import dataclasses

POSITION_COLUMNS = ("x_m", "y_m", "z_m")
VELOCITY_COLUMNS = ("vx_mps", "vy_mps", "vz_mps")
#: the ball state (position, velocity), in this order wherever it is an array (n, 6)
STATE_COLUMNS = POSITION_COLUMNS + VELOCITY_COLUMNS
#: the variances of the six state components, in the order of STATE_COLUMNS
VARIANCE_COLUMNS = ("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")


class RowArrays:
    """Base of a frozen dataclass whose fields are arrays over the same rows of a table
    (the columns taken once, so that repeated queries do not go through pandas):
    ``take`` gives the same view of a subset of the rows."""

    def take(self, rows):
        return type(self)(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))


__all__ = ["POSITION_COLUMNS", "RowArrays", "STATE_COLUMNS", "VARIANCE_COLUMNS", "VELOCITY_COLUMNS"]
