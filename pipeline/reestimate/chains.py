"""Step 5, joint fits (``pipeline.reestimate``): every run of consecutive flights fitted
together with the times of the events between and around them (Gauss-Newton over the fits
and the times)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..linalg import spd_inv
from .blade import frame_at
from .flights import d2_point
from .params import EPOCH_FLIGHT, KIND_BREAK, KIND_HOP, KIND_IMPACT
from .records import Fit
from .restitution import Restitution
from .track import Track

LAW_RESTITUTION_SIGMA = 0.05  # the restitution's impact-to-impact uncertainty in _law_prior (plus the estimate's)
LAW_FLOOR_MPS = 0.05          # and what the law leaves out (spin, friction), in every direction [m/s]


def solve_chains(tr: Track, epochs, bnds, spans, rest: Restitution | None):
    """Joint fits (``_chain_solve``) of each run of consecutive flights with the events
    between and around them; updates the fits, the event times and their sigmas in place.
    The impact law uses the episode's estimated restitution ``rest`` (``restitution``): its
    value, and its sigma added in quadrature to the law's own restitution uncertainty;
    ``rest`` None: no impact law at all (neither the prior of short end flights nor the law
    between flights: the fits the restitution is estimated from).

    Every event but a break (an unexplained velocity change off the blade) puts the ball
    on the blade at its time; consecutive flights meet at their event; a matched
    microphone event pins its time within ``mic_sigma_s``. The frames are those of each
    flight's span (hops also get their in-plane knots from the contact smoother);
    Tukey reweighting of the frames, three rounds. A short flight into the episode's
    first impact or out of its last also gets the impact law's velocity (``_law_prior``)."""
    i = 0
    ne = len(epochs)
    while i < ne:
        if epochs[i].kind != EPOCH_FLIGHT:
            i += 1
            continue
        j = i
        while j + 1 < ne and epochs[j + 1].kind == EPOCH_FLIGHT:
            j += 1
        _solve_chain(tr, epochs, bnds, spans, i, j, rest)
        i = j + 1


def _chain_points(tr: Track, epochs, spans, chain: list):
    """The points of the flights ``chain`` (epoch indices): the usable frames of each
    flight's span (a hop keeps its members) and the knots of a hop, fixed (never
    down-weighted). Returns (t (N,), X (N, 3), W (N, 3, 3), flight in the chain (N,),
    fixed (N,)); N may be 0. Updates the flights' members to their span's frames."""
    t = tr.t
    ne = len(epochs)
    pts_t, pts_X, pts_W, pts_e, pts_fixed = [], [], [], [], []
    for ci, e_i in enumerate(chain):
        e = epochs[e_i]
        a, b = spans[e_i]
        last = e_i == ne - 1
        mem = [int(k) for k in tr.V if a <= t[k] < b or (last and t[k] == b)] if not e.hop else list(e.members)
        if not e.hop and len(mem) >= 2:
            e.members = mem
        for k in e.members:
            pts_t.append(t[k])
            pts_X.append(tr.X[k])
            pts_W.append(tr.W[k])
            pts_e.append(ci)
            pts_fixed.append(False)
        for kt, kp, kw in e.knots:
            pts_t.append(kt)
            pts_X.append(kp)
            pts_W.append(kw)
            pts_e.append(ci)
            pts_fixed.append(True)
    return (np.array(pts_t, dtype=np.float64), np.array(pts_X, dtype=np.float64).reshape(-1, 3),
            np.array(pts_W, dtype=np.float64).reshape(-1, 3, 3), np.array(pts_e, dtype=np.int64),
            np.array(pts_fixed, dtype=bool))


def _law_prior(tr: Track, epochs, bnds, e_i: int, rest: Restitution):
    """The impact law's word on the velocity of flight ``e_i`` when it is a short flight at
    an end of the episode (fewer than ``min_flight_frames`` frames, not a hop: the flight
    into the first impact, ``leadflight``, ``kicks``, or out of the last, ``tailflight``),
    whose one to five frames would otherwise decide its velocity alone (one frame 2-3 ms
    before an impact makes a free fit exactly determined, the frame's depth noise of
    several cm a velocity error of m/s): the neighbour flight's velocity there, its normal part relative to
    the blade (SCIENCE.md "Ball flight and impacts": v+.n - u.n = -alpha (v-.n - u.n), the
    tangential part unchanged) turned into the other side's, alpha the episode's estimate
    ``rest``; as (t, v (3,), information
    (3, 3)): the neighbour's velocity covariance carried through the law, the
    restitution's uncertainty (``LAW_RESTITUTION_SIGMA`` and the estimate's sigma in
    quadrature) along the normal and the floor
    ``LAW_FLOOR_MPS``. None when the neighbour is not a flight its own frames resolve
    (fewer than ``min_flight_frames`` frames: palm probe 89 of seed 3131, whose short
    first flight ends 0.3 ms before the next event, so that its neighbour is a hop without
    frames) across an impact, and when the neighbour's normal speed relative to the blade
    has the wrong sign for its side (the flight after not leaving the blade, the flight
    before not approaching it: no impact the law describes).

    Approximations (review14a 6): the neighbour's fit before the joint fit enters as a
    fixed pseudo-measurement while the neighbour's own frames are in the same joint fit
    (its information counted twice, the correlation ignored); the Jacobian I - c n n^T
    leaves out how u depends on the ball's position and the event's time; the prior's
    time is the event's before the joint fit retimes it (only gravity enters the velocity:
    about 1 cm/s per ms)."""
    e, ne = epochs[e_i], len(epochs)
    if e.kind != EPOCH_FLIGHT or e.hop or len(e.members) >= tr.p.min_flight_frames or ne < 2:
        return None
    if e_i == 0:
        side, k = -1, 1
    elif e_i == ne - 1:
        side, k = 1, ne - 2
    else:
        return None
    b = next((b for b in bnds if {b.before, b.after} == {e_i, k}), None)
    nb = epochs[k]
    if b is None or b.kind != KIND_IMPACT or nb.kind != EPOCH_FLIGHT or nb.fit is None or not nb.ok \
            or len(nb.members) < tr.p.min_flight_frames:
        return None
    t = float(b.t_s)
    f = nb.fit
    tau = t - f.t_ref
    th = np.asarray(f.theta, dtype=np.float64)
    p_n = th[:3] + th[3:] * tau
    p_n[2] -= 0.5 * tr.g * tau * tau
    v_n = th[3:].copy()
    v_n[2] -= tr.g * tau
    _a, _lat, n, om = frame_at(tr.tj, tr.q, tr.qd, t)
    u = np.cross(om, p_n - tr.r * n)
    vn = float((v_n - u) @ n)
    if vn * side >= 0.0:  # after: leaving the blade (vn > 0); before: approaching it (vn < 0)
        return None
    alpha = rest.value
    sig_alpha = math.hypot(LAW_RESTITUTION_SIGMA, rest.sigma)
    if side < 0:        # the neighbour is the flight after: the law backwards
        c, dv_da = 1.0 + 1.0 / alpha, vn / alpha ** 2
    else:               # the flight before: forwards
        c, dv_da = 1.0 + alpha, -vn
    v = v_n - c * vn * n
    J = np.eye(3) - c * np.outer(n, n)
    cov = J @ np.asarray(f.cov, dtype=np.float64)[3:, 3:] @ J.T
    cov += (dv_da * sig_alpha) ** 2 * np.outer(n, n) + LAW_FLOOR_MPS ** 2 * np.eye(3)
    return t, v, np.linalg.inv(cov)


def _chain_events(tr: Track, bnds, ev: list, i: int, j: int):
    """The events ``ev`` (indices into bnds) of the chain of flights i..j as arrays: time,
    the flight before and after (in the chain, -1 outside it), the microphone time (NaN
    when none) and its sigma, and whether the ball is on the blade (not a break)."""
    evs = [bnds[k] for k in ev]
    bt = np.array([b.t_s for b in evs], dtype=np.float64)
    bl = np.array([b.before - i if i <= b.before <= j else -1 for b in evs], dtype=np.int64)
    br = np.array([b.after - i if i <= b.after <= j else -1 for b in evs], dtype=np.int64)
    bmic = np.array([tr.t_mic[b.mic] if b.mic >= 0 else np.nan for b in evs], dtype=np.float64)
    bsm = np.full(len(ev), tr.p.mic_sigma_s)
    bblade = np.array([b.kind != KIND_BREAK for b in evs], dtype=np.bool_)
    return bt, bl, br, bmic, bsm, bblade


def _law_candidates(bnds, ev: list, bl: np.ndarray, br: np.ndarray) -> np.ndarray:
    """Which events ``ev`` of a chain the impact law may tie (``_add_law_rows``): an impact or
    a hop landing between two flights of the chain (not a break, not a contact's begin or
    end)."""
    return np.array([bnds[k].kind in (KIND_IMPACT, KIND_HOP) and bl[q] >= 0 and br[q] >= 0 for q, k in enumerate(ev)],
                    dtype=np.bool_)


def _robust_rounds(tr: Track, T, Xp, Wp, pe, fixed, t_ref, theta0, bt, bl, br, bmic, bsm, bblade, blaw, priors,
                   law):
    """Three rounds of ``_chain_solve`` with Tukey reweighting of the (not fixed) points,
    the impact law with law = (restitution, its sigma); returns its result and the points'
    weights (theta, covs, bt, bsig, ok, pw), or None."""
    p = tr.p
    pw = np.ones(len(T))
    res = None
    for _round in range(3):
        res = _chain_solve(T, Xp, Wp, pe, pw, t_ref, theta0, bt, bl, br, bmic, bsm, bblade, blaw, tr.g, tr.r,
                           tr.tj, tr.q, tr.qd, p.knot_sigma_m, p.knot_sigma_m, 0.02, 12, law[0], law[1],
                           p.law_floor_mps, *priors)
        if not res[4]:
            break
        th_all = res[0]
        for k in range(len(T)):
            if fixed[k]:
                continue
            d = math.sqrt(d2_point(th_all[pe[k]], t_ref[pe[k]], T[k], Xp[k], Wp[k], tr.g) / 3.0)
            u = d / p.tukey_c
            pw[k] = (1.0 - u * u) ** 2 if u < 1.0 else 0.0
    return None if res is None else (*res, pw)


def _solve_chain(tr: Track, epochs, bnds, spans, i: int, j: int, rest: Restitution | None) -> None:
    """The joint fit of the flights i..j (consecutive) and the events around them.

    First without the impact law (``_robust_rounds``); then again with the law at every
    impact or hop between two flights of the chain (``_law_candidates``; not next to a
    short end flight, which has ``_law_prior``) whose free fit does not contradict it
    (``_law_chi2`` below ``gate_chi2``), dropping it again where it moves the event's
    time by more than ``law_move_sigmas`` sigmas of the free fit (a time the law found
    alone, e.g. from the blade's acceleration, is not trusted); never at an event without
    a microphone event (catch probe 28 of seed 1010: an unheard hop landing the law's time
    derivative alone moved 7.3 ms late; catch 38 of 2424, 12 ms). Palm and short hops: a
    flight of one to three frames after an impact has a velocity its frames barely
    determine (11 mm frame noise), the law gives it from the arc before. The law's
    restitution is the episode's estimate ``rest``, its uncertainty ``law_alpha_sigma``
    and the estimate's sigma in quadrature (in the gate too)."""
    p = tr.p
    ne = len(epochs)
    chain = list(range(i, j + 1))
    ev = []  # indices into bnds
    if i > 0:
        ev.append(i - 1)
    ev += list(range(i, j))
    if j < ne - 1:
        ev.append(j)
    T, Xp, Wp, pe, fixed = _chain_points(tr, epochs, spans, chain)
    if not len(T):
        return
    t_ref = np.array([epochs[e_i].fit.t_ref for e_i in chain], dtype=np.float64)
    theta0 = np.array([epochs[e_i].fit.theta for e_i in chain], dtype=np.float64).reshape(-1, 6)
    bt, bl, br, bmic, bsm, bblade = _chain_events(tr, bnds, ev, i, j)
    laws = [(ci, _law_prior(tr, epochs, bnds, e_i, rest)) for ci, e_i in enumerate(chain)
            if e_i in (0, ne - 1) and rest is not None]
    laws = [(ci, lp) for ci, lp in laws if lp is not None]
    lp_e = np.array([ci for ci, _lp in laws], dtype=np.int64)
    priors = (lp_e, np.array([lp[0] for _ci, lp in laws], dtype=np.float64),
              np.array([lp[1] for _ci, lp in laws], dtype=np.float64).reshape(-1, 3),
              np.array([lp[2] for _ci, lp in laws], dtype=np.float64).reshape(-1, 3, 3))
    cand = _law_candidates(bnds, ev, bl, br) if p.law_alpha_sigma > 0.0 and rest is not None \
        else np.zeros(len(ev), dtype=np.bool_)
    # a flight with the prior above (a short end flight) has the law from it already
    cand &= ~(np.isin(bl, lp_e) | np.isin(br, lp_e))
    # not at an event without a microphone event: the law's time derivative would time it alone
    cand &= np.isfinite(bmic)
    blaw = np.zeros(len(ev), dtype=np.bool_)
    law = (rest.value, math.hypot(p.law_alpha_sigma, rest.sigma)) if rest is not None else (p.restitution, 0.0)
    res = _robust_rounds(tr, T, Xp, Wp, pe, fixed, t_ref, theta0, bt, bl, br, bmic, bsm, bblade, blaw, priors, law)
    if res is not None and res[4] and cand.any():
        # the impact law ties the flights at each impact the free joint fit does not contradict
        theta_f, covs_f, bt_f = res[0], res[1], res[2]
        for q_ in np.flatnonzero(cand):
            blaw[q_] = _law_chi2(theta_f, covs_f, t_ref, bt_f[q_], bl[q_], br[q_], tr.g, tr.r, law[0], law[1],
                                 p.law_floor_mps, tr.tj, tr.q, tr.qd) < p.gate_chi2
        if blaw.any():
            res_l = _robust_rounds(tr, T, Xp, Wp, pe, fixed, t_ref, theta0, bt, bl, br, bmic, bsm, bblade, blaw, priors,
                                   law)
            if res_l is not None and res_l[4] and p.law_move_sigmas > 0:
                # an event the law moves beyond law_move_sigmas of the free fit's sigma: the law is not for it
                moved = blaw & (np.abs(res_l[2] - bt_f) > p.law_move_sigmas * np.maximum(res[3], 1e-4))
                if moved.any():
                    blaw &= ~moved
                    res_l = _robust_rounds(tr, T, Xp, Wp, pe, fixed, t_ref, theta0, bt, bl, br, bmic, bsm, bblade,
                                           blaw, priors, law) if blaw.any() else None
            if res_l is not None and res_l[4]:
                res = res_l
    if res is not None and res[4]:
        pw = res[5]
        theta, covs, bt_new, bsig, _ok = res[:5]
        for ci, e_i in enumerate(chain):
            e = epochs[e_i]
            e.fit = Fit(float(t_ref[ci]), theta[ci].copy(), covs[ci].copy())
            sel = (pe == ci) & ~fixed
            e.weights = pw[sel].copy()
        for q_, k in enumerate(ev):
            bnds[k].t_s = float(bt_new[q_])
            bnds[k].sigma_s = float(max(bsig[q_], 1e-5))


@njit(cache=True)
def _vel_at(theta, t_ref, e, tt, g, out):
    """Velocity (3,) of flight e of a chain at time tt [s] into out."""
    out[0] = theta[e, 3]
    out[1] = theta[e, 4]
    out[2] = theta[e, 5] - g * (tt - t_ref[e])


@njit(cache=True)
def _add_row(H, gv, idx, coef, rhs, w):
    """Add the weighted scalar residual row coef . x[idx] = rhs to the normal equations."""
    for u in range(idx.shape[0]):
        gv[idx[u]] += w * coef[u] * rhs
        for v in range(idx.shape[0]):
            H[idx[u], idx[v]] += w * coef[u] * coef[v]


@njit(cache=True)
def _add_flight_rows(H, gv, theta0, t, X, W, pe, pw, t_ref, g):
    """The normal equations of ``_chain_solve``: each flight's weak prior on theta0, and
    the rows of its points (weighted by W and pw)."""
    m = t_ref.shape[0]
    y = np.empty(3)
    for e in range(m):
        for a in range(6):
            wp = 1.0 if a < 3 else 0.01
            H[6 * e + a, 6 * e + a] += wp
            gv[6 * e + a] += wp * theta0[e, a]
    for k in range(t.shape[0]):
        e = pe[k]
        w = pw[k]
        if w <= 0.0 or e < 0:
            continue
        tau = t[k] - t_ref[e]
        y[0] = X[k, 0]
        y[1] = X[k, 1]
        y[2] = X[k, 2] + 0.5 * g * tau * tau
        o = 6 * e
        for a in range(3):
            wy = 0.0
            for c in range(3):
                wy += w * W[k, a, c] * y[c]
            gv[o + a] += wy
            gv[o + a + 3] += tau * wy
            for c in range(3):
                wac = w * W[k, a, c]
                H[o + a, o + c] += wac
                H[o + a, o + c + 3] += tau * wac
                H[o + a + 3, o + c] += tau * wac
                H[o + a + 3, o + c + 3] += tau * tau * wac


@njit(cache=True)
def _add_prior_rows(H, gv, lp_e, lp_t, lp_v, lp_W, t_ref, g):
    """The normal equations of ``_chain_solve``: the impact law's velocity lp_v[k] (3,) at
    time lp_t[k] of flight lp_e[k], with information lp_W[k] (linear in theta)."""
    y = np.empty(3)
    for k in range(lp_e.shape[0]):
        e = lp_e[k]
        o = 6 * e + 3
        y[0] = lp_v[k, 0]
        y[1] = lp_v[k, 1]
        y[2] = lp_v[k, 2] + g * (lp_t[k] - t_ref[e])
        for a in range(3):
            for c in range(3):
                H[o + a, o + c] += lp_W[k, a, c]
                gv[o + a] += lp_W[k, a, c] * y[c]


@njit(cache=True)
def _add_event_rows(H, gv, theta, t_ref, bt, bt0, bl, br, bmic, bsig_mic, bblade, g, r, tj, q, qd, sig_cont,
                    sig_blade, sig_dt0):
    """The normal equations of ``_chain_solve``: the rows of each event (its prior time,
    the microphone, continuity of the flights on both sides, the ball on the blade),
    linearised at the current iterate theta, bt."""
    m = t_ref.shape[0]
    vl = np.empty(3)
    vr = np.empty(3)
    pc = np.empty(3)
    idx5 = np.zeros(5, dtype=np.int64)
    coef5 = np.zeros(5)
    idx7 = np.zeros(7, dtype=np.int64)
    coef7 = np.zeros(7)
    for j in range(bt.shape[0]):
        col = 6 * m + j
        H[col, col] += 1.0 / (sig_dt0 * sig_dt0)
        gv[col] += (bt0[j] - bt[j]) / (sig_dt0 * sig_dt0)
        if math.isfinite(bmic[j]):
            wm = 1.0 / (bsig_mic[j] * bsig_mic[j])
            H[col, col] += wm
            gv[col] += wm * (bmic[j] - bt[j])
        el, er = bl[j], br[j]
        if el >= 0 and er >= 0:
            tl = bt[j] - t_ref[el]
            tr_ = bt[j] - t_ref[er]
            _vel_at(theta, t_ref, el, bt[j], g, vl)
            _vel_at(theta, t_ref, er, bt[j], g, vr)
            wc = 1.0 / (sig_cont * sig_cont)
            for a in range(3):
                # p_l(bt + d) - p_r(bt + d) = 0, linearised in d
                idx5[0], idx5[1], idx5[2], idx5[3], idx5[4] = 6 * el + a, 6 * el + a + 3, 6 * er + a, \
                    6 * er + a + 3, col
                coef5[0], coef5[1], coef5[2], coef5[3], coef5[4] = 1.0, tl, -1.0, -tr_, vl[a] - vr[a]
                rhs = 0.5 * g * (tl * tl - tr_ * tr_) if a == 2 else 0.0
                # the d column multiplies the previous iterate's velocities: keep the
                # linearisation point consistent (d is the step from bt)
                _add_row(H, gv, idx5, coef5, rhs, wc)
        if bblade[j]:
            _a, _l, nrm, om = frame_at(tj, q, qd, bt[j])
            wb = 1.0 / (sig_blade * sig_blade)
            for s in range(2):
                e = el if s == 0 else er
                if e < 0:
                    continue
                te = bt[j] - t_ref[e]
                for a in range(3):
                    pc[a] = theta[e, a] + theta[e, a + 3] * te
                pc[2] -= 0.5 * g * te * te
                _vel_at(theta, t_ref, e, bt[j], g, vl)
                u0 = om[1] * (pc[2] - r * nrm[2]) - om[2] * (pc[1] - r * nrm[1])
                u1 = om[2] * (pc[0] - r * nrm[0]) - om[0] * (pc[2] - r * nrm[2])
                u2 = om[0] * (pc[1] - r * nrm[1]) - om[1] * (pc[0] - r * nrm[0])
                vrel = (vl[0] - u0) * nrm[0] + (vl[1] - u1) * nrm[1] + (vl[2] - u2) * nrm[2]
                for a in range(3):
                    idx7[a] = 6 * e + a
                    idx7[a + 3] = 6 * e + a + 3
                    coef7[a] = nrm[a]
                    coef7[a + 3] = te * nrm[a]
                idx7[6] = col
                coef7[6] = vrel
                _add_row(H, gv, idx7, coef7, r + nrm[2] * 0.5 * g * te * te, wb)


@njit(cache=True)
def _law_residual(theta, t_ref, el, er, tt, g, r, alpha, tj, q, qd, out):
    """The impact law's residual at time tt [s] between flight el (before) and er (after)
    of a chain, in the blade frame: out[0] = n . (v_er - law(v_el)), out[1], out[2] the
    same along the blade's axis a and lateral l (the tangential velocity is kept); the law
    (SCIENCE.md): n . v+ = n . u - alpha n . (v- - u), u the blade point's velocity under
    the ball. Returns the relative normal speed n . (v_el - u) before the impact."""
    a, lat, n, om = frame_at(tj, q, qd, tt)
    te = tt - t_ref[el]
    px = theta[el, 0] + theta[el, 3] * te
    py = theta[el, 1] + theta[el, 4] * te
    pz = theta[el, 2] + theta[el, 5] * te - 0.5 * g * te * te
    cx, cy, cz = px - r * n[0], py - r * n[1], pz - r * n[2]
    u0 = om[1] * cz - om[2] * cy
    u1 = om[2] * cx - om[0] * cz
    u2 = om[0] * cy - om[1] * cx
    vl0, vl1, vl2 = theta[el, 3], theta[el, 4], theta[el, 5] - g * te
    vr0, vr1, vr2 = theta[er, 3], theta[er, 4], theta[er, 5] - g * (tt - t_ref[er])
    un = u0 * n[0] + u1 * n[1] + u2 * n[2]
    vln = vl0 * n[0] + vl1 * n[1] + vl2 * n[2]
    vrn = vr0 * n[0] + vr1 * n[1] + vr2 * n[2]
    out[0] = vrn - un + alpha * (vln - un)
    out[1] = (vr0 - vl0) * a[0] + (vr1 - vl1) * a[1] + (vr2 - vl2) * a[2]
    out[2] = (vr0 - vl0) * lat[0] + (vr1 - vl1) * lat[1] + (vr2 - vl2) * lat[2]
    return vln - un


@njit(cache=True)
def _law_component(theta, t_ref, el, er, tt, g, r, alpha, tj, q, qd, x):
    """Component x of ``_law_residual`` at tt."""
    out = np.empty(3)
    _law_residual(theta, t_ref, el, er, tt, g, r, alpha, tj, q, qd, out)
    return out[x]


@njit(cache=True)
def _law_weights(vn_rel, sig_alpha, sig_floor, out):
    """Inverse variances of the law's three residual rows: along the normal the restitution's
    uncertainty sig_alpha times the normal speed, plus sig_floor [m/s] on every row (the
    blade's velocity from the interpolated joints, unmodelled effects)."""
    out[0] = 1.0 / (sig_alpha * sig_alpha * vn_rel * vn_rel + sig_floor * sig_floor)
    out[1] = 1.0 / (sig_floor * sig_floor)
    out[2] = 1.0 / (sig_floor * sig_floor)


@njit(cache=True)
def _law_chi2(theta, covs, t_ref, tt, el, er, g, r, alpha, sig_alpha, sig_floor, tj, q, qd):
    """chi^2 (3 dof) of the impact law at an event of a free joint fit: the residual
    (``_law_residual``) against its variance from the two flights' velocity covariances
    (the cross-covariance ignored) and the law's own (``_law_weights``)."""
    res = np.empty(3)
    vn = _law_residual(theta, t_ref, el, er, tt, g, r, alpha, tj, q, qd, res)
    a, lat, n, _om = frame_at(tj, q, qd, tt)
    wl = np.empty(3)
    _law_weights(vn, sig_alpha, sig_floor, wl)
    # residual = B (v_er - M v_el) with B the rows (n, a, l), M = I - (1 + alpha) n n^T
    B = np.empty((3, 3))
    for c in range(3):
        B[0, c] = n[c]
        B[1, c] = a[c]
        B[2, c] = lat[c]
    Ml = np.empty((3, 3))
    for x in range(3):
        for c in range(3):
            Ml[x, c] = B[x, c] - ((1.0 + alpha) * n[c] if x == 0 else 0.0)
    # velocity covariance of a flight at tt: vz = theta5 - g (tt - t_ref): the marginal 3x3 block
    S = np.zeros((3, 3))
    for x in range(3):
        S[x, x] += 1.0 / wl[x]
        for y in range(3):
            acc = 0.0
            for c in range(3):
                for d in range(3):
                    acc += B[x, c] * covs[er, 3 + c, 3 + d] * B[y, d] + Ml[x, c] * covs[el, 3 + c, 3 + d] * Ml[y, d]
            S[x, y] += acc
    Si, ok = spd_inv(S)
    if not ok:
        return np.inf
    chi2 = 0.0
    for x in range(3):
        for y in range(3):
            chi2 += res[x] * Si[x, y] * res[y]
    return chi2


@njit(cache=True)
def _add_law_rows(H, gv, theta, t_ref, bt, bl, br, blaw, g, r, alpha, sig_alpha, sig_floor, tj, q, qd):
    """The normal equations of ``_chain_solve``: for each event with blaw, the impact law
    between the flights on its two sides (``_law_residual``, three rows weighted by
    ``_law_weights``), linearised at the current iterate: linear in the velocities, the
    time step through the residual's numeric time derivative."""
    m = t_ref.shape[0]
    res = np.empty(3)
    wl = np.empty(3)
    idx = np.zeros(7, dtype=np.int64)
    coef = np.zeros(7)
    h = 1e-5
    for j in range(bt.shape[0]):
        if not blaw[j]:
            continue
        el, er = bl[j], br[j]
        if el < 0 or er < 0:
            continue
        col = 6 * m + j
        vn = _law_residual(theta, t_ref, el, er, bt[j], g, r, alpha, tj, q, qd, res)
        _law_weights(vn, sig_alpha, sig_floor, wl)
        a, lat, n, _om = frame_at(tj, q, qd, bt[j])
        for x in range(3):
            b = n if x == 0 else (a if x == 1 else lat)
            kl = alpha if x == 0 else -1.0  # d res_x / d v_el = kl b (the blade velocity's part is constant)
            lin = 0.0
            for c in range(3):
                idx[c] = 6 * el + 3 + c
                coef[c] = kl * b[c]
                idx[3 + c] = 6 * er + 3 + c
                coef[3 + c] = b[c]
                lin += coef[c] * theta[el, 3 + c] + coef[3 + c] * theta[er, 3 + c]
            idx[6] = col
            coef[6] = (_law_component(theta, t_ref, el, er, bt[j] + h, g, r, alpha, tj, q, qd, x) -
                       _law_component(theta, t_ref, el, er, bt[j] - h, g, r, alpha, tj, q, qd, x)) / (2.0 * h)
            # res(theta', bt + d) ~ res(theta, bt) + coef . (theta' - theta) + coef[6] d = 0
            _add_row(H, gv, idx, coef, lin - res[x], wl[x])


@njit(cache=True)
def _chain_solve(t, X, W, pe, pw, t_ref, theta0, bt, bl, br, bmic, bsig_mic, bblade, blaw, g, r, tj, q, qd,
                 sig_cont, sig_blade, sig_dt0, iters, alpha, sig_alpha, sig_floor, lp_e, lp_t, lp_v, lp_W):
    """Joint weighted LS of m flights and the times of the nb events between/around them.

    Points: t (N,), X (N, 3), W (N, 3, 3), their flight pe (N,) in 0..m-1 and robust
    weight pw (N,). Flight e: p(t) = theta_e[:3] + theta_e[3:] (t - t_ref[e]) - g/2
    (t - t_ref[e])^2 z, started from theta0 (m, 6) (also a very weak prior: 1 m, 10 m/s).
    Event j at time bt[j] [s] between flights bl[j] and br[j] (-1: none on that side):
      continuity p_bl(bt) = p_br(bt) when both sides exist (std sig_cont [m]);
      on the blade n . p_side(bt) = r for each side when bblade[j] (std sig_blade [m]);
      the microphone time bmic[j] when finite (std bsig_mic[j] [s]);
      a weak prior keeping bt near its start (std sig_dt0 [s]);
      when blaw[j], the impact law between the two flights (restitution alpha along the
      blade normal, the tangential velocity kept; ``_add_law_rows``, stds sig_alpha times
      the normal speed and sig_floor [m/s]).
    Impact-law priors: flight lp_e[k] has velocity lp_v[k] at lp_t[k] (information lp_W[k]).
    The time offsets enter linearly through the velocities of the previous iterate
    (Gauss-Newton); stops when the times move less than 1 us.
    Returns (theta (m, 6), cov (m, 6, 6) marginal, bt (nb,), bsig (nb,), ok)."""
    m = t_ref.shape[0]
    nb = bt.shape[0]
    n = 6 * m + nb
    theta = theta0.copy()
    covs = np.zeros((m, 6, 6))
    bsig = np.full(nb, np.nan)
    bt = bt.copy()
    bt0 = bt.copy()
    H = np.zeros((n, n))
    gv = np.zeros(n)
    Hi = np.zeros((n, n))
    ok = False
    for _it in range(iters):
        H[:, :] = 0.0
        gv[:] = 0.0
        _add_flight_rows(H, gv, theta0, t, X, W, pe, pw, t_ref, g)
        _add_prior_rows(H, gv, lp_e, lp_t, lp_v, lp_W, t_ref, g)
        _add_event_rows(H, gv, theta, t_ref, bt, bt0, bl, br, bmic, bsig_mic, bblade, g, r, tj, q, qd, sig_cont,
                        sig_blade, sig_dt0)
        _add_law_rows(H, gv, theta, t_ref, bt, bl, br, blaw, g, r, alpha, sig_alpha, sig_floor, tj, q, qd)
        Hi, ok = spd_inv(H)
        if not ok:
            return theta, covs, bt, bsig, False
        maxstep = 0.0
        for a in range(n):
            acc = 0.0
            for c in range(n):
                acc += Hi[a, c] * gv[c]
            if a < 6 * m:
                theta[a // 6, a % 6] = acc
            else:
                d = min(max(acc, -0.005), 0.005)
                bt[a - 6 * m] += d
                maxstep = max(maxstep, abs(d))
        if maxstep < 1e-6:
            break
    for e in range(m):
        for a in range(6):
            for c in range(6):
                covs[e, a, c] = Hi[6 * e + a, 6 * e + c]
    for j in range(nb):
        bsig[j] = math.sqrt(max(Hi[6 * m + j, 6 * m + j], 0.0))
    return theta, covs, bt, bsig, ok

