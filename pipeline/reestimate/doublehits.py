"""Double hits (``pipeline.reestimate``): the blade hits the ball twice within a few frames.

A ball that leaves the blade slowly after an impact (a hop of a millimetre or two) and is
hit hard by the rising blade 20-100 ms later looks, to the segmentation, like one impact
followed by one arc: the one or two frames of the low hop lie within the blob noise of
the blade, so the arc after the second hit is fitted through them and the second hit's
microphone event is rejected for want of an event to match. The arc is then bent to
those frames and runs 5-6 cm off the truth for the first frames after the second hit
(catch probes 34 and 40 of seed 909).

``split_double_hits`` tries, for each flight that begins at an impact, every unused
microphone event heard within ``MAX_DOUBLE_S`` after it as a second hit: a hop from the
blade at the first impact to the blade at the heard time (both ends knots on the blade,
the ball's in-plane position carried with the blade), and a new arc leaving the blade
there. The split is taken when it fits the flight's frames better, by
``hop_evidence_chi2`` in their (robustly capped) Mahalanobis chi^2, than the one arc, and
the hop stays above the blade. The two models have the same number of free parameters
(the hop is fixed by its two knots, each arc by its frames and one knot), so the
threshold is the evidence of ``hops.split_hops``.

The mirror (``_split_before``): an unused microphone event heard within ``MAX_DOUBLE_S``
before an impact that ends a flight is tried as the first hit of a pair, the arc onto the
blade at the heard time and a hop from there to the impact (catch probe 47 of seed 1515).
The first hit may also be unheard while later ones are heard (catch probe 34 of seed 1111:
four hits in 56 ms, the first missed): the arc's own blade root is then a candidate too
(``_own_roots``: for each cut of the flight's frames in that window, where the robust arc
of the frames before the cut meets the blade before the first frame after it). Such a
candidate needs ``UNHEARD_EXTRA_CHI2`` more evidence than a heard one: its time is fitted,
not measured, and the microphone misses only about one impact in fifty (2 ln 49 = 7.8 in
chi^2, plus one for the time). The candidate with the largest gain over its threshold wins.
The 9 is approximate (review14a 8): it is argued for one hypothesis, while ``_own_roots``
offers one candidate per cut of the frames in the window (up to about 12 at 60 Hz) and the
best one wins; that search is not counted (it would add about 2 ln 12 = 5).
"""

from __future__ import annotations

import numpy as np

from .blade import frame_at, gap_along
from .flights import ballistic, d2_point
from .hops import fit_with_knots
from .params import EPOCH_FLIGHT, KIND_IMPACT
from .records import Event, WorkEpoch
from .segmentation import MIN_EVENT_SIGMA_S, root_sigma

MAX_DOUBLE_S = 0.2      # how long after an impact a heard event may be its second hit [s]
MIN_DOUBLE_S = 0.002    # and how soon (closer, the two are one impact within the mic's jitter)
INPLANE_SIGMA_M = 0.005  # the in-plane knot: the ball's position on the blade carried over the hop
BELOW_BLADE_M = 0.005   # how far below the blade the hop may dip between its knots (the knots' tolerance)
UNHEARD_EXTRA_CHI2 = 9.0  # the extra evidence an unheard first hit needs (module docstring)


def split_double_hits(tr, epochs: list, bnds: list, spans: list, points: list, used: np.ndarray):
    """Epochs, events, spans and hop points with each flight that holds a second hit split
    into the hop and the arc after it (module docstring); ``used`` in place."""
    for i in range(len(epochs) - 1, 0, -1):
        e = epochs[i]
        if e.kind != EPOCH_FLIGHT or e.hop or not e.ok or e.fit is None or bnds[i - 1].kind != KIND_IMPACT:
            continue
        t1 = float(bnds[i - 1].t_s)
        a, b = spans[i]
        last = i == len(epochs) - 1
        frames = [int(k) for k in tr.V if a <= tr.t[k] < b or (last and tr.t[k] == b)]
        mic = tr.t_mic
        cands = [int(j) for j in np.flatnonzero(~used & (mic > t1 + MIN_DOUBLE_S) & (mic < min(b, t1 + MAX_DOUBLE_S)))]
        prev = epochs[i - 1]
        src = prev.fit if prev.kind == EPOCH_FLIGHT and prev.fit is not None else e.fit
        p1, _v = ballistic(src.theta, src.t_ref, t1, tr.g)
        best = None
        for j in cands:
            split = _split_at(tr, frames, t1, p1, float(mic[j]))
            if split is not None and (best is None or split[0] < best[0]):
                best = split + (j,)
        if best is None:
            continue
        _gain, hop, after, t_m, j = best
        used[j] = True
        epochs[i:i + 1] = [hop, after]
        spans[i:i + 1] = [(a, t_m), (t_m, b)]
        moved = [ev.moved(1) if k >= i else ev for k, ev in enumerate(bnds)]
        bnds[:] = moved[:i] + [Event(t_m, tr.p.mic_sigma_s, KIND_IMPACT, j, i, i + 1)] + moved[i:]
        for pt in points:
            if pt.before > i:
                pt.before += 1
                pt.after += 1
    for i in range(len(epochs) - 1, 0, -1):
        e = epochs[i - 1]
        if e.kind != EPOCH_FLIGHT or e.hop or not e.ok or e.fit is None or bnds[i - 1].kind != KIND_IMPACT:
            continue
        t1 = float(bnds[i - 1].t_s)
        a, b = spans[i - 1]
        frames = [int(k) for k in tr.V if a <= tr.t[k] < b]
        mic = tr.t_mic
        lo = max(a, t1 - MAX_DOUBLE_S)
        cands = [(float(mic[j]), tr.p.mic_sigma_s, int(j), tr.p.hop_evidence_chi2)
                 for j in np.flatnonzero(~used & (mic < t1 - MIN_DOUBLE_S) & (mic > lo))]
        cands += _own_roots(tr, frames, lo, t1 - MIN_DOUBLE_S)
        nxt = epochs[i]
        src = nxt.fit if nxt.kind == EPOCH_FLIGHT and nxt.fit is not None and nxt.ok else e.fit
        p1, _v = ballistic(src.theta, src.t_ref, t1, tr.g)
        best = None
        for t_c, sig_c, j, thr in cands:
            split = _split_before(tr, frames, t1, p1, t_c, thr)
            if split is not None and (best is None or split[0] < best[0]):
                best = split + (sig_c, j)
        if best is None:
            continue
        _gain, arc, hop, t_m, sig_m, j = best
        if j >= 0:
            used[j] = True
        epochs[i - 1:i] = [arc, hop]
        spans[i - 1:i] = [(a, t_m), (t_m, b)]
        moved = [ev.moved(1) if k >= i - 1 else ev for k, ev in enumerate(bnds)]
        bnds[:] = moved[:i - 1] + [Event(t_m, sig_m, KIND_IMPACT, j, i - 1, i)] + moved[i - 1:]
        for pt in points:
            if pt.before > i - 1:
                pt.before += 1
                pt.after += 1
    return epochs, bnds, spans, points


def _knot(tr, t: float, s: float, w: float):
    """The ball on the blade at t [s] at in-plane coordinates (s, w) [m]: (t, P, W), the
    normal within ``knot_sigma_m``, in plane within ``INPLANE_SIGMA_M``; and W's in-plane
    part (the hop's knots in the joint fit, which puts the ball on the blade itself)."""
    a, lat, n, _w = frame_at(tr.tj, tr.q, tr.qd, t)
    P = s * a + w * lat + tr.r * n
    inplane = (np.outer(a, a) + np.outer(lat, lat)) / INPLANE_SIGMA_M ** 2
    return (t, P, inplane + np.outer(n, n) / tr.p.knot_sigma_m ** 2), (t, P, inplane)


def _chi2(tr, fit, members) -> float:
    """Sum over the frames of their Mahalanobis distance^2 from the arc, each capped where
    the Tukey weight of the fits reaches zero (an outlier counts the same under both
    models)."""
    cap = 3.0 * tr.p.tukey_c ** 2
    return float(sum(min(d2_point(fit.theta, fit.t_ref, tr.t[k], tr.X[k], tr.W[k], tr.g), cap) for k in members))


def _split_two(tr, frames: list, t1: float, p1: np.ndarray, t_m: float, thr: float, hop_first: bool):
    """The split of a flight (its frames, on the blade at t1 [s] at p1) at a second blade
    contact at t_m, shared by ``_split_at`` (hop_first: t_m after t1, the hop t1..t_m then the
    arc) and ``_split_before`` (t_m before t1, the arc onto the blade at t_m then the hop
    t_m..t1): one arc through the knot at t1 against the two through the knots at t1 and t_m
    (the hop) and at t_m (the arc), the hop above the blade. Returns (gain in chi^2, the
    epoch before t_m, the epoch after it) when the gain exceeds thr, else None."""
    before = [k for k in frames if tr.t[k] < t_m]
    after = [k for k in frames if tr.t[k] > t_m]
    if len(after if hop_first else before) < 3:
        return None
    a1, l1, _n1, _w1 = frame_at(tr.tj, tr.q, tr.qd, t1)
    s, w = float(a1 @ p1), float(l1 @ p1)
    k1, k1_in = _knot(tr, t1, s, w)
    km, km_in = _knot(tr, t_m, s, w)
    one, _w1s, ok1 = fit_with_knots(tr, frames, [k1])
    fb, wb, ok_b = fit_with_knots(tr, before, [k1, km] if hop_first else [km])
    fa, wa, ok_a = fit_with_knots(tr, after, [km] if hop_first else [km, k1])
    if not (ok1 and ok_b and ok_a):
        return None
    gain = _chi2(tr, one, frames) - _chi2(tr, fb, before) - _chi2(tr, fa, after)
    if gain <= thr:
        return None
    hop = fb if hop_first else fa
    ts = np.linspace(min(t1, t_m), max(t1, t_m), 9)[1:-1]
    if min(gap_along(hop.theta, hop.t_ref, tq, tr.g, tr.r, tr.tj, tr.q, tr.qd)[0] for tq in ts) < -BELOW_BLADE_M:
        return None
    if hop_first:
        return gain, WorkEpoch(EPOCH_FLIGHT, before, fit=fb, weights=wb, ok=True, hop=True, knots=[k1_in, km_in]), \
            WorkEpoch(EPOCH_FLIGHT, after, fit=fa, weights=wa, ok=True)
    return gain, WorkEpoch(EPOCH_FLIGHT, before, fit=fb, weights=wb, ok=True), \
        WorkEpoch(EPOCH_FLIGHT, after, fit=fa, weights=wa, ok=True, hop=True, knots=[km_in, k1_in])


def _split_at(tr, frames: list, t1: float, p1: np.ndarray, t_m: float):
    """The split of the flight (its frames, leaving the blade at t1 [s] from p1) at a second
    hit at t_m: (the single arc's chi^2 minus the split's, negated, the hop epoch, the arc
    epoch after, t_m) when it is taken, else None (``_split_two``)."""
    sp = _split_two(tr, frames, t1, p1, t_m, tr.p.hop_evidence_chi2, True)
    return None if sp is None else (-sp[0], sp[1], sp[2], t_m)


def _own_roots(tr, frames: list, lo: float, hi: float) -> list:
    """The unheard first hits the flight's own frames point to: for each cut of its frames
    with the cut in (lo, hi) [s] and at least ``min_flight_frames`` frames before it, the
    time the robust arc of the frames before the cut meets the blade between the last of
    them and the first after, as candidates (t, sigma, -1 (no microphone event), the
    evidence asked: ``hop_evidence_chi2`` plus ``UNHEARD_EXTRA_CHI2``)."""
    out = []
    thr = tr.p.hop_evidence_chi2 + UNHEARD_EXTRA_CHI2
    for c in range(tr.p.min_flight_frames, len(frames)):
        ta, tb = float(tr.t[frames[c - 1]]), float(tr.t[frames[c]])
        if tb <= lo or ta >= hi:
            continue
        fit = tr.fit(frames[:c], robust=True)
        if not fit.ok:
            continue
        root = tr.root(fit, ta, min(tb, hi), 1)
        if root > lo:
            out.append((float(root), max(root_sigma(tr, fit, root), MIN_EVENT_SIGMA_S), -1, thr))
    return out


def _split_before(tr, frames: list, t1: float, p1: np.ndarray, t_m: float, thr: float):
    """The split of the flight (its frames, meeting the blade at the impact t1 [s] at p1)
    at a first hit at t_m < t1 (heard, or the arc's own root) asking a gain of thr in chi^2
    (module docstring): (the threshold minus the gain, the
    arc epoch ending at t_m, the hop epoch from t_m to t1, t_m) when it is taken, else
    None. The mirror of ``_split_at``: one arc onto the blade at t1 against the arc onto
    the blade at t_m and the hop from there to t1 (``_split_two``)."""
    sp = _split_two(tr, frames, t1, p1, t_m, thr, False)
    return None if sp is None else (thr - sp[0], sp[1], sp[2], t_m)


def merge_collapsed_hops(tr, epochs: list, bnds: list, spans: list, points: list, used: np.ndarray) -> bool:
    """After a joint fit: a hop between two flights whose events the fit has put less than
    ``MIN_DOUBLE_S`` apart, or out of time order, is no hop: the two hits are one impact
    (the split rules only take hits ``MIN_DOUBLE_S`` apart, but the joint fit retimes them;
    palm probe 89 of seed 3131 ended its first flight 0.3 ms after the heard hit that
    should have followed it, across a hop of negative length). The hop epoch is removed and
    its two events become one impact: the heard one (the other's microphone event, if any,
    is free again), else the one with the smaller sigma. Two heard events the microphone
    put ``MIN_DOUBLE_S`` or more apart are two hits whatever the fit says, and stay (catch
    probe 51 of seed 4747: true bounces 5.0 ms apart, heard 4.9 ms apart, which the joint
    fit squeezed to 1.98 ms; review14a). Lists in place, ``used`` too; returns whether
    anything was merged."""
    merged = False
    i = 1
    while i < len(epochs) - 1:
        e, b0, b1 = epochs[i], bnds[i - 1], bnds[i]
        if not (e.kind == EPOCH_FLIGHT and e.hop and epochs[i - 1].kind == EPOCH_FLIGHT
                and epochs[i + 1].kind == EPOCH_FLIGHT and b1.t_s - b0.t_s < MIN_DOUBLE_S) \
                or (b0.mic >= 0 and b1.mic >= 0 and abs(tr.t_mic[b1.mic] - tr.t_mic[b0.mic]) >= MIN_DOUBLE_S):
            i += 1
            continue
        if (b0.mic >= 0) != (b1.mic >= 0):
            keep, drop = (b0, b1) if b0.mic >= 0 else (b1, b0)
        else:
            keep, drop = (b0, b1) if b0.sigma_s <= b1.sigma_s else (b1, b0)
        if drop.mic >= 0:
            used[drop.mic] = False
        ev = Event(float(keep.t_s), float(keep.sigma_s), KIND_IMPACT, keep.mic, i - 1, i)
        del epochs[i]
        spans[i - 1:i + 2] = [(spans[i - 1][0], ev.t_s), (ev.t_s, spans[i + 1][1])]
        bnds[i - 1:] = [ev] + [x.moved(-1) for x in bnds[i + 1:]]
        for pt in points:
            if pt.before > i:
                pt.before -= 1
                pt.after -= 1
        merged = True
    return merged


__all__ = ["merge_collapsed_hops", "split_double_hits"]
