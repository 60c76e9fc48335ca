"""The states next to an event (``pipeline.reestimate``): which side of it a frame lies on.

A frame a millisecond from an impact is on one side of it by less than the impact time's
uncertainty (the joint fit's sigma: about 1 ms with a 1 ms microphone), and its measured
position cannot tell the sides apart (the two arcs meet there). Giving it the state of
the nearer side's fit puts the whole velocity jump into the state whenever the side is
wrong. The minimum-variance state is the mean over the two sides, weighted by the
probability of each given the event time's posterior N(t_s, sigma_s):
p = Phi((t - t_s) / sigma_s) after, 1 - p before; its variance adds the spread between the
sides, p (1 - p) (x_after - x_before)^2. A row further than ``SIDE_WINDOW_SIGMAS`` sigmas
from every event keeps the state of its own epoch (p is then within 3e-5 of 0 or 1).
The row's epoch (and its support) stay those of the side it is assigned to.
"""

from __future__ import annotations

import math

import numpy as np

from .flights import ballistic, state_cov
from .params import EPOCH_FLIGHT

SIDE_WINDOW_SIGMAS = 4.0


def epoch_states(tr, e, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States (n, 6) and their variances (n, 6) of the working epoch ``e`` at the times tq [s]."""
    tq = np.asarray(tq, dtype=np.float64)
    if e.kind == EPOCH_FLIGHT:
        st = np.empty((len(tq), 6))
        var = np.empty((len(tq), 6))
        t_ref, theta, cov = e.fit
        for i, tk in enumerate(tq):
            st[i, :3], st[i, 3:] = ballistic(theta, t_ref, float(tk), tr.g)
            var[i] = state_cov(cov, t_ref, float(tk))
        return st, var
    return e.smoother.states(tq)


def blend_sides(tr, epochs, events, t: np.ndarray, ep_id: np.ndarray, st: np.ndarray, var: np.ndarray) -> None:
    """Replace (in place) the states ``st`` and variances ``var`` of the rows within
    ``SIDE_WINDOW_SIGMAS`` sigmas of an event between two epochs by the mean over the two
    sides (module docstring). Rows of other epochs (another event between) are left alone."""
    for ev in events:
        a, b = ev.before, ev.after
        if a < 0 or b < 0 or a == b or not (math.isfinite(ev.sigma_s) and ev.sigma_s > 0):
            continue
        rows = np.flatnonzero((np.abs(t - ev.t_s) < SIDE_WINDOW_SIGMAS * ev.sigma_s) & ((ep_id == a) | (ep_id == b)))
        if not len(rows):
            continue
        xa, va = epoch_states(tr, epochs[a], t[rows])
        xb, vb = epoch_states(tr, epochs[b], t[rows])
        good = np.all(np.isfinite(xa), axis=1) & np.all(np.isfinite(xb), axis=1)
        rows, xa, va, xb, vb = rows[good], xa[good], va[good], xb[good], vb[good]
        z = (t[rows] - ev.t_s) / ev.sigma_s
        p = np.array([0.5 * math.erfc(-float(zk) / math.sqrt(2.0)) for zk in z])[:, None]
        d = xb - xa
        st[rows] = (1.0 - p) * xa + p * xb
        var[rows] = (1.0 - p) * va + p * vb + p * (1.0 - p) * d * d


__all__ = ["SIDE_WINDOW_SIGMAS", "blend_sides", "epoch_states"]
