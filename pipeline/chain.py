"""How a composition hands the ball on: the ``ChainReport`` of a set of behaviours
(prepares edges, handovers, bypassed and unreachable behaviours, broken links), in plain
sentences for dpp fit and the report. Pure computation; re-exported by
pipeline.composition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from .composition import FEATURES, Behaviour, check_chain, composite_order, goal_in, prepares_graph


@dataclass(frozen=True)
class ChainReport:
    """How a composition hands the ball on (``chain_report``).

    order: the priority order (``composite_order``); edges: every prepares edge b -> c;
    handovers: for each behaviour, the behaviour that runs at its goal (the first in priority
    whose domain contains the goal set; None when that is itself or none); bypassed: behaviours
    on the way to the task goal (neither the task goal nor an unconstrained domain) to which
    no behaviour hands over, so they run only when a throw or a poke puts the ball in their
    cell; unreachable: behaviours whose domain lies inside the domain of an earlier one (an
    empty cell); problems: ``check_chain``."""

    order: tuple[str, ...]
    edges: tuple[tuple[str, str], ...]
    handovers: dict[str, str | None]
    bypassed: tuple[str, ...]
    unreachable: dict[str, str]
    problems: tuple[str, ...]

    @property
    def holds(self) -> bool:
        """Every behaviour is reached and none is bypassed or unreachable."""
        return not (self.problems or self.bypassed or self.unreachable)

    def sentences(self) -> list[str]:
        """The chain in plain words, one sentence per fact (edges, handovers, bypass, problems)."""
        out = ["prepares edges: " + (", ".join(f"{a} -> {b}" for a, b in self.edges) or "none")]
        hand = [f"{a} hands the ball to {b}" for a, b in self.handovers.items() if b is not None]
        if hand:
            out.append("; ".join(hand))
        for name in self.bypassed:
            givers = [f"{a} -> {b}" for a, b in self.handovers.items() if b is not None and a != name]
            out.append(f"{name} is bypassed: no behaviour hands the ball to it ("
                       + (", ".join(givers) if givers else "no goal lies in its cell")
                       + "); it runs only when a throw or a poke puts the ball in its cell")
        for name, why in self.unreachable.items():
            out.append(f"{name} is unreachable: {why}")
        out.extend(self.problems)
        if self.holds:
            out.append("the chain holds: every behaviour hands the ball to the next one down to the task goal")
        return out


def chain_report(behaviours: Sequence[Behaviour]) -> ChainReport:
    """The ``ChainReport`` of a set of behaviours (see there)."""
    order = composite_order(behaviours)
    graph = prepares_graph(order)
    edges = tuple((a, b) for a, targets in graph.items() for b in targets)
    handovers: dict[str, str | None] = {}
    for b in order:
        to = next((c for c in order if c.domain.contains_box(goal_in(b, c))), None)
        handovers[b.name] = None if to is None or to is b else to.name
    unreachable = {}
    for i, c in enumerate(order):
        cover = next((d for d in order[:i] if d.domain.contains_box(c.domain)), None)
        if cover is not None:
            bounds = ", ".join(f"{f} < {lab + '=' if lab else ''}{hi:.4g} within {f} < {dl + '=' if dl else ''}{dh:.4g}"
                               for f, lab, hi, dl, dh in zip(FEATURES, c.domain.labels, c.domain.upper(),
                                                             cover.domain.labels, cover.domain.upper())
                               if math.isfinite(dh))
            unreachable[c.name] = (f"its domain lies inside the domain of {cover.name}, which comes first "
                                   f"({bounds}), so its cell is empty")
    receivers = {b for b in handovers.values() if b is not None}
    bypassed = tuple(c.name for c in order if not c.is_task_goal and not c.domain.is_everything()
                     and c.name not in receivers and c.name not in unreachable)
    return ChainReport(tuple(b.name for b in order), edges, handovers, bypassed, unreachable,
                       tuple(check_chain(order)))
