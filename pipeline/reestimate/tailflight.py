"""The flight after an episode's last resolvable epoch (``pipeline.reestimate``).

The mirror of ``leadflight``: an episode that ends a few frames after an impact (a probe's
fixed duration) leaves a flight of one to five frames, too few for an epoch of its own.
Left alone, the last epoch's fit is carried through the blade to the end of the data (its
frames there are off the fit, so they are extrapolated rows), the impact is not found,
its microphone event is rejected, and the frames just after the impact, whose positions
still agree with the arc before it, carry that arc's velocity.

``tail_flight`` looks at the last flight epoch's fit run forwards: the impact is at a
microphone event heard while that fit is within ``mic_gate_m`` of the blade, after the
epoch's second-to-last used frame, or else where the fit meets the blade there. It is
taken only when some usable frame after it is off the fit (``gate_chi2``) and the frames
after it are not mostly on the blade (a landing into contact is left to the others). The
frames after the impact form a short flight whose first fit uses them and one knot, the
impact point of the arc before; the joint fit (``chains.solve_chains``) ties the two and
gives the short flight the velocity the impact law, run forwards from the arc before,
says it has (``chains._law_prior``).
"""

from __future__ import annotations

import numpy as np

from .flights import ballistic
from .hops import fit_with_knots
from .params import EPOCH_FLIGHT, KIND_IMPACT
from .records import Event, Fit, WorkEpoch
from .segmentation import MIN_EVENT_SIGMA_S, root_sigma

KNOT_SIGMA_M = 0.005  # the impact point of the arc before, as a pseudo-measurement of the tail's fit


def tail_flight(tr, epochs: list, bnds: list, spans: list, used: np.ndarray):
    """Epochs, boundaries and spans with the short last flight appended when the last epoch
    is a flight that must have hit the blade before the episode's last usable frame (in
    place for ``used``). Unchanged otherwise."""
    if not epochs or epochs[-1].kind != EPOCH_FLIGHT or not epochs[-1].ok or not len(tr.V):
        return epochs, bnds, spans
    t, p, last = tr.t, tr.p, epochs[-1]
    own = [int(k) for k in last.members]
    w = np.asarray(last.weights if last.weights is not None else np.ones(len(own)), dtype=np.float64)
    good = sorted(k for k, wk in zip(own, w) if wk >= 0.5)
    if len(good) < 3:
        return epochs, bnds, spans
    fit = tr.fit(good, robust=True)
    if not fit.ok:
        return epochs, bnds, spans
    t_lo, t_end = float(t[good[-2]]), float(t[tr.V[-1]])
    root = tr.root(fit, t_lo, t_end, 1)
    mic = tr.t_mic
    cands = []
    for j in np.flatnonzero((mic > t_lo) & (mic < t_end) & ~used):
        gp, inside = tr.fitted_gap(fit, float(mic[j]))
        if inside and abs(gp) < p.mic_gate_m:
            cands.append(int(j))
    im = -1
    if cands:
        im = min(cands, key=lambda j: abs(mic[j] - root)) if root >= 0.0 else cands[0]
        t_imp, sigma = float(mic[im]), p.mic_sigma_s
    elif root >= 0.0:
        t_imp, sigma = root, root_sigma(tr, fit, root)
    else:
        return epochs, bnds, spans
    tail = [int(k) for k in tr.V if t[k] > t_imp]
    if not tail or not any(tr.d2(fit, k) >= p.gate_chi2 for k in tail) or \
            float(np.mean(tr.on[np.asarray(tail)])) > p.max_on_blade_fraction:
        return epochs, bnds, spans
    p_imp, _v = ballistic(fit.theta, fit.t_ref, t_imp, tr.g)
    tfit, tw, ok = fit_with_knots(tr, tail, [(t_imp, p_imp, np.eye(3) / KNOT_SIGMA_M ** 2)])
    if not ok:
        return epochs, bnds, spans
    if im >= 0:
        used[im] = True
    rest = [k for k in own if t[k] <= t_imp]
    t_ref, theta, cov, wts, fine = tr.fit(rest, robust=True)
    if fine:
        last.members, last.fit, last.weights = rest, Fit(t_ref, theta, cov), wts
    n = len(epochs)
    new_b = Event(float(t_imp), max(float(sigma), MIN_EVENT_SIGMA_S), KIND_IMPACT, im, n - 1, n)
    end = min(float(t[tail[-1]]) + p.edge_extrapolate_s, float(t[-1]))
    new_spans = list(spans[:-1]) + [(spans[-1][0], float(t_imp)), (float(t_imp), end)]
    return list(epochs) + [WorkEpoch(EPOCH_FLIGHT, tail, fit=tfit, weights=tw, ok=True)], list(bnds) + [new_b], \
        new_spans


__all__ = ["tail_flight"]
