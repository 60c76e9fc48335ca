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
    g = gravity_mps2
    m = len(spans.epoch)
    i_e = np.full(n, -1, dtype=np.int64)  # each query's span (-1: its epoch has none)
    if m:
        pos = np.minimum(np.searchsorted(spans.epoch, epoch), m - 1)
        i_e = np.where((epoch >= 0) & (spans.epoch[pos] == epoch), pos, -1)
    # the rows of each query's epoch: r_order[lo:hi] (in index order)
    r_order = np.argsort(E, kind="stable")
    T_by, E_by = T[r_order], E[r_order]
    lo, hi = np.searchsorted(E_by, epoch, "left"), np.searchsorted(E_by, epoch, "right")
    has_rows = (epoch >= 0) & (hi > lo)

    def ballistic(q: np.ndarray, s0: np.ndarray, dt: np.ndarray) -> None:
        out[q, :3] = s0[:, :3] + s0[:, 3:] * dt[:, None]
        out[q, 2] -= 0.5 * g * dt ** 2
        out[q, 3:] = s0[:, 3:]
        out[q, 5] -= g * dt

    # an epoch without rows: carried from its start state
    q = np.flatnonzero((epoch >= 0) & ~has_rows & (i_e >= 0))
    q = q[np.all(np.isfinite(spans.start_state[i_e[q]]), axis=1)]
    ballistic(q, spans.start_state[i_e[q]], (t_ns[q] - spans.start_ns[i_e[q]]).astype(np.float64) * 1e-9)
    var[q] = 0.0
    # a flight epoch: propagated from its nearest row; with every epoch's rows in time
    # order one after another (the usual case) one search serves all, else per epoch
    flight = has_rows.copy()
    if m:
        flight &= (i_e < 0) | (spans.kind[np.maximum(i_e, 0)] == EPOCH_FLIGHT)
    q = np.flatnonzero(flight)
    if len(q) and not np.all(np.diff(T_by) >= 0):
        for e in np.unique(epoch[q]):
            qe = q[epoch[q] == e]
            k = _nearest_rows(T_by[lo[qe[0]]:hi[qe[0]]], t_ns[qe])
            _flight_at(out, var, qe, r_order[lo[qe[0]] + k], t_ns, T, S, Vv, ballistic)
    elif len(q):
        n_rows = hi[q] - lo[q]
        j = np.clip(np.searchsorted(T_by, t_ns[q], "left") - lo[q], 0, n_rows - 1)
        jm = np.clip(j - 1, 0, n_rows - 1)
        tq = t_ns[q]
        near = np.where(np.abs(T_by[lo[q] + jm] - tq) < np.abs(T_by[lo[q] + j] - tq), jm, j)
        _flight_at(out, var, q, r_order[lo[q] + near], t_ns, T, S, Vv, ballistic)
    # a contact epoch: interpolated between its bracketing rows
    q = np.flatnonzero(has_rows & ~flight)
    for e in np.unique(epoch[q]):
        qe = q[epoch[q] == e]
        rows = r_order[lo[qe[0]]:hi[qe[0]]]
        tq, tr_ = t_ns[qe], T[rows]
        for c in range(6):
            out[qe, c] = np.interp(tq, tr_, S[rows, c])
            var[qe, c] = np.interp(tq, tr_, Vv[rows, c])
    return out, var, epoch


def _nearest_rows(tr_: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Index into the sorted times tr_ of the nearest to each tq (the later on a tie)."""
    j = np.clip(np.searchsorted(tr_, tq), 0, len(tr_) - 1)
    jm = np.clip(j - 1, 0, len(tr_) - 1)
    return np.where(np.abs(tr_[jm] - tq) < np.abs(tr_[j] - tq), jm, j)


def _flight_at(out, var, q, k, t_ns, T, S, Vv, ballistic) -> None:
    """The queries q propagated ballistically from the rows k."""
    ballistic(q, S[k], (t_ns[q] - T[k]).astype(np.float64) * 1e-9)
    var[q] = Vv[k]

