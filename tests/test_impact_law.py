"""The impact law in the joint fits (``pipeline.reestimate.chains``), against the simulator's truth.

A flight of a few frames after an impact (a low hop of a catch probe) has a velocity its
frames barely determine (about 11 mm of noise per triangulated frame); the law ties it to
the arc before the impact (SCIENCE.md "Ball flight and impacts": the normal velocity
relative to the blade reversed and scaled by the restitution, the tangential part kept).
The cases are of development seed 2424 (session 14): catch probes whose velocity 2-100 ms
after an impact was 0.10-0.15 m/s off before the law, and one (catch 38) where a first
version of the law, trusted with the time as well, moved an unheard impact 12 ms late.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import test_reestimate as TR
import test_support as S
from pipeline import reestimate as rx
from pipeline.params import with_probe
from pipeline.reestimate.chains import _law_residual
from pipeline.segments import IMPACT_BOUNCE

SEED = 2424
VEL = ["vx_mps", "vy_mps", "vz_mps"]


@functools.lru_cache(maxsize=None)
def _episode(kind: str, e: int):
    ep = TR.simulate(e, with_probe(S.BLOBS, kind), seed=SEED)
    return ep, rx.reestimate_episode(**TR.estimate_inputs(ep, use_blobs=True))


def _after(ep, est, t_true: float, lo: float = 0.002, hi: float = 0.1):
    """Velocity errors [m/s] on the benchmark's samples (observer valid, state supported)
    lo..hi s after the true impact at t_true and before the next true event."""
    idx, ok = TR.same_samples(ep, est)
    t = ep.truth["t_s"][idx]
    later = ep.truth_impacts["t_s"][ep.truth_impacts["t_s"] > t_true + 1e-9]
    t_next = later[0] if len(later) else np.inf
    m = ok & (t - t_true >= lo) & (t - t_true < hi) & (t < t_next)
    v = est.states[VEL].to_numpy()[idx][m]
    return np.linalg.norm(v - ep.truth["vel_mps"][idx][m], axis=1)


def _true_impact(ep, t_approx: float) -> float:
    imp = ep.truth_impacts[ep.truth_impacts["kind"] == IMPACT_BOUNCE]
    k = int(np.argmin(np.abs(imp["t_s"] - t_approx)))
    assert abs(imp["t_s"][k] - t_approx) < 1e-3
    return float(imp["t_s"][k])


def test_the_law_holds_for_the_simulated_impacts():
    """The residual the joint fit drives to zero, evaluated with the TRUE velocities just
    before and after each true bounce of a catch probe, is at the level of the law's stated
    uncertainty (the blade's velocity from joints logged at 200 Hz and interpolated), and
    zero along the blade."""
    ep, _est = _episode("catch", 38)
    T, j = ep.truth, ep.joints
    tj = np.ascontiguousarray(j["t_s"], dtype=np.float64)
    q, qd = np.ascontiguousarray(j["q_rad"]), np.ascontiguousarray(j["qd_radps"])
    ti = ep.truth_impacts
    out, res = np.empty(3), []
    for k, ii in enumerate(ti):
        if ii["kind"] != IMPACT_BOUNCE:
            continue
        prev = ti["t_s"][k - 1] if k else -np.inf
        nxt = ti["t_s"][k + 1] if k + 1 < len(ti) else np.inf
        kb = np.flatnonzero((T["t_s"] < ii["t_s"]) & (T["t_s"] > prev))
        ka = np.flatnonzero((T["t_s"] > ii["t_s"]) & (T["t_s"] < nxt))
        if not len(kb) or not len(ka):
            continue
        theta = np.array([[*T["pos_m"][kb[-1]], *T["vel_mps"][kb[-1]]], [*T["pos_m"][ka[0]], *T["vel_mps"][ka[0]]]])
        t_ref = np.array([T["t_s"][kb[-1]], T["t_s"][ka[0]]])
        _law_residual(theta, t_ref, 0, 1, float(ii["t_s"]), 9.81, 0.02, 0.7, tj, q, qd, out)
        res.append(out.copy())
    res = np.array(res)
    assert len(res) >= 5
    assert np.sqrt(np.mean(res[:, 0] ** 2)) < 0.05
    assert np.max(np.abs(res[:, 1:])) < 1e-3


@pytest.mark.parametrize("e, t_impact, before", [(14, 3.9954, 0.153), (41, 5.9333, 0.154), (15, 0.7008, 0.112),
                                                 (13, 2.5038, 0.102)])
def test_a_short_flight_after_an_impact_takes_its_velocity_from_the_law(e, t_impact, before):
    """Catch probes of seed 2424 with two to four usable frames after an impact: the velocity
    2-100 ms after it (RMS on the benchmark's samples) within 0.05 m/s of the truth (before the
    law, ``before`` m/s, on main fcc0097; on main f1cb0cc 0.153, 0.04 (passes), 0.112, 0.073)."""
    ep, est = _episode("catch", e)
    err = _after(ep, est, _true_impact(ep, t_impact))
    assert len(err) >= 2
    assert float(np.sqrt(np.mean(err ** 2))) < 0.05


def test_the_law_does_not_time_an_unheard_impact():
    """Catch probe 38 of seed 2424, the impact at 2.5886 s (its microphone event rejected):
    the event stays within 3 ms of the truth and the velocity 2-100 ms after it within
    0.1 m/s (0.04 on main fcc0097, 0.59 on main f1cb0cc with session 13's rules; 0.85 with a
    first version of the law trusted with the time, 12 ms late)."""
    ep, est = _episode("catch", 38)
    t_true = _true_impact(ep, 2.5886)
    ev = est.impacts[~est.impacts["rejected"]]["t_ns"].to_numpy() * 1e-9
    assert float(np.min(np.abs(ev - t_true))) < 0.003
    err = _after(ep, est, t_true)
    assert len(err) >= 3
    assert float(np.sqrt(np.mean(err ** 2))) < 0.1
