"""Evidence that a ball resting on the blade was in flight before or after a microphone
event that the frames cannot resolve (``pipeline.reestimate``, used by ``kicks``).

A hop of a few millimetres is within the frames' noise (about 12 mm per point from the
blobs), yet heard. Three kinds of evidence other than the frames say the ball flew:

* **Lift-off by the blade** (``liftoff_time``). A resting ball stays on the blade while the
  blade pushes it, n . (x'' + g z) >= 0 for the blade point x under the ball (the normal
  specific force; SCIENCE.md: resting contact lasts "until the paddle accelerates it
  off"). The measured joints give x'' (central differences of the blade point at the
  ball's in-plane position, every ``LIFTOFF_STEP_S``): where it falls below
  ``-liftoff_margin_mps2`` the blade left the ball. From there the ball flies with the
  blade point's velocity at the lift-off (``landing_time``: the root of that arc with the
  measured blade); a heard impact near that landing (within ``mic_match_s`` plus a
  quarter of the predicted flight time, for the error of the lift-off state) is its
  landing.
* **A bounce** (``bounced_in``). A resting ball leaves the blade only when the blade pulls
  away from it, and then with the blade point's velocity. An arc that leaves the blade
  faster than that (relative normal velocity above ``LEAVE_MARGIN_MPS`` plus
  ``LEAVE_SIGMAS`` of its sigma) with no lift-off before it came in flying and bounced
  (the impact law: v_n after = -restitution v_n before): the frames before it were a
  flight, however near the blade their noise puts them (a falling ball's blob points
  have depth errors of a few cm).
* **A run of heard impacts** (``heard_run``): an impact followed by at least two more
  within ``MAX_HOP_S`` of each other is a ball bouncing, not a false alarm (at the
  microphone's false-alarm rate, 0.1-0.5 per second, two within 0.3 s of an event are
  rare).
"""

from __future__ import annotations

import numpy as np

from .blade import frame_at, gap_along
from .flights import ballistic, state_cov
from .records import Fit

LIFTOFF_STEP_S = 0.001
MAX_HOP_S = 0.3   # the longest hop counted as one of a run of bounces (a 11 cm hop)
LEAVE_MARGIN_MPS = 0.2
LEAVE_SIGMAS = 3.0


def _point(tr, s_m: float, w_m: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    a, lat, n, _om = frame_at(tr.tj, tr.q, tr.qd, t)
    return s_m * a + w_m * lat + tr.r * n, n


def liftoff_time(tr, s_m: float, w_m: float, t0: float, t1: float) -> float:
    """The first time [s] in (t0, t1) at which the blade point at in-plane coordinates
    (s_m, w_m) [m] accelerates away from a ball resting on it (normal specific force below
    ``-liftoff_margin_mps2``), -1.0 when it never does."""
    h = LIFTOFF_STEP_S
    gz = np.array([0.0, 0.0, tr.g])
    margin = tr.p.liftoff_margin_mps2
    for t in np.arange(t0 + h, t1, h):
        x0, n = _point(tr, s_m, w_m, float(t))
        xp, _ = _point(tr, s_m, w_m, float(t) + h)
        xm, _ = _point(tr, s_m, w_m, float(t) - h)
        if float(n @ ((xp - 2.0 * x0 + xm) / (h * h) + gz)) < -margin:
            return float(t)
    return -1.0


def landing_time(tr, s_m: float, w_m: float, t_off: float) -> float:
    """Time [s] at which a ball leaving the blade at t_off [s] from in-plane coordinates
    (s_m, w_m) [m] with the blade point's velocity lands on the blade again (within
    ``MAX_HOP_S``), -1.0 when it does not."""
    x, _n = _point(tr, s_m, w_m, t_off)
    _a, _lat, _n2, om = frame_at(tr.tj, tr.q, tr.qd, t_off)
    arc = Fit(t_off, np.concatenate([x, np.cross(om, x)]), np.zeros((6, 6)))
    return tr.root(arc, t_off + LIFTOFF_STEP_S, t_off + MAX_HOP_S, 1)


def heard_landing(tr, s_m: float, w_m: float, t0: float, t_m: float) -> float:
    """The lift-off time [s] in (t0, t_m) (``liftoff_time``) whose predicted landing
    (``landing_time``) is within ``mic_match_s`` plus a quarter of the predicted flight of
    the heard impact at t_m [s]; -1.0 when there is none."""
    t_off = liftoff_time(tr, s_m, w_m, t0, t_m)
    while t_off >= 0.0:
        land = landing_time(tr, s_m, w_m, t_off)
        if land >= 0.0 and abs(land - t_m) <= tr.p.mic_match_s + 0.25 * (land - t_off):
            return t_off
        t_off = liftoff_time(tr, s_m, w_m, max(land, t_off + LIFTOFF_STEP_S), t_m) if land >= 0.0 else -1.0
    return -1.0


def bounced_in(tr, fit, t_ev: float, t_lo: float) -> bool:
    """The arc ``fit`` leaves the blade at t_ev [s] with a normal velocity relative to the
    blade above ``LEAVE_MARGIN_MPS`` plus ``LEAVE_SIGMAS`` of its sigma, and the blade
    never accelerated away from a ball resting under that point in (t_lo, t_ev)
    (``liftoff_time``): the ball came in flying (module docstring)."""
    p_imp, v = ballistic(fit.theta, fit.t_ref, t_ev, tr.g)
    _a, _lat, n, om = frame_at(tr.tj, tr.q, tr.qd, t_ev)
    vn = float((v - np.cross(om, p_imp - tr.r * n)) @ n)
    sig = float(np.sqrt(np.sum(n * n * state_cov(fit.cov, fit.t_ref, t_ev)[3:])))
    if vn <= LEAVE_MARGIN_MPS + LEAVE_SIGMAS * sig:
        return False
    _gap, s_m, w_m = gap_along(fit.theta, fit.t_ref, t_ev, tr.g, tr.r, tr.tj, tr.q, tr.qd)
    return liftoff_time(tr, s_m, w_m, t_lo, t_ev) < 0.0


def heard_run(mic: np.ndarray, j: int) -> bool:
    """Microphone event j (of the sorted times ``mic``) is followed by at least two more
    events, each within ``MAX_HOP_S`` of the one before. Events already matched to impacts
    of the track count too: they were heard all the same, and a matched one is, if anything,
    the surer impact (catch probe 34 of seed 8282: heard at 9.8, 101.6 and 120.5 ms, the last
    the impact that ends the first contact epoch; skipping it left no run, the first impact
    rejected)."""
    t_prev, n = float(mic[j]), 0
    for k in range(j + 1, len(mic)):
        if float(mic[k]) - t_prev > MAX_HOP_S:
            break
        t_prev, n = float(mic[k]), n + 1
        if n >= 2:
            return True
    return False


__all__ = ["LEAVE_MARGIN_MPS", "LEAVE_SIGMAS", "LIFTOFF_STEP_S", "MAX_HOP_S", "bounced_in", "heard_landing", "heard_run",
           "landing_time", "liftoff_time"]
