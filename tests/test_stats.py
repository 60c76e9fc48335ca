"""Binomial statistics against closed forms and known values."""

import math

import numpy as np
from hypothesis import given, strategies as st

from pipeline.stats import binom_cdf, mcnemar_exact, sign_test, wilson_interval


def test_binom_cdf_matches_direct_sum():
    for n in (1, 5, 20, 60):
        for k in range(-1, n + 1):
            direct = sum(math.comb(n, i) for i in range(0, k + 1)) / 2 ** n if k >= 0 else 0.0
            assert abs(binom_cdf(k, n) - direct) < 1e-12


def test_mcnemar_known_values():
    assert mcnemar_exact(0, 0) == 1.0
    assert abs(mcnemar_exact(0, 10) - 2 / 1024) < 1e-15  # all ten discordant pairs one way
    assert abs(mcnemar_exact(3, 7) - 2 * sum(math.comb(10, i) for i in range(4)) / 1024) < 1e-12
    assert mcnemar_exact(5, 5) == 1.0


def test_sign_test_drops_zeros():
    assert sign_test([0, 0, 1]) == mcnemar_exact(1, 0)
    assert sign_test(np.r_[np.ones(9), -1.0]) == mcnemar_exact(9, 1)


@given(st.integers(0, 500), st.integers(1, 500))
def test_wilson_interval_contains_the_rate(k, n):
    k = min(k, n)
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
