"""Features of a ball state relative to the task goal (SCIENCE.md "Domains, goals").

eta   [J/kg] vertical energy  g (z - z_g) + zdot^2 / 2
phi   [m]    horizontal position error  |(x, y) - (x_g, y_g)|
kappa [m/s]  horizontal speed  |(xdot, ydot)|

A ball state b is a (6,) array (x, y, z, xdot, ydot, zdot) in m and m/s.
The switching rule is evaluated by ``choose_mode``: a priority list of boxes in feature
space (one per behaviour, in backchaining order, built by pipeline.composition); the
first box that contains the features wins. The simulator, the live controller and the
offline relabelling all call this one function.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .modes import CATCH, HOLD, JUGGLE, MODE_NAMES, PALM  # noqa: F401 (the codes, defined once)


@njit(cache=True, inline="always")
def features(b, goal_x: float, goal_y: float, goal_z: float, g: float):
    """(eta [J/kg], phi [m], kappa [m/s]) of ball state b relative to the goal point [m]."""
    eta, phi = eta_phi(b, goal_x, goal_y, goal_z, g)
    kappa = math.hypot(b[3], b[4])
    return eta, phi, kappa


@njit(cache=True, inline="always")
def eta_phi(b, goal_x: float, goal_y: float, goal_z: float, g: float):
    """features' (eta [J/kg], phi [m])."""
    eta = g * (b[2] - goal_z) + 0.5 * b[5] * b[5]
    phi = math.hypot(b[0] - goal_x, b[1] - goal_y)
    return eta, phi


@njit(cache=True, inline="always")
def kappa_kept(b, memo) -> float:
    """features' kappa = hypot(b[3], b[4]) [m/s], kept in memo (3,): the (xdot, ydot) it was
    last taken of and its value (zeros: hypot(0, 0) = 0). The control step's estimate keeps
    its horizontal velocity between measurements in flight, so at 1 kHz most steps find it
    kept. The same value bit for bit: libm's hypot depends on |xdot|, |ydot| only, and == is
    true only for the same magnitudes (NaN never: taken afresh)."""
    if b[3] == memo[0] and b[4] == memo[1]:
        return memo[2]
    kappa = math.hypot(b[3], b[4])
    memo[0] = b[3]
    memo[1] = b[4]
    memo[2] = kappa
    return kappa


@njit(cache=True)
def choose_mode(eta: float, phi: float, kappa: float, bounds, modes) -> int:
    """Mode id of the first behaviour whose box contains (eta, phi, kappa).

    bounds (n, 3): strict upper bounds on (eta, phi, kappa) per behaviour in priority order
    (inf where a feature is unconstrained); modes (n,) their ids. Returns HOLD when no box
    contains the state (cannot happen when the last behaviour's domain is everything)."""
    for i in range(bounds.shape[0]):
        if eta < bounds[i, 0] and phi < bounds[i, 1] and kappa < bounds[i, 2]:
            return modes[i]
    return HOLD


@njit(cache=True)
def features_table(states, goal_x: float, goal_y: float, goal_z: float, g: float):
    """Features for states (n, 6): returns (n, 3) array of (eta, phi, kappa)."""
    out = np.empty((states.shape[0], 3))
    for i in range(states.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = features(states[i], goal_x, goal_y, goal_z, g)
    return out


@njit(cache=True)
def choose_modes(feats, bounds, modes):
    """choose_mode over rows of feats (n, 3); returns (n,) int64 mode ids."""
    out = np.empty(feats.shape[0], dtype=np.int64)
    for i in range(feats.shape[0]):
        out[i] = choose_mode(feats[i, 0], feats[i, 1], feats[i, 2], bounds, modes)
    return out
