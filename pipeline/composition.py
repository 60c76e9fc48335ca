"""Sequential composition of behaviours: the "prepares" graph and backchaining
(SCIENCE.md "Domains, goals and the composite controller").

Everything here lives in feature space (eta [J/kg], phi [m], kappa [m/s]) as computed by
pipeline.features.features: eta = g (z - z_g) + zdot^2 / 2 of the ball centre relative to
the goal point, phi the horizontal distance to the goal point, kappa the horizontal speed.

* A ``Box`` (pipeline.featuresets, with ``GoalOrbit`` and ``Behaviour``) is a set {lo <= feature < hi} per feature. Domains are open upper-bounded boxes
  (lower bounds -inf), the only kind pipeline.features.choose_mode can evaluate. Goal sets
  are small boxes around the point a behaviour converges to (``Box.around``).
* Behaviour 1 *prepares* behaviour 2 when its goal lies inside the other's domain,
  G_1 subset D_2 (``prepares``; self-loops are not edges of the graph).
* ``backchain`` orders behaviours breadth-first from those whose goal is the task goal:
  layer 0 = the task-goal behaviours, layer k+1 = the not yet ordered behaviours that
  prepare an ordered one. Inside one layer a behaviour whose domain strictly contains the
  domain of another of the same layer comes after it (narrow domains first, otherwise a
  general behaviour would claim the whole cell of a specific one), ties in input order.
* Behaviours that backchaining never reaches are an error of the composition:
  ``backchain`` raises ``CompositionError`` naming each of them and why it prepares none
  of the ordered ones; ``backchain_partial`` returns (ordered, unreached) instead, and
  ``composite_order`` appends the unreached ones (narrow first) so that a controller can
  still run a broken composition (e.g. to study bad thresholds in simulation).
* The cell of a behaviour is its domain minus the domains of the behaviours before it in
  priority order, i.e. "the first box in priority order that contains the state wins"
  (``cell_of``), which is exactly what ``priority_table`` + features.choose_mode evaluate.
* ``switching_rule(thresholds, deployment, physics, probe)`` is THE switching rule of the
  palm/catch/juggle deployment, built in this one place for the simulator's loop, the live
  controller, offline relabelling and the threshold fit: the composite order, its priority
  table for choose_mode and the broken prepares links (``SwitchingRule``). A probe rule
  runs one behaviour everywhere (a one-row table), as probe experiments do.

Pure computation, no file I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from .errors import ThresholdsError
from .featuresets import FEATURES, GOAL_TOL, UNITS, Behaviour, Box, CompositionError, GoalOrbit  # noqa: F401
from .params import Deployment, Physics, Thresholds


def _check_names(behaviours: Sequence[Behaviour]) -> None:
    seen: set[str] = set()
    for b in behaviours:
        if not isinstance(b, Behaviour):
            raise CompositionError(f"expected Behaviour instances, got {b!r}")
        if b.name in seen:
            raise CompositionError(f"behaviour name {b.name!r} appears twice; names must be unique")
        seen.add(b.name)


def goal_in(b1: Behaviour, b2: Behaviour) -> Box:
    """The goal set of b1 in the features of b2 (b1.goal when either has no orbit)."""
    if b1.orbit is None or b2.orbit is None or b1 is b2:
        return b1.goal
    return b1.orbit.box_in(b2.orbit)


def prepares(b1: Behaviour, b2: Behaviour) -> bool:
    """True when b1 prepares b2: the goal of b1 lies inside the domain of b2 (G_1 subset D_2)."""
    return b2.domain.contains_box(goal_in(b1, b2))


def prepares_graph(behaviours: Sequence[Behaviour]) -> dict[str, list[str]]:
    """name -> names of the other behaviours it prepares (input order; no self-loops)."""
    _check_names(behaviours)
    return {b.name: [c.name for c in behaviours if c is not b and prepares(b, c)] for b in behaviours}


def _narrow_first(layer: list[Behaviour]) -> list[Behaviour]:
    """Stable order of one layer: a behaviour whose domain strictly contains k others of the
    layer goes after those (key = k, a linear extension of strict inclusion)."""
    def k(b: Behaviour) -> int:
        return sum(1 for c in layer if c is not b and b.domain.contains_box(c.domain)
                   and not c.domain.contains_box(b.domain))
    return sorted(layer, key=k)


def backchain_partial(behaviours: Sequence[Behaviour]) -> tuple[list[Behaviour], list[Behaviour]]:
    """Breadth-first backchaining (module docstring); returns (priority order, unreached)."""
    behaviours = list(behaviours)
    _check_names(behaviours)
    layer = _narrow_first([b for b in behaviours if b.is_task_goal])
    ordered: list[Behaviour] = []
    seen: set[str] = set()
    while layer:
        ordered.extend(layer)
        seen.update(b.name for b in layer)
        layer = _narrow_first([b for b in behaviours if b.name not in seen
                               and any(prepares(b, c) for c in ordered)])
    unreached = [b for b in behaviours if b.name not in seen]
    return ordered, unreached


def backchain(behaviours: Sequence[Behaviour]) -> list[Behaviour]:
    """Priority order by backchaining; raises CompositionError when no behaviour has the task
    goal or some behaviour is never reached (naming it and why)."""
    behaviours = list(behaviours)
    ordered, unreached = backchain_partial(behaviours)
    if not ordered:
        raise CompositionError(
            f"no behaviour has the task goal (is_task_goal); behaviours: {', '.join(b.name for b in behaviours)}")
    if unreached:
        why = "; ".join(f"{b.name}: {_why_prepares_none(b, ordered)}" for b in unreached)
        raise CompositionError(f"backchaining never reaches {', '.join(b.name for b in unreached)} ({why})")
    return ordered


def composite_order(behaviours: Sequence[Behaviour]) -> list[Behaviour]:
    """The backchained order followed by the unreached behaviours (narrow domains first).

    Equals ``backchain`` when the composition holds; with a broken chain it is the priority
    order a controller still runs (check the links with ``check_chain``)."""
    ordered, unreached = backchain_partial(behaviours)
    return ordered + _narrow_first(unreached)


def cell_of(order: Sequence[Behaviour], eta: float, phi: float, kappa: float) -> Behaviour | None:
    """Behaviour whose cell (domain minus the domains before it) contains the features
    (eta [J/kg], phi [m], kappa [m/s]); None when no domain does. Reference (pure Python)
    for priority_table + features.choose_mode."""
    for b in order:
        if b.domain.contains(eta, phi, kappa):
            return b
    return None


def priority_table(order: Sequence[Behaviour]) -> tuple[np.ndarray, np.ndarray]:
    """(bounds float64 (n, 3) of the domains' strict upper bounds on (eta [J/kg], phi [m],
    kappa [m/s]), modes int64 (n,)) in priority order, for features.choose_mode."""
    order = list(order)
    _check_names(order)
    if not order:
        raise CompositionError("priority_table: empty priority order")
    for b in order:
        if any(lo != -math.inf for lo in b.domain.lower()):
            raise CompositionError(
                f"priority_table: domain of {b.name!r} has a finite lower bound {b.domain.lower()!r}; "
                "choose_mode evaluates upper bounds only")
    bounds = np.ascontiguousarray([b.domain.upper() for b in order], dtype=np.float64).reshape(len(order), 3)
    modes = np.ascontiguousarray([b.mode_id for b in order], dtype=np.int64)
    return bounds, modes


def _fmt(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else str(v)


def _why_not_inside(goal: Box, domain: Box) -> str:
    """Reasons why goal is not a subset of domain, one clause per violated bound."""
    out = []
    for i, f in enumerate(FEATURES):
        g_hi, d_hi = goal.upper()[i], domain.upper()[i]
        if g_hi > d_hi:
            lab = f"{domain.labels[i]}=" if domain.labels[i] else ""
            out.append(f"goal {f} up to {g_hi:.4g} {UNITS[i]} not below {lab}{_fmt(d_hi)}")
        g_lo, d_lo = goal.lower()[i], domain.lower()[i]
        if g_lo < d_lo:
            out.append(f"goal {f} from {g_lo:.4g} {UNITS[i]} below the domain's lower bound {_fmt(d_lo)}")
    return ", ".join(out) if out else "goal set is inside the domain"


def _why_prepares_none(b: Behaviour, targets: Iterable[Behaviour]) -> str:
    parts = [f"{'does not prepare' if i == 0 else 'nor'} {c.name}: {_why_not_inside(goal_in(b, c), c.domain)}"
             for i, c in enumerate(targets)]
    return "; ".join(parts) if parts else "there is nothing before it to prepare"


def check_chain(order: Sequence[Behaviour]) -> list[str]:
    """Broken links of a priority order; empty when the composition holds.

    The first behaviour must have the task goal; every later one must have the task goal or
    prepare at least one behaviour before it. A message for a broken behaviour names the
    nearest earlier behaviour first, e.g. "juggle does not prepare catch: goal eta up to
    8.054 J/kg not below K4=7.0 (nor palm: ...)". Also reported: duplicate names and
    domains that leave part of feature space to no behaviour (choose_mode would return HOLD).
    """
    order = list(order)
    if not order:
        return ["empty priority order: no behaviour at all"]
    try:
        _check_names(order)
    except CompositionError as exc:
        return [str(exc)]
    problems: list[str] = []
    if not order[0].is_task_goal:
        problems.append(f"{order[0].name} is first in priority but its goal is not the task goal")
    for i in range(1, len(order)):
        b = order[i]
        if b.is_task_goal or any(prepares(b, order[j]) for j in range(i)):
            continue
        earlier = order[i - 1::-1]
        first = f"{b.name} does not prepare {earlier[0].name}: {_why_not_inside(goal_in(b, earlier[0]), earlier[0].domain)}"
        rest = [f"{c.name}: {_why_not_inside(goal_in(b, c), c.domain)}" for c in earlier[1:]]
        problems.append(first + (f" (nor {'; nor '.join(rest)})" if rest else ""))
    if not any(all(h == math.inf for h in b.domain.upper()) for b in order):
        problems.append("no behaviour has a domain unconstrained from above: large features fall in no "
                        "cell and choose_mode returns HOLD")
    return problems


def validate_thresholds(th: Thresholds) -> Thresholds:
    """Return th if K1..K4 are finite positive numbers (not bool), else raise ThresholdsError."""
    if not isinstance(th, Thresholds):
        raise ThresholdsError(f"expected a pipeline.params.Thresholds, got {type(th).__name__}")
    for key, val in th._asdict().items():
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ThresholdsError(f"threshold {key!r}: expected a finite positive number, got {val!r} "
                                  f"({type(val).__name__})")
        if not (math.isfinite(val) and val > 0):
            raise ThresholdsError(f"threshold {key!r}: expected a finite positive number, got {val!r}")
    return th


def default_behaviours(thresholds: Thresholds, dep: Deployment = Deployment(),
                       phys: Physics = Physics(), goal_tol: Sequence[float] = GOAL_TOL) -> list[Behaviour]:
    """Palm, catch and juggle with the SCIENCE.md domains and the goals their mirror laws
    converge to, in feature coordinates (ball centre relative to the goal point): the
    behaviours of pipeline.deployment.default_deployment.

    D_P = {eta < K1}; D_C = {phi < K2, kappa < K3, eta < K4}; D_J = everything.
    The mirror laws regulate the energy of the ball's lowest point above the impact plane
    z = 0 (pipeline.mirror), so the ball centre peaks r above the set-point apex:
    G_J: eta = g (juggle_apex + r - z_g), G_C: eta = g (catch_apex + r - z_g) (catch is the
    juggle law with a low set point: it leaves the ball bouncing ~0.10 m high, which palm
    must then contain; hence SCIENCE.md's condition K1 > g x 0.10), G_P (task goal): ball at
    rest on the blade at the goal point, eta = g (r - z_g); phi = kappa = 0 for all three.
    Each point goal is a box of half-widths goal_tol (eta [J/kg], phi [m], kappa [m/s]).
    """
    from .deployment import default_deployment

    return default_deployment(thresholds, dep).behaviours_for(phys, goal_tol)


@dataclass(frozen=True, eq=False)
class SwitchingRule:
    """The switching rule of a deployment (build it with ``switching_rule`` for K1..K4 of
    palm/catch/juggle, ``deployment_rule`` for any deployment).

    thresholds: K1..K4 it was built from (None for a deployment file's rule); table: the
    behaviours in priority order as pipeline.behaviours records (what the control step
    runs; for a probe rule the one probed behaviour without bounds); order: the behaviours in priority order
    (``composite_order``); bounds float64 (n, 3) and modes int64 (n,): the read-only
    priority table that features.choose_mode evaluates; problems: the broken prepares links
    (``check_chain`` of the order; empty when the composition holds; always empty for a
    probe rule, which composes nothing); probe: "" or the behaviour a probe rule runs
    everywhere."""

    thresholds: Thresholds | None
    order: tuple[Behaviour, ...]
    bounds: np.ndarray
    modes: np.ndarray
    problems: tuple[str, ...]
    probe: str = ""
    table: np.ndarray | None = None

    def mode(self, eta_jpkg: float, phi_m: float, kappa_mps: float) -> int:
        """Mode id the rule gives for features (eta [J/kg], phi [m], kappa [m/s])."""
        from .features import choose_mode

        return int(choose_mode(float(eta_jpkg), float(phi_m), float(kappa_mps), self.bounds, self.modes))


def switching_rule(thresholds: Thresholds, dep: Deployment = Deployment(), phys: Physics = Physics(),
                   probe: str = "") -> SwitchingRule:
    """The switching rule of thresholds K1..K4 for the palm/catch/juggle deployment ``dep``
    (``default_behaviours``, ordered by ``composite_order``). With ``probe`` (palm, catch or
    juggle) the rule runs that behaviour everywhere (a one-row table with no bounds).
    Raises ThresholdsError for bad thresholds, CompositionError for an unknown probe."""
    from .deployment import default_deployment

    return deployment_rule(default_deployment(validate_thresholds(thresholds), dep), phys, probe, thresholds)


def deployment_rule(spec, phys: Physics = Physics(), probe: str = "",
                    thresholds: Thresholds | None = None) -> SwitchingRule:
    """The switching rule of a pipeline.deployment.DeploymentSpec: its behaviours ordered by
    ``composite_order`` (backchaining; the prepares graph computed from goals and domains),
    after the containing behaviours (``contain``, file order: they take over whenever the
    ball is escaping the reach, whatever the chain), the priority table and the control
    step's behaviour table; the chain is checked without the containing behaviours.
    ``probe`` names the one behaviour a probe rule runs everywhere."""
    from .behaviours import behaviour_table

    by_name = {b.name: b for b in spec.behaviours}
    behaviours = spec.behaviours_for(phys)
    first = [b for b in behaviours if by_name[b.name].contain]  # containment comes before the chain
    order = tuple(first + composite_order([b for b in behaviours if not by_name[b.name].contain]))
    if probe:
        b = next((b for b in order if b.name == probe), None)
        if b is None:
            raise CompositionError(f"probe behaviour {probe!r}: expected one of {', '.join(x.name for x in order)}")
        bounds = np.array([[math.inf, math.inf, math.inf]])
        modes = np.array([b.mode_id], dtype=np.int64)
        problems: tuple[str, ...] = ()
        table = behaviour_table([by_name[probe]], probe=True)
    else:
        bounds, modes = priority_table(order)
        problems = tuple(check_chain(order[len(first):]))
        table = behaviour_table([by_name[b.name] for b in order])
    bounds.flags.writeable = False
    modes.flags.writeable = False
    return SwitchingRule(thresholds, order, bounds, modes, problems, probe, table)


def __getattr__(name: str):
    """ChainReport and chain_report live in pipeline.chain (which imports this module)."""
    if name in ("ChainReport", "chain_report"):
        from . import chain

        return getattr(chain, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
