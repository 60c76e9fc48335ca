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
from . import relabelstates as rs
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
    """RelabelError naming the table and the columns it lacks (of those relabelling reads;
    the states' ``support`` is checked by ``support.supported_mask``)."""
    for name, df, cols in (("modes", modes, REQUIRED_MODES_COLUMNS),
                           ("states", states, rx.StateArrays.columns()),
                           ("impacts_reestimated", impacts, rx.EventArrays.columns())):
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
    zero = (np.zeros(len(modes.t_ns), np.int64), np.zeros(len(states.t_ns), np.int64),
            np.zeros(len(impacts.t_ns), np.int64))
    columns, summaries = relabel_run(modes, zero[0], states, zero[1], supported, impacts, zero[2], deployment,
                                     physics, thresholds, params, rule)
    del columns["episode"]
    return columns, {k: int(v[0]) for k, v in summaries.items() if k != "episode"}


def relabel_run(modes: ModeSamples, mode_episode: np.ndarray, states: rx.StateArrays, state_episode: np.ndarray,
                supported: np.ndarray, impacts: rx.EventArrays, impact_episode: np.ndarray,
                deployment: Deployment = Deployment(), physics: Physics = Physics(),
                thresholds: Thresholds | None = None, params: RelabelConfig = RelabelConfig(),
                rule: SwitchingRule | None = None) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``relabel_arrays`` over every episode of a run in one pass (vectorised over the
    whole tables, ``relabelstates.Packing``): each array comes with the episode of each
    of its rows (``mode_episode`` (n,) etc.); the episodes relabelled are those with mode
    samples. Returns the per-sample columns (RELABEL_COLUMNS and ``episode``; by episode,
    then time) and the summaries (one entry per episode, ``episode`` and the counts of
    ``relabel_arrays``' summary), identical to relabelling each episode alone."""
    p = params
    if thresholds is not None:
        from .composition import validate_thresholds
        validate_thresholds(thresholds)
    if rule is not None and not isinstance(rule, SwitchingRule):
        raise RelabelError(f"rule: expected a composition.SwitchingRule, got {type(rule).__name__}")
    try:
        pk = rs.Packing.of([(mode_episode, modes.t_ns), (state_episode, states.t_ns),
                            (impact_episode, impacts.t_ns)], [states.epoch, impacts.epoch_before, impacts.epoch_after])
    except rs.TooLong as exc:  # tens of thousands of episodes: in two halves
        eps = np.unique(mode_episode)
        if len(eps) < 2:
            raise RelabelError(f"episode {eps[0] if len(eps) else '?'}: {exc}") from None
        halves = []
        for h in (eps[:len(eps) // 2], eps[len(eps) // 2:]):
            m, s_, i = np.isin(mode_episode, h), np.isin(state_episode, h), np.isin(impact_episode, h)
            halves.append(relabel_run(modes.take(m), mode_episode[m], states.take(s_), state_episode[s_], supported[s_],
                                      impacts.take(i), impact_episode[i], deployment, physics, thresholds, params,
                                      rule))
        return tuple({k: np.concatenate([h[j][k] for h in halves]) for k in halves[0][j]} for j in (0, 1))
    t_all = pk.times(mode_episode, modes.t_ns)
    order = np.argsort(t_all, kind="stable")
    modes, t = modes.take(order), t_all[order]
    win = pk.window(t)
    st, ev = pk.pack(states, state_episode, impacts, impact_episode)
    st, ev = _supported_only(st, supported, ev)
    g = physics.gravity_mps2
    goal = (deployment.goal_x_m, deployment.goal_y_m, deployment.goal_z_m)
    n = len(t)
    rec_keys = modes.keys
    if thresholds is not None:
        keys = np.tile(np.array([float(x) for x in thresholds], dtype=np.float64), (n, 1))
    else:
        keys = rec_keys
    tables = RuleTables(deployment, physics, None if rule is None else (rule.bounds, rule.modes))
    online = modes.mode
    F_on = modes.features

    spans = rs.spans_of(st, ev, pk)
    S, V, ep = rs.states_at_samples(st, spans, t, g, int(round(p.extrapolate_s * 1e9)), pk)
    F, sF = _features(S, V, goal, g)
    floors = np.array([p.eta_floor_jpkg, p.phi_floor_m, p.kappa_floor_mps])
    half = np.maximum(p.n_sigma * np.nan_to_num(sF, nan=0.0), floors)
    mask = support_masks(F - half, F + half, keys, tables)
    if spans is not None:
        sel, other_ep = rs.other_sides(spans, t, ep, p.n_sigma, p.time_floor_s, pk)
        if len(sel):
            S2, V2, _ = rx.states_at(st, spans, t[sel], g, epoch=other_ep)
            F2, sF2 = _features(S2, V2, goal, g)
            h2 = np.maximum(p.n_sigma * np.nan_to_num(sF2, nan=0.0), floors)
            np.bitwise_or.at(mask, sel, support_masks(F2 - h2, F2 + h2, keys[sel], tables))
    relabel = rule_modes(F, keys, tables)
    has_est = np.all(np.isfinite(F), axis=1)
    agree = has_est & (((mask >> np.clip(online, 0, 62)) & 1) == 1) & (online != HOLD)
    exact = relabel == online

    cause, window = _causes(agree, has_est, online, mask, t, F, F_on, keys, rec_keys, tables, thresholds, p)
    first = np.concatenate([[True], win[1:] != win[:-1]])
    switched, to_hold, spurious = _switches(modes.switched, online, window, first)
    rel_valid = relabel >= 0
    rel_switch = np.concatenate([[False], (relabel[1:] != relabel[:-1]) & rel_valid[1:] & rel_valid[:-1]]) & ~first

    episode = pk.episodes[win]
    columns = {
        "episode": episode, "t_ns": modes.t_ns, "online_mode": online, "relabel_mode": relabel, "agree": agree,
        "exact": exact, "ambiguous": popcount(mask) > 1, "cause": cause.astype(str),
        "online_switch": switched, "spurious": spurious,
        "eta_online_jpkg": F_on[:, 0], "phi_online_m": F_on[:, 1], "kappa_online_mps": F_on[:, 2],
        "eta_jpkg": F[:, 0], "phi_m": F[:, 1], "kappa_mps": F[:, 2],
        "sigma_eta_jpkg": sF[:, 0], "sigma_phi_m": sF[:, 1], "sigma_kappa_mps": sF[:, 2],
        "support": mask, "k1_jpkg": keys[:, 0], "k2_m": keys[:, 1], "k3_mps": keys[:, 2],
        "k4_jpkg": keys[:, 3],
    }
    ranks, r = np.unique(win, return_inverse=True)
    k = len(ranks)

    def count(x: np.ndarray) -> np.ndarray:
        return np.bincount(r, weights=None if x is None else x.astype(np.int64), minlength=k).astype(np.int64)

    summaries: dict[str, np.ndarray] = {
        "episode": pk.episodes[ranks], "samples": count(None), "agree": count(agree), "exact": count(exact),
        "online_switches": count(switched), "spurious_switches": count(spurious), "hold_switches": count(to_hold),
        "relabel_switches": count(rel_switch),
    }
    for c in CAUSES[1:]:
        summaries[f"cause_{c}"] = count(cause == c)
    return columns, summaries


def _supported_only(states: rx.StateArrays, supported: np.ndarray, impacts: rx.EventArrays):
    """The supported state rows, and the events but those starting an epoch none of whose
    states is supported (its state is not carried from its start either)."""
    kept = states.take(np.flatnonzero(supported))
    gone = np.setdiff1d(states.epoch, kept.epoch)  # epochs none of whose states is supported
    if len(gone) and len(impacts.t_ns):
        impacts = impacts.take(np.flatnonzero(~np.isin(impacts.epoch_after, gone)))  # nor carried from their start
    return kept, impacts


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



def _switches(recorded: np.ndarray, online: np.ndarray, window: np.ndarray, first: np.ndarray):
    """Online switches (recorded or a change of mode), those to or from hold, and the
    spurious ones: to a behaviour in the support at no sample of its latency window.
    first (n,): the first sample of each episode (no switch there; hold before it)."""
    switched = recorded.copy()
    prev = np.concatenate([[HOLD], online[:-1]])
    prev[first] = HOLD
    switched |= online != prev
    switched[first] = False
    to_hold = switched & ((online == HOLD) | (prev == HOLD))
    spurious = switched & ~to_hold & ((window >> np.clip(online, 0, 62)) & 1 == 0)
    return switched, to_hold, spurious


__all__ = ["CAUSES", "RELABEL_COLUMNS", "RelabelError", "RelabelConfig", "EpisodeRelabel", "ModeSamples", "check_tables",
           "relabel_arrays", "relabel_episode", "relabel_run"]

