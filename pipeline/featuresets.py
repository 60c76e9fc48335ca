"""The sets of the composition in feature space (eta [J/kg], phi [m], kappa [m/s]; see
pipeline.features): ``Box`` (a set lo <= feature < hi per feature; domains are open
upper-bounded boxes, goal sets small boxes about a point), ``GoalOrbit`` (a behaviour's
goal placed in the world, so that it can be read in another behaviour's features) and
``Behaviour`` (name, domain, goal, mode). pipeline.composition builds the prepares graph
and the backchained order over them. Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import DppError

FEATURES = ("eta", "phi", "kappa")
UNITS = ("J/kg", "m", "m/s")

#: Half-widths (eta [J/kg], phi [m], kappa [m/s]) of the tiny box that represents a point goal.
GOAL_TOL = (0.01, 0.001, 0.001)


class CompositionError(DppError):
    """A set of behaviours does not compose: unreachable behaviour, no task goal, bad table."""


def _num(x: float, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
        raise CompositionError(f"{what}: expected a number (inf allowed), got {x!r}")
    return float(x)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in feature space: lo <= feature < hi for each feature.

    Upper bounds (strict) eta_jpkg [J/kg], phi_m [m], kappa_mps [m/s]; math.inf means
    unconstrained. Lower bounds (closed) default to -inf; domains must keep them at -inf
    (choose_mode evaluates upper bounds only), goal boxes use them. ``labels`` names the
    upper bounds in messages, e.g. ("K4", "K2", "K3"); "" for none.
    """

    eta_jpkg: float = math.inf
    phi_m: float = math.inf
    kappa_mps: float = math.inf
    eta_min_jpkg: float = -math.inf
    phi_min_m: float = -math.inf
    kappa_min_mps: float = -math.inf
    labels: tuple[str, str, str] = field(default=("", "", ""), compare=False)  # names in messages only

    def __post_init__(self) -> None:
        for name in ("eta_jpkg", "phi_m", "kappa_mps", "eta_min_jpkg", "phi_min_m", "kappa_min_mps"):
            object.__setattr__(self, name, _num(getattr(self, name), f"Box.{name}"))
        if len(self.labels) != 3 or not all(isinstance(s, str) for s in self.labels):
            raise CompositionError(f"Box.labels: expected 3 strings, got {self.labels!r}")
        object.__setattr__(self, "labels", tuple(self.labels))

    @classmethod
    def around(cls, eta_jpkg: float, phi_m: float, kappa_mps: float,
               tol: Sequence[float] = GOAL_TOL) -> "Box":
        """Tiny box [v - tol, v + tol) around the point goal (eta [J/kg], phi [m], kappa [m/s])."""
        c = (eta_jpkg, phi_m, kappa_mps)
        if len(tol) != 3 or any(not (t > 0 and math.isfinite(t)) for t in tol):
            raise CompositionError(f"goal tolerance: expected 3 finite positive numbers, got {tuple(tol)!r}")
        for v, f in zip(c, FEATURES):
            if not math.isfinite(_num(v, f"goal {f}")):
                raise CompositionError(f"goal {f}: expected a finite number, got {v!r}")
        return cls(c[0] + tol[0], c[1] + tol[1], c[2] + tol[2], c[0] - tol[0], c[1] - tol[1], c[2] - tol[2])

    def upper(self) -> tuple[float, float, float]:
        """Strict upper bounds (eta [J/kg], phi [m], kappa [m/s])."""
        return (self.eta_jpkg, self.phi_m, self.kappa_mps)

    def lower(self) -> tuple[float, float, float]:
        """Closed lower bounds (eta [J/kg], phi [m], kappa [m/s])."""
        return (self.eta_min_jpkg, self.phi_min_m, self.kappa_min_mps)

    def is_empty(self) -> bool:
        """True when some lower bound is not below its upper bound (the set is empty)."""
        return any(lo >= hi for lo, hi in zip(self.lower(), self.upper()))

    def is_everything(self) -> bool:
        """True when no feature is constrained."""
        return all(h == math.inf for h in self.upper()) and all(lo == -math.inf for lo in self.lower())

    def contains(self, eta: float, phi: float, kappa: float) -> bool:
        """Point membership: lo <= x < hi for (eta [J/kg], phi [m], kappa [m/s])."""
        return (self.eta_min_jpkg <= eta < self.eta_jpkg and self.phi_min_m <= phi < self.phi_m
                and self.kappa_min_mps <= kappa < self.kappa_mps)

    def contains_box(self, other: "Box") -> bool:
        """Set inclusion other subset self (an empty box is inside every box)."""
        if other.is_empty():
            return True
        return (all(o >= s for o, s in zip(other.lower(), self.lower()))
                and all(o <= s for o, s in zip(other.upper(), self.upper())))


@dataclass(frozen=True)
class GoalOrbit:
    """Where a behaviour's goal lies in the world, so that it can be read in the features
    of another behaviour with another goal point: the behaviour's feature origin (x_m, y_m,
    z_m) [m], the height top_z_m [m] of the ball centre at the top of its goal orbit (at
    rest on the blade: the ball radius), gravity [m/s^2] and the half-widths of the goal box
    (eta [J/kg], phi [m], kappa [m/s])."""

    x_m: float
    y_m: float
    z_m: float
    top_z_m: float
    gravity_mps2: float
    tol: tuple[float, float, float] = GOAL_TOL

    def box_in(self, other: "GoalOrbit") -> Box:
        """This goal as a box in the features of ``other``'s origin: eta = g (top - z_o),
        phi = the horizontal distance of the goal points, kappa = 0 (the ball stops moving
        sideways at a goal)."""
        return Box.around(self.gravity_mps2 * (self.top_z_m - other.z_m),
                          math.hypot(self.x_m - other.x_m, self.y_m - other.y_m), 0.0, self.tol)


@dataclass(frozen=True)
class Behaviour:
    """One constituent controller: its mode id (pipeline.features), domain D and goal set G
    (both Boxes in its own feature space); ``is_task_goal`` when G is the task goal itself;
    ``orbit`` (optional) places the goal in the world, for deployments whose behaviours have
    different goal points (``goal_in``)."""

    name: str
    mode_id: int
    domain: Box
    goal: Box
    is_task_goal: bool = False
    orbit: GoalOrbit | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise CompositionError(f"Behaviour.name: expected a non-empty string, got {self.name!r}")
        if isinstance(self.mode_id, bool) or not isinstance(self.mode_id, (int, np.integer)):
            raise CompositionError(f"behaviour {self.name!r}: mode_id must be an int, got {self.mode_id!r}")
        object.__setattr__(self, "mode_id", int(self.mode_id))
        if not isinstance(self.domain, Box) or not isinstance(self.goal, Box):
            raise CompositionError(f"behaviour {self.name!r}: domain and goal must be Box instances")
