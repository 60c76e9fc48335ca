"""Shared test configuration.

Hypothesis's "too slow" health check measures wall time of input generation; on a
loaded two-core machine (CI, or several jobs at once) the first draw can include
numba compilation and takes tens of seconds, which says nothing about the code under
test. Deadlines are off for the same reason; every property keeps its own
max_examples.
"""
from hypothesis import HealthCheck, settings

settings.register_profile(
    "dpp", suppress_health_check=[HealthCheck.too_slow], deadline=None
)
settings.load_profile("dpp")
