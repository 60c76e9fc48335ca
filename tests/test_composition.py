"""Composition: prepares graph, backchaining, cells, priority table, chain checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.composition import (Behaviour, Box, CompositionError, backchain, backchain_partial,
                                  cell_of, check_chain, composite_order, default_behaviours,
                                  prepares_graph, priority_table, switching_rule)
from pipeline.errors import ThresholdsError
from pipeline.features import CATCH, JUGGLE, PALM, choose_mode
from pipeline.params import Deployment, Physics, Thresholds


def literal_rule(eta: float, phi: float, kappa: float, th: Thresholds) -> int:
    """SCIENCE.md: palm if eta<K1 else catch if phi<K2 and kappa<K3 and eta<K4 else juggle."""
    if eta < th.k1_jpkg:
        return PALM
    if phi < th.k2_m and kappa < th.k3_mps and eta < th.k4_jpkg:
        return CATCH
    return JUGGLE


# ---------------------------------------------------------------- Box

def test_box_contains_is_strict_above_closed_below():
    box = Box(1.0, 2.0, 3.0, eta_min_jpkg=-1.0)
    assert box.contains(0.999, 1.999, 2.999)
    assert not box.contains(1.0, 0.0, 0.0)
    assert not box.contains(0.0, 2.0, 0.0)
    assert not box.contains(0.0, 0.0, 3.0)
    assert box.contains(-1.0, 0.0, 0.0) and not box.contains(-1.0001, 0.0, 0.0)
    assert Box().contains(1e300, 1e300, 1e300) and Box().is_everything()


def test_box_inclusion():
    d = Box(9.0, 0.06, 0.25)
    assert d.contains_box(Box.around(7.85, 0.0, 0.0))
    assert not d.contains_box(Box.around(8.995, 0.0, 0.0))  # upper end 9.005 sticks out
    assert d.contains_box(Box(9.0, 0.06, 0.25))  # {x<a} subset {x<a}
    assert not Box(1.0, 1.0, 1.0, eta_min_jpkg=0.0).contains_box(Box(0.5, 0.5, 0.5))  # lower bound
    assert d.contains_box(Box(20.0, 1.0, 1.0, eta_min_jpkg=30.0))  # empty set is inside anything
    assert Box().contains_box(d) and not d.contains_box(Box())


def test_box_rejects_nan_and_bad_tolerance():
    with pytest.raises(CompositionError, match="eta_jpkg"):
        Box(math.nan)
    with pytest.raises(CompositionError, match="tolerance"):
        Box.around(1.0, 0.0, 0.0, tol=(0.0, 0.1, 0.1))


# ---------------------------------------------------------------- generic graphs

def _synthetic():
    """A task; B and D prepare A; C (unbounded) prepares B only; E's goal lies outside A, B, D."""
    a = Behaviour("A", 10, Box(1.0, 1.0, 1.0), Box.around(0.1, 0.1, 0.1), is_task_goal=True)
    b = Behaviour("B", 11, Box(2.0, 2.0, 2.0), Box.around(0.5, 0.5, 0.5))
    c = Behaviour("C", 12, Box(), Box.around(1.5, 1.5, 1.5))
    d = Behaviour("D", 13, Box(1.5, 1.5, 1.5), Box.around(0.2, 0.2, 0.2))
    e = Behaviour("E", 14, Box(100.0, 100.0, 100.0), Box.around(50.0, 50.0, 50.0))
    return a, b, c, d, e


def test_four_behaviour_graph_orders_breadth_first():
    a, b, c, d, _ = _synthetic()
    for inputs in ([c, d, b, a], [a, b, c, d], [b, c, a, d]):
        order = backchain(inputs)
        names = [x.name for x in order]
        # layer 0: A; layer 1: B and D (both prepare A; D's domain is inside B's -> D first); layer 2: C
        assert names == ["A", "D", "B", "C"], names
        assert check_chain(order) == []
    g = prepares_graph([a, b, c, d])
    assert g == {"A": ["B", "C", "D"], "B": ["A", "C", "D"], "C": ["B"], "D": ["A", "B", "C"]}
    bounds, modes = priority_table(backchain([a, b, c, d]))
    assert bounds.dtype == np.float64 and bounds.shape == (4, 3) and bounds.flags.c_contiguous
    assert modes.dtype == np.int64 and modes.tolist() == [10, 13, 11, 12]
    assert np.isinf(bounds[3]).all()


def test_unreachable_behaviour_is_reported():
    a, b, c, d, e = _synthetic()
    ordered, unreached = backchain_partial([a, b, d, e])
    assert [x.name for x in ordered] == ["A", "D", "B"] and [x.name for x in unreached] == ["E"]
    with pytest.raises(CompositionError, match=r"never reaches E \(E: does not prepare A: goal eta up to 50"):
        backchain([a, b, d, e])
    with pytest.raises(CompositionError, match="no behaviour has the task goal"):
        backchain([b, c])
    assert [x.name for x in composite_order([e, a, b, d])] == ["A", "D", "B", "E"]
    # with the unbounded C in the set, E's goal lies in C's domain and E becomes reachable
    assert [x.name for x in backchain([a, b, c, d, e])] == ["A", "D", "B", "C", "E"]


def test_duplicate_names_rejected():
    a, b, *_ = _synthetic()
    with pytest.raises(CompositionError, match="twice"):
        backchain([a, b, Behaviour("B", 1, Box(), Box())])


def test_check_chain_reports_first_not_task_goal_and_coverage():
    a, b, c, d, _ = _synthetic()
    problems = check_chain([b, a])
    assert any("B is first" in p for p in problems)
    problems = check_chain([a, d, b])  # nothing unbounded
    assert any("HOLD" in p for p in problems)
    assert check_chain([]) != []


# ---------------------------------------------------------------- the three behaviours

def test_default_order_is_palm_catch_juggle():
    order = backchain(default_behaviours(Thresholds(), Deployment(), Physics()))
    assert [b.name for b in order] == ["palm", "catch", "juggle"]
    assert [b.mode_id for b in order] == [PALM, CATCH, JUGGLE]
    assert check_chain(order) == []
    g = prepares_graph(order)
    assert "palm" in g["catch"] and "catch" in g["juggle"] and "palm" not in g["juggle"]


def test_default_goals_in_feature_space():
    g, r = Physics().gravity_mps2, Physics().ball_radius_m
    palm, catch, juggle = default_behaviours(Thresholds())
    assert palm.is_task_goal and not catch.is_task_goal and not juggle.is_task_goal
    assert palm.goal.contains(g * r, 0.0, 0.0)
    assert catch.goal.contains(g * (0.10 + r), 0.0, 0.0)
    assert juggle.goal.contains(g * (0.8 + r), 0.0, 0.0)
    assert juggle.domain.is_everything()


def test_broken_link_k4_reported():
    th = Thresholds(k4_jpkg=7.0)
    order = composite_order(default_behaviours(th))
    assert [b.name for b in order] == ["palm", "catch", "juggle"]
    problems = check_chain(order)
    assert len(problems) == 1
    assert problems[0].startswith("juggle does not prepare catch: goal eta up to")
    assert "K4=7.0" in problems[0]
    with pytest.raises(CompositionError, match="juggle"):
        backchain(default_behaviours(th))


def test_broken_link_k1_reported():
    problems = check_chain(composite_order(default_behaviours(Thresholds(k1_jpkg=0.9))))
    assert len(problems) == 1 and problems[0].startswith("catch does not prepare palm") and "K1=0.9" in problems[0]


def test_switching_rule_is_the_one_table_and_its_problems():
    th = Thresholds(k4_jpkg=7.0)
    rule = switching_rule(th)
    bounds, modes = priority_table(composite_order(default_behaviours(th)))
    np.testing.assert_array_equal(rule.bounds, bounds)
    np.testing.assert_array_equal(rule.modes, modes)
    assert rule.problems == tuple(check_chain(composite_order(default_behaviours(th))))
    assert len(rule.problems) == 1 and rule.thresholds == th and rule.probe == ""
    assert not rule.bounds.flags.writeable and not rule.modes.flags.writeable
    assert rule.mode(8.0, 0.0, 0.0) == JUGGLE and rule.mode(5.0, 0.01, 0.01) == CATCH and rule.mode(1.0, 1, 1) == PALM
    assert switching_rule(Thresholds()).problems == ()
    probe = switching_rule(Thresholds(), probe="catch")
    assert list(probe.modes) == [CATCH] and np.all(np.isinf(probe.bounds)) and probe.problems == ()
    assert probe.mode(100.0, 5.0, 5.0) == CATCH
    with pytest.raises(CompositionError, match="toss"):
        switching_rule(Thresholds(), probe="toss")


def test_default_behaviours_validates_thresholds():
    with pytest.raises(ThresholdsError, match="k2_m"):
        default_behaviours(Thresholds(k2_m=-0.1))
    with pytest.raises(ThresholdsError, match="k3_mps"):
        default_behaviours(Thresholds(k3_mps=math.nan))


pos = st.floats(min_value=1e-3, max_value=20.0, allow_nan=False)
feat = st.tuples(st.floats(-30.0, 30.0), st.floats(0.0, 0.5), st.floats(0.0, 2.0))


@settings(max_examples=300, deadline=None)
@given(th=st.builds(Thresholds, pos, pos, pos, pos), pts=st.lists(feat, min_size=1, max_size=20))
def test_priority_table_equals_literal_rule(th, pts):
    order = composite_order(default_behaviours(th))
    bounds, modes = priority_table(order)
    for eta, phi, kappa in pts:
        # also probe the boundaries exactly
        for e in (eta, th.k1_jpkg, th.k4_jpkg):
            want = literal_rule(e, phi, kappa, th)
            assert choose_mode(e, phi, kappa, bounds, modes) == want
            assert cell_of(order, e, phi, kappa).mode_id == want


@settings(max_examples=100, deadline=None)
@given(pts=st.lists(feat, min_size=1, max_size=20))
def test_cells_are_first_box_wins(pts):
    a, b, c, d, _ = _synthetic()
    order = backchain([a, b, c, d])
    bounds, modes = priority_table(order)
    for p in pts:
        cell = cell_of(order, *p)
        # domain minus the domains claimed before it
        i = order.index(cell)
        assert cell.domain.contains(*p) and not any(o.domain.contains(*p) for o in order[:i])
        assert choose_mode(*p, bounds, modes) == cell.mode_id


def test_priority_table_rejects_lower_bounds():
    with pytest.raises(CompositionError, match="lower bound"):
        priority_table([Behaviour("x", 0, Box(1.0, eta_min_jpkg=0.0), Box(), True)])
