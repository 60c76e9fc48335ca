"""Kicks (``pipeline.reestimate``): a ball resting on the blade that the blade hits into
hops again, heard by the microphone long after its landing.

``hops.split_hops`` looks for hops only within the settling time after a landing; a
behaviour that pops the resting ball (catch) makes hops of a few centimetres later on,
which would stay folded into the contact epoch, the ball's state put on the moving blade
while it flies above it. ``split_kicks`` takes, in the rest of a contact epoch, the first
unused microphone event from which the frames fit an arc to the next microphone event (or
to the epoch's end, when that is a heard impact) better, by ``hop_evidence_chi2``, than
they lie on the blade: the blade hit the resting ball there. The hops after it follow the
rule of ``split_hops`` (``hops._accept_hops``). The contact epoch becomes the contact
before the kick, the hops, and the rest after them (unless the last hop reaches the
epoch's end); each contact piece keeps at least three frames, or the kick is not taken,
except at the episode's start, where fewer frames before the kick, or frames before a first
hop that bounced off the blade (``liftoff.bounced_in``), are the flight into it (fitted
with the kick's point on the blade as a knot, as ``leadflight`` does).

Hops of a few millimetres are heard but within the frames' noise, so the frames cannot
beat the blade by ``hop_evidence_chi2``. Where other evidence says the ball flew
(``liftoff``: the measured blade lifted it off into a flight that lands at the heard
impact, or, at the episode's start where the frames before the event do not show it
resting (fewer than three, or as near an arc into the event as the blade: ``_rest_shown``),
a run of heard impacts begins there, matched ones counted), the kick is taken when the frames do not contradict its
first arc (the blade not better by ``hop_evidence_chi2``, the rule of ``split_hops``);
when they cannot hold an arc at all, the heard impacts become ``KIND_HOP`` points inside
the contact epoch (the state stays on the blade, within the hop's height of the truth).
"""

from __future__ import annotations

import numpy as np

from .blade import gap_chi2
from .contact import ContactSmoother
from .liftoff import MAX_HOP_S, bounced_in, heard_landing, heard_run
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_CONTACT_BEGINS, KIND_HOP, KIND_IMPACT
from .records import Event, WorkEpoch


def still_blade_ratio(alpha: float) -> float:
    """alpha / (1 - alpha): the sum of the remaining bounce times over the last one, on a
    still blade (alpha the restitution; 1 - alpha floored at 0.05)."""
    return alpha / max(1.0 - alpha, 0.05)


def split_kicks(tr, out, region: list, sm: ContactSmoother, a: float, b: float, used, ends_heard: bool,
                accept_hops, hop_arc, emit_hop, fit_with_knots, end_event=None) -> None:
    """Split the rest contact epoch [a, b] that ``out`` (a ``hops._Split``) ends with at the
    first kick (module docstring), in place for ``out`` and ``used``. ``accept_hops``,
    ``hop_arc``, ``emit_hop`` and ``fit_with_knots`` are ``hops._accept_hops``,
    ``hops._hop_arc``, the emission of one hop epoch and ``hops.fit_with_knots`` (passed in:
    hops imports this module). ``end_event``: the take-off that ends the epoch into a
    flight (None when it ends otherwise); when the kick's last hop lands, heard, too close
    to it for a rest of three frames, the hop bounced into that flight: the take-off
    becomes that impact (in place)."""
    p, mic, t = tr.p, tr.t_mic, tr.t
    ci = len(out.epochs) - 1
    if ci < 0 or out.epochs[ci].kind != EPOCH_CONTACT:
        return
    after_points = max([pt.t_s for pt in out.points if pt.before in (-1, ci)] + [a])
    cands = [int(j) for j in range(len(mic)) if not used[j] and after_points < mic[j] < b]
    ends = cands + ([-1] if ends_heard else [])
    t_lo = after_points
    for k, m in enumerate(cands):
        t_m = float(mic[m])
        before = [j for j in region if t[j] < t_m]
        lead = [int(j) for j in tr.V if t[j] < t_m] if ci == 0 else []
        unseen = ci == 0 and (len(before) < 3 or not _rest_shown(tr, lead, sm, t_m, fit_with_knots))
        flew = _flew(tr, region, m, t_lo, unseen)
        heard = flew is not None
        t_lo = t_m
        nxt = ends[k + 1] if k + 1 < len(ends) else None
        first = hop_arc(tr, sm, t_m, float(mic[nxt]) if nxt is not None and nxt >= 0 else float(b)) \
            if nxt is not None and (len(before) >= 3 or lead) else None
        strong = first is not None and first.ok and len(first.members) >= 2 and \
            first.chi2_arc + p.hop_evidence_chi2 < first.chi2_blade
        weak = heard and first is not None and first.ok and first.chi2_blade + p.hop_evidence_chi2 >= first.chi2_arc
        if not (strong or weak):
            if heard:
                _heard_points(tr, out, used, cands[k:], ci, flew)
                return
            if nxt is None:
                return
            continue
        hop_t, hop_m, arcs, _rest = accept_hops(tr, sm, ends[k + 1:], t_m, b)
        closed = len(hop_m) > 1 and hop_m[-1] == -1
        rest = [j for j in region if t[j] >= hop_t[-1]]
        if arcs and not closed and len(rest) < 3 and end_event is not None and hop_m[-1] >= 0:
            # the last hop bounced into the flight after the epoch: its landing is that take-off
            end_event.t_s, end_event.sigma_s, end_event.kind = hop_t[-1], p.mic_sigma_s, KIND_IMPACT
            end_event.mic = hop_m[-1]
            used[hop_m[-1]] = True
            hop_m[-1] = -1
            closed = True
        if not arcs or (not closed and len(rest) < 3):
            continue
        if len(before) >= 3 and not (lead and bounced_in(tr, arcs[0].fit, t_m, float(t[lead[0]]))):
            out.epochs[ci] = WorkEpoch(EPOCH_CONTACT, before, smoother=ContactSmoother(tr, before, a, t_m))
        else:
            # the episode's first frames, too few to rest on the blade, or a first hop that
            # bounced off the blade (``liftoff.bounced_in``): the flight into the kick
            kp, kw = sm.knot(t_m)
            lfit, lw, ok = fit_with_knots(tr, lead, [(t_m, kp, kw)])
            if not ok:
                continue
            out.epochs[ci] = WorkEpoch(EPOCH_FLIGHT, lead, fit=lfit, weights=lw, ok=True)
        out.spans[ci] = (out.spans[ci][0], t_m)
        used[m] = True
        out.bounds.append(Event(t_m, p.mic_sigma_s, KIND_IMPACT, m, ci, ci + 1))
        for k_arc, arc in enumerate(arcs):
            emit_hop(tr, out, arc, hop_t[k_arc], hop_t[k_arc + 1])
            im = hop_m[k_arc + 1]
            if im >= 0:
                used[im] = True
                out.bounds.append(Event(hop_t[k_arc + 1], p.mic_sigma_s, KIND_IMPACT, im, len(out.epochs) - 1,
                                        len(out.epochs)))
        if not closed:
            out.bounds[-1].kind = KIND_CONTACT_BEGINS
            out.epochs.append(WorkEpoch(EPOCH_CONTACT, rest, smoother=ContactSmoother(tr, rest, hop_t[-1], b)))
            out.spans.append((hop_t[-1], b))
        return


def _rest_shown(tr, lead: list, sm: ContactSmoother, t_m: float, fit_with_knots) -> bool:
    """The episode's first frames ``lead`` (every usable one before the microphone event
    at t_m [s]) show the ball resting on the blade: they lie on the blade better, by
    ``hop_evidence_chi2`` in the chi^2 of their distances from it, than on the arc that
    ends on the blade at t_m (fitted to them with the contact smoother's point there as a
    knot, as ``leadflight`` does), or no such arc fits them. The test by which
    ``hops.split_hops`` ends a landing's hops (the ball rests), here asked of the frames
    before a heard event at the episode's start: a ball resting there for a few frames
    and one dropped a centimetre onto the blade give the same frames (palm probe 25 of
    seed 8282: three frames, chi^2 0.7 about the arc, 3.9 about the blade; a drop of
    1.6 cm heard at 47.4 ms, then a run of heard hops), while a long rest refuses every
    arc from its first frame to the event."""
    if not lead:
        return False
    kp, kw = sm.knot(t_m)
    fit, _w, ok = fit_with_knots(tr, lead, [(t_m, kp, kw)])
    if not ok:
        return True
    c_arc, c_blade = gap_chi2(tr, lead, fit)
    return c_blade + tr.p.hop_evidence_chi2 < c_arc


def _in_plane(tr, region: list, t_m: float) -> tuple[float, float]:
    """In-plane blade coordinates (s, w) [m] of the resting ball near t_m [s]: the median of
    the nearest five frames of the contact epoch."""
    near = sorted(region, key=lambda j: abs(tr.t[j] - t_m))[:5]
    return float(np.nanmedian(tr.bs[near])), float(np.nanmedian(tr.bw[near]))


def _flew(tr, region: list, m: int, t_lo: float, unseen_start: bool) -> float | None:
    """Evidence other than the frames that the ball was in flight next to microphone event
    m (``liftoff``): at the episode's start, before the frames could show it resting
    (``unseen_start``), a run of heard impacts beginning at it (returns the event's time);
    or the blade lifting it off between t_lo (the previous event) and the event into a
    flight that lands there (``liftoff.heard_landing``; returns the lift-off time). None
    without such evidence."""
    t_m = float(tr.t_mic[m])
    if unseen_start and heard_run(tr.t_mic, m):
        return t_m
    if not region:
        return None
    s_m, w_m = _in_plane(tr, region, t_m)
    t_off = heard_landing(tr, s_m, w_m, max(t_lo, t_m - MAX_HOP_S), t_m)
    return t_off if t_off >= 0.0 else None


def _heard_points(tr, out, used, cands: list, ci: int, t_flew: float) -> None:
    """Heard impacts of hops too small for the frames (``KIND_HOP`` points inside the contact
    epoch ci): the first of ``cands``, its run of heard impacts (``liftoff.heard_run``: each
    within ``MAX_HOP_S`` of the one before) when the evidence was that run (t_flew is its
    time), else the later ones within the remaining bounce times of the hop that began at
    the lift-off t_flew (1.5 alpha / (1 - alpha) times its duration, as
    ``hops._small_hops``)."""
    p, mic = tr.p, tr.t_mic
    t0 = float(mic[cands[0]])
    run = t_flew >= t0
    limit = t0 + 1.5 * still_blade_ratio(p.restitution) * (t0 - t_flew) + 0.01  # not SETTLE_RATIO_MIN's floor
    t_prev = t0
    for j in cands:
        tj = float(mic[j])
        if (run and tj - t_prev > MAX_HOP_S) or (not run and tj > limit):
            break
        used[j] = True
        out.points.append(Event(tj, p.mic_sigma_s, KIND_HOP, j, ci, ci))
        t_prev = tj


__all__ = ["split_kicks", "still_blade_ratio"]
