"""benchmarks/bench_domaincheck.py's scoring: invocations from the mode samples, the truth
at their start, success as reaching the handover's domain (its own code)."""
from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

from bench_domaincheck import inside, invocations, score  # noqa: E402

G = 9.81


def _truth(t, x, y, z, vx=0.0, vy=0.0, vz=0.0):
    n = len(t)
    f = lambda v: np.broadcast_to(np.asarray(v, float), (n,))  # noqa: E731
    return np.column_stack([t, f(x), f(y), f(z), f(vx), f(vy), f(vz)])


def test_invocations_are_runs_of_one_row_with_holds_skipped():
    t = np.arange(8.0)
    rows = np.array([-1, 2, 2, -1, 2, 1, 1, 0])
    assert invocations(t, rows) == [(2, 1.0, 4.0), (1, 5.0, 6.0), (0, 7.0, 7.0)]


def test_inside_is_strict_about_the_goal():
    tr = _truth([0.0, 0.1, 0.2], [0.6, 0.75, 0.6], 0.0, 0.0, [0.0, 0.0, 0.5])
    assert inside(tr, np.array([0.6, 0.0, 0.0]), np.array([1.0, 0.1, 0.5]), G).tolist() == [True, False, False]


def test_success_is_the_truth_reaching_the_handover_domain_before_the_composite_gives_up():
    """Behaviour 'far' (row 1) hands over to 'near' (row 0, the task goal): its invocation
    succeeds when the true ball enters near's box before the next invocation ends (that of
    near) or starts (any other); an invocation started outside far's box is counted apart."""
    names = ["near", "far"]
    goals = {"near": np.array([0.6, 0.0, 0.0]), "far": np.array([0.6, 0.0, 0.0])}
    uppers = {"near": np.array([np.inf, 0.05, np.inf]), "far": np.array([np.inf, 0.5, np.inf])}
    handover = {"near": None, "far": "near"}
    t = np.linspace(0.0, 1.0, 101)
    closing = _truth(t, 0.6, 0.3 - 0.3 * t, 0.1)        # reaches phi < 0.05 at t > 0.83
    ep_ok = (0, "success", closing, np.array([0.1, 0.5, 0.9]), np.array([1, 1, 0]))
    ep_short = (1, "dropped", closing, np.array([0.1, 0.5]), np.array([1, -1]))  # ran last, truth gets there
    standing = _truth(t, 0.6, 0.3, 0.1)
    ep_fail = (2, "dropped", standing, np.array([0.1, 0.5]), np.array([1, 0]))
    ep_out = (3, "dropped", _truth(t, 0.6, 0.7, 0.1), np.array([0.1]), np.array([1]))
    tally = score([ep_ok, ep_short, ep_fail, ep_out], names, goals, uppers, handover, G)
    assert tally["far"] == [3, 2, 1]
    # near ran last in a success (ok), and in a drop started outside its box (phi 0.3)
    assert tally["near"] == [1, 1, 1]
