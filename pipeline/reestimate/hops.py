"""Step 4, hops (``pipeline.reestimate``): the microphone events after a landing that
are hops from the blade to the blade, each a flight epoch fitted with knots on the blade."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from .blade import frame_at, gap_along
from .contact import ContactSmoother
from .flights import d2_point, fit_flight
from .kicks import split_kicks
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_CONTACT_BEGINS, KIND_HOP, KIND_IMPACT
from .records import Event, Fit, WorkEpoch
from .segmentation import relative_normal_speed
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


def _hop_arc(tr: Track, sm: ContactSmoother, t0: float, t1: float) -> _Arc:
    """Fit of the hop from the blade at t0 to the blade at t1 [s] (an ``_Arc``)."""
    mem = [int(k) for k in tr.V if t0 < tr.t[k] < t1]
    k0, k1 = sm.knot(t0), sm.knot(t1)
    knots = [(t0, k0[0], k0[1]), (t1, k1[0], k1[1])]
    fit, wts, ok = fit_with_knots(tr, mem, knots)
    c_arc = c_blade = 0.0
    if mem and ok:
        mm = np.asarray(mem, dtype=np.int64)
        h = np.array([gap_along(fit.theta, fit.t_ref, tr.t[k], tr.g, tr.r, tr.tj, tr.q, tr.qd)[0] for k in mm])
        gk, sk = tr.gap[mm], tr.sig_n[mm]
        c_arc = float(np.sum(((gk - h) / sk) ** 2))
        c_blade = float(np.sum((gk / sk) ** 2))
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
        hop_t, hop_m, arcs, rest_from = _accept_hops(tr, sm, cands, a, b)
        if rest_from is not None:
            _small_hops(tr, landing, a, hop_t, cands[rest_from:], used, out.points)
        _emit(tr, out, region, sm, b, hop_t, hop_m, arcs, used)
        split_kicks(tr, out, region, sm, hop_t[-1], b, used, ends_heard, _accept_hops, _hop_arc, _emit_hop,
                    fit_with_knots)
    return out.epochs, out.bounds, out.spans, out.points


def _ratio(tr: Track) -> float:
    """alpha / (1 - alpha): the sum of the remaining bounce times over the last one."""
    alpha = tr.p.restitution
    return alpha / max(1.0 - alpha, 0.05)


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


def _accept_hops(tr: Track, sm: ContactSmoother, cands: list, a: float, b: float):
    """The candidates taken in time order (see ``split_hops``). Returns (hop times, the
    landing first; their microphone events, -2 the landing and -1 the epoch's end; the
    arcs between them, as ``_hop_arc``; the index of the candidate where the ball rests,
    None when it does not)."""
    p, mic = tr.p, tr.t_mic
    hop_t = [a]
    hop_m = [-2]
    arcs = []
    for ih, im in enumerate(cands):
        th = float(mic[im]) if im >= 0 else float(b)
        arc = _hop_arc(tr, sm, hop_t[-1], th)
        if not arc.ok or arc.chi2_blade + p.hop_evidence_chi2 < arc.chi2_arc:
            return hop_t, hop_m, arcs, ih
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
    return hop_t, hop_m, arcs, None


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
