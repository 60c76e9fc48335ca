"""Steps 2-3, segmentation and first fits (``pipeline.reestimate``): the greedy flight
pieces, the epochs assembled from them, their robust fits, the times of the events
between epochs and the microphone events matched to them.

Epochs are ``records.WorkEpoch`` and the events between them ``records.Event``."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .blade import frame_at
from .flights import ballistic, gap_var
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_BREAK, KIND_CONTACT_BEGINS, KIND_CONTACT_ENDS, KIND_IMPACT
from .records import Event, Fit, WorkEpoch
from .track import Track


class _Piece(NamedTuple):
    """A flight grown greedily (``Track.grow``): its members, the outliers skipped inside
    it, how it ended (KIND_IMPACT, KIND_BREAK, -1 at the end of the data) and when."""

    members: list
    outliers: list
    end_kind: int
    end_t: float


def segment(tr: Track):
    """Greedy segmentation: flights (members, end kind, end time) and leftover frames."""
    V = tr.V
    pieces = []
    pos = 0
    leftovers = []
    while pos < len(V):
        opt = tr.seed(pos)
        if opt is None:
            leftovers.append(int(V[pos]))
            pos += 1
            continue
        members, outl, nxt, end_kind, end_t = tr.grow(pos, opt)
        # the frames skipped inside the seed are outliers of this flight
        inside = set(int(x) for x in V[pos:int(np.searchsorted(V, members[-1])) + 1])
        outl = sorted(inside - set(int(x) for x in members))
        pieces.append(_Piece([int(x) for x in members], outl, end_kind, end_t))
        pos = nxt
    return pieces, leftovers


def relative_normal_speed(tr: Track, fit, t):
    """Normal speed [m/s] of the fitted ball relative to the blade point under it at t
    (negative: approaching), and the blade normal."""
    p, v = ballistic(fit.theta, fit.t_ref, t, tr.g)
    a, lat, n, w = frame_at(tr.tj, tr.q, tr.qd, t)
    u = np.cross(w, p - tr.r * n)
    return float((v - u) @ n), n


def root_sigma(tr: Track, fit, t):
    vn, n = relative_normal_speed(tr, fit, t)
    var = gap_var(fit.cov, fit.t_ref, t, n)
    return math.sqrt(max(var, 1e-12)) / max(abs(vn), 0.05)


def _boundary_time(tr: Track, A, B, t_lastA, t_firstB, ta, tb):
    """Time [s], sigma [s] and kind of the event between flights A and B (fits) whose last
    and first frames are at t_lastA and t_firstB; blade roots are searched in [ta, tb]."""
    tA = tr.root(A, ta, tb, 1)
    tB = tr.root(B, ta, tb, -1)
    ests = []
    if tA >= 0.0:
        ests.append((tA, root_sigma(tr, A, tA)))
    if tB >= 0.0:
        ests.append((tB, root_sigma(tr, B, tB)))
    if ests:
        w = np.array([1.0 / s ** 2 for _t, s in ests])
        tt = np.array([t for t, _s in ests])
        t_hat = float(np.sum(w * tt) / np.sum(w))
        return t_hat, float(1.0 / math.sqrt(np.sum(w))), KIND_IMPACT
    # no blade contact: the two trajectories meet (gravity cancels: linear in t)
    pA, vA = ballistic(A.theta, A.t_ref, t_lastA, tr.g)
    pB, vB = ballistic(B.theta, B.t_ref, t_lastA, tr.g)
    dv = vA - vB
    dp = pA - pB
    den = float(dv @ dv)
    t_hat = t_lastA - float(dp @ dv) / den if den > 1e-12 else 0.5 * (t_lastA + t_firstB)
    t_hat = min(max(t_hat, t_lastA), t_firstB)
    return t_hat, (t_firstB - t_lastA) / math.sqrt(12.0), KIND_BREAK


def assemble(tr: Track, pieces, leftovers):
    """Epochs (``WorkEpoch``) from the greedy pieces: long flights stay flights, the rest of the
    frames form contact epochs where they lie on the blade."""
    p = tr.p
    def resolvable(pc):
        mem = pc.members
        if len(mem) < p.min_flight_frames:
            return False
        return float(np.mean(tr.on[np.asarray(mem)])) <= p.max_on_blade_fraction

    flights = [pc for pc in pieces if resolvable(pc)]
    rest = set(leftovers)
    for pc in pieces:
        if not resolvable(pc):
            rest.update(pc.members)
            rest.update(pc.outliers)
    rest = np.array(sorted(rest), dtype=np.int64)
    t = tr.t
    epochs = []
    bounds = [-math.inf] + [t[f.members[-1]] for f in flights]
    starts = [t[f.members[0]] for f in flights] + [math.inf]
    for i in range(len(flights) + 1):
        lo, hi = bounds[i], starts[i]
        gap_frames = rest[(t[rest] > lo) & (t[rest] < hi)] if len(rest) else rest
        on = [int(k) for k in gap_frames if tr.on[k]]
        if len(on) >= 3:
            epochs.append(WorkEpoch(EPOCH_CONTACT, on))
        if i < len(flights):
            epochs.append(WorkEpoch(EPOCH_FLIGHT, flights[i].members))
    return epochs or _lone_arc(tr)


def _lone_arc(tr: Track) -> list:
    """An episode in which no epoch was found (too few stereo frames for a resolvable
    flight, none resting on the blade: a ball falling past the blade, seen by both cameras
    only at the start and the end): one flight epoch of all its usable frames when they
    are at least four and one arc holds them all (each within ``gate_chi2`` of the robust
    fit, none down-weighted below 0.5); an impact would have bent the arc. Else none."""
    V = [int(k) for k in tr.V]
    if len(V) < 4:
        return []
    fit = tr.fit(V, robust=True)
    if not fit.ok or np.min(fit.weights) < 0.5 or not tr.consistent(fit, V):
        return []
    return [WorkEpoch(EPOCH_FLIGHT, V)]


def fit_epochs(tr: Track, epochs, spans=None):
    """Robust fits of the flights (all usable frames inside their span when spans are
    given, else their members). Returns True when some flight's frames changed."""
    t = tr.t
    changed = False
    for i, e in enumerate(epochs):
        if e.kind != EPOCH_FLIGHT:
            continue
        if spans is not None:
            a, b = spans[i]
            mem = [int(k) for k in tr.V if a <= t[k] < b or (i == len(epochs) - 1 and t[k] == b)]
            if e.fit is not None and len(e.members):
                mem = _edge_members(tr, e, mem, first=i == 0, last=i == len(epochs) - 1)
            if len(mem) >= 3 and mem != e.members:
                e.members = mem
                changed = True
            elif e.fit is not None:
                continue
        t_ref, theta, cov, wts, good = tr.fit(e.members, robust=True)
        if not good:
            t_ref, theta, cov, wts, good = tr.fit(e.members, robust=False)
        e.fit = Fit(t_ref, theta, cov)
        e.weights = wts
        e.ok = good
    return changed


def _edge_members(tr: Track, e, mem: list, first: bool, last: bool) -> list:
    """The frames ``mem`` of an epoch's span without those beyond its members at the
    episode's ends that its fit does not predict. The span of the first (last) epoch
    reaches ``edge_extrapolate_s`` before (after) its first (last) member, for the frames
    without a usable stereo pair there; a usable frame in that reach was left out by the
    segmentation, and joins the epoch only as a flight grows: outwards from the members,
    while each frame is within ``gate_chi2`` of the fit. This is a simplified
    ``Track.grow`` (review14a 5): the fit is not refitted as frames join, the walk does
    not stop at a blade root or a heard event between two frames, and one outlier ends
    it (grow skips a frame whose two successors fit), so a single bad triangulation at
    the edge cuts off the rest of a legitimate reach. Also (review14a 4) the joint fits
    (``chains._chain_points``) give a flight every usable frame of its span again, this
    reach included (seen in 5 of 480 episodes of session 14, 1-2 frames at the last
    epoch's end, no row harmed). Without this
    the reach crept by ``edge_extrapolate_s`` at each refit and pulled in the frames of
    another arc (the fall into the first impact), whose weight can drag the robust fit
    off the epoch's own frames."""
    t = tr.t
    lo, hi = float(t[e.members[0]]), float(t[e.members[-1]])
    inner = [k for k in mem if lo <= t[k] <= hi]
    before = [k for k in mem if t[k] < lo]
    after = [k for k in mem if t[k] > hi]
    keep_before, keep_after = [], []
    if first:
        for k in reversed(before):
            if tr.d2(e.fit, k) >= tr.p.gate_chi2:
                break
            keep_before.append(k)
        keep_before.reverse()
    else:
        keep_before = before
    if last:
        for k in after:
            if tr.d2(e.fit, k) >= tr.p.gate_chi2:
                break
            keep_after.append(k)
    else:
        keep_after = after
    return keep_before + inner + keep_after


def spans_between(tr: Track, epochs, bnds):
    """Time span [start, end] [s] of each epoch: from the event before it to the event after it;
    at the ends of the episode from its first / last frame, extended by up to
    ``edge_extrapolate_s`` to the frames without a usable stereo pair beyond them."""
    t = tr.t
    ext = tr.p.edge_extrapolate_s
    out = []
    for i, e in enumerate(epochs):
        mem = e.members  # a hop heard by the microphone only may hold no frame
        a = bnds[i - 1].t_s if i > 0 else (max(t[mem[0]] - ext, t[0]) if len(mem) else t[0])
        b = bnds[i].t_s if i < len(epochs) - 1 else (min(t[mem[-1]] + ext, t[-1]) if len(mem) else t[-1])
        out.append((a, b))
    return out


MIN_EVENT_SIGMA_S = 1e-4


def boundaries(tr: Track, epochs):
    """Times of the events between consecutive epochs and the spans of the epochs."""
    t = tr.t
    out = []
    for i in range(len(epochs) - 1):
        A, B = epochs[i], epochs[i + 1]
        t_lastA, t_firstB = t[A.members[-1]], t[B.members[0]]
        # roots are searched one frame further on each side: a frame next to the event
        # may sit on the wrong side of it until the fits settle
        ta = t[A.members[-2]] if len(A.members) >= 2 else t_lastA
        tb = t[B.members[1]] if len(B.members) >= 2 else t_firstB
        if A.kind == EPOCH_FLIGHT and B.kind == EPOCH_FLIGHT:
            th, sg, kind = _boundary_time(tr, A.fit, B.fit, t_lastA, t_firstB, ta, tb)
        elif A.kind == EPOCH_FLIGHT:  # landing on the blade
            th = tr.root(A.fit, ta, tb, 1)
            kind = KIND_CONTACT_BEGINS
            if th < 0.0:
                th, sg = 0.5 * (t_lastA + t_firstB), (t_firstB - t_lastA) / math.sqrt(12.0)
            else:
                sg = root_sigma(tr, A.fit, th)
        else:  # take-off from the blade
            th = tr.root(B.fit, ta, tb, -1) if B.kind == EPOCH_FLIGHT else -1.0
            kind = KIND_CONTACT_ENDS
            if th < 0.0:
                th, sg = 0.5 * (t_lastA + t_firstB), (t_firstB - t_lastA) / math.sqrt(12.0)
            else:
                sg = root_sigma(tr, B.fit, th)
        # two epochs that meet at one frame give a zero-width bracket: never claim more
        # precision than a tenth of a millisecond
        out.append(Event(float(th), max(float(sg), MIN_EVENT_SIGMA_S), kind, -1, i, i + 1))
    spans = []
    for i, e in enumerate(epochs):
        a = out[i - 1].t_s if i > 0 else t[e.members[0]]
        b = out[i].t_s if i < len(epochs) - 1 else t[e.members[-1]]
        spans.append((a, b))
    return out, spans


def match_mic(tr: Track, bnds):
    """Attach microphone events to the events of the track (in place).

    An event of the track and the nearest unused microphone event within
    ``mic_match_s`` (plus twice the event's sigma) are the same impact: the time becomes
    their inverse-variance mean, a break or a take-off becomes an impact. Returns the
    boolean mask of the microphone events used."""
    used = np.zeros(len(tr.t_mic), dtype=bool)
    for b in bnds:
        m = nearest_mic(tr, b.t_s, b.sigma_s, used)
        if m is not None:
            b.mic, b.t_s, b.sigma_s = m
            used[b.mic] = True
            if b.kind in (KIND_BREAK, KIND_CONTACT_ENDS):
                b.kind = KIND_IMPACT
    return used


def nearest_mic(tr: Track, t_s: float, sigma_s: float, used: np.ndarray):
    """The nearest unused microphone event to a track's event at t_s +- sigma_s [s], when
    within ``mic_match_s`` plus twice that sigma (the same impact): (its index, the fused
    time, the fused sigma), the time the inverse-variance mean of both; None otherwise."""
    mic, p = tr.t_mic, tr.p
    if len(mic) == 0:
        return None
    d = np.abs(mic - t_s)
    d[used] = np.inf
    im = int(np.argmin(d))
    if d[im] > p.mic_match_s + 2.0 * sigma_s:
        return None
    w1, w2 = 1.0 / sigma_s ** 2, 1.0 / p.mic_sigma_s ** 2
    return im, float((w1 * t_s + w2 * mic[im]) / (w1 + w2)), float(1.0 / math.sqrt(w1 + w2))

