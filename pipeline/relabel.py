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
import math
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from . import reestimate as rx
from .composition import SwitchingRule, switching_rule
from .errors import DppError
from .features import HOLD, choose_mode, choose_modes
from .params import Deployment, Physics, Thresholds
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
class RelabelParams:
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


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeRelabel:
    """Result of ``relabel_episode``: the per-sample table (RELABEL_COLUMNS) and the
    episode summary (counts: samples, agree, exact, disagreements per cause, online
    switches, spurious switches, switches to or from hold, relabelled switches)."""

    table: pd.DataFrame
    summary: dict[str, Any]


@njit(cache=True)
def _support_mask(lo, hi, bounds, modes):
    """Bit mask (bit m for mode m) of the modes choose_mode gives inside the boxes
    [lo, hi] (n, 3) of features; 0 where a box has NaN."""
    n = lo.shape[0]
    out = np.zeros(n, dtype=np.int64)
    cand = np.empty((3, 2 + 2 * bounds.shape[0]))
    cnt = np.zeros(3, dtype=np.int64)
    for i in range(n):
        bad = False
        for a in range(3):
            if not (math.isfinite(lo[i, a]) and math.isfinite(hi[i, a])):
                bad = True
        if bad:
            continue
        for a in range(3):
            c = 0
            cand[a, c] = lo[i, a]
            c += 1
            cand[a, c] = hi[i, a]
            c += 1
            for b in range(bounds.shape[0]):
                k = bounds[b, a]
                if math.isfinite(k) and lo[i, a] <= k <= hi[i, a]:
                    cand[a, c] = k
                    c += 1
                    below = np.nextafter(k, -np.inf)
                    if below >= lo[i, a]:
                        cand[a, c] = below
                        c += 1
            cnt[a] = c
        mask = 0
        for x in range(cnt[0]):
            for y in range(cnt[1]):
                for z in range(cnt[2]):
                    m = choose_mode(cand[0, x], cand[1, y], cand[2, z], bounds, modes)
                    mask |= 1 << m
        out[i] = mask
    return out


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


class _Tables:
    """Priority tables per thresholds (cached), or one fixed table."""

    def __init__(self, dep: Deployment, phys: Physics, rule=None):
        self.dep, self.phys = dep, phys
        self.rule = rule
        self.cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def get(self, k: tuple[float, float, float, float]):
        if self.rule is not None:
            return self.rule
        if k not in self.cache:
            th = Thresholds(*[float(x) for x in k])
            rule = switching_rule(th, self.dep, self.phys)
            self.cache[k] = (rule.bounds, rule.modes)
        return self.cache[k]


def _key_groups(keys: np.ndarray) -> list[tuple[tuple[float, ...], np.ndarray]]:
    """The distinct thresholds rows of ``keys`` (n, 4) and the samples of each."""
    if len(keys) == 0:
        return []
    if np.all(keys == keys[0]):  # the usual case: one thresholds file for the whole episode
        return [(tuple(float(x) for x in keys[0]), np.arange(len(keys)))]
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return [(tuple(float(x) for x in u), np.flatnonzero(inv == i)) for i, u in enumerate(uniq)]


def _masks(F_lo, F_hi, keys: np.ndarray, tables: _Tables):
    out = np.zeros(len(F_lo), dtype=np.int64)
    for k, sel in _key_groups(keys):
        b, m = tables.get(k)
        out[sel] = _support_mask(np.ascontiguousarray(F_lo[sel]), np.ascontiguousarray(F_hi[sel]), b, m)
    return out


def _modes_of(F, keys: np.ndarray, tables: _Tables):
    out = np.full(len(F), -1, dtype=np.int64)
    ok = np.all(np.isfinite(F), axis=1)
    for k, sel in _key_groups(keys):
        sel = sel[ok[sel]]
        if len(sel):
            b, m = tables.get(k)
            out[sel] = choose_modes(np.ascontiguousarray(F[sel]), b, m)
    return out


def _window_bits(mask: np.ndarray, lo_i: np.ndarray, hi_i: np.ndarray) -> np.ndarray:
    """The OR of ``mask`` over the samples lo_i[i] .. hi_i[i] - 1 of each sample i (one
    cumulative count per bit)."""
    out = np.zeros(len(mask), dtype=np.int64)
    top = int(mask.max()).bit_length() if len(mask) else 0
    for b in range(top):
        c = np.concatenate([[0], np.cumsum((mask >> b) & 1)])
        out |= ((c[hi_i] - c[lo_i]) > 0).astype(np.int64) << b
    return out


def _popcount(mask: np.ndarray) -> np.ndarray:
    top = int(mask.max()).bit_length() if len(mask) else 0
    return sum(((mask >> b) & 1) for b in range(top)) if top else np.zeros(len(mask), dtype=np.int64)


REQUIRED_MODES_COLUMNS = ("t_ns", "mode", "eta_jpkg", "phi_m", "kappa_mps", "switched",
                          "k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")


@dataclasses.dataclass(frozen=True, eq=False)
class ModeSamples:
    """The columns of one episode's ``modes`` table that relabelling reads (it puts them in
    time order): t_ns (n,), mode (n,), features (n, 3) eta, phi, kappa online, switched (n,) and keys
    (n, 4) the thresholds K1..K4 in force."""

    t_ns: np.ndarray
    mode: np.ndarray
    features: np.ndarray
    switched: np.ndarray
    keys: np.ndarray

    @classmethod
    def of(cls, modes: pd.DataFrame) -> "ModeSamples":
        return cls(modes["t_ns"].to_numpy(dtype=np.int64), modes["mode"].to_numpy(dtype=np.int64),
                   modes[["eta_jpkg", "phi_m", "kappa_mps"]].to_numpy(dtype=np.float64),
                   modes["switched"].to_numpy(dtype=bool),
                   modes[["k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"]].to_numpy(dtype=np.float64))

    def take(self, rows) -> "ModeSamples":
        return ModeSamples(self.t_ns[rows], self.mode[rows], self.features[rows], self.switched[rows],
                           self.keys[rows])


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
                    params: RelabelParams = RelabelParams(),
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
                   thresholds: Thresholds | None = None, params: RelabelParams = RelabelParams(),
                   rule: SwitchingRule | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``relabel_episode`` on arrays: the mode samples, every state row with the mask of
    the supported ones (``support.supported_mask``) and the events of one episode.
    Returns the columns of the per-sample table (RELABEL_COLUMNS) and the summary."""
    if len(modes.t_ns) == 0:
        raise RelabelError("modes table: no samples to relabel")
    p = params
    if np.any(np.diff(modes.t_ns) < 0):
        modes = modes.take(np.argsort(modes.t_ns, kind="stable"))
    kept = states.take(np.flatnonzero(supported))
    gone = np.setdiff1d(states.epoch, kept.epoch)  # epochs none of whose states is supported
    if len(gone) and len(impacts.t_ns):
        impacts = impacts.take(np.flatnonzero(~np.isin(impacts.epoch_after, gone)))  # nor carried from their start
    states = kept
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
    tables = _Tables(deployment, physics, None if rule is None else (rule.bounds, rule.modes))
    online = modes.mode
    F_on = modes.features

    # the re-estimated states and their support
    if len(states.t_ns) and (states.epoch >= 0).any():
        spans = rx.epoch_spans(states, impacts)
        arrays = states
        # samples just outside the first or last epoch (within extrapolate_s) belong to it
        ext = int(round(p.extrapolate_s * 1e9))
        first, last = int(np.argmin(spans.start_ns)), int(np.argmax(spans.end_ns))
        ep0 = np.full(n, -1, dtype=np.int64)
        for e, a, b in zip(spans.epoch, spans.start_ns, spans.end_ns):
            ep0[(t >= a) & (t <= b) & (ep0 < 0)] = e
        ep0[(ep0 < 0) & (t < spans.start_ns[first]) & (t >= spans.start_ns[first] - ext)] = spans.epoch[first]
        ep0[(ep0 < 0) & (t > spans.end_ns[last]) & (t <= spans.end_ns[last] + ext)] = spans.epoch[last]
        S, V, ep = rx.states_at(arrays, spans, t, g, epoch=ep0)
        # a sample further than extrapolate_s from every used state has none (the fit is
        # not carried across states the re-estimate marks unsupported)
        tk = np.sort(arrays.t_ns)
        j = np.clip(np.searchsorted(tk, t), 1, max(len(tk) - 1, 1))
        near = np.minimum(np.abs(t - tk[j - 1]), np.abs(tk[np.minimum(j, len(tk) - 1)] - t))
        far = near > ext
        S[far], V[far], ep[far] = np.nan, np.nan, -1
    else:
        spans = None
        S, V, ep = np.full((n, 6), np.nan), np.full((n, 6), np.nan), np.full(n, -1, dtype=np.int64)
    F, sF = _features(S, V, goal, g)
    floors = np.array([p.eta_floor_jpkg, p.phi_floor_m, p.kappa_floor_mps])
    half = np.maximum(p.n_sigma * np.nan_to_num(sF, nan=0.0), floors)
    mask = _masks(F - half, F + half, keys, tables)
    if spans is not None:
        # near a boundary the state of the other side counts too (one query for all of them)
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
            S2, V2, _ = rx.states_at(arrays, spans, t[sel], g, epoch=other_ep)
            F2, sF2 = _features(S2, V2, goal, g)
            h2 = np.maximum(p.n_sigma * np.nan_to_num(sF2, nan=0.0), floors)
            np.bitwise_or.at(mask, sel, _masks(F2 - h2, F2 + h2, keys[sel], tables))
    relabel = _modes_of(F, keys, tables)
    has_est = np.all(np.isfinite(F), axis=1)
    agree = has_est & (((mask >> np.clip(online, 0, 62)) & 1) == 1) & (online != HOLD)
    exact = relabel == online

    # latency: the online mode in the support at a sample within +- latency_s
    L = int(round(p.latency_s * 1e9))
    lo_i = np.searchsorted(t, t - L, side="left")
    hi_i = np.searchsorted(t, t + L, side="right")
    window = _window_bits(mask, lo_i, hi_i)
    in_window = ((window >> np.clip(online, 0, 62)) & 1 == 1) & ~agree & has_est & (online != HOLD)

    # edge box around the re-estimated features
    edge = np.array([p.edge_eta_jpkg, p.edge_phi_m, p.edge_kappa_mps])
    inside_edge = np.all(np.abs(F_on - F) <= edge, axis=1)
    rec_modes = _modes_of(F_on, rec_keys, tables)
    given_modes = _modes_of(F_on, keys, tables) if thresholds is not None else rec_modes
    cause = np.select(
        [agree, ~has_est, online == HOLD, in_window,
         (thresholds is not None) & (rec_modes == online) & (given_modes != online),
         ~inside_edge, rec_modes == online],
        ["", "no_estimate", "observer_invalid", "latency", "thresholds_differ", "observer_error", "threshold_edge"],
        default="unexplained").astype(object)

    # online switches and whether the re-estimate supports them
    switched = modes.switched.copy()
    prev = np.concatenate([[HOLD], online[:-1]])
    switched |= online != prev
    switched[0] = False
    to_hold = switched & ((online == HOLD) | (prev == HOLD))
    n_hold_switches = int(to_hold.sum())
    spurious = switched & ~to_hold & ((window >> np.clip(online, 0, 62)) & 1 == 0)
    rel_valid = relabel >= 0
    rel_switches = int(np.sum((relabel[1:] != relabel[:-1]) & rel_valid[1:] & rel_valid[:-1]))

    columns = {
        "t_ns": t, "online_mode": online, "relabel_mode": relabel, "agree": agree, "exact": exact,
        "ambiguous": _popcount(mask) > 1, "cause": cause.astype(str),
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
        "hold_switches": n_hold_switches, "relabel_switches": rel_switches,
    }
    for c in CAUSES[1:]:
        summary[f"cause_{c}"] = int(np.sum(cause == c))
    return columns, summary


__all__ = ["CAUSES", "RELABEL_COLUMNS", "RelabelError", "RelabelParams", "EpisodeRelabel", "ModeSamples", "check_tables",
           "relabel_arrays", "relabel_episode"]
