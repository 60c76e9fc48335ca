"""Reading a states table back (``pipeline.reestimate``): the spans of its epochs and the
re-estimated state at any time, from the tables alone (relabel, fit, report)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..columns import POSITION_COLUMNS, STATE_COLUMNS, VARIANCE_COLUMNS, RowArrays, column
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, EPOCH_KIND_NAMES


@dataclasses.dataclass(frozen=True, eq=False)
class EpochSpans:
    """Time spans of the epochs of a states table (ns): epoch ids, kinds (EPOCH_*),
    start and end times, the sigma [s] of the event at each start and end (0 at the ends
    of the data), and the state (6,) just after each start event (NaN without one), which
    carries an epoch too short to hold a frame."""

    epoch: np.ndarray
    kind: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray
    start_sigma_s: np.ndarray
    end_sigma_s: np.ndarray
    start_state: np.ndarray


def epoch_spans(states: "pd.DataFrame | StateArrays", impacts: "pd.DataFrame | EventArrays") -> EpochSpans:
    """Spans of the epochs of one episode's ``states`` table (or its ``StateArrays``); an
    epoch starts at the event (row of ``impacts``, or its ``EventArrays``, not rejected)
    whose epoch_after is it and ends at the one whose epoch_before is it, else at its first
    / last row. Epochs without rows (a hop shorter than a frame period) are known from the
    impacts alone."""
    st = states if isinstance(states, StateArrays) else StateArrays.of(states)
    im = impacts if isinstance(impacts, EventArrays) else EventArrays.of(impacts)
    ep, t = st.epoch, st.t_ns
    use = ~im.rejected & (im.epoch_before != im.epoch_after)
    ev_t, ev_sig, ev_b, ev_a, ev_s = (x[use] for x in (im.t_ns, im.sigma_s, im.epoch_before, im.epoch_after,
                                                         im.after_state))
    ids = np.unique(np.concatenate([ep, ev_b, ev_a]))
    ids = ids[ids >= 0].astype(np.int64)
    m = len(ids)
    start = np.zeros(m, dtype=np.int64)
    end = np.zeros(m, dtype=np.int64)
    kind = np.full(m, EPOCH_FLIGHT, dtype=np.int64)
    if len(ep):
        order = np.argsort(ep, kind="stable")
        e_sorted = ep[order]
        lo, hi = np.searchsorted(e_sorted, ids, side="left"), np.searchsorted(e_sorted, ids, side="right")
        for i in np.flatnonzero(hi > lo):
            rows = order[lo[i]:hi[i]]
            start[i], end[i] = t[rows].min(), t[rows].max()
            kind[i] = EPOCH_FLIGHT if st.flight[rows[0]] else EPOCH_CONTACT
    s_sig = np.zeros(m)
    e_sig = np.zeros(m)
    s_state = np.full((m, 6), np.nan)
    pos = {int(e): i for i, e in enumerate(ids)}
    for r in range(len(ev_t)):
        ia, ib = pos.get(int(ev_a[r]), -1), pos.get(int(ev_b[r]), -1)
        if ia >= 0:
            start[ia], s_sig[ia], s_state[ia] = ev_t[r], ev_sig[r], ev_s[r]
        if ib >= 0:
            end[ib], e_sig[ib] = ev_t[r], ev_sig[r]
    return EpochSpans(ids, kind, start, end, s_sig, e_sig, s_state)


@dataclasses.dataclass(frozen=True, eq=False)
class StateArrays(RowArrays):
    """The columns of one episode's ``states`` table that ``states_at`` and
    ``epoch_spans`` read, as arrays (taken once, so that repeated queries do not go
    through pandas): t_ns (n,), epoch (n,), flight (n,) bool (epoch_kind is flight), S (n,
    6) the state (m, m/s), V (n, 6) its variances. ``take`` gives a subset of the rows."""

    t_ns: np.ndarray = column("t_ns", np.int64)
    epoch: np.ndarray = column("epoch", np.int64)
    flight: np.ndarray = column("epoch_kind", bool, equals=EPOCH_KIND_NAMES[EPOCH_FLIGHT])
    S: np.ndarray = column(STATE_COLUMNS, np.float64)
    V: np.ndarray = column(VARIANCE_COLUMNS, np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class EventArrays(RowArrays):
    """The columns of one episode's ``impacts_reestimated`` table that ``epoch_spans``
    reads: t_ns, sigma_s, rejected, epoch_before, epoch_after (n,) and the state just
    after each event, after_state (n, 6) (its point and velocity after)."""

    t_ns: np.ndarray = column("t_ns", np.int64)
    sigma_s: np.ndarray = column("sigma_s", np.float64)
    rejected: np.ndarray = column("rejected", bool)
    epoch_before: np.ndarray = column("epoch_before", np.int64)
    epoch_after: np.ndarray = column("epoch_after", np.int64)
    after_state: np.ndarray = column(POSITION_COLUMNS + ("vx_after_mps", "vy_after_mps", "vz_after_mps"), np.float64)


def states_at(states: "pd.DataFrame | StateArrays", spans: EpochSpans, t_ns: np.ndarray, gravity_mps2: float,
              epoch: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-estimated states at arbitrary times t_ns (n,) from one episode's states table
    (or its ``StateArrays``).

    In a flight epoch the state is the ballistic propagation (gravity_mps2 [m/s^2]) of
    the epoch's nearest row (exact: the rows are the fit), or of its start state when it
    has no row; in a contact epoch it is interpolated linearly between the bracketing
    rows. The epoch is the one whose span contains t, or ``epoch`` (n,) when given (-1:
    none). Returns (state (n, 6) m and m/s, variances (n, 6), epoch (n,)); NaN and -1
    outside every epoch (variances 0 for a state carried from its start event)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    n = len(t_ns)
    out = np.full((n, 6), np.nan)
    var = np.full((n, 6), np.nan)
    if epoch is None:
        epoch = np.full(n, -1, dtype=np.int64)
        for e, a, b in zip(spans.epoch, spans.start_ns, spans.end_ns):
            epoch[(t_ns >= a) & (t_ns <= b) & (epoch < 0)] = e
    epoch = np.asarray(epoch, dtype=np.int64)
    arr = states if isinstance(states, StateArrays) else StateArrays.of(states)
    S, Vv, T, E = arr.S, arr.V, arr.t_ns, arr.epoch
    where = {int(e): i for i, e in enumerate(spans.epoch)}
    g = gravity_mps2
    for e in np.unique(epoch[epoch >= 0]):
        q = np.flatnonzero(epoch == e)
        rows = np.flatnonzero(E == e)
        tq = t_ns[q]
        i_e = where.get(int(e), -1)
        if len(rows) == 0:
            if i_e < 0 or not np.all(np.isfinite(spans.start_state[i_e])):
                continue
            s0 = spans.start_state[i_e]
            dt = (tq - spans.start_ns[i_e]).astype(np.float64) * 1e-9
            out[q, :3] = s0[:3] + s0[3:] * dt[:, None]
            out[q, 2] -= 0.5 * g * dt ** 2
            out[q, 3:] = s0[3:]
            out[q, 5] -= g * dt
            var[q] = 0.0
            continue
        tr_ = T[rows]
        if i_e < 0 or spans.kind[i_e] == EPOCH_FLIGHT:
            j = np.clip(np.searchsorted(tr_, tq), 0, len(rows) - 1)
            jm = np.clip(j - 1, 0, len(rows) - 1)
            near = np.where(np.abs(tr_[jm] - tq) < np.abs(tr_[j] - tq), jm, j)
            k = rows[near]
            dt = (tq - T[k]).astype(np.float64) * 1e-9
            out[q, :3] = S[k, :3] + S[k, 3:] * dt[:, None]
            out[q, 2] -= 0.5 * g * dt ** 2
            out[q, 3:] = S[k, 3:]
            out[q, 5] -= g * dt
            var[q] = Vv[k]
        else:
            for c in range(6):
                out[q, c] = np.interp(tq, tr_, S[rows, c])
                var[q, c] = np.interp(tq, tr_, Vv[rows, c])
    return out, var, epoch

