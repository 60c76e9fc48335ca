"""The containing behaviour's domain rule (pipeline.containfit) on synthetic paired evidence
with a known answer, and the paired probes it is fitted from (pipeline.domainfit)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.catchbox import fit_catch_box
from pipeline.containfit import ContainFit, UncertifiedFit, certify_split, fit_contain_box
from pipeline.domainfit import BehaviourProbes, fit_behaviour
from pipeline.fit import FitConfig, FitError

SHAPE = ("eta_jpkg", "phi_m", "kappa_mps")
CFG = FitConfig(target=0.9)


def _evidence(n: int, seed: int, p_bat, p_chain):
    """n paired probes uniform in eta [0, 20) J/kg, phi [0, 1) m, kappa [0, 2) m/s; each arm
    succeeds with probability p(features) (callables of the (n, 3) features), independently."""
    rng = np.random.default_rng(seed)
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
    return f, rng.random(n) < p_bat(f), rng.random(n) < p_chain(f)


def _far_is_harder(f):
    """The bat: 99 % near (phi < 0.6 m), 85 % far (the far escaping balls are harder)."""
    return np.where(f[:, 1] < 0.6, 0.99, 0.85)


def test_far_hard_balls_stay_in_the_box_where_the_bat_still_beats_the_chain():
    """Known answer: the bat succeeds 99 % near and 85 % far, the chain 10 % everywhere. The
    whole box meets the target (0.99 x 0.6 + 0.85 x 0.4 = 93.4 %) and the bat beats the chain
    at every edge, so the containing rule keeps the whole data box; the shell rule of the
    other behaviours cuts phi off near 0.6 m (its edge must itself reach the target)."""
    f, bat, chain = _evidence(6000, 1, _far_is_harder, lambda f: np.full(len(f), 0.10))
    fit = fit_contain_box(f, bat, chain, CFG)
    assert isinstance(fit, ContainFit)
    assert fit.bounds["eta_jpkg"] > 0.97 * 20 and fit.bounds["phi_m"] > 0.97 and fit.bounds["kappa_mps"] > 0.97 * 2
    # n, successes, lcb: the held-out half's (the certification); the search saw the other half
    assert fit.certified and fit.n_search_probes == fit.n_certify_probes == 3000
    assert fit.lcb >= 0.9 and fit.n >= 0.97 ** 3 * 3000 and fit.wins_shell > 5 * fit.losses_shell
    assert fit.search_n >= 0.97 ** 3 * 3000 and fit.wins > 5 * fit.losses
    shell = fit_catch_box(f[:, 1], f[:, 2], f[:, 0], bat, CFG)
    assert shell.bounds["k2_m"] < 0.7  # the goal-shell rule: the far balls go to the chain


def test_the_box_ends_where_the_chain_starts_beating_the_bat():
    """Known answer: above kappa 1.2 m/s the chain (95 %) beats the bat (60 %); below it the bat
    (99 %) beats the chain (10 %). The kappa bound lies near 1.2 m/s: the face slab (under
    the default "non-inferior", grown inward until it holds its share of the box's probes)
    may reach a little past 1.2 while the bat is not shown 10 points worse there, not far;
    the other bounds keep the whole data."""
    fast = lambda f: f[:, 2] >= 1.2  # noqa: E731
    f, bat, chain = _evidence(8000, 2, lambda f: np.where(fast(f), 0.60, 0.99),
                              lambda f: np.where(fast(f), 0.95, 0.10))
    fit = fit_contain_box(f, bat, chain, CFG)
    assert 1.15 < fit.bounds["kappa_mps"] < 1.5, fit.bounds
    assert fit.bounds["phi_m"] > 0.97 and fit.bounds["eta_jpkg"] > 0.97 * 20
    assert fit.weakest_face == "kappa_mps" and fit.wins_face > fit.losses_face


def test_no_box_when_the_evidence_is_below_target_or_the_chain_does_better():
    """The rule fails, naming why: the bat's success below the target everywhere (85 %), a
    chain better than the bat everywhere (99 % against 95 %), or too few probes."""
    f, bat, chain = _evidence(4000, 3, lambda f: np.full(len(f), 0.85), lambda f: np.full(len(f), 0.1))
    with pytest.raises(FitError, match="no contain box reaches the target"):
        fit_contain_box(f, bat, chain, CFG)
    f, bat, chain = _evidence(4000, 4, lambda f: np.full(len(f), 0.95), lambda f: np.full(len(f), 0.99))
    with pytest.raises(FitError, match="do not beat the chain"):
        fit_contain_box(f, bat, chain, CFG)
    with pytest.raises(FitError, match="too little evidence"):
        fit_contain_box(f[:20], bat[:20], chain[:20], CFG)
    with pytest.raises(FitError, match="expected one of each"):
        fit_contain_box(f, bat, chain[:-1], CFG)


def test_a_bat_no_better_than_the_chain_seldom_gets_a_box():
    """Both arms 97 % everywhere, independently: the bat is not needed, and on 20 evidence
    sets the rule gives a box on few of them (measured: 2 of 20, chance runs of wins over
    the many boxes searched; README). Without the test over the whole box (shell and faces
    only) it gave one on 5 of 6."""
    boxes = 0
    for seed in range(4, 24):
        f, bat, chain = _evidence(4000, seed, lambda f: np.full(len(f), 0.97), lambda f: np.full(len(f), 0.97))
        try:
            fit_contain_box(f, bat, chain, CFG, edge="not worse")
            boxes += 1
        except UncertifiedFit as exc:  # a chance box of the search, refused by the held-out probes
            assert "does not beat the chain" in str(exc) and not exc.fit.certified
        except FitError as exc:
            assert "do not beat the chain" in str(exc)
    assert boxes <= 3


def test_bounds_respect_the_probe_box_and_the_chain_floor():
    """max_bounds caps each feature at the box it was probed in (in eta, phi, kappa order);
    min_bounds refuses a box below the goals handed to it."""
    f, bat, chain = _evidence(6000, 5, lambda f: np.full(len(f), 0.99), lambda f: np.full(len(f), 0.1))
    fit = fit_contain_box(f, bat, chain, CFG, max_bounds=(12.0, 0.5, 1.5))
    assert 0.8 * 12 < fit.bounds["eta_jpkg"] <= 12.0 and 0.4 < fit.bounds["phi_m"] <= 0.5
    assert 1.2 < fit.bounds["kappa_mps"] <= 1.5
    with pytest.raises(FitError, match="above the bounds"):
        fit_contain_box(f, bat, chain, CFG, min_bounds=(25.0, 0.0, 0.0))


def test_fit_behaviour_fits_paired_probes_by_the_containing_rule():
    """BehaviourProbes with chain_success (a containing behaviour's) go to fit_contain_box, in
    the deployment's (eta, phi, kappa) order; without it the same evidence takes the shell
    rule, which cuts the far balls off."""
    f, bat, chain = _evidence(6000, 1, _far_is_harder, lambda f: np.full(len(f), 0.10))
    probes = BehaviourProbes("contain", f, bat, 0, chain_success=chain)
    box, fit = fit_behaviour(probes, SHAPE, CFG)
    assert isinstance(fit, ContainFit) and box.upper() == tuple(fit.bounds[k] for k in SHAPE)
    assert box.phi_m > 0.97
    plain, _ = fit_behaviour(dataclasses.replace(probes, chain_success=None), SHAPE, CFG)
    assert plain.phi_m < 0.7
    with pytest.raises(FitError, match="fitted in eta, phi and kappa"):
        fit_behaviour(probes, ("eta_jpkg",), CFG)
    assert math.isinf(BehaviourProbes("x", f, bat, 0).probed[0])


def test_the_box_holds_the_paths_of_the_successes():
    """Known answer: every success's path reaches kappa 0.5 m/s above its start (the bat's fast
    return flight). Counted on the starts alone the box ends at the starts' kappa (2 m/s);
    with the paths it reaches past them (to 2.5 m/s), or the successes whose path would
    leave it would not be the bat's."""
    f, bat, chain = _evidence(6000, 6, lambda f: np.full(len(f), 0.97), lambda f: np.full(len(f), 0.1))
    path = f + np.array([0.0, 0.0, 0.5])
    starts = fit_contain_box(f, bat, chain, CFG)
    paths = fit_contain_box(f, bat, chain, CFG, path_upper=path)
    assert starts.bounds["kappa_mps"] <= 2.0 + 1e-6 < 2.4 < paths.bounds["kappa_mps"] <= 2.5 + 1e-6
    # every start inside; a held-out path may reach past the search part's largest one (the grid's top)
    assert paths.n + paths.search_n == len(f)
    assert int(bat.sum()) - 5 <= paths.successes + paths.search_successes <= int(bat.sum())
    # a path cap below the paths: successes leaving the box count as failures, the target fails
    with pytest.raises(FitError, match="no contain box reaches the target"):
        fit_contain_box(f, bat, chain, CFG, max_bounds=(math.inf, math.inf, 1.0), path_upper=f + [0.0, 0.0, 1.5])


def _rig_like(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) features about like the containing bat's probes (review-pipe F3.2): eta U(0, 14)
    J/kg, phi 0.5 sqrt(U) m, kappa Gamma(2, 0.2) m/s."""
    return np.column_stack([rng.uniform(0, 14, n), 0.5 * np.sqrt(rng.uniform(0, 1, n)), rng.gamma(2.0, 0.2, n)])


@pytest.mark.parametrize("quarter", range(4))
def test_a_flat_success_below_the_target_is_seldom_certified(quarter):
    """Review-pipe F3.2's experiment: the bat's true success a flat 0.88 < target 0.9
    everywhere (so every box returned is a false pass), the chain 65 % independently, 1500
    paired probes, 200 evidence sets. The search alone, on the same probes that choose the
    box, returned one on 29 of 100 (its bound is the largest of many); certified on the
    held-out half, a box may pass on at most 5 % + slack of them (measured: 0 of 200 under
    "beats", 1 of 200 under the default "non-inferior"; benchmarks/fit_falsepass.py). The 200
    sets in four quarters of 50 (so that the suite's workers share them: 85-130 s in one test),
    each held to the same 8 % (at most 4 of its 50; the whole, 16 of 200, was the bound before)."""
    boxes = 0
    for j in range(50 * quarter, 50 * (quarter + 1)):
        rng = np.random.default_rng([7, j])
        f = _rig_like(rng, 1500)
        bat, chain = rng.uniform(size=1500) < 0.88, rng.uniform(size=1500) < 0.65
        try:
            fit = fit_contain_box(f, bat, chain, CFG)
        except FitError:
            continue
        assert fit.certified and fit.lcb >= 0.9
        boxes += 1
    assert boxes <= 4, f"{boxes} of sets {50 * quarter}-{50 * quarter + 49} (flat 0.88) got a certified box"


def test_the_split_is_the_generator_s_and_the_search_never_sees_the_held_out_probes():
    """certify_split: a permutation from the Generator (the same generator seed, the same
    split; None a fixed split), the held-out share rounded, the parts disjoint and whole.
    Changing only held-out probes' outcomes leaves the chosen box and the search's figures
    unchanged and changes only the certification."""
    a, b = certify_split(101, 0.5, np.random.default_rng(3))
    a2, b2 = certify_split(101, 0.5, np.random.default_rng(3))
    assert np.array_equal(a, a2) and np.array_equal(b, b2) and len(b) == 50 and len(a) == 51
    assert np.array_equal(np.sort(np.concatenate((a, b))), np.arange(101))
    assert np.array_equal(certify_split(101, 0.5, None)[1], certify_split(101, 0.5, None)[1])
    assert not np.array_equal(certify_split(101, 0.5, np.random.default_rng(4))[1], b)
    f, bat, chain = _evidence(4000, 8, lambda f: np.full(len(f), 0.98), lambda f: np.full(len(f), 0.1))
    fit = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng(5))
    _s, held = certify_split(4000, 0.5, np.random.default_rng(5))
    worse = bat.copy()
    worse[held] = False  # every held-out probe a failure: the search's box is not certified
    with pytest.raises(UncertifiedFit, match="fails its certification") as err:
        fit_contain_box(f, worse, chain, CFG, rng=np.random.default_rng(5))
    got = err.value.fit
    assert got.bounds == fit.bounds and not got.certified and got.successes == 0 and got.lcb < 1e-12
    assert (got.search_n, got.search_successes, got.search_lcb) == (fit.search_n, fit.search_successes,
                                                                    fit.search_lcb)
    with pytest.raises(FitError, match="certify must lie"):
        fit_contain_box(f, bat, chain, CFG, certify=1.0)


def test_fit_behaviour_splits_by_the_probes_seed_and_refuses_an_uncertified_box():
    """fit_behaviour splits a containing behaviour's probes by their seed (the same seed, the
    same fit; another seed, another split) and raises (a FitError) for a box that fails its
    certification, so deploy.fit_domains keeps the behaviour's domain."""
    from pipeline.containfit import CERTIFY_STREAM

    f, bat, chain = _evidence(4000, 9, lambda f: np.full(len(f), 0.98), lambda f: np.full(len(f), 0.1))
    probes = BehaviourProbes("contain", f, bat, 0, chain_success=chain, seed=11)
    _box, fit = fit_behaviour(probes, SHAPE, CFG)
    direct = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng([11, CERTIFY_STREAM]))
    assert fit == direct
    _s, held = certify_split(4000, 0.5, np.random.default_rng([11, CERTIFY_STREAM]))
    worse = bat.copy()
    worse[held] = False
    with pytest.raises(FitError, match="fails its certification"):
        fit_behaviour(dataclasses.replace(probes, success=worse), SHAPE, CFG)
    # another seed splits differently: the same outcomes are no longer all-failing on its held-out part
    _b2, other = fit_behaviour(dataclasses.replace(probes, seed=12), SHAPE, CFG)
    assert other.certified and (other.successes, other.n) != (fit.successes, fit.n) or other.bounds != fit.bounds


def test_a_refusal_names_the_failing_test_the_boxes_and_the_figures():
    """Known answer: the bat 96 % everywhere, the chain 10 % below phi 0.7 m and 99 % above it,
    and the chain requires phi above 0.9 m (min_bounds). Every box the chain allows has its
    phi face where the chain wins: the refusal names that test (face phi_m) for every box
    reaching the target, shows the largest such box with each paired test's counts (the
    whole box and the other faces pass, the bat winning most pairs; the phi face fails,
    the chain winning most) and is a FitError whose message carries the same figures.
    Before session 14 the refusal was one sentence without a box or a count."""
    from pipeline.containfit import REGIONS, NoContainBox

    rng = np.random.default_rng(12)
    n = 6000
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
    bat = rng.random(n) < 0.96
    chain = rng.random(n) < np.where(f[:, 1] >= 0.7, 0.99, 0.10)
    with pytest.raises(NoContainBox) as err:  # the session-10 edge rule: the bat beats the chain in each face
        fit_contain_box(f, bat, chain, CFG, min_bounds=(0.0, 0.9, 0.0), edge="beats")
    r = err.value.refusal
    assert r.stage == "bounds" and r.search_probes == r.certify_probes == 3000
    assert r.reach_target > 0 and r.passing == 0 and r.boxes >= r.reach_target
    failing = dict(r.failing)
    assert tuple(failing) == REGIONS and failing["face phi_m"] == r.reach_target and failing["box"] == 0
    big = r.candidates[0]
    assert big.why.startswith("the largest box reaching the target") and big.target_ok and big.lcb >= 0.9
    assert big.bounds["phi_m"] > 0.9 and big.n > 0.9 * 3000
    tests = {t.region: t for t in big.tests}
    assert tuple(tests) == REGIONS and big.failed == ("face phi_m",)
    phi = tests["face phi_m"]
    assert not phi.passed and phi.losses > 3 * phi.wins and phi.lcb < 0.5 and "share lower bound" in phi.why
    assert 0.15 * 3000 < phi.n < 0.25 * 3000  # the outer fifth of phi
    whole = tests["box"]
    assert whole.passed and whole.wins > 10 * whole.losses and whole.lcb > 0.9 and whole.n == big.n
    # the message: the stage, the failing test, the box and its counts
    msg = str(err.value)
    assert "above the bounds" in msg and "[bounds]" in msg and "face phi_m" in msg and "FAILS" in msg
    assert f"{phi.wins}/{phi.losses}" in msg and f"{big.successes}/{big.n}" in msg
    assert isinstance(err.value, FitError)


def test_a_refusal_by_the_count_says_so_and_one_of_the_target_names_the_best_box():
    """Too few discordant pairs in a face is named as such (not as a lost share), and a bat
    below the target everywhere is refused at [target] with the box of the best lower bound."""
    from pipeline.containfit import NoContainBox

    f, bat, chain = _evidence(600, 13, lambda f: np.full(len(f), 0.999), lambda f: np.full(len(f), 0.97))
    with pytest.raises(NoContainBox) as err:
        fit_contain_box(f, bat, chain, CFG, edge="beats")  # beats' faces count discordant pairs
    r = err.value.refusal
    assert r.stage == "chain" and r.candidates
    bad = [t for t in r.candidates[0].tests if not t.passed]
    assert bad and all("needed" in t.why and t.wins + t.losses < CFG.min_shell for t in bad)
    f, bat, chain = _evidence(4000, 3, lambda f: np.full(len(f), 0.85), lambda f: np.full(len(f), 0.1))
    with pytest.raises(NoContainBox, match=r"\[target\]") as err:
        fit_contain_box(f, bat, chain, CFG)
    r = err.value.refusal
    assert r.reach_target == 0 and r.candidates[0].why == "the box with the best lower bound"
    assert not r.candidates[0].target_ok and r.candidates[0].lcb < 0.9


def test_an_uncertified_box_s_refusal_shows_the_held_out_figures():
    """The certification's refusal names the held-out test that fails, with its counts, and
    the search's figures of the chosen box; a certified fit carries both sets of tests (rule
    "beats": a shell and two held-out tests)."""
    f, bat, chain = _evidence(4000, 8, lambda f: np.full(len(f), 0.98), lambda f: np.full(len(f), 0.1))
    fit = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng(5), edge="beats")
    assert [t.region for t in fit.search_tests][:2] == ["box", "shell"] and all(t.passed for t in fit.search_tests)
    assert [t.region for t in fit.certify_tests] == ["held-out target", "held-out box"]
    assert fit.certify_tests[0].wins == fit.successes and fit.certify_tests[1].wins == fit.wins
    _s, held = certify_split(4000, 0.5, np.random.default_rng(5))
    worse = bat.copy()
    worse[held] = False
    with pytest.raises(UncertifiedFit) as err:
        fit_contain_box(f, worse, chain, CFG, rng=np.random.default_rng(5), edge="beats")
    r = err.value.refusal
    assert r.stage == "certification" and r.candidates[0].bounds == fit.bounds
    target, paired = r.certification
    assert not target.passed and target.wins == 0 and target.losses == target.n > 0
    assert not paired.passed and paired.wins == 0
    assert "held-out target" in str(err.value) and "FAILS" in str(err.value)


def test_join_probes_concatenates_episode_ranges():
    """join_probes: the parts' evidence in order, their counts summed; parts of another
    behaviour or seed are refused."""
    from pipeline.domainfit import join_probes

    f, bat, chain = _evidence(10, 14, lambda f: np.full(len(f), 0.9), lambda f: np.full(len(f), 0.5))
    a = BehaviourProbes("contain", f[:4], bat[:4], 1, 2, 0, 3, 1, chain_success=chain[:4], path_upper=f[:4] + 1,
                        seed=5)
    b = BehaviourProbes("contain", f[4:], bat[4:], 0, 1, 2, 0, 4, chain_success=chain[4:], path_upper=f[4:] + 1,
                        seed=5)
    j = join_probes([a, b])
    assert np.array_equal(j.features, f) and np.array_equal(j.success, bat) and np.array_equal(j.chain_success, chain)
    assert np.array_equal(j.path_upper, f + 1) and j.n_drawn == a.n_drawn + b.n_drawn
    assert (j.n_unsafe, j.n_lockon_lost, j.n_never_ran, j.n_in_target, j.n_not_handed) == (1, 3, 2, 3, 5)
    with pytest.raises(ValueError, match="different"):
        join_probes([a, dataclasses.replace(b, seed=6)])


def test_the_edge_rule_not_worse_keeps_a_good_bat_s_sparse_edges():
    """Session 14's edge rule "not worse" (not the default: see the test after the next). Starts like the rig's (long-tailed kappa, _rig_like) and paths
    that reach past them (every path kappa + 0.4 m/s): the faces of a box holding the paths
    are judged at the starts' extent, where a long tail leaves few probes. The bat 94 %, the
    chain 75 %, everywhere: the bat is needed and good. The session-10 rule ("beats" in
    every face) refuses it by the count (fewer than 10 pairs in a face), at any box that
    holds the paths; "not worse" (the chain does not beat the bat at an edge, the bat beats
    it over the whole box) certifies a box holding them."""
    from pipeline.containfit import NoContainBox

    rng = np.random.default_rng(15)
    f = _rig_like(rng, 3000)
    bat, chain = rng.random(3000) < 0.94, rng.random(3000) < 0.75
    path = f + np.array([0.0, 0.0, 0.4])
    with pytest.raises(NoContainBox) as err:
        fit_contain_box(f, bat, chain, CFG, path_upper=path, edge="beats")
    r = err.value.refusal
    assert r.stage == "chain" and r.reach_target > 0
    big = {t.region: t for t in r.candidates[0].tests}
    assert big["box"].passed and not big["face kappa_mps"].passed and "needed" in big["face kappa_mps"].why
    fit = fit_contain_box(f, bat, chain, CFG, path_upper=path, edge="not worse")
    assert fit.certified and fit.lcb >= 0.9 and fit.n >= 0.98 * fit.n_certify_probes  # nearly every held-out start
    assert fit.wins > 3 * fit.losses


def test_the_edge_rule_not_worse_still_refuses_a_bat_the_chain_beats_or_equals():
    """"not worse" keeps the whole-box test: arms equal (the bat not needed) give a box on few
    evidence sets (the test above with the arms equal), and a chain that beats the bat over
    a dense region past an edge still ends the box near it."""
    boxes = 0
    for seed in range(30, 50):
        f, bat, chain = _evidence(4000, seed, lambda f: np.full(len(f), 0.97), lambda f: np.full(len(f), 0.97))
        try:
            fit_contain_box(f, bat, chain, CFG, edge="not worse")
            boxes += 1
        except FitError:
            pass
    assert boxes <= 3
    fast = lambda f: f[:, 1] >= 0.7  # noqa: E731
    f, bat, chain = _evidence(8000, 16, lambda f: np.where(fast(f), 0.93, 0.99),
                              lambda f: np.where(fast(f), 0.99, 0.10))
    fit = fit_contain_box(f, bat, chain, CFG, edge="not worse")
    assert 0.65 < fit.bounds["phi_m"] < 0.9, fit.bounds


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_beats_edge_rule_keeps_a_sparse_tail_the_chain_wins_out_of_the_box(seed):
    """review14b's case: a long-tailed kappa whose top 5 % the chain wins every time (the bat
    0 %, the chain 100 % there; below it the bat 99 %, the chain 30 %). The bat is needed
    and good below the tail, so a box exists; its kappa face at the tail holds few pairs.
    "not worse" passes that face for want of power and took 96-150 of the 150 tail probes
    into a certified box; "beats" (the default until session 15) keeps the box's kappa bound
    near the tail's start and at most a fifth of the tail inside."""
    f, bat, chain, tail = _long_tail_chain_wins(seed)
    fit = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng([seed, 9]), edge="beats")
    assert fit.edge == "beats" and fit.certified
    inside = np.all(f < np.array([fit.bounds[k] for k in ("eta_jpkg", "phi_m", "kappa_mps")]), axis=1)
    assert (inside & tail).sum() <= 0.2 * tail.sum(), ((inside & tail).sum(), fit.bounds)


# --- the edge rule "non-inferior" (session 15): face slabs of a share of the box's probes,
# a paired non-inferiority test with a margin fixed in FitConfig, re-run on the held-out half

NI = "non-inferior"


def test_a_non_inferior_face_needs_edge_min_probes_whatever_its_pairs():
    """The slab guard (review15b 9): without discordant pairs the score test alone would pass
    a face from about 25 probes; the rule refuses any slab under edge_min (40) probes, and
    passes one of edge_min with the same (empty) pair counts."""
    from statistics import NormalDist

    from pipeline.containfit import _noninferior, noninferiority_z

    z = NormalDist().inv_cdf(CFG.confidence)
    n = np.arange(20, 61)
    w = lo = np.zeros(n.size, int)
    score_alone = noninferiority_z(n, w, lo, CFG.edge_margin) >= z
    assert score_alone[n < CFG.edge_min].any()  # the guard is what refuses these
    got = _noninferior(w, lo, CFG, z, n)
    assert not got[n < CFG.edge_min].any() and got[n >= CFG.edge_min].all()


def test_the_non_inferiority_score_test_holds_its_level_at_the_margin():
    """noninferiority_z (Tango's paired score test): pairs drawn at the margin's boundary (the
    bat's success exactly edge_margin below the chain's) are declared non-inferior at most
    about 5 % of the time, whatever the discordance; with no discordant pair edge_min probes
    suffice at the default margin, and a chain ahead by twice the margin is refused."""
    from statistics import NormalDist

    from pipeline.containfit import noninferiority_lower, noninferiority_z

    z = NormalDist().inv_cdf(CFG.confidence)
    d = CFG.edge_margin
    rng = np.random.default_rng(151)
    for n in (40, 100):
        for p_l in (d, d + 0.05, d + 0.3):
            m = rng.multinomial(n, [p_l - d, p_l, 1 - 2 * p_l + d], size=40000)
            rate = float(np.mean(noninferiority_z(n, m[:, 0], m[:, 1], d) >= z))
            assert rate <= 0.065, (n, p_l, rate)
    assert float(noninferiority_z(CFG.edge_min, 0, 0, d)) >= z
    assert float(noninferiority_z(200, 10, 50, d)) < z  # the chain 20 points ahead
    # the printed bound inverts the test: a margin just above it passes, just below it fails
    lb = noninferiority_lower(80, 6, 2, CFG.confidence)
    assert float(noninferiority_z(80, 6, 2, -lb + 1e-6)) >= z > float(noninferiority_z(80, 6, 2, -lb - 1e-3))


def _long_tail_chain_wins(seed: int):
    """review14b's case2: kappa exponential, its top 5 % won by the chain
    every time (the bat 0 %, the chain 100 %), below it the bat 99 %, the chain 30 %."""
    n = 3000
    rng = np.random.default_rng([4242, seed])
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.exponential(0.2, n)))
    tail = f[:, 2] >= np.quantile(f[:, 2], 0.95)
    bat = np.where(tail, False, rng.random(n) < 0.99)
    chain = np.where(tail, True, rng.random(n) < 0.30)
    return f, bat, chain, tail


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_non_inferior_rule_keeps_a_sparse_tail_the_chain_wins_out_of_the_box(seed):
    """review14b's long tail under "non-inferior": the kappa face's slab holds at least
    edge_min probes whatever the box, so a box reaching into the tail has the tail's probes
    in its slab, where the chain is 100 points ahead, and fails. The certified box ends where
    "beats" ends it (measured on seeds 0-5: the same kappa bound, 0-32 of the 150 tail
    probes inside); "not worse" took 96-150. It is the default rule since session 16: a fit
    that names none gives the same box."""
    f, bat, chain, tail = _long_tail_chain_wins(seed)
    fit = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng([seed, 9]), edge=NI)
    default = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng([seed, 9]))
    assert default.edge == NI and default.bounds == fit.bounds and default.lcb == fit.lcb
    beats = fit_contain_box(f, bat, chain, CFG, rng=np.random.default_rng([seed, 9]), edge="beats")
    assert fit.edge == NI and fit.certified
    inside = np.all(f < np.array([fit.bounds[k] for k in SHAPE]), axis=1)
    assert (inside & tail).sum() <= 0.25 * tail.sum(), ((inside & tail).sum(), fit.bounds)
    assert fit.bounds["kappa_mps"] <= beats.bounds["kappa_mps"] * 1.1
    assert [t.region for t in fit.certify_tests] == ["held-out target", "held-out box", "held-out face eta_jpkg",
                                                     "held-out face phi_m", "held-out face kappa_mps"]
    kappa = fit.search_tests[-1]
    assert kappa.region == "face kappa_mps" and kappa.n >= CFG.edge_min and kappa.slab.startswith("kappa_mps >= ")
    assert kappa.bound is not None and kappa.bound >= -CFG.edge_margin and kappa.rule == NI


def _as_good_to_the_extent(seed: int):
    """Rig-like starts (_rig_like) with paths past them (path kappa = start + 0.3 m/s); above
    kappa's 80 % quantile the bat and the chain are equally good (99 % each: few discordant
    pairs), below it the bat 97 %, the chain 40 %: the bat is needed below and as good as
    the chain up to the data's extent."""
    rng = np.random.default_rng([16, seed])
    f = _rig_like(rng, 3000)
    hi = f[:, 2] >= np.quantile(f[:, 2], 0.8)
    bat = rng.random(3000) < np.where(hi, 0.99, 0.97)
    chain = rng.random(3000) < np.where(hi, 0.99, 0.40)
    return f, bat, chain, f + np.array([0.0, 0.0, 0.3])


def test_the_non_inferior_rule_certifies_a_bat_as_good_as_the_chain_to_the_data_s_extent():
    """Where the bat is as good as the chain at the data's extent, "beats" refuses by the face
    count (fewer than 10 discordant pairs: it cannot show superiority where both succeed),
    and "non-inferior" certifies a box holding the paths, on most evidence sets (measured:
    seeds 1-5 certified, seed 0 refused by its held-out kappa face, 0 of 1 pairs with 41
    probes: the price of the margin test's power)."""
    from pipeline.containfit import NoContainBox

    certified = 0
    for seed in (1, 2, 3):
        f, bat, chain, path = _as_good_to_the_extent(seed)
        with pytest.raises(NoContainBox) as err:
            fit_contain_box(f, bat, chain, CFG, path_upper=path, edge="beats")
        assert err.value.refusal.stage == "chain" and err.value.refusal.edge == "beats"
        try:
            fit = fit_contain_box(f, bat, chain, CFG, path_upper=path, edge=NI)
        except UncertifiedFit:
            continue
        assert fit.lcb >= 0.9 and fit.n >= 0.99 * fit.n_certify_probes  # nearly every held-out start
        assert fit.bounds["kappa_mps"] > f[:, 2].max()  # the paths past the starts are held
        certified += 1
    assert certified >= 2


def test_the_non_inferior_rule_re_runs_the_edge_tests_on_the_held_out_half():
    """The held-out half is tested at the edges too: the chain made to win every held-out
    probe in the top of kappa refuses the search's box at [certification], naming the
    held-out kappa face; the search's figures are unchanged."""
    f, bat, chain, path = _as_good_to_the_extent(1)
    fit = fit_contain_box(f, bat, chain, CFG, path_upper=path, edge=NI, rng=np.random.default_rng(5))
    assert fit.certified
    _s, held = certify_split(len(f), 0.5, np.random.default_rng(5))
    top = np.zeros(len(f), dtype=bool)
    top[held[f[held, 2] >= np.quantile(f[held, 2], 0.9)]] = True
    worse_bat, better_chain = np.where(top, False, bat), np.where(top, True, chain)
    with pytest.raises(UncertifiedFit) as err:
        fit_contain_box(f, worse_bat, better_chain, CFG, path_upper=path, edge=NI, rng=np.random.default_rng(5))
    r = err.value.refusal
    assert r.stage == "certification" and r.edge == NI and err.value.fit.bounds == fit.bounds
    bad = [t.region for t in r.certification if not t.passed]
    assert "held-out face kappa_mps" in bad and "non-inferior" in str(err.value)


def test_the_non_inferior_rule_accepts_a_deficit_under_its_margin_and_refuses_one_over_it():
    """Session 13's known answer (the refusal test above: past phi 0.7 m the chain 99 %, the bat
    96 %): a deficit of 3 points is under the margin (edge_margin 0.1), so "non-inferior"
    certifies the box to phi's extent, which "beats" refuses (review14b case3b; the price
    of a margin, README). A deficit of 12 points past phi 0.7 m (the bat 87 %) ends the box
    near 0.7 m, and with the chain requiring phi > 0.9 m no box is certified. With the arms
    equal (97 % each) a certified box on at most 2 of 20 evidence sets."""
    def case(p_far):
        rng = np.random.default_rng(12)
        n = 6000
        f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.uniform(0, 2.0, n)))
        bat = rng.random(n) < np.where(f[:, 1] >= 0.7, p_far, 0.96)
        chain = rng.random(n) < np.where(f[:, 1] >= 0.7, 0.99, 0.10)
        return f, bat, chain

    f, bat, chain = case(0.96)
    assert fit_contain_box(f, bat, chain, CFG, min_bounds=(0.0, 0.9, 0.0), edge=NI).bounds["phi_m"] > 0.99
    f, bat, chain = case(0.87)
    assert 0.7 < fit_contain_box(f, bat, chain, CFG, edge=NI).bounds["phi_m"] < 0.8
    with pytest.raises(FitError) as err:
        fit_contain_box(f, bat, chain, CFG, min_bounds=(0.0, 0.9, 0.0), edge=NI)
    assert err.value.refusal.edge == NI
    boxes = 0
    for seed in range(4, 24):
        f, bat, chain = _evidence(4000, seed, lambda f: np.full(len(f), 0.97), lambda f: np.full(len(f), 0.97))
        try:
            fit_contain_box(f, bat, chain, CFG, edge=NI)
            boxes += 1
        except FitError:
            pass
    assert boxes <= 2


def test_a_not_worse_face_shows_the_chain_s_share_and_a_pass_by_count():
    """review14b 6: a "not worse" face's printout carries the chain's share lower bound (the
    figure the rule decides on) beside the bat's, and says when it passed by the count."""
    from pipeline.containfit import NoContainBox

    f, bat, chain = _evidence(600, 13, lambda f: np.full(len(f), 0.999), lambda f: np.full(len(f), 0.97))
    try:
        fit = fit_contain_box(f, bat, chain, CFG, edge="not worse")
        tests = fit.search_tests
    except (NoContainBox, UncertifiedFit) as exc:
        tests = exc.refusal.candidates[0].tests
    face = [t for t in tests if t.region.startswith("face")][0]
    assert face.bound is not None and "the chain's share lower bound" in face.describe()
    assert face.rule == "not worse"
    if face.wins + face.losses < CFG.min_shell:
        assert "passes by the count" in face.describe()


def test_the_face_slabs_match_a_direct_count():
    """containfit._slabs (cumulative histograms over every box) against a direct count on the
    probes for random boxes: the slab of face j is the fewest grid steps inward from the face
    holding max(edge_share x the box's probes, edge_min) of the box's starts; in it the pairs
    only the bat won (its path inside the box) and only the chain won."""
    from pipeline.containfit import _slabs

    rng = np.random.default_rng(152)
    n = 900
    si = np.column_stack([rng.integers(0, 13, n), rng.integers(0, 11, n), (rng.exponential(3, n)).astype(int)])
    si = np.minimum(si, [12, 10, 14])
    pi = np.minimum(si + rng.integers(0, 3, (n, 3)) * (rng.random((n, 1)) < 0.3), [12, 10, 14])
    s, c = rng.random(n) < 0.9, rng.random(n) < 0.6
    shape = (14, 12, 16)
    cfg = FitConfig(target=0.9, edge_share=0.05, edge_min=25)
    got = _slabs(si, pi, s, c, shape, cfg)
    for _ in range(300):
        i = tuple(int(rng.integers(0, m - 1)) for m in shape)
        inside = np.all(si <= np.array(i), axis=1)
        path_in = np.all(pi <= np.array(i), axis=1)
        need = max(math.ceil(cfg.edge_share * inside.sum() - 1e-9), cfg.edge_min)
        for j in range(3):
            n_s, w_s, l_s, t_s = (x[i] for x in got[j])
            t = next((t for t in range(1, shape[j] + 1) if (inside & (si[:, j] > i[j] - t)).sum() >= need), 0)
            slab = inside & (si[:, j] > i[j] - t) if t else inside
            assert t_s == t and n_s == slab.sum(), (i, j)
            assert w_s == (slab & s & ~c & path_in).sum() and l_s == (slab & c & ~(s & path_in)).sum(), (i, j)


def test_a_non_inferior_refusal_at_the_target_shows_the_best_box_s_own_slabs():
    """A bat below the target everywhere (85 %) is refused at [target] under "non-inferior"
    too; the box of the best lower bound is shown with its own face slabs (edge_min or more
    probes each, grown from its faces; before, the slabs of a box that could not pass were
    not computed and it showed the whole box)."""
    from pipeline.containfit import NoContainBox

    f, bat, chain = _evidence(4000, 3, lambda f: np.full(len(f), 0.85), lambda f: np.full(len(f), 0.1))
    with pytest.raises(NoContainBox, match=r"\[target\]") as err:
        fit_contain_box(f, bat, chain, CFG, edge=NI)
    r = err.value.refusal
    assert r.edge == NI and r.reach_target == 0
    faces = [t for t in r.candidates[0].tests if t.region.startswith("face")]
    assert len(faces) == 3 and all(CFG.edge_min <= t.n <= r.candidates[0].n for t in faces)
    assert all(t.slab and t.slab != "the whole box" for t in faces), [t.slab for t in faces]


def test_the_packaged_fitted_containment_deployment_carries_a_certified_bat_box():
    """dpp/defaults/deployment_contain_fitted.json (bench_domainfit --behaviour contain --out on
    the containment rig, review17a): only the bat's domain differs from deployment_contain.json;
    its held-out evidence is certified by the containing rule with the one-sided Wilson bound it
    records at or above the target, the bat beat the chain there, its fresh probes reach the
    target, and the note names the fit's seed and rig. The session-16 file kept beside it
    (fixtures/deployment_contain_band_fitted.json) passes the same checks."""
    import json
    from pathlib import Path

    from ingest.deployment import read_deployment
    from pipeline.fitbase import wilson_lower

    fx = Path(__file__).resolve().parent.parent / "fixtures"
    hand = read_deployment(fx / "deployment_contain.json").spec
    for name, seed, rig in (("deployment_contain_fitted.json", 6637, "fixtures/sim_contain.toml"),
                            ("deployment_contain_band_fitted.json", 6651, "fixtures/sim_contain_nogate.toml")):
        doc = json.loads((fx / name).read_text())
        fitted = read_deployment(fx / name).spec
        assert set(doc["evidence"]) == {"contain"}
        for b in fitted.behaviours:
            h = next(x for x in hand.behaviours if x.name == b.name)
            assert dataclasses.replace(b, domain=h.domain) == h, (name, b.name)
            assert (b.domain == h.domain) == (b.name != "contain"), (name, b.name)
        e = doc["evidence"]["contain"]
        assert e["certified"] is True and e["edge_rule"] == "non-inferior"
        lcb = float(wilson_lower(np.array([e["successes"]]), np.array([e["n"]]), 0.95)[0])
        assert e["lcb"] == pytest.approx(lcb) and lcb >= 0.9, name
        assert e["wins"] > e["losses"], name
        assert e["fresh_successes"] >= 0.9 * e["fresh_inside"] > 0, name
        assert f"seed {seed}" in doc["note"] and f"rig {rig}" in doc["note"], name
