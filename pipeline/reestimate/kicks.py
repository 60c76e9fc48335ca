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
except at the episode's start, where fewer frames before the kick are the flight into it
(fitted with the kick's point on the blade as a knot, as ``leadflight`` does).
"""

from __future__ import annotations

from .contact import ContactSmoother
from .params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_CONTACT_BEGINS, KIND_IMPACT
from .records import Event, WorkEpoch


def split_kicks(tr, out, region: list, sm: ContactSmoother, a: float, b: float, used, ends_heard: bool,
                accept_hops, hop_arc, emit_hop, fit_with_knots) -> None:
    """Split the rest contact epoch [a, b] that ``out`` (a ``hops._Split``) ends with at the
    first kick (module docstring), in place for ``out`` and ``used``. ``accept_hops``,
    ``hop_arc``, ``emit_hop`` and ``fit_with_knots`` are ``hops._accept_hops``,
    ``hops._hop_arc``, the emission of one hop epoch and ``hops.fit_with_knots`` (passed in:
    hops imports this module)."""
    p, mic, t = tr.p, tr.t_mic, tr.t
    ci = len(out.epochs) - 1
    if ci < 0 or out.epochs[ci].kind != EPOCH_CONTACT:
        return
    after_points = max([pt.t_s for pt in out.points if pt.before in (-1, ci)] + [a])
    cands = [int(j) for j in range(len(mic)) if not used[j] and after_points < mic[j] < b]
    ends = cands + ([-1] if ends_heard else [])
    for k, m in enumerate(cands):
        t_m = float(mic[m])
        before = [j for j in region if t[j] < t_m]
        lead = [int(j) for j in tr.V if t[j] < t_m] if ci == 0 else []
        if len(before) < 3 and not lead:
            continue
        nxt = ends[k + 1] if k + 1 < len(ends) else None
        if nxt is None:
            return
        first = hop_arc(tr, sm, t_m, float(mic[nxt]) if nxt >= 0 else float(b))
        if not (first.ok and len(first.members) >= 2 and first.chi2_arc + p.hop_evidence_chi2 < first.chi2_blade):
            continue
        hop_t, hop_m, arcs, _rest = accept_hops(tr, sm, ends[k + 1:], t_m, b)
        closed = len(hop_m) > 1 and hop_m[-1] == -1
        rest = [j for j in region if t[j] >= hop_t[-1]]
        if not arcs or (not closed and len(rest) < 3):
            continue
        if len(before) >= 3:
            out.epochs[ci] = WorkEpoch(EPOCH_CONTACT, before, smoother=ContactSmoother(tr, before, a, t_m))
        else:
            # the episode's first frames, too few to rest on the blade: the flight into the kick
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


__all__ = ["split_kicks"]
