"""The working records of the steps of ``pipeline.reestimate``: an epoch while the steps
refine it, and an event between two epochs. Both are mutable (the steps move frames
between epochs, refit them and retime the events); ``result`` turns them into the frozen
``Epoch`` records and the impacts table."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np


class Fit(NamedTuple):
    """A flight's fit: theta (6,) = position [m] and velocity [m/s] at t_ref [s], and its
    covariance cov (6, 6)."""

    t_ref: float
    theta: np.ndarray
    cov: np.ndarray


class TrackFit(NamedTuple):
    """``Track.fit``: a ``Fit`` (the same first three fields) with the members' robust
    weights and whether the fit is usable."""

    t_ref: float
    theta: np.ndarray
    cov: np.ndarray
    weights: np.ndarray
    ok: bool


@dataclasses.dataclass(eq=False)
class WorkEpoch:
    """One epoch of the track while it is refined.

    kind: EPOCH_FLIGHT or EPOCH_CONTACT; members: indices of the frames it uses (in time
    order). A flight: fit (a ``Fit``), None until fitted; weights: the members' robust weights; ok: the fit is
    usable; hop: a hop from the blade to the blade (its members stay fixed), with knots
    [(t, P, W)]: the in-plane pseudo-points at its ends. A contact epoch: smoother, its
    ``contact.ContactSmoother`` once the hops are split."""

    kind: int
    members: list
    fit: Fit | None = None
    weights: np.ndarray | None = None
    ok: bool = False
    hop: bool = False
    knots: list = dataclasses.field(default_factory=list)
    smoother: Any = None


@dataclasses.dataclass(eq=False)
class Event:
    """An event between epochs ``before`` and ``after`` (indices; -1 none, equal for a hop
    inside a contact epoch): time t_s and its sigma [s], kind (KIND_*), the index of its
    microphone event (-1 when none was heard)."""

    t_s: float
    sigma_s: float
    kind: int
    mic: int
    before: int
    after: int

    def moved(self, by: int) -> "Event":
        """The same event with its epoch indices moved by ``by`` (an epoch inserted or
        removed before it)."""
        return Event(self.t_s, self.sigma_s, self.kind, self.mic, self.before + by, self.after + by)


__all__ = ["Event", "Fit", "TrackFit", "WorkEpoch"]
