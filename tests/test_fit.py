"""Threshold fitting against synthetic invocations with a known true domain."""


import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.fit import (ROUTE_BYPASS, ROUTE_CATCH, FitConfig, FitError, fit_catch_box, fit_from_evidence, fit_palm,
                          wilson_lower)
from pipeline.stats import wilson_interval

TRUE_K1 = 2.0
TRUE_BOX = (0.05, 0.20, 8.0)


def synth_palm(rng, n, inside=0.995, outside=0.3, eta_max=4.0):
    eta = rng.uniform(0, eta_max, n)
    p = np.where(eta < TRUE_K1, inside, outside)
    return {"eta_jpkg": eta, "success": rng.uniform(size=n) < p}


def synth_catch(rng, n, inside=0.995, outside=0.3):
    phi = rng.uniform(0, 0.12, n)
    kappa = rng.uniform(0, 0.5, n)
    eta = rng.uniform(0, 14.0, n)
    ins = (phi < TRUE_BOX[0]) & (kappa < TRUE_BOX[1]) & (eta < TRUE_BOX[2])
    return {"phi_m": phi, "kappa_mps": kappa, "eta_jpkg": eta,
            "success": rng.uniform(size=n) < np.where(ins, inside, outside)}


def true_rate_palm(k1, inside=0.995, outside=0.3, eta_max=4.0):
    """Exact success rate of the uniform palm population restricted to eta < k1."""
    a = min(k1, TRUE_K1)
    return (a * inside + max(k1 - TRUE_K1, 0) * outside) / k1


def test_wilson_lower_matches_the_two_sided_interval_at_double_alpha():
    for k, n in ((0, 10), (5, 10), (10, 10), (95, 100), (990, 1000)):
        lo, _ = wilson_interval(k, n, confidence=0.90)
        assert abs(wilson_lower(k, n, 0.95) - lo) < 1e-12


def test_palm_threshold_recovers_the_true_edge_and_meets_the_target():
    rng = np.random.default_rng(1)
    d = synth_palm(rng, 20_000)
    fit = fit_palm(d["eta_jpkg"], d["success"], FitConfig())
    k1 = fit.bounds["k1_jpkg"]
    assert 0.85 * TRUE_K1 < k1 <= 1.05 * TRUE_K1
    assert true_rate_palm(k1) >= 0.95
    assert fit.lcb >= 0.95 and fit.lcb_shell >= 0.95 and fit.n >= 30


def test_shell_test_refuses_a_bad_edge_hidden_by_a_good_centre():
    # success 1.0 below 1.0 J/kg, 0.9 between 1 and 2: the whole of [0, 2) averages 0.95
    rng = np.random.default_rng(2)
    eta = rng.uniform(0, 2.0, 40_000)
    succ = rng.uniform(size=eta.size) < np.where(eta < 1.0, 1.0, 0.9)
    with_shell = fit_palm(eta, succ, FitConfig(target=0.93)).bounds["k1_jpkg"]
    assert with_shell < 1.25  # the 0.9 region is excluded because its shell fails
    no_shell = fit_palm(eta, succ, FitConfig(target=0.93, shell=1e-9, min_shell=1)).bounds["k1_jpkg"]
    assert no_shell > with_shell + 0.3


def test_catch_box_is_close_to_the_true_box():
    rng = np.random.default_rng(3)
    d = synth_catch(rng, 60_000)
    fit = fit_catch_box(d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"], FitConfig())
    k2, k3, k4 = fit.bounds["k2_m"], fit.bounds["k3_mps"], fit.bounds["k4_jpkg"]
    vol = k2 * k3 * k4
    true_vol = np.prod(TRUE_BOX)
    assert 0.6 * true_vol < vol < 1.15 * true_vol
    assert k2 <= TRUE_BOX[0] * 1.08 and k3 <= TRUE_BOX[1] * 1.08 and k4 <= TRUE_BOX[2] * 1.08
    assert fit.lcb >= 0.95 and fit.lcb_shell >= 0.95


def test_too_little_evidence_refuses():
    rng = np.random.default_rng(4)
    d = synth_palm(rng, 12)
    with pytest.raises(FitError, match="too little evidence"):
        fit_palm(d["eta_jpkg"], d["success"])


@pytest.mark.parametrize("case", ["empty", "all_failed", "nan"])
def test_bad_input_gives_clear_errors(case):
    eta = np.linspace(0, 3, 100)
    succ = np.ones(100, bool)
    if case == "empty":
        eta, succ = eta[:0], succ[:0]
        match = "no palm invocations"
    elif case == "all_failed":
        succ[:] = False
        match = "every one of the 100 palm invocations failed"
    else:
        eta[7] = np.nan
        match = "not finite .* first at row 7"
    with pytest.raises(FitError, match=match):
        fit_palm(eta, succ)


def _box_rule_holds(d, bounds, cfg):
    """The fit's validity rule, counted directly: inside, shell and each face."""
    k2, k3, k4 = bounds["k2_m"], bounds["k3_mps"], bounds["k4_jpkg"]
    phi, kap, eta, ok = d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"]
    inside = (phi < k2) & (kap < k3) & (eta < k4)
    sh = cfg.shell
    shell = inside & ~((phi < sh * k2) & (kap < sh * k3) & (eta < sh * k4))
    faces = [inside & (phi >= sh * k2), inside & (kap >= sh * k3), inside & (eta >= sh * k4)]
    for mask, need in ((inside, cfg.min_evidence), (shell, cfg.min_shell), *((f, cfg.min_shell) for f in faces)):
        # the grid's bounds are exact up to rounding: allow a hair of slack in the counts
        if mask.sum() < need or wilson_lower(ok[mask].sum(), mask.sum(), cfg.confidence) < cfg.target - 1e-9:
            return False
    return True


def test_fine_search_grows_the_box_and_keeps_the_rule():
    rng = np.random.default_rng(7)
    d = synth_catch(rng, 20_000)
    cfg = FitConfig()
    coarse = fit_catch_box(d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"],
                           FitConfig(refine_rounds=0)).bounds
    fine = fit_catch_box(d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"], cfg).bounds
    assert np.prod(list(fine.values())) >= np.prod(list(coarse.values()))
    assert _box_rule_holds(d, fine, cfg) and _box_rule_holds(d, coarse, cfg)
    # nearer the true box than the coarse grid's 12 % steps allow
    assert np.prod(list(fine.values())) > 0.8 * np.prod(TRUE_BOX)


def test_palm_max_bound_caps_k1():
    rng = np.random.default_rng(8)
    d = synth_palm(rng, 20_000)
    k1 = fit_palm(d["eta_jpkg"], d["success"]).bounds["k1_jpkg"]
    capped = fit_palm(d["eta_jpkg"], d["success"], max_bound=1.5).bounds["k1_jpkg"]
    assert capped <= 1.5 < k1
    with pytest.raises(FitError, match="no valid palm domain has K1 <= 0.01"):
        fit_palm(d["eta_jpkg"], d["success"], max_bound=0.01)


def _catch_with_box(rng, n, box):
    phi, kappa, eta = rng.uniform(0, 0.15, n), rng.uniform(0, 0.5, n), rng.uniform(0, 14.0, n)
    ins = (phi < box[0]) & (kappa < box[1]) & (eta < box[2])
    return {"phi_m": phi, "kappa_mps": kappa, "eta_jpkg": eta, "success": rng.uniform(size=n) < np.where(ins, 0.995, 0.3)}


def _palm_steps(rng, n, edges, rates, eta_max):
    eta = rng.uniform(0, eta_max, n)
    p = np.select([eta < e for e in edges], rates, default=0.2)
    return {"eta_jpkg": eta, "success": rng.uniform(size=n) < p}


def test_chain_through_catch_when_palm_ends_below_juggles_goal():
    rng = np.random.default_rng(5)
    palm = _palm_steps(rng, 5000, [2.0], [0.995], 4.0)
    catch = _catch_with_box(rng, 20_000, (0.06, 0.25, 11.0))
    fit = fit_from_evidence(palm, lambda k1: catch, FitConfig(bootstrap=30), np.random.default_rng(6))
    assert fit.route == ROUTE_CATCH and fit.bypass is None and fit.catch_box_keeps_juggle_goal
    assert fit.chain.holds and fit.chain.handovers == {"palm": None, "catch": "palm", "juggle": "catch"}
    assert fit.thresholds.k4_jpkg > 8.05
    for key in ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"):
        lo, hi = fit.intervals[key]
        assert 0 < lo <= hi


def test_bypass_only_when_palm_evidence_at_juggles_goal_supports_it():
    rng = np.random.default_rng(9)
    catch = _catch_with_box(rng, 20_000, (0.06, 0.25, 11.0))
    cfg = FitConfig(bootstrap=0)
    # palm succeeds up to 10 J/kg: juggle's goal (8.04 J/kg) inside, and well supported
    strong = _palm_steps(rng, 20_000, [10.0], [0.995], 12.0)
    fit = fit_from_evidence(strong, lambda k1: catch, cfg)
    assert fit.route == ROUTE_BYPASS and fit.bypass.supported and fit.thresholds.k1_jpkg > 8.05
    assert fit.chain.handovers["juggle"] == "palm" and fit.chain.bypassed == ("catch",)
    assert any("catch is bypassed" in s for s in fit.chain.sentences())
    assert any("bypassed" in n for n in fit.notes)
    # palm fails often just below juggle's goal (6.4-8 J/kg) and is good on either side: the
    # domain up to 10 J/kg passes as a whole and in its shell (8-10), but palm's evidence at
    # juggle's goal energy does not, so the bypass is refused and K1 stays below that region
    weak = _palm_steps(rng, 20_000, [6.4, 8.0, 10.0], [1.0, 0.8, 1.0], 12.0)
    cfg = FitConfig(bootstrap=0, target=0.93)
    assert fit_palm(weak["eta_jpkg"], weak["success"], cfg).bounds["k1_jpkg"] > 9.5
    fit = fit_from_evidence(weak, lambda k1: catch, cfg)
    assert fit.route == ROUTE_CATCH and fit.bypass is not None and not fit.bypass.supported
    assert fit.thresholds.k1_jpkg < 7.0 and fit.chain.handovers["juggle"] == "catch" and fit.chain.holds
    assert any("does not support bypassing catch" in n for n in fit.notes)


def test_broken_chain_is_reported_not_hidden():
    rng = np.random.default_rng(10)
    palm = _palm_steps(rng, 5000, [2.0], [0.995], 4.0)
    catch = _catch_with_box(rng, 20_000, TRUE_BOX)  # K4 near 8 J/kg: juggle's goal is outside every valid box
    fit = fit_from_evidence(palm, lambda k1: catch, FitConfig(bootstrap=0))
    assert not fit.catch_box_keeps_juggle_goal and fit.chain.problems
    assert "juggle does not prepare catch" in fit.chain.problems[0]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.80, 0.97))
def test_any_fitted_domain_passes_its_own_tests(seed, target):
    """Invariant: whatever the data, a returned K satisfies the stated evidence rules."""
    rng = np.random.default_rng(seed)
    d = synth_palm(rng, 3000, inside=rng.uniform(0.9, 1.0), outside=rng.uniform(0.0, 0.9))
    cfg = FitConfig(target=target)
    try:
        fit = fit_palm(d["eta_jpkg"], d["success"], cfg)
    except FitError:
        return
    k1 = fit.bounds["k1_jpkg"]
    inside = d["eta_jpkg"] < k1
    shell = inside & (d["eta_jpkg"] >= cfg.shell * k1)
    assert inside.sum() == fit.n >= cfg.min_evidence and shell.sum() == fit.n_shell >= cfg.min_shell
    assert wilson_lower(d["success"][inside].sum(), inside.sum(), cfg.confidence) >= target
    assert wilson_lower(d["success"][shell].sum(), shell.sum(), cfg.confidence) >= target


def _exhaustive_box_volume(d, cfg, size=18):
    """The largest volume of a box on a quantile grid of the data (``size`` bounds per
    feature) passing the fit's rule (``_box_rule_holds``): an independent sweep."""
    grids = [np.quantile(d[k], np.linspace(0.05, 1.0, size)) * (1 + 1e-9) for k in ("phi_m", "kappa_mps", "eta_jpkg")]
    best = 0.0
    for k2 in grids[0]:
        for k3 in grids[1]:
            for k4 in grids[2]:
                v = k2 * k3 * k4
                if v > best and _box_rule_holds(d, {"k2_m": k2, "k3_mps": k3, "k4_jpkg": k4}, cfg):
                    best = v
    return best


def _two_lobes() -> dict:
    """Probes whose success is high in the union of a wide-kappa box and a long-eta box."""
    rng = np.random.default_rng(11)
    n = 6000
    phi, kappa, eta = rng.uniform(0, 0.15, n), rng.uniform(0, 0.6, n), rng.uniform(0, 16.0, n)
    ins = ((phi < 0.06) & (kappa < 0.45) & (eta < 7.0)) | ((phi < 0.11) & (kappa < 0.18) & (eta < 13.0))
    return {"phi_m": phi, "kappa_mps": kappa, "eta_jpkg": eta, "success": rng.uniform(size=n) < np.where(ins, 0.99, 0.3)}


def test_fine_search_from_several_starts_matches_an_exhaustive_sweep():
    """Success is high in the union of two boxes of different shapes (a wide-kappa one and
    a long-eta one): the valid boxes form two lobes. The fine search refines the largest
    coarse boxes of both (``refine_starts``): the fitted box passes the rule, is never
    smaller than the one refined from the single largest coarse box, and is at least 0.95
    of the largest box an exhaustive quantile-grid sweep finds under the same rule
    (measured: 1.26 of it; the grid sweep is coarser). On the probes of
    benchmarks/bench_fit_truth.py the single start stopped in the other lobe, at 0.85 of
    the volume the eight starts find (0.517 against 0.611)."""
    d = _two_lobes()
    cfg = FitConfig(target=0.9)
    cols = (d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"])
    fit = fit_catch_box(*cols, cfg).bounds
    one = fit_catch_box(*cols, dataclasses.replace(cfg, refine_starts=1)).bounds
    assert _box_rule_holds(d, fit, cfg)
    vol = np.prod(list(fit.values()))
    assert vol >= np.prod(list(one.values())) * (1 - 1e-9)
    assert vol >= 0.95 * _exhaustive_box_volume(d, cfg)


def test_a_capped_catch_box_stays_inside_its_cap_and_passes_the_rule():
    """``max_bounds`` (the box a handover-probed behaviour was probed in): the same data as
    the two-lobe test, uncapped the fit reaches past phi 0.09 m and eta 11 J/kg; capped at
    phi 0.09, kappa 0.5, eta 11 no bound exceeds the cap, the box still passes the rule, and
    it keeps most of the long-eta lobe inside the cap (over half of 0.09 x 0.18 x 11)."""
    d = _two_lobes()
    cfg = FitConfig(target=0.9)
    cols = (d["phi_m"], d["kappa_mps"], d["eta_jpkg"], d["success"])
    free = fit_catch_box(*cols, cfg).bounds
    cap = (0.09, 0.5, 11.0)
    assert free["k2_m"] > cap[0] and free["k4_jpkg"] > cap[2]  # the cap binds
    capped = fit_catch_box(*cols, cfg, max_bounds=cap).bounds
    assert capped["k2_m"] <= cap[0] and capped["k3_mps"] <= cap[1] and capped["k4_jpkg"] <= cap[2]
    assert _box_rule_holds(d, capped, cfg)
    assert np.prod(list(capped.values())) > 0.5 * cap[0] * 0.18 * cap[2]  # the long-eta lobe, cut at the cap
