"""Step 4, hops (``pipeline.reestimate``): the microphone events after a landing that
are hops from the blade to the blade, each a flight epoch fitted with knots on the blade."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from .blade import frame_at, gap_chi2
from .contact import ContactSmoother
from .flights import d2_point, fit_flight
from .kicks import split_kicks, still_blade_ratio
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_CONTACT_BEGINS, KIND_CONTACT_ENDS, KIND_HOP, KIND_IMPACT
from .records import Event, Fit, WorkEpoch
from .segmentation import MIN_EVENT_SIGMA_S, relative_normal_speed, root_sigma
from .track import Track


def fit_with_knots(tr: Track, members, knots):
    """Robust flight fit of the frames ``members`` plus pseudo-points ``knots`` [(t, P, W)]
    that are never down-weighted. Returns (``Fit``, weights of the members, ok)."""
    mem = np.asarray(members, dtype=np.int64)
    t = np.concatenate([tr.t[mem], [k[0] for k in knots]])
    X = np.concatenate([tr.X[mem].reshape(-1, 3), np.array([k[1] for k in knots]).reshape(-1, 3)])
    W = np.concatenate([tr.W[mem].reshape(-1, 3, 3), np.array([k[2] for k in knots]).reshape(-1, 3, 3)])
    idx = np.arange(len(t), dtype=np.int64)
    t_ref = float(np.mean(t))
    wts = np.ones(len(t))
    theta, cov, ok = fit_flight(t, X, W, idx, wts, t_ref, tr.g)
    if not ok:
        return Fit(t_ref, theta, cov), np.zeros(len(mem)), False
    for _ in range(10):
        changed = 0.0
        for i in range(len(mem)):
            d = math.sqrt(d2_point(theta, t_ref, t[i], X[i], W[i], tr.g) / 3.0)
            u = d / tr.p.tukey_c
            nw = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
            changed = max(changed, abs(nw - wts[i]))
            wts[i] = nw
        th2, cov2, ok2 = fit_flight(t, X, W, idx, wts, t_ref, tr.g)
        if not ok2:
            break
        theta, cov = th2, cov2
        if changed < 1e-3:
            break
    return Fit(t_ref, theta, cov), wts[:len(mem)], True


class _Arc(NamedTuple):
    """One hop's fit: fit (a ``Fit``), the members' weights, ok, the members, the
    chi^2 of the frames' blade distances about the arc and about the blade, and the two
    knots (t, P, W) at its ends."""

    fit: Fit
    weights: np.ndarray
    ok: bool
    members: list
    chi2_arc: float
    chi2_blade: float
    knots: list


def _hop_arc(tr: Track, sm: ContactSmoother, t0: float, t1: float, lands: bool = True) -> _Arc:
    """Fit of the hop from the blade at t0 to the blade at t1 [s] (an ``_Arc``); with
    ``lands`` False the ball is still flying at t1 (the episode's end): no knot there and
    the frame at t1 belongs to the arc."""
    mem = [int(k) for k in tr.V if t0 < tr.t[k] < t1 or (not lands and tr.t[k] == t1)]
    k0 = sm.knot(t0)
    knots = [(t0, k0[0], k0[1])]
    if lands:
        k1 = sm.knot(t1)
        knots.append((t1, k1[0], k1[1]))
    fit, wts, ok = fit_with_knots(tr, mem, knots)
    c_arc, c_blade = gap_chi2(tr, mem, fit) if ok else (0.0, 0.0)
    return _Arc(fit, wts, ok, mem, c_arc, c_blade, knots)


@dataclasses.dataclass
class _Split:
    """What ``split_hops`` builds: epochs, the events between consecutive ones, the spans
    and the hop points inside contact epochs (``records``)."""

    epochs: list = dataclasses.field(default_factory=list)
    bounds: list = dataclasses.field(default_factory=list)
    spans: list = dataclasses.field(default_factory=list)
    points: list = dataclasses.field(default_factory=list)


def split_hops(tr: Track, epochs, bnds, spans, used):
    """Replace each contact epoch that follows a landing by its hops and its rest.

    Candidates: the microphone events inside the contact epoch within the settling time
    after the landing, 1.5 * 2 alpha |v_n| / (g (1 - alpha)) + 50 ms for a landing at
    relative normal speed v_n (the sum of the decaying bounce times), and the epoch's end
    when that is a heard impact. Between two hops the ball flies from the blade to the
    blade: each hop is a flight epoch fitted to its frames and to two knots on the blade
    at its ends (in-plane position from the contact smoother, normal position r above the
    blade within ``knot_sigma_m``). Taken in time order, a candidate is
    * dropped (its microphone event rejected) when one arc over it fits the frames'
      distances from the blade better by ``hop_evidence_chi2`` than two arcs split at it;
    * the end of the hops when the frames of its arc lie on the blade better by
      ``hop_evidence_chi2`` than on the arc: the ball rests. The later candidates within
      1.5 alpha / (1 - alpha) times the last hop's duration (the remaining bounce times)
      are hops too small to resolve (``KIND_HOP`` points inside the contact epoch), the
      rest are rejected.
    Before the ball is taken to rest there, and after the last candidate, a hop whose
    landing was not heard is looked for (``_unheard_hop``: the arc from the blade fitted
    to the frames, landing where it meets the blade again; in the episode's last epoch
    it may still fly at the end), taken by the same evidence; its landing is an impact
    found by the track.
    Returns (epochs, boundaries between consecutive epochs, spans, point hops)."""
    out = _Split()
    for i, e in enumerate(epochs):
        a, b = spans[i]
        if i > 0:
            out.bounds.append(dataclasses.replace(bnds[i - 1], before=len(out.epochs) - 1, after=len(out.epochs)))
        if e.kind != EPOCH_CONTACT:
            out.epochs.append(e)
            out.spans.append((a, b))
            continue
        region = [int(k) for k in tr.V if a <= tr.t[k] <= b and tr.on[k]]
        if len(region) < 3:
            region = list(e.members)
        sm = ContactSmoother(tr, region, a, b)
        landing = epochs[i - 1].fit if i > 0 and epochs[i - 1].kind == EPOCH_FLIGHT else None
        # a contact epoch that ends at a heard impact (not a quiet take-off) ended in
        # flight: its last hop reaches that impact
        ends_heard = i < len(epochs) - 1 and bnds[i].kind == KIND_IMPACT and bnds[i].mic >= 0
        cands = _candidates(tr, landing, a, b, used, ends_heard)
        take_off = bnds[i] if i < len(epochs) - 1 and bnds[i].kind == KIND_CONTACT_ENDS and bnds[i].mic < 0 and \
            epochs[i + 1].kind == EPOCH_FLIGHT else None
        hop_t, hop_m, arcs, rest_from = _accept_hops(tr, sm, cands, a, b, used if landing is not None else None,
                                                     last=i == len(epochs) - 1, take_off=take_off)
        if rest_from is not None:
            _small_hops(tr, landing, a, hop_t, cands[rest_from:], used, out.points)
        _emit(tr, out, region, sm, b, hop_t, hop_m, arcs, used)
        _kicks(tr, out, region, sm, hop_t[-1], b, used, ends_heard, take_off)
        if take_off is not None and take_off.kind == KIND_IMPACT:
            spans[i + 1] = (take_off.t_s, spans[i + 1][1])  # the flight begins at the last hop's landing
    return out.epochs, out.bounds, out.spans, out.points


def _kicks(tr: Track, out: _Split, region: list, sm: ContactSmoother, a: float, b: float, used,
           ends_heard: bool, take_off) -> None:
    """``kicks.split_kicks`` on the rest [a, b] that ``out`` ends with, again on the rest
    after each kick's hops or heard points, until the rest holds no more (a behaviour
    that pops the resting ball keeps doing so: each kick is one of many). ``take_off``:
    the event ending the epoch into a flight, when it is a take-off (``split_kicks``)."""
    for _ in range(len(tr.t_mic) + 1):
        n_e, n_p = len(out.epochs), len(out.points)
        split_kicks(tr, out, region, sm, a, b, used, ends_heard, _accept_hops, _hop_arc, _emit_hop, fit_with_knots,
                    take_off)
        if (len(out.epochs), len(out.points)) == (n_e, n_p) or out.epochs[-1].kind != EPOCH_CONTACT:
            return
        if len(out.epochs) > n_e:  # a kick: its hops, then the rest after them
            region, sm, a = list(out.epochs[-1].members), out.epochs[-1].smoother, out.spans[-1][0]


# The least settling ratio (``_ratio``): alpha / (1 - alpha) is a still blade's (2.33 at 0.7), but a behaviour
# that drives the resting ball keeps its hops up (development seed 2424: successive true hop durations' ratio
# median 0.96 in catch probes against 0.71 palm and 0.70 ordinary), so a window from it is too short there
# (review16d 9: told 0.8, ratio 4.0, did better than told the truth). 4.0 chosen on dev seed 2424 over none
# (velocity 0..100 ms after impacts, all runs, 0.2673 -> 0.2562; catch 0.232 -> 0.217; rows and first impacts
# the same); 6.0 not tried.
SETTLE_RATIO_MIN = 4.0


def _ratio(tr: Track) -> float:
    """``still_blade_ratio`` of the segmentation's restitution (the run's pooled estimate), at
    least ``SETTLE_RATIO_MIN`` (driven hops)."""
    return max(still_blade_ratio(tr.p.restitution), SETTLE_RATIO_MIN)


def _candidates(tr: Track, landing, a: float, b: float, used, ends_heard: bool) -> list:
    """The microphone events (indices; -1 the epoch's end at b) that may be hops of the
    contact epoch [a, b] after a landing by the flight fit ``landing`` (none without one)."""
    if landing is None:
        return []
    mic = tr.t_mic
    vn, _n = relative_normal_speed(tr, landing, a)
    settle = 1.5 * 2.0 * _ratio(tr) * abs(vn) / tr.p.gravity_mps2 + 0.05
    cands = [im for im in range(len(mic)) if not used[im] and a < mic[im] < min(b, a + settle)]
    if ends_heard:
        cands.append(-1)
    return cands


def _accept_hops(tr: Track, sm: ContactSmoother, cands: list, a: float, b: float, used=None, last: bool = False,
                 take_off=None):
    """The candidates taken in time order (see ``split_hops``). Given ``used`` (the
    microphone events matched so far), where the frames refuse the arc to the next
    candidate (or no candidate is left), a hop whose landing was not a candidate is
    looked for (``_unheard_hop``; with ``last``, the epoch is the episode's last and the
    hop may still fly at its end, or, with ``take_off``, land at that event). Returns (hop times, the landing first; their
    microphone events, -2 the landing, -1 the epoch's end and UNHEARD a landing found
    from the frames alone; the arcs between them, as ``_hop_arc``; the index of the
    candidate where the ball rests, None when it does not)."""
    p, mic = tr.p, tr.t_mic
    hop_t = [a]
    hop_m = [-2]
    arcs = []
    ih = 0
    while True:
        if ih >= len(cands):
            found = _unheard_hop(tr, sm, hop_t[-1], b, last, used, take_off) \
                if used is not None and hop_m[-1] != -1 else None
            if found is None:
                return hop_t, hop_m, arcs, None
            arcs.append(found[0])
            hop_t.append(found[1])
            hop_m.append(found[2])
            continue
        im = cands[ih]
        th = float(mic[im]) if im >= 0 else float(b)
        arc = _hop_arc(tr, sm, hop_t[-1], th)
        if not arc.ok or arc.chi2_blade + p.hop_evidence_chi2 < arc.chi2_arc:
            found = _unheard_hop(tr, sm, hop_t[-1], th, False, used) if used is not None else None
            if found is None:
                return hop_t, hop_m, arcs, ih
            arcs.append(found[0])
            hop_t.append(found[1])
            hop_m.append(found[2])
            while ih < len(cands) and cands[ih] >= 0 and mic[cands[ih]] <= found[1]:
                ih += 1  # a candidate the hop's landing took or passed
            continue
        ih += 1
        if len(arcs) >= 1 and hop_m[-1] >= 0:
            merged = _hop_arc(tr, sm, hop_t[-2], th)
            if merged.ok and merged.chi2_arc + p.hop_evidence_chi2 < arcs[-1].chi2_arc + arc.chi2_arc:
                # one arc over the previous candidate explains the frames better
                hop_t.pop()
                hop_m.pop()
                arcs[-1] = merged
                hop_t.append(th)
                hop_m.append(im)
                continue
        arcs.append(arc)
        hop_t.append(th)
        hop_m.append(im)


UNHEARD = -3  # ``_accept_hops``: a hop's landing found from the frames alone


def _unheard_hop(tr: Track, sm: ContactSmoother, t0: float, t_end: float, open_end: bool, used, take_off=None):
    """A hop from the blade at t0 [s] whose landing before t_end the microphone missed: the
    frames after t0 fitted to an arc leaving the blade at t0 (its knot), the landing where
    that arc meets the blade again, the hop's frames those before it (refitted until they
    do not change). An arc that has not come down by t_end is, with ``open_end`` (the
    episode's last epoch), a hop cut by the episode's end; with ``take_off`` (the event
    ending the epoch, a take-off into a flight), a hop that lands after it but before the
    next usable frame (or within ``mic_match_s`` plus three of its sigmas): the take-off
    was that landing, bouncing the ball into the flight, and becomes that impact (in
    place; ``used`` too). A landing within
    ``mic_match_s`` (plus twice its sigma) of a microphone event not ``used`` (heard after
    all, outside the settling time of the candidates) is that event, as in ``match_mic``.
    Taken when it holds at least two frames and they fit the arc better than the blade by
    ``hop_evidence_chi2`` (the test of ``split_hops``), or, for a heard landing, when they
    do not fit the blade better by as much (the rule of the candidates). Returns (the
    ``_Arc``, its end time, and the index of its microphone event, UNHEARD for a landing
    found from the frames alone or -1 for the epoch's end) or None."""
    t, p = tr.t, tr.p
    reach = t_end
    if take_off is not None:
        # the take-off is bracketed by the frames around it: the hop may land up to the
        # first frame after it (or within the matching tolerance and three sigmas)
        later = tr.t[tr.V[tr.t[tr.V] > t_end]]
        reach = max(t_end + p.mic_match_s + 3.0 * take_off.sigma_s, float(later[0]) if len(later) else t_end)
    frames = [int(k) for k in tr.V if t0 < t[k] < t_end or ((open_end or take_off is not None) and t[k] == t_end)]
    if len(frames) < 2:
        return None
    k0 = sm.knot(t0)
    mem, root, fit = frames[:3], -1.0, None
    for _ in range(6):
        fit, _w, ok = fit_with_knots(tr, mem, [(t0, k0[0], k0[1])])
        if not ok:
            return None
        root = tr.root(fit, t0 + 1e-3, reach, 1)
        new = [k for k in frames if t[k] < root] if root >= 0.0 else (frames if open_end else [])
        if len(new) < 2:
            return None
        if new == mem:
            break
        mem = new
    at_take_off = take_off is not None and root >= t_end
    end, im = (root, UNHEARD) if root >= 0.0 else (t_end, -1)
    if root >= 0.0:
        tol = p.mic_match_s + 2.0 * root_sigma(tr, fit, root)
        near = [int(j) for j in np.flatnonzero(~used & (np.abs(tr.t_mic - root) <= tol) & (tr.t_mic > t0))]
        if near:
            im = min(near, key=lambda j: abs(tr.t_mic[j] - root))
            end = float(tr.t_mic[im])
    arc = _hop_arc(tr, sm, t0, end) if root >= 0.0 else _hop_arc(tr, sm, t0, t_end, lands=False)
    if not arc.ok or len(arc.members) < 2:
        return None
    if im >= 0:  # a heard landing: kept where the frames do not contradict it, as a candidate
        ok = arc.chi2_blade + p.hop_evidence_chi2 >= arc.chi2_arc
    else:
        ok = arc.chi2_arc + p.hop_evidence_chi2 < arc.chi2_blade
    if not ok:
        return None
    if at_take_off:
        take_off.kind, take_off.t_s = KIND_IMPACT, float(end)
        take_off.sigma_s = p.mic_sigma_s if im >= 0 else max(root_sigma(tr, arc.fit, end), MIN_EVENT_SIGMA_S)
        if im >= 0:
            take_off.mic = im
            used[im] = True
        return arc, end, -1
    return arc, end, im


def _small_hops(tr: Track, landing, a: float, hop_t: list, rest: list, used, points: list) -> None:
    """Where the ball rests: the candidates ``rest`` within the remaining bounce times of
    the last hop are hops too small to resolve (appended to ``points``, their microphone
    events used); the others stay unused (rejected)."""
    p, mic = tr.p, tr.t_mic
    t_last = hop_t[-1]
    dur = (hop_t[-1] - hop_t[-2]) if len(hop_t) >= 2 else 0.0
    if dur <= 0.0 and landing is not None:
        vn, _n = relative_normal_speed(tr, landing, a)
        dur = 2.0 * p.restitution * abs(vn) / p.gravity_mps2
    limit = t_last + 1.5 * _ratio(tr) * dur + 0.01
    for jm in rest:
        if jm >= 0 and mic[jm] <= limit:
            used[jm] = True
            points.append(Event(float(mic[jm]), p.mic_sigma_s, KIND_HOP, jm, -1, -1))


def _emit_hop(tr: Track, out: _Split, arc: _Arc, t0: float, t1: float) -> None:
    """Append one hop from the blade at t0 to the blade at t1 [s]: a flight epoch with its
    frames and the in-plane parts of its knots (the joint fit puts it on the blade)."""
    inplane = []
    for kt, kp, kw in arc.knots:
        nk = frame_at(tr.tj, tr.q, tr.qd, kt)[2]
        inplane.append((kt, kp, kw - np.outer(nk, nk) / tr.p.knot_sigma_m ** 2))
    out.epochs.append(WorkEpoch(EPOCH_FLIGHT, arc.members, fit=arc.fit, weights=arc.weights, ok=arc.ok, hop=True,
                                knots=inplane))
    out.spans.append((t0, t1))


def _emit(tr: Track, out: _Split, region: list, sm: ContactSmoother, b: float, hop_t: list, hop_m: list,
          arcs: list, used) -> None:
    """Append the hops of one contact epoch (flight epochs with their in-plane knots and
    the heard impacts between them) and, unless the last hop ends the epoch, the rest."""
    p = tr.p
    closed = len(hop_m) > 1 and hop_m[-1] == -1
    n_arcs = len(arcs)
    for k_arc, arc in enumerate(arcs):
        _emit_hop(tr, out, arc, hop_t[k_arc], hop_t[k_arc + 1])
        t1 = hop_t[k_arc + 1]
        im = hop_m[k_arc + 1]
        if im >= 0:
            used[im] = True
            out.bounds.append(Event(t1, p.mic_sigma_s, KIND_IMPACT, im, len(out.epochs) - 1, len(out.epochs)))
        elif im == UNHEARD:
            sig = max(root_sigma(tr, arc.fit, t1), MIN_EVENT_SIGMA_S)
            out.bounds.append(Event(t1, sig, KIND_IMPACT, -1, len(out.epochs) - 1, len(out.epochs)))
    if n_arcs:
        # the landing that began the region was a bounce
        out.bounds[-n_arcs if closed else -1 - n_arcs].kind = KIND_IMPACT
    if closed:
        for pt in out.points:
            if pt.before == -1:
                pt.before = pt.after = len(out.epochs) - 1
        return
    if n_arcs:
        out.bounds[-1].kind = KIND_CONTACT_BEGINS  # the last hop begins the rest
    ci = len(out.epochs)
    for pt in out.points:
        if pt.before == -1:
            pt.before = pt.after = ci
    out.epochs.append(WorkEpoch(EPOCH_CONTACT, [k for k in region if tr.t[k] >= hop_t[-1]], smoother=sm))
    out.spans.append((hop_t[-1], b))
