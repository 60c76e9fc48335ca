"""The flight before an episode's first resolvable epoch (``pipeline.reestimate``).

A probe episode often starts a few frames above the blade: its first flight ends in an
impact after one to eight frames, too few for a flight epoch of its own (a seed needs four
consistent points, a resolvable flight ``min_flight_frames``). Left alone, those frames
are dropped and the first epoch (the arc after the impact) is carried backwards through
the blade, and the microphone event of the impact is rejected for want of an event to
match.

``lead_flight`` looks at the first flight epoch's fit run backwards: if it reaches the
moving blade after the episode's first usable frame, the ball left the blade there (it
cannot have flown through it), so an impact at that time starts the epoch. The usable
frames before it form a short flight epoch; its first fit uses those frames and one knot,
the impact point of the next arc (several frames or one). The joint fit
(``chains.solve_chains``) then makes the two flights meet on the blade at the impact,
pinned by the microphone event when one was heard within ``mic_match_s``, and gives the
short flight the velocity the impact law, run backwards from the next arc, says it had
(``chains._law_prior``): one frame before the impact is then enough to fix the short
flight, and its frames' depth noise is not taken for its velocity.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .blade import frame_at, gap_chi2
from .contact import ContactSmoother
from .flights import ballistic
from .hops import _hop_arc, fit_with_knots
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_CONTACT_BEGINS, KIND_IMPACT
from .records import Event, Fit, WorkEpoch
from .segmentation import MIN_EVENT_SIGMA_S, nearest_mic, root_sigma

KNOT_SIGMA_M = 0.005  # the impact point of the next arc, as a pseudo-measurement of the first fit


def lead_flight(tr, epochs: list, bnds: list, spans: list, used: np.ndarray):
    """Epochs, boundaries and spans with the short first flight prepended when the first
    epoch is a flight that must have left the blade after the first usable frame (in
    place for ``used``, the microphone events matched so far). Unchanged otherwise.

    The impact is at a microphone event heard while the first epoch's fit (its used
    frames only) is within ``mic_gate_m`` of the blade, before its second used frame (a
    frame a few ms before an impact lies on the next arc too; it may be heard up to
    ``mic_match_s`` before the first frame, and the flight into it then holds no row);
    without one, at the latest time that fit, run backwards, meets the blade there. A microphone event
    without such a root counts only when some frame before it is off the fit, or when
    the fit is on the blade (within the contact tolerance) at its time."""
    if not epochs or not len(tr.V):
        return epochs, bnds, spans
    if epochs[0].kind == EPOCH_CONTACT:
        dissolved = _contact_on_next_arc(tr, epochs, bnds, spans, used)
        if dissolved is None:
            return _before_contact(tr, epochs, bnds, spans, used)
        epochs, bnds, spans = dissolved
    if not epochs[0].ok:
        return epochs, bnds, spans
    t, p, first = tr.t, tr.p, epochs[0]
    own = [int(k) for k in first.members]
    w = np.asarray(first.weights if first.weights is not None else np.ones(len(own)), dtype=np.float64)
    good = sorted(k for k, wk in zip(own, w) if wk >= 0.5)
    t0 = float(t[tr.V[0]])
    if len(good) < 3:
        return epochs, bnds, spans
    fit = tr.fit(good, robust=True)
    if not fit.ok:
        return epochs, bnds, spans
    t_hi = float(t[good[1]])
    root = tr.root(fit, t0, t_hi, -1)
    mic = tr.t_mic
    cands = []
    # a microphone event may come before the first usable frame, even (within its
    # matching tolerance) before the first frame
    for j in np.flatnonzero((mic > float(t[0]) - p.mic_match_s) & (mic < t_hi) & ~used):
        gp, inside = tr.fitted_gap(fit, float(mic[j]))
        if inside and abs(gp) < p.mic_gate_m:
            cands.append(int(j))
    im = -1
    if cands:
        im = min(cands, key=lambda j: abs(mic[j] - root)) if root >= 0.0 else cands[-1]
        t_imp, sigma = float(mic[im]), p.mic_sigma_s
    elif root >= 0.0:
        t_imp, sigma = root, root_sigma(tr, fit, root)
    else:
        return epochs, bnds, spans
    lead = [int(k) for k in tr.V if t[k] < t_imp]
    if not lead:
        if im < 0:
            return epochs, bnds, spans
        used[im] = True
        return _unseen_lead(tr, epochs, bnds, spans, fit, t_imp, sigma, im)
    if root < 0.0 and set(lead) <= set(good):
        # a sound heard while the frames before it fly on the same arc: an impact only
        # when the arc is on the blade then (the frames lie a few ms before it)
        gp, _inside = tr.fitted_gap(fit, t_imp)
        if abs(gp) > p.contact_gap_margin_m + p.contact_gap_sigmas * float(np.nanmedian(tr.sig_n[good])):
            return epochs, bnds, spans
    if im >= 0:
        used[im] = True
    p_imp, _v = ballistic(fit.theta, fit.t_ref, t_imp, tr.g)
    knot = (t_imp, p_imp, np.eye(3) / KNOT_SIGMA_M ** 2)
    lfit, lw, ok = fit_with_knots(tr, lead, [knot])
    if not ok:
        return epochs, bnds, spans
    new_e = WorkEpoch(EPOCH_FLIGHT, lead, fit=lfit, weights=lw, ok=True)
    rest = [k for k in own if t[k] >= t_imp]
    t_ref, theta, cov, wts, fine = tr.fit(rest, robust=True)
    if fine:
        first.members, first.fit, first.weights = rest, Fit(t_ref, theta, cov), wts
    shifted = [b.moved(1) for b in bnds]
    new_b = Event(float(t_imp), max(float(sigma), MIN_EVENT_SIGMA_S), KIND_IMPACT, im, 0, 1)
    a0 = max(float(t[lead[0]]) - p.edge_extrapolate_s, float(t[0]))
    new_spans = [(a0, float(t_imp)), (float(t_imp), spans[0][1])] + list(spans[1:])
    return [new_e] + list(epochs), [new_b] + shifted, new_spans


# ``impact_before_first_frame``: how many sigmas of its blade root (``root_sigma``) the first arc may leave
# the blade before the episode's first usable frame and still be taken to have left it at an impact the
# frames cannot place on either side of that frame. Two, a two-sided 95 % gate, fixed by that reading; on the
# development seeds 8282 and 2424 (main's first epochs before lead_flight, each refitted robustly) the arcs
# that run back into the blade before their first frame did so 0.1-1.2 sigmas before it where the first true
# impact came 0.8-7.5 ms after the frame (catch 42, 61, palm 35, 61 of 8282; palm 69, catch 61, 69 of 2424)
# and 4.8-78 sigmas before it where none came (a probe started on a rising arc, as if it had just left the
# blade: 19 episodes).
ROOT_BEFORE_SIGMAS = 2.0


def impact_before_first_frame(tr, epochs: list, bnds: list, spans: list, points: list, used: np.ndarray):
    """Epochs, events, spans and hop points with an impact prepended where the first epoch
    is a flight that leaves the blade, run backwards, just before the episode's first
    usable frame t0: a resolvable arc (``min_flight_frames`` frames or more) holding that
    frame, whose blade root (the latest time it meets the blade, searched up to
    ``edge_extrapolate_s`` before t0) lies within ``ROOT_BEFORE_SIGMAS`` of the root's
    sigma before t0. The ball cannot have flown through the blade, so it left the blade
    there; and a frame 2 ms before an impact lies within its noise of the arc after it
    (catch probe 42 of seed 8282: hit at 2.4 ms, unheard, the one frame before it on the
    arc, whose root is at -5.5 +- 7.2 ms), so the frames cannot say on which side of t0.
    ``lead_flight`` only looks after t0, and later steps may make the first epoch such an
    arc (palm probe 42 of seed 8282: a low hop taken out of a first contact epoch by
    ``kicks``, its first frame 2 ms before the unheard bounce that began it). The impact
    is the root (``track_found``), or the nearest unused microphone event within
    ``mic_match_s`` plus twice the root's sigma (the fused time: ``segmentation.nearest_mic``, as ``match_mic``); the
    flight into it holds no row and takes its state from the impact law run backwards
    (``_unseen_lead``). An arc that leaves the blade well before its first frame (a probe
    started on a rising arc) is left alone: the ball left the blade before the episode.
    ``used`` and ``points`` in place."""
    if not epochs or not len(tr.V):
        return epochs, bnds, spans, points
    first, p = epochs[0], tr.p
    t0 = float(tr.t[tr.V[0]])
    if first.kind != EPOCH_FLIGHT or first.hop or not first.ok or first.fit is None or \
            len(first.members) < p.min_flight_frames or float(tr.t[first.members[0]]) != t0:
        return epochs, bnds, spans, points
    root = tr.root(first.fit, t0 - p.edge_extrapolate_s, t0, -1)
    if root <= t0 - p.edge_extrapolate_s - 1e-9:  # none (-1.0)
        return epochs, bnds, spans, points
    sigma = max(root_sigma(tr, first.fit, root), MIN_EVENT_SIGMA_S)
    if t0 - root > ROOT_BEFORE_SIGMAS * sigma:
        return epochs, bnds, spans, points
    t_imp, im = root, -1
    m = nearest_mic(tr, root, sigma, used)
    if m is not None:
        im, t_imp, sigma = m
        used[im] = True
    epochs, bnds, spans = _unseen_lead(tr, epochs, bnds, spans, first.fit, t_imp, sigma, im)
    for pt in points:
        pt.before += 1
        pt.after += 1
    return epochs, bnds, spans, points


def _arc_beats_blade(tr, lead: list, lfit) -> bool:
    """The frames ``lead`` fit the arc ``lfit`` better, by ``hop_evidence_chi2`` in the chi^2
    of their distances from the blade, than they lie on the blade (the test of a hop)."""
    c_arc, c_blade = gap_chi2(tr, lead, lfit)
    return c_arc + tr.p.hop_evidence_chi2 < c_blade


def _drop_into_first_event(tr, epochs: list, bnds: list, spans: list):
    """A first epoch of contact whose frames all come before the event that ends it, with a
    flight after that event: when its frames fit an arc ending on the blade at the event
    (the next flight's point there as a knot) better than they lie on the blade
    (``_arc_beats_blade``), the ball was dropping onto the blade, not resting on it: the
    epoch becomes that flight and the event an impact. Unchanged otherwise."""
    if len(epochs) < 2 or epochs[1].kind != EPOCH_FLIGHT or not epochs[1].ok or not bnds:
        return epochs, bnds, spans
    ev, nxt = bnds[0], epochs[1]
    lead = [int(k) for k in tr.V if tr.t[k] < ev.t_s]
    if len(lead) < 2 or any(tr.t[k] >= ev.t_s for k in epochs[0].members):
        return epochs, bnds, spans
    p_imp, _v = ballistic(nxt.fit.theta, nxt.fit.t_ref, ev.t_s, tr.g)
    lfit, lw, ok = fit_with_knots(tr, lead, [(ev.t_s, p_imp, np.eye(3) / KNOT_SIGMA_M ** 2)])
    if not ok or not _arc_beats_blade(tr, lead, lfit):
        return epochs, bnds, spans
    ev.kind = KIND_IMPACT
    return [WorkEpoch(EPOCH_FLIGHT, lead, fit=lfit, weights=lw, ok=True)] + list(epochs[1:]), bnds, spans


def _unseen_lead(tr, epochs: list, bnds: list, spans: list, fit, t_imp: float, sigma: float, im: int):
    """An impact heard (microphone event ``im`` at t_imp, where the first epoch's fit run
    backwards is on the blade) after the episode's first frame but before its first usable
    stereo frame: the flight into it has no measurement. Its state is the impact law run
    backwards from the first epoch's fit at t_imp (the normal part of the velocity
    relative to the blade divided by -restitution, the tangential part unchanged;
    ``physics.restitute``), its covariance the fit's with the velocity block widened by
    (1 + 1/restitution)^2; its rows are extrapolated (no measurement of its own), the
    impact is found and its microphone event confirmed. The joint fit keeps it a flight
    that meets the next arc on the blade at the impact."""
    p = tr.p
    p_imp, v_after = ballistic(fit.theta, fit.t_ref, t_imp, tr.g)
    _a, _lat, n, om = frame_at(tr.tj, tr.q, tr.qd, t_imp)
    u = np.cross(om, p_imp - tr.r * n)
    vn_after = float((v_after - u) @ n)
    v_before = v_after - (1.0 + 1.0 / p.restitution) * vn_after * n
    F = np.eye(6)
    F[:3, 3:] = (t_imp - fit.t_ref) * np.eye(3)   # the fit's state moved to t_imp
    cov = F @ np.asarray(fit.cov, dtype=np.float64) @ F.T
    cov[3:, :] *= 1.0 + 1.0 / p.restitution
    cov[:, 3:] *= 1.0 + 1.0 / p.restitution
    new_e = WorkEpoch(EPOCH_FLIGHT, [], fit=Fit(float(t_imp), np.concatenate([p_imp, v_before]), cov),
                      weights=np.zeros(0), ok=True)
    shifted = [b.moved(1) for b in bnds]
    new_b = Event(float(t_imp), max(float(sigma), MIN_EVENT_SIGMA_S), KIND_IMPACT, im, 0, 1)
    # an impact heard just before the first frame: the flight into it holds no row
    t_first = min(float(tr.t[0]), float(t_imp))
    new_spans = [(t_first, float(t_imp)), (float(t_imp), spans[0][1])] + list(spans[1:])
    return [new_e] + list(epochs), [new_b] + shifted, new_spans


def _contact_on_next_arc(tr, epochs: list, bnds: list, spans: list, used: np.ndarray):
    """A first contact epoch that is mostly the start of the next flight: the blade
    tolerance of a contact point (``contact_gap_sigmas`` normal sigmas plus a margin, a few
    cm with blob noise) also takes the first frames of the arc just after an impact. The
    trailing members that lie on the next flight's arc (within ``gate_chi2``) move to that
    flight; when fewer than three points on the blade are left, the contact epoch was not
    one (``_assemble`` needs three) and is dissolved: its other frames are free again, so
    the first epoch is the flight and ``lead_flight`` looks for the short flight before it.
    Returns the new (epochs, bnds, spans), or None when the contact epoch stays (in place
    for ``used``: a microphone event matched to the dissolved boundary is free again)."""
    if len(epochs) < 2 or epochs[1].kind != EPOCH_FLIGHT or not epochs[1].ok:
        return None
    contact, flight = epochs[0], epochs[1]
    members = sorted(int(k) for k in contact.members)
    keep = len(members)
    while keep > 0 and tr.d2(flight.fit, members[keep - 1]) < tr.p.gate_chi2:
        keep -= 1
    moved, left = members[keep:], members[:keep]
    if not moved or sum(bool(tr.on[k]) for k in left) >= 3:
        return None
    t_ref, theta, cov, wts, fine = tr.fit(moved + [int(k) for k in flight.members], robust=True)
    if not fine:
        return None
    new_flight = dataclasses.replace(flight, members=moved + [int(k) for k in flight.members],
                                     fit=Fit(t_ref, theta, cov), weights=wts)
    first_b = bnds[0]
    if first_b.mic >= 0:
        used[int(first_b.mic)] = False
    shifted = [b.moved(-1) for b in bnds[1:]]
    return [new_flight] + list(epochs[2:]), shifted, [(spans[0][0], spans[1][1])] + list(spans[2:])


def _before_contact(tr, epochs: list, bnds: list, spans: list, used: np.ndarray):
    """A first epoch of contact that begins with a drop onto the blade: the frames before
    its first microphone event (with a frame before it) form a flight into that impact
    when they fit an arc ending on the blade there better, by ``hop_evidence_chi2``, than
    they lie on the blade (the test of a hop, ``hops.split_hops``); the contact
    epoch then starts at the impact, and its hops are found as after any landing.

    An event the frames fly over is no drop: when one arc from the first frame to the
    next heard event inside the epoch fits the frames' distances from the blade better, by
    ``hop_evidence_chi2``, than the arc into the event and a hop from it to that next one
    (``_flown_over``; the test by which ``split_hops`` drops a heard hop), the event stays
    unused and the next one is tried in its place (palm probe 76 of seed 8181: a false
    alarm at 101 ms while the ball flew 4-5 cm above the blade from the first frame to its
    first impact at 198 ms, heard at 197.8; taken as the drop, the arc was put on the blade
    at 101 ms, a measured row 5.5 cm from the truth)."""
    t, p, first = tr.t, tr.p, epochs[0]
    a, b = spans[0]
    mic = tr.t_mic
    js = [int(j) for j in np.flatnonzero((mic > t[tr.V[0]]) & (mic < b) & ~used)]
    if not js:
        return _drop_into_first_event(tr, epochs, bnds, spans)
    for n_j, j in enumerate(js):
        t_imp = float(mic[j])
        lead = [int(k) for k in tr.V if t[k] < t_imp]
        region = [int(k) for k in first.members if t[k] >= t_imp]
        if not lead or len(region) < 3:
            return _drop_into_first_event(tr, epochs, bnds, spans)
        sm = ContactSmoother(tr, region, t_imp, b)
        kp, kw = sm.knot(t_imp)
        lfit, lw, ok = fit_with_knots(tr, lead, [(t_imp, kp, kw)])
        if not ok:
            return epochs, bnds, spans
        if not _arc_beats_blade(tr, lead, lfit):
            return epochs, bnds, spans
        if n_j + 1 < len(js) and _flown_over(tr, sm, lead, lfit, t_imp, float(mic[js[n_j + 1]])):
            continue
        used[j] = True
        new_e = WorkEpoch(EPOCH_FLIGHT, lead, fit=lfit, weights=lw, ok=True)
        first.members = region
        shifted = [x.moved(1) for x in bnds]
        new_b = Event(t_imp, p.mic_sigma_s, KIND_CONTACT_BEGINS, j, 0, 1)
        a0 = max(float(t[lead[0]]) - p.edge_extrapolate_s, float(t[0]))
        return [new_e] + list(epochs), [new_b] + shifted, [(a0, t_imp), (t_imp, b)] + list(spans[1:])
    return epochs, bnds, spans


def _flown_over(tr, sm: ContactSmoother, lead: list, lfit, t_imp: float, t_next: float) -> bool:
    """One arc from the frames ``lead`` (before the heard event at t_imp [s]) over t_imp to
    the blade at the next heard event t_next (the contact smoother's point there as a
    knot) fits the frames' distances from the blade better, by ``hop_evidence_chi2``, than
    the arc ``lfit`` into t_imp and a hop from t_imp to t_next (``hops._hop_arc``)."""
    hop = _hop_arc(tr, sm, t_imp, t_next)
    if not hop.ok:
        return False
    mid = [int(k) for k in tr.V if t_imp < tr.t[k] < t_next]
    kn, kwn = sm.knot(t_next)
    mfit, _w, ok = fit_with_knots(tr, lead + mid, [(t_next, kn, kwn)])
    if not ok:
        return False
    split = gap_chi2(tr, lead, lfit)[0] + hop.chi2_arc
    return gap_chi2(tr, lead + mid, mfit)[0] + tr.p.hop_evidence_chi2 < split


__all__ = ["impact_before_first_frame", "lead_flight"]
