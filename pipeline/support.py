"""How each re-estimated state is supported by the measurements (pure computation).

Every row of the ``states`` table (``pipeline.reestimate``) carries ``support`` and
``support_gap_s``:

* ``measured``: within its epoch's measurements, no further than ``measured_gap_s`` from
  a stereo measurement the epoch's fit uses (robust weight >= 0.5);
* ``bridged``: enclosed on both sides by measurements of its epoch or by the events that
  bound it (an impact, a landing, a take-off: each fixed by the epochs on both sides and
  by the microphone), yet further than ``measured_gap_s`` from a used measurement, and no
  further than ``bridge_s`` (frames without a stereo pair, the last frames before an
  impact, a hop too short to hold a frame);
* ``extrapolated``: beyond the measurements with nothing on the far side (before the first
  or after the last used measurement of the episode), further than ``bridge_s`` from
  any, further than ``measured_gap_s`` from one while the row's own stereo measurement
  is rejected by the fit, or inside a *contradicted stretch* (the fit carried across
  frames that contradict it): the fit carried past its data, not a measured state. A
  contradicted stretch is a run of consecutive rows of one epoch, each with its stereo
  measurement rejected by the fit or without one, holding at least two rejected
  measurements (as in the segmentation, two successive points off a fit mean the fit is
  wrong there; a lone rejected point between used ones is an outlier and stays measured);
* ``none``: no state (outside every epoch).

``support_gap_s`` is the distance in time [s] to the nearest measurement used by the row's
own epoch, or, for a row between an event and its epoch's first or last measurement, by
the epoch across that event when that one is nearer (inf when there is none).

Later stages (relabel, fit, report, Rerun view) use ``supported_states``: the rows measured
or bridged, unless asked for the extrapolated ones too.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import DppError

MEASURED, BRIDGED, EXTRAPOLATED, NONE = "measured", "bridged", "extrapolated", "none"
SUPPORT_KINDS = (MEASURED, BRIDGED, EXTRAPOLATED, NONE)
SUPPORTED = (MEASURED, BRIDGED)
USED_WEIGHT = 0.5


class SupportError(DppError):
    """A states table without the support columns (made by an older dpp estimate)."""


def classify(t_s: np.ndarray, epoch: np.ndarray, used_times: list[np.ndarray], measured_gap_s: float,
             bridge_s: float, rejected: np.ndarray | None = None,
             has_measurement: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Support of each row of one episode's states.

    t_s (n,) row times [s]; epoch (n,) int the row's epoch index (-1: none), epochs in time
    order and contiguous (epoch i is bounded by events with epochs i-1 and i+1, the first
    and last by the ends of the data); used_times[i]: sorted times [s] of the measurements
    epoch i's fit uses; rejected (n,) bool: the row has a usable stereo measurement that
    its epoch's fit does not use; has_measurement (n,) bool: the row has a usable stereo
    measurement (default: every row; rows without one extend a contradicted stretch).
    Returns (support (n,) object array of SUPPORT_KINDS, gap (n,) s)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    epoch = np.asarray(epoch, dtype=np.int64)
    n = len(t_s)
    rejected = np.zeros(n, dtype=bool) if rejected is None else np.asarray(rejected, dtype=bool)
    has_measurement = np.ones(n, dtype=bool) if has_measurement is None else np.asarray(has_measurement, dtype=bool)
    contradicted = _contradicted(epoch, rejected, has_measurement)
    support = np.full(n, NONE, dtype=object)
    gap = np.full(n, np.inf)
    m = len(used_times)
    for i in range(m):
        rows = np.flatnonzero(epoch == i)
        if not len(rows):
            continue
        tq = t_s[rows]
        own = np.asarray(used_times[i], dtype=np.float64)
        d_own = _nearest(own, tq)
        before = np.full(len(rows), np.inf) if i == 0 else _nearest(np.asarray(used_times[i - 1]), tq)
        after = np.full(len(rows), np.inf) if i == m - 1 else _nearest(np.asarray(used_times[i + 1]), tq)
        if len(own):
            left_own, right_own = tq >= own[0], tq <= own[-1]
        else:
            left_own = right_own = np.zeros(len(rows), dtype=bool)
        # a row beyond its epoch's first (last) measurement leans on the event before
        # (after) it, fixed by the epoch across it: only where such an event exists
        left = left_own | (i > 0)
        right = right_own | (i < m - 1)
        g = d_own.copy()
        g = np.where(~left_own & (i > 0), np.minimum(g, before), g)
        g = np.where(~right_own & (i < m - 1), np.minimum(g, after), g)
        s = np.full(len(rows), EXTRAPOLATED, dtype=object)
        s[left & right & ~rejected[rows] & (g <= bridge_s)] = BRIDGED
        s[left_own & right_own & (g <= measured_gap_s)] = MEASURED
        s[contradicted[rows]] = EXTRAPOLATED
        support[rows] = s
        gap[rows] = g
    return support, gap


def _contradicted(epoch: np.ndarray, rejected: np.ndarray, has_measurement: np.ndarray) -> np.ndarray:
    """Rows (n,) bool inside a contradicted stretch (module docstring): runs of consecutive
    rows of one epoch (rows in time order), each rejected or without a measurement, with
    at least two rejected rows."""
    n = len(epoch)
    out = np.zeros(n, dtype=bool)
    free = (rejected | ~has_measurement) & (epoch >= 0)
    k = 0
    while k < n:
        if not free[k]:
            k += 1
            continue
        end = k
        while end + 1 < n and free[end + 1] and epoch[end + 1] == epoch[k]:
            end += 1
        if int(rejected[k:end + 1].sum()) >= 2:
            out[k:end + 1] = True
        k = end + 1
    return out


def _nearest(sorted_t: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Distance from each tq to the nearest of sorted_t (inf when it is empty)."""
    if not len(sorted_t):
        return np.full(len(tq), np.inf)
    j = np.clip(np.searchsorted(sorted_t, tq), 1, max(len(sorted_t) - 1, 1))
    lo = sorted_t[np.maximum(j - 1, 0)]
    hi = sorted_t[np.minimum(j, len(sorted_t) - 1)]
    return np.minimum(np.abs(tq - lo), np.abs(tq - hi))


def supported_mask(states: pd.DataFrame, extrapolated: bool = False) -> np.ndarray:
    """Boolean mask of the rows of a ``states`` table that later stages use: measured or
    bridged (and, with ``extrapolated``, extrapolated too). Raises SupportError when the
    table has no ``support`` column (re-run ``dpp estimate``)."""
    if "support" not in states.columns:
        raise SupportError("states table: no 'support' column (made by an older dpp estimate); "
                           "run dpp estimate again to mark how each state is supported")
    allowed = SUPPORTED + ((EXTRAPOLATED,) if extrapolated else ())
    return states["support"].isin(allowed).to_numpy()


def supported_states(states: pd.DataFrame, extrapolated: bool = False) -> pd.DataFrame:
    """The rows of a ``states`` table that later stages use (see ``supported_mask``)."""
    return states[supported_mask(states, extrapolated)]


__all__ = ["BRIDGED", "EXTRAPOLATED", "MEASURED", "NONE", "SUPPORTED", "SUPPORT_KINDS", "SupportError",
           "classify", "supported_mask", "supported_states"]
