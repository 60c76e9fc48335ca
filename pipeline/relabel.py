"""Offline relabelling of mode switches (DESIGN.md stage 4).

Replays the switching rule of the composite controller (``pipeline.features.choose_mode``
over the backchained priority table of ``pipeline.composition``, the very code the live
controller runs) on the re-estimated ball states of ``pipeline.reestimate`` and compares
it, sample by sample, with the modes the controller chose online. Pure computation:
DataFrames and frozen dataclasses in and out, no files, nothing random.

Units: features eta [J/kg], phi [m], kappa [m/s]; times ``t_ns`` int64 ns.

Definitions (one row per sample of the episode's ``modes`` table, time t):

* online mode / features: the ``modes`` row (the mode the controller ran, from the
  observer's estimate; mode 3 = hold when the observer had no valid estimate).
* re-estimated state at t: ``reestimate.states_at`` (ballistic within a flight epoch,
  interpolated within a contact epoch). Its feature uncertainty is the box
  f +- max(n_sigma * sigma_f, floor_f) with sigma_f propagated from the state variances:
  sigma_eta^2 = g^2 var_z + vz^2 var_vz, sigma_phi^2 = (dx^2 var_x + dy^2 var_y) / phi^2,
  sigma_kappa^2 = (vx^2 var_vx + vy^2 var_vy) / kappa^2. When t lies within
  n_sigma * sigma_t + time_floor_s of an epoch boundary (an impact whose time is known to
  sigma_t), the states on both sides of it count.
* relabelled mode: the rule applied to the re-estimated point features (-1 where there
  is no re-estimated state).
* support: the set of modes the rule gives anywhere in the uncertainty box (both sides
  of a nearby boundary); computed exactly (box domains: the rule is constant between
  thresholds, so the box's corners and each threshold crossing inside it are enough).
* agree: the online mode is in the support, i.e. the re-estimate cannot refute the
  online choice. ``exact`` is the stricter online == relabelled.
* cause of a disagreement, the first that applies:
  - ``no_estimate``: no re-estimated state at t (before the first or after the last
    usable detection, or only an extrapolated one);
  - ``observer_invalid``: the online mode is hold (the observer had no valid estimate);
  - ``latency``: the online mode is in the support at another sample within
    +- ``latency_s`` (default two frames) of t: the re-estimated rule makes the same
    switch, earlier or later;
  - ``observer_error``: the online features lie outside the re-estimated features'
    edge box f +- edge_f (edge_f = ``edge_eta_jpkg``, ``edge_phi_m``,
    ``edge_kappa_mps``, about the online observer's ordinary error): the observer was
    far off;
  - ``threshold_edge``: the online features are within the edge box yet on the other
    side of a threshold: a state on a threshold's edge, where an ordinary estimation
    error flips the decision;
  - ``thresholds_differ``: only with explicitly given thresholds, when the online mode
    is what the recorded thresholds give for the online features but the given ones do
    not;
  - ``unexplained``: none of these (does not happen when the online modes are the rule
    of the recorded features).
* spurious switch: an online switch to a behaviour (juggle, catch or palm) that is in
  the support at no sample within +- ``latency_s`` of it. Switches to or from hold are
  counted apart.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from . import reestimate as rx
from .columns import RowArrays, column
from .composition import SwitchingRule
from .configcheck import Range, check, positive
from .errors import DppError
from .features import HOLD
from .params import Deployment, Physics, Thresholds
from .rulebox import RuleTables, popcount, rule_modes, support_masks, window_bits
from .support import supported_mask

CAUSES = ("", "no_estimate", "observer_invalid", "latency", "observer_error", "threshold_edge",
          "thresholds_differ", "unexplained")

RELABEL_COLUMNS = ("t_ns", "online_mode", "relabel_mode", "agree", "exact", "ambiguous", "cause",
                   "online_switch", "spurious",
                   "eta_online_jpkg", "phi_online_m", "kappa_online_mps",
                   "eta_jpkg", "phi_m", "kappa_mps", "sigma_eta_jpkg", "sigma_phi_m", "sigma_kappa_mps",
                   "support", "k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")


class RelabelError(DppError):
    """An episode cannot be relabelled: missing columns, no modes, bad thresholds."""


@dataclasses.dataclass(frozen=True)
class RelabelConfig:
    """Tolerances of the relabelling (see the module docstring for their use).

    n_sigma: width of the re-estimate's uncertainty box in standard deviations;
    eta_floor_jpkg, phi_floor_m, kappa_floor_mps: its smallest half widths; time_floor_s:
    smallest half width of the time window around a boundary; latency_s: how far apart
    an online and a re-estimated switch may be and still be the same switch;
    edge_eta_jpkg, edge_phi_m, edge_kappa_mps: half widths of the edge box (about the
    online observer's ordinary feature error); extrapolate_s: how far before the first
    or after the last re-estimated state a sample still gets the nearest epoch's state;
    extrapolated: use the states the re-estimate marks extrapolated too (by default only
    the measured and bridged ones, ``pipeline.support``)."""

    n_sigma: float = 4.0
    eta_floor_jpkg: float = 0.05
    phi_floor_m: float = 0.002
    kappa_floor_mps: float = 0.01
    time_floor_s: float = 0.002
    latency_s: float = 2.0 / 60.0 + 0.001
    edge_eta_jpkg: float = 0.5
    edge_phi_m: float = 0.02
    edge_kappa_mps: float = 0.08
    extrapolate_s: float = 1.0 / 60.0 + 0.001
    extrapolated: bool = False

    RANGES: ClassVar[dict[str, Range]] = {
        "n_sigma": positive(), "eta_floor_jpkg": Range(0.0), "phi_floor_m": Range(0.0),
        "kappa_floor_mps": Range(0.0), "time_floor_s": Range(0.0), "latency_s": Range(0.0),
        "edge_eta_jpkg": Range(0.0), "edge_phi_m": Range(0.0), "edge_kappa_mps": Range(0.0),
        "extrapolate_s": Range(0.0)}

    def __post_init__(self) -> None:
        check(self, "relabel", RelabelError)


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeRelabel:
    """Result of ``relabel_episode``: the per-sample table (RELABEL_COLUMNS) and the
    episode summary (counts: samples, agree, exact, disagreements per cause, online
    switches, spurious switches, switches to or from hold, relabelled switches)."""

    table: pd.DataFrame
    summary: dict[str, Any]


def _features(S: np.ndarray, V: np.ndarray, goal: tuple[float, float, float], g: float):
    """Point features (n, 3) and their standard deviations (n, 3) of states S with
    variances V (n, 6)."""
    dx, dy = S[:, 0] - goal[0], S[:, 1] - goal[1]
    eta = g * (S[:, 2] - goal[2]) + 0.5 * S[:, 5] ** 2
    phi = np.hypot(dx, dy)
    kappa = np.hypot(S[:, 3], S[:, 4])
    with np.errstate(invalid="ignore", divide="ignore"):
        s_eta = np.sqrt(g * g * V[:, 2] + S[:, 5] ** 2 * V[:, 5])
        s_phi = np.sqrt((dx ** 2 * V[:, 0] + dy ** 2 * V[:, 1]) / np.maximum(phi ** 2, 1e-12))
        s_kap = np.sqrt((S[:, 3] ** 2 * V[:, 3] + S[:, 4] ** 2 * V[:, 4]) / np.maximum(kappa ** 2, 1e-12))
    return np.stack([eta, phi, kappa], axis=1), np.stack([s_eta, s_phi, s_kap], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class ModeSamples(RowArrays):
    """The columns of one episode's ``modes`` table that relabelling reads (it puts them in
    time order): t_ns (n,), mode (n,), features (n, 3) eta, phi, kappa online, switched (n,) and keys
    (n, 4) the thresholds K1..K4 in force."""

    t_ns: np.ndarray = column("t_ns", np.int64)
    mode: np.ndarray = column("mode", np.int64)
    features: np.ndarray = column(("eta_jpkg", "phi_m", "kappa_mps"), np.float64)
    switched: np.ndarray = column("switched", bool)
    keys: np.ndarray = column(("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"), np.float64)


REQUIRED_MODES_COLUMNS = ModeSamples.columns()


def check_tables(modes: pd.DataFrame, states: pd.DataFrame, impacts: pd.DataFrame) -> None:
    """RelabelError naming the table and the columns it lacks."""
    for name, df, cols in (("modes", modes, REQUIRED_MODES_COLUMNS),
                           ("states", states, rx.STATES_COLUMNS),
                           ("impacts_reestimated", impacts, rx.IMPACTS_COLUMNS)):
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise RelabelError(f"{name} table: missing column(s) {', '.join(missing)}")


def relabel_episode(modes: pd.DataFrame, states: pd.DataFrame, impacts: pd.DataFrame,
                    deployment: Deployment = Deployment(), physics: Physics = Physics(),
                    thresholds: Thresholds | None = None,
                    params: RelabelConfig = RelabelConfig(),
                    rule: SwitchingRule | None = None) -> EpisodeRelabel:
    """Relabel one episode.

    modes: the episode's ``modes`` table (REQUIRED_MODES_COLUMNS: the online mode and
    features per sample and the thresholds k1..k4 in force); states, impacts: the
    episode's ``states`` and ``impacts_reestimated`` tables from
    ``reestimate.reestimate_episode``; deployment: the goal point and set points (the
    behaviours' goals fix the backchained order); physics: gravity and ball radius;
    thresholds: replay with these instead of the recorded ones; rule: a fixed switching
    rule (composition.switching_rule) that replaces the recorded thresholds' rule for every
    sample, e.g. the single behaviour of a probe run. Raises RelabelError when a column is missing
    or there are no mode samples. (``relabel_arrays`` is the same on arrays taken once per
    run.)"""
    check_tables(modes, states, impacts)
    supported = supported_mask(states, params.extrapolated)
    columns, summary = relabel_arrays(ModeSamples.of(modes), rx.StateArrays.of(states), supported,
                                      rx.EventArrays.of(impacts), deployment, physics, thresholds, params, rule)
    return EpisodeRelabel(pd.DataFrame(columns), summary)


def relabel_arrays(modes: ModeSamples, states: rx.StateArrays, supported: np.ndarray, impacts: rx.EventArrays,
                   deployment: Deployment = Deployment(), physics: Physics = Physics(),
                   thresholds: Thresholds | None = None, params: RelabelConfig = RelabelConfig(),
                   rule: SwitchingRule | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``relabel_episode`` on arrays: the mode samples, every state row with the mask of
    the supported ones (``support.supported_mask``) and the events of one episode.
    Returns the columns of the per-sample table (RELABEL_COLUMNS) and the summary."""
    if len(modes.t_ns) == 0:
        raise RelabelError("modes table: no samples to relabel")
    p = params
    if np.any(np.diff(modes.t_ns) < 0):
        modes = modes.take(np.argsort(modes.t_ns, kind="stable"))
    states, impacts = _supported_only(states, supported, impacts)
    g = physics.gravity_mps2
    goal = (deployment.goal_x_m, deployment.goal_y_m, deployment.goal_z_m)
    t = modes.t_ns
    n = len(t)
    rec_keys = modes.keys
    if thresholds is not None:
        from .composition import validate_thresholds
        validate_thresholds(thresholds)
        keys = np.tile(np.array([float(x) for x in thresholds], dtype=np.float64), (n, 1))
    else:
        keys = rec_keys
    if rule is not None and not isinstance(rule, SwitchingRule):
        raise RelabelError(f"rule: expected a composition.SwitchingRule, got {type(rule).__name__}")
    tables = RuleTables(deployment, physics, None if rule is None else (rule.bounds, rule.modes))
    online = modes.mode
    F_on = modes.features

    spans, S, V, ep = _states_at_samples(states, impacts, t, g, p)
    F, sF = _features(S, V, goal, g)
    floors = np.array([p.eta_floor_jpkg, p.phi_floor_m, p.kappa_floor_mps])
    half = np.maximum(p.n_sigma * np.nan_to_num(sF, nan=0.0), floors)
    mask = support_masks(F - half, F + half, keys, tables)
    if spans is not None:
        _add_other_sides(mask, states, spans, t, ep, keys, tables, goal, g, floors, p)
    relabel = rule_modes(F, keys, tables)
    has_est = np.all(np.isfinite(F), axis=1)
    agree = has_est & (((mask >> np.clip(online, 0, 62)) & 1) == 1) & (online != HOLD)
    exact = relabel == online

    cause, window = _causes(agree, has_est, online, mask, t, F, F_on, keys, rec_keys, tables, thresholds, p)
    switched, to_hold, spurious = _switches(modes.switched, online, window)
    rel_valid = relabel >= 0
    rel_switches = int(np.sum((relabel[1:] != relabel[:-1]) & rel_valid[1:] & rel_valid[:-1]))

    columns = {
        "t_ns": t, "online_mode": online, "relabel_mode": relabel, "agree": agree, "exact": exact,
        "ambiguous": popcount(mask) > 1, "cause": cause.astype(str),
        "online_switch": switched, "spurious": spurious,
        "eta_online_jpkg": F_on[:, 0], "phi_online_m": F_on[:, 1], "kappa_online_mps": F_on[:, 2],
        "eta_jpkg": F[:, 0], "phi_m": F[:, 1], "kappa_mps": F[:, 2],
        "sigma_eta_jpkg": sF[:, 0], "sigma_phi_m": sF[:, 1], "sigma_kappa_mps": sF[:, 2],
        "support": mask, "k1_jpkg": keys[:, 0], "k2_m": keys[:, 1], "k3_mps": keys[:, 2],
        "k4_jpkg": keys[:, 3],
    }
    summary: dict[str, Any] = {
        "samples": n, "agree": int(agree.sum()), "exact": int(exact.sum()),
        "online_switches": int(switched.sum()), "spurious_switches": int(spurious.sum()),
        "hold_switches": int(to_hold.sum()), "relabel_switches": rel_switches,
    }
    for c in CAUSES[1:]:
        summary[f"cause_{c}"] = int(np.sum(cause == c))
    return columns, summary


def _supported_only(states: rx.StateArrays, supported: np.ndarray, impacts: rx.EventArrays):
    """The supported state rows, and the events but those starting an epoch none of whose
    states is supported (its state is not carried from its start either)."""
    kept = states.take(np.flatnonzero(supported))
    gone = np.setdiff1d(states.epoch, kept.epoch)  # epochs none of whose states is supported
    if len(gone) and len(impacts.t_ns):
        impacts = impacts.take(np.flatnonzero(~np.isin(impacts.epoch_after, gone)))  # nor carried from their start
    return kept, impacts


def _states_at_samples(states: rx.StateArrays, impacts: rx.EventArrays, t: np.ndarray, g: float,
                       p: RelabelConfig):
    """The re-estimated state at each sample time t (n,): (epoch spans or None without an
    epoch, states (n, 6), variances (n, 6), epoch (n,)); NaN and -1 where none."""
    n = len(t)
    if not (len(states.t_ns) and (states.epoch >= 0).any()):
        return None, np.full((n, 6), np.nan), np.full((n, 6), np.nan), np.full(n, -1, dtype=np.int64)
    spans = rx.epoch_spans(states, impacts)
    # samples just outside the first or last epoch (within extrapolate_s) belong to it
    ext = int(round(p.extrapolate_s * 1e9))
    first, last = int(np.argmin(spans.start_ns)), int(np.argmax(spans.end_ns))
    ep0 = np.full(n, -1, dtype=np.int64)
    for e, a, b in zip(spans.epoch, spans.start_ns, spans.end_ns):
        ep0[(t >= a) & (t <= b) & (ep0 < 0)] = e
    ep0[(ep0 < 0) & (t < spans.start_ns[first]) & (t >= spans.start_ns[first] - ext)] = spans.epoch[first]
    ep0[(ep0 < 0) & (t > spans.end_ns[last]) & (t <= spans.end_ns[last] + ext)] = spans.epoch[last]
    S, V, ep = rx.states_at(states, spans, t, g, epoch=ep0)
    # a sample further than extrapolate_s from every used state has none (the fit is
    # not carried across states the re-estimate marks unsupported)
    tk = np.sort(states.t_ns)
    j = np.clip(np.searchsorted(tk, t), 1, max(len(tk) - 1, 1))
    near = np.minimum(np.abs(t - tk[j - 1]), np.abs(tk[np.minimum(j, len(tk) - 1)] - t))
    far = near > ext
    S[far], V[far], ep[far] = np.nan, np.nan, -1
    return spans, S, V, ep


def _add_other_sides(mask: np.ndarray, states: rx.StateArrays, spans: rx.EpochSpans, t: np.ndarray,
                     ep: np.ndarray, keys: np.ndarray, tables: RuleTables, goal, g: float, floors: np.ndarray,
                     p: RelabelConfig) -> None:
    """Near a boundary the state of the other side counts too: OR its support into mask
    (in place; one query for all of them)."""
    sels, others = [], []
    for i_e in range(len(spans.epoch)):
        for tb, sg, other in ((spans.start_ns[i_e], spans.start_sigma_s[i_e], i_e - 1),
                              (spans.end_ns[i_e], spans.end_sigma_s[i_e], i_e + 1)):
            if other < 0 or other >= len(spans.epoch) or not sg > 0:
                continue
            w = p.n_sigma * sg + p.time_floor_s
            sel = np.flatnonzero((np.abs(t - tb) * 1e-9 <= w) & (ep == spans.epoch[i_e]))
            if len(sel):
                sels.append(sel)
                others.append(np.full(len(sel), spans.epoch[other], dtype=np.int64))
    if sels:
        sel, other_ep = np.concatenate(sels), np.concatenate(others)
        S2, V2, _ = rx.states_at(states, spans, t[sel], g, epoch=other_ep)
        F2, sF2 = _features(S2, V2, goal, g)
        h2 = np.maximum(p.n_sigma * np.nan_to_num(sF2, nan=0.0), floors)
        np.bitwise_or.at(mask, sel, support_masks(F2 - h2, F2 + h2, keys[sel], tables))


def _causes(agree, has_est, online, mask, t, F, F_on, keys, rec_keys, tables: RuleTables,
            thresholds: Thresholds | None, p: RelabelConfig):
    """The cause of each sample's disagreement (CAUSES, "" where it agrees; the module
    docstring says which applies), and the support OR-ed over each latency window."""
    # latency: the online mode in the support at a sample within +- latency_s
    L = int(round(p.latency_s * 1e9))
    lo_i = np.searchsorted(t, t - L, side="left")
    hi_i = np.searchsorted(t, t + L, side="right")
    window = window_bits(mask, lo_i, hi_i)
    in_window = ((window >> np.clip(online, 0, 62)) & 1 == 1) & ~agree & has_est & (online != HOLD)

    # edge box around the re-estimated features
    edge = np.array([p.edge_eta_jpkg, p.edge_phi_m, p.edge_kappa_mps])
    inside_edge = np.all(np.abs(F_on - F) <= edge, axis=1)
    rec_modes = rule_modes(F_on, rec_keys, tables)
    given_modes = rule_modes(F_on, keys, tables) if thresholds is not None else rec_modes
    cause = np.select(
        [agree, ~has_est, online == HOLD, in_window,
         (thresholds is not None) & (rec_modes == online) & (given_modes != online),
         ~inside_edge, rec_modes == online],
        ["", "no_estimate", "observer_invalid", "latency", "thresholds_differ", "observer_error", "threshold_edge"],
        default="unexplained").astype(object)
    return cause, window



def _switches(recorded: np.ndarray, online: np.ndarray, window: np.ndarray):
    """Online switches (recorded or a change of mode), those to or from hold, and the
    spurious ones: to a behaviour in the support at no sample of its latency window."""
    switched = recorded.copy()
    prev = np.concatenate([[HOLD], online[:-1]])
    switched |= online != prev
    switched[0] = False
    to_hold = switched & ((online == HOLD) | (prev == HOLD))
    spurious = switched & ~to_hold & ((window >> np.clip(online, 0, 62)) & 1 == 0)
    return switched, to_hold, spurious


__all__ = ["CAUSES", "RELABEL_COLUMNS", "RelabelError", "RelabelConfig", "EpisodeRelabel", "ModeSamples", "check_tables",
           "relabel_arrays", "relabel_episode"]

