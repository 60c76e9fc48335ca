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


# -- the gate, the move rule and the law at a hop, on a synthetic chain ------------------------------------------
# A still blade (q fixed: the blade point under the ball does not move, u = 0), a ball falling onto it at 2 m/s
# normal speed (0.3 m/s along the blade) and leaving with restitution e_true, frames every 1/60 s with 4 mm of
# isotropic noise, one heard event near the true impact. ``_solve_chain`` runs with the episode's restitution
# given as 0.7 (no samples, sigma 0: the configured value alone) against the fit without the law
# (law_alpha_sigma 0), on copies of the same first fits.

_Q = np.array([0.2, -0.3, 0.1])
_T1 = 0.30      # the true impact [s]
_NOISE = 0.004  # per frame and axis [m]


def _chain(e_true: float, n_after: int, kind: int, seed: int = 3):
    """(track, epochs, events, spans, truth) of two flights meeting at one event of ``kind`` (heard, its
    microphone 0.3 ms late): the flight before with 17 frames, the flight after with ``n_after``."""
    import types

    from pipeline.reestimate.blade import frame_at
    from pipeline.reestimate.flights import fit_flight
    from pipeline.reestimate.params import EPOCH_FLIGHT
    from pipeline.reestimate.records import Event, Fit, WorkEpoch

    g, r = 9.81, 0.02
    tj = np.array([0.0, 2.0])
    q, qd = np.stack([_Q, _Q]), np.zeros((2, 3))
    a, lat, n, _w = frame_at(tj, q, qd, _T1)
    p1 = 0.6 * a + 0.02 * lat + r * n
    v_before = 0.3 * a - 2.0 * n
    v_after = v_before - (1.0 + e_true) * float(v_before @ n) * n
    t = np.concatenate([_T1 - (np.arange(17)[::-1] + 0.5) / 60.0, _T1 + (np.arange(n_after) + 0.5) / 60.0])
    side = t > _T1
    tau = t - _T1
    X = p1 + np.where(side[:, None], v_after, v_before) * tau[:, None]
    X[:, 2] -= 0.5 * g * tau * tau
    rng = np.random.default_rng(seed)
    X = X + rng.normal(0.0, _NOISE, X.shape)
    W = np.repeat((np.eye(3) / _NOISE ** 2)[None], len(t), axis=0)
    p = rx.EstimateConfig()
    tr = types.SimpleNamespace(t=t, X=X, W=W, V=np.arange(len(t)), g=g, r=r, tj=tj, q=q, qd=qd,
                               t_mic=np.array([_T1 + 0.0003]), p=p)
    epochs = []
    for idx in (np.flatnonzero(~side), np.flatnonzero(side)):
        t_ref = float(np.mean(t[idx]))
        theta, cov, ok = fit_flight(t, X, W, idx.astype(np.int64), np.ones(len(idx)), t_ref, g)
        epochs.append(WorkEpoch(EPOCH_FLIGHT, [int(k) for k in idx], Fit(t_ref, theta, cov), np.ones(len(idx)),
                                bool(ok)))
    bnds = [Event(_T1 + 0.0005, 0.001, kind, 0, 0, 1)]
    spans = [(0.0, _T1 + 0.0005), (_T1 + 0.0005, float(t[-1]))]
    return tr, epochs, bnds, spans, (v_before, v_after)


def _solve(e_true: float, n_after: int, kind: int, **params):
    """The chain of ``_chain`` solved (``chains._solve_chain``) with EstimateConfig fields ``params``;
    returns (epochs, events, truth)."""
    import copy
    import dataclasses

    from pipeline.reestimate import chains
    from pipeline.reestimate.restitution import Restitution

    tr, epochs, bnds, spans, truth = _chain(e_true, n_after, kind)
    tr.p = dataclasses.replace(tr.p, **params)
    epochs, bnds = copy.deepcopy(epochs), copy.deepcopy(bnds)
    chains._solve_chain(tr, epochs, bnds, spans, 0, 1, Restitution(0.7, 0.0, 0.7, 0.1, np.zeros((0, 4)), 0))
    return epochs, bnds, truth


def _same(x, y) -> bool:
    return all(np.array_equal(a.fit.theta, b.fit.theta) and np.array_equal(a.fit.cov, b.fit.cov)
               for a, b in zip(x[0], y[0])) and x[1][0].t_s == y[1][0].t_s


def test_the_gate_leaves_the_law_out_where_the_free_fit_contradicts_it():
    """Two well-measured flights (17 frames each side) whose impact had restitution 0.35 against the law's
    0.7: the free fit's law chi^2 is far above gate_chi2, so the law is left out and the result is the free
    fit's, bit for bit. With the true restitution 0.7 the same chain passes the gate and the law changes
    the fit (and brings the normal velocity after the impact closer to what the law says)."""
    from pipeline.reestimate.params import KIND_IMPACT

    bad = _solve(0.35, 17, KIND_IMPACT)
    assert _same(bad, _solve(0.35, 17, KIND_IMPACT, law_alpha_sigma=0.0))
    good, free = _solve(0.7, 17, KIND_IMPACT), _solve(0.7, 17, KIND_IMPACT, law_alpha_sigma=0.0)
    assert not _same(good, free)


def test_the_move_rule_drops_the_law_at_an_event_it_moves():
    """The law passes the gate on the true chain (above) but moves the event's time a little; with
    law_move_sigmas tiny every move is too far, the law is dropped again and the result is the free fit's
    bit for bit; with law_move_sigmas 0 (never) the law stays."""
    from pipeline.reestimate.params import KIND_IMPACT

    free = _solve(0.7, 17, KIND_IMPACT, law_alpha_sigma=0.0)
    assert _same(_solve(0.7, 17, KIND_IMPACT, law_move_sigmas=1e-9), free)
    kept = _solve(0.7, 17, KIND_IMPACT, law_move_sigmas=0.0)
    assert not _same(kept, free)
    assert abs(kept[1][0].t_s - free[1][0].t_s) > 0.0


def test_the_law_ties_a_short_flight_after_a_hop():
    """The event is a hop landing (KIND_HOP) and the flight after it, the episode's last, has three frames
    (50 ms): no short-end-flight prior (``_law_prior`` is for impacts), so the general law at the hop gives
    it its velocity from the 17 frames before: within 0.05 m/s of the truth, and less than half the error
    of the fit without the law."""
    from pipeline.reestimate.params import KIND_HOP

    law = _solve(0.7, 3, KIND_HOP)
    free = _solve(0.7, 3, KIND_HOP, law_alpha_sigma=0.0)
    from pipeline.reestimate.flights import ballistic

    v_after = law[2][1]
    err_law = float(np.linalg.norm(ballistic(law[0][1].fit.theta, law[0][1].fit.t_ref, _T1, 9.81)[1] - v_after))
    err_free = float(np.linalg.norm(ballistic(free[0][1].fit.theta, free[0][1].fit.t_ref, _T1, 9.81)[1] - v_after))
    assert err_law < 0.05, (err_law, err_free)
    assert err_law < 0.5 * err_free, (err_law, err_free)
