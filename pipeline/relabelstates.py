"""The re-estimated states at the mode samples of a whole run, for ``pipeline.relabel``.

Relabelling replays the switching rule over every mode sample of a run at once. The
episodes of the run are packed into one time line (``Packing``): each episode's times
are moved into a window of their own, ``gap_ns`` long and longer than any episode by a
minute, and its epoch ids into a block of their own. No search (the epoch a sample lies
in, the nearest state, the latency window, the other side of an impact) can then reach
from one episode into another, and every time difference within an episode is the same
integer as before. The states are read back by ``reestimate.states_at`` as for one
episode (``relabel`` of one episode is the packing of one).

Pure computation: arrays in and out, times int64 ns.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from . import reestimate as rx

# packed times must stay exact in float64 (np.interp converts them)
_EXACT_NS = 2 ** 52
# the margin of each episode's window beyond its longest episode
_MARGIN_NS = 60_000_000_000


class TooLong(ValueError):
    """The episodes do not fit one packed time line (relabel them in parts)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Packing:
    """Where each episode of a run goes on the packed time line.

    episodes: the run's episode ids (sorted, unique); gap_ns: the window of each; shift_ns
    (k,): added to episode k's times (its window starts at k * gap_ns); stride: the
    block of epoch ids of each episode (packed epoch = k * stride + epoch)."""

    episodes: np.ndarray
    gap_ns: int
    shift_ns: np.ndarray
    stride: int

    @classmethod
    def of(cls, times: list[tuple[np.ndarray, np.ndarray]], epochs: list[np.ndarray]) -> "Packing":
        """The packing of the (episode (n,), t_ns (n,)) pairs of every table of a run and
        the epoch ids (any shape) that occur in them."""
        eps = np.unique(np.concatenate([e for e, _ in times]).astype(np.int64))
        k = len(eps)
        lo = np.full(k, np.iinfo(np.int64).max)
        hi = np.full(k, np.iinfo(np.int64).min)
        for e, t in times:
            if len(t):
                r = np.searchsorted(eps, e)
                np.minimum.at(lo, r, t)
                np.maximum.at(hi, r, t)
        extent = int(np.max(hi - lo)) if k else 0
        gap = extent + _MARGIN_NS
        if k * gap >= _EXACT_NS:
            raise TooLong(f"{k} episodes of up to {extent * 1e-9:.0f} s do not fit one packed time line")
        top = max([int(np.max(x)) for x in epochs if np.size(x)] + [0])
        return cls(eps, gap, np.arange(k, dtype=np.int64) * gap - lo, top + 2)

    def rank(self, episode: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.episodes, episode)

    def times(self, episode: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
        return t_ns + self.shift_ns[self.rank(episode)]

    def epochs(self, episode: np.ndarray, epoch: np.ndarray) -> np.ndarray:
        """Packed epoch ids (-1 and other negative ids stay -1: no epoch)."""
        return np.where(epoch >= 0, self.rank(episode) * self.stride + epoch, -1)

    def window(self, t_packed: np.ndarray) -> np.ndarray:
        """The rank of the episode whose window holds each packed time."""
        return t_packed // self.gap_ns

    def pack(self, states: rx.StateArrays, state_ep: np.ndarray, events: rx.EventArrays,
             event_ep: np.ndarray) -> tuple[rx.StateArrays, rx.EventArrays]:
        st = dataclasses.replace(states, t_ns=self.times(state_ep, states.t_ns),
                                 epoch=self.epochs(state_ep, states.epoch))
        ev = dataclasses.replace(events, t_ns=self.times(event_ep, events.t_ns),
                                 epoch_before=self.epochs(event_ep, events.epoch_before),
                                 epoch_after=self.epochs(event_ep, events.epoch_after))
        return st, ev


def spans_of(states: rx.StateArrays, events: rx.EventArrays, packing: Packing) -> rx.EpochSpans | None:
    """The epoch spans of packed states and events, each kept inside its episode's
    window (an epoch known from one event only has one open end, which would otherwise
    reach into the neighbouring episodes); None without any state in an epoch. The
    events of an episode none of whose states is in an epoch are left out (that episode
    has no re-estimated state, as when it is relabelled alone)."""
    valid = states.epoch >= 0
    if not (len(states.t_ns) and valid.any()):
        return None
    have = np.unique(packing.window(states.t_ns[valid]))
    keep = np.isin(packing.window(events.t_ns), have)
    spans = rx.epoch_spans(states, events.take(np.flatnonzero(keep)))
    win = spans.epoch // packing.stride
    lo, hi = win * packing.gap_ns, (win + 1) * packing.gap_ns - 1
    return dataclasses.replace(spans, start_ns=np.clip(spans.start_ns, lo, hi), end_ns=np.clip(spans.end_ns, lo, hi))


@njit(cache=True)
def _first_in_window(t, t_win, start, end, win, epoch):  # pragma: no cover - compiled
    out = np.full(len(t), -1, dtype=np.int64)
    m = len(epoch)
    for i in range(len(t)):
        # the spans of the sample's window (ids rank-major, so they are one run of indices)
        w = t_win[i]
        a = np.searchsorted(win, w)
        for j in range(a, m):
            if win[j] != w:
                break
            if start[j] <= t[i] <= end[j]:
                out[i] = epoch[j]
                break
    return out


def _first_containing(t: np.ndarray, spans: rx.EpochSpans, packing: Packing) -> np.ndarray:
    """The first epoch (in id order) whose span holds each time, -1 for none: each time is
    compared only with the spans of its own episode (``spans_of`` keeps them in its
    window)."""
    win = spans.epoch // packing.stride
    return _first_in_window(t, packing.window(t), spans.start_ns, spans.end_ns, win, spans.epoch)


def states_at_samples(states: rx.StateArrays, spans: rx.EpochSpans | None, t: np.ndarray, g: float,
                      extrapolate_ns: int, packing: Packing):
    """The re-estimated state at each packed sample time t (n,): (states (n, 6),
    variances (n, 6), packed epoch (n,)); NaN and -1 where none. A sample within
    extrapolate_ns before its episode's first epoch or after its last belongs to it; a
    sample further than extrapolate_ns from every state has none (the fit is not carried
    across states the re-estimate marks unsupported)."""
    n = len(t)
    if spans is None:
        return np.full((n, 6), np.nan), np.full((n, 6), np.nan), np.full(n, -1, dtype=np.int64)
    ep0 = _first_containing(t, spans, packing)
    win = spans.epoch // packing.stride
    m = len(spans.epoch)
    idx = np.arange(m)
    first = np.lexsort((idx, spans.start_ns, win))  # per window: earliest start, lowest id first
    last = np.lexsort((idx, -spans.end_ns, win))     # per window: latest end, lowest id first
    wins, at = np.unique(win[first], return_index=True)
    f_of, l_of = first[at], last[np.unique(win[last], return_index=True)[1]]
    r = np.searchsorted(wins, packing.window(t))
    has = (r < len(wins)) & (wins[np.minimum(r, len(wins) - 1)] == packing.window(t))
    rc = np.minimum(r, len(wins) - 1)
    f, lst = f_of[rc], l_of[rc]
    before = has & (ep0 < 0) & (t < spans.start_ns[f]) & (t >= spans.start_ns[f] - extrapolate_ns)
    ep0[before] = spans.epoch[f[before]]
    after = has & (ep0 < 0) & (t > spans.end_ns[lst]) & (t <= spans.end_ns[lst] + extrapolate_ns)
    ep0[after] = spans.epoch[lst[after]]
    S, V, ep = rx.states_at(states, spans, t, g, epoch=ep0)
    tk = np.sort(states.t_ns)
    j = np.clip(np.searchsorted(tk, t), 1, max(len(tk) - 1, 1))
    near = np.minimum(np.abs(t - tk[j - 1]), np.abs(tk[np.minimum(j, len(tk) - 1)] - t))
    far = near > extrapolate_ns
    S[far], V[far], ep[far] = np.nan, np.nan, -1
    return S, V, ep


def other_sides(spans: rx.EpochSpans, t: np.ndarray, ep: np.ndarray, n_sigma: float, time_floor_s: float,
                packing: Packing) -> tuple[np.ndarray, np.ndarray]:
    """The samples within the uncertainty of a boundary of their epoch (n_sigma times
    the event's sigma plus time_floor_s) and the epoch on the other side of it, in the
    same episode: (sample indices, packed epochs), a sample near both ends listed twice."""
    have = ep >= 0
    k = np.full(len(t), -1, dtype=np.int64)
    k[have] = np.searchsorted(spans.epoch, ep[have])
    win = spans.epoch // packing.stride
    m = len(spans.epoch)
    sels, others = [], []
    for tb, sg, step in ((spans.start_ns, spans.start_sigma_s, -1), (spans.end_ns, spans.end_sigma_s, 1)):
        nb = np.arange(m) + step
        ok_span = (nb >= 0) & (nb < m) & (sg > 0)
        ok_span[ok_span] &= win[nb[ok_span]] == win[ok_span]
        i = np.flatnonzero(have)
        i = i[ok_span[k[i]]]
        ki = k[i]
        w = n_sigma * sg[ki] + time_floor_s
        near = np.abs(t[i] - tb[ki]) * 1e-9 <= w
        sels.append(i[near])
        others.append(spans.epoch[nb[ki[near]]])
    return np.concatenate(sels), np.concatenate(others).astype(np.int64)


__all__ = ["Packing", "TooLong", "other_sides", "spans_of", "states_at_samples"]
