"""Invocations of behaviours and their outcomes, the evidence for fitting K1-K4.

An invocation is a maximal interval of one behaviour (juggle, catch or palm) in the mode
trace of an episode. A hold (the observer had no valid estimate, the paddle held still)
pauses the running behaviour without ending it; a leading hold is no invocation. It is labelled from the ball states
(re-estimated ``states`` when available, else the online observer, else truth):

* palm succeeds when the ball reaches the task goal during it (the episode's success,
  whose rest began inside the interval);
* catch succeeds when, during it and before any loss, the state reaches the palm domain
  near the goal: eta < K1 and phi < near_goal_m;
* juggle succeeds when the state reaches the catch domain (phi < K2, kappa < K3, eta < K4).

Its start state is the first state sample at or after its start; its outcome looks at the
states up to the first sample after its end (the switch is decided between samples). Pure computation on
pandas tables with the dataset's column names (ingest/tables.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from .errors import DppError
from .features import CATCH, HOLD, JUGGLE, MODE_NAMES, PALM, features_table
from .params import Deployment, Physics, Thresholds

COLUMNS = ("run_id", "episode", "behaviour", "mode", "start_t_ns", "end_t_ns", "duration_s",
           "eta_jpkg", "phi_m", "kappa_mps", "success", "end_reason", "n_states")


class InvocationError(DppError):
    """The tables do not allow labelling invocations."""


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    near_goal_m: float = 0.05     # catch must bring the ball this close to the goal (horizontally)
    min_duration_s: float = 0.0   # shorter invocations are dropped


def _intervals(t: np.ndarray, mode: np.ndarray, t_end: int) -> list[tuple[int, int, int, int]]:
    """(mode, start_t, end_t, next_mode) of the maximal runs of equal mode; next_mode -1 at the end."""
    out = []
    if len(t) == 0:
        return out
    change = np.flatnonzero(np.diff(mode) != 0) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(t)]))
    for a, b in zip(starts, ends):
        nxt = int(mode[b]) if b < len(t) else -1
        stop = int(t[b]) if b < len(t) else int(t_end)
        out.append((int(mode[a]), int(t[a]), stop, nxt))
    return out


def _fill_holds(mode: np.ndarray) -> np.ndarray:
    """Replace each HOLD by the last behaviour before it (leading holds stay HOLD)."""
    out = mode.copy()
    last = HOLD
    for i in range(len(out)):
        if out[i] == HOLD:
            out[i] = last
        else:
            last = out[i]
    return out


def label_invocations(modes: pd.DataFrame, states: pd.DataFrame, episodes: pd.DataFrame,
                      thresholds: Thresholds, dep: Deployment = Deployment(), phys: Physics = Physics(),
                      cfg: LabelConfig = LabelConfig()) -> pd.DataFrame:
    """One row per invocation (columns ``COLUMNS``) from the tables of a dataset.

    modes: run_id, episode, t_ns, mode. states: run_id, episode, t_ns, x_m..vz_mps.
    episodes: run_id, episode, end_t_ns, outcome, start_t_ns, time_to_rest_s."""
    for name, df, need in (("modes", modes, ("run_id", "episode", "t_ns", "mode")),
                           ("states", states, ("run_id", "episode", "t_ns", "x_m", "y_m", "z_m",
                                               "vx_mps", "vy_mps", "vz_mps")),
                           ("episodes", episodes, ("run_id", "episode", "start_t_ns", "end_t_ns", "outcome",
                                                   "time_to_rest_s"))):
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise InvocationError(f"table {name}: missing column(s) {', '.join(missing)}; has {list(df.columns)}")
    g = phys.gravity_mps2
    th = thresholds
    rows = []
    st_groups = {k: v for k, v in states.groupby(["run_id", "episode"], sort=False)}
    ep_index = episodes.set_index(["run_id", "episode"])
    for key, m in modes.groupby(["run_id", "episode"], sort=True):
        if key not in ep_index.index or key not in st_groups:
            continue
        ep = ep_index.loc[key]
        st = st_groups[key].sort_values("t_ns")
        ts = st["t_ns"].to_numpy(np.int64)
        b = st[["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]].to_numpy(np.float64)
        finite = np.all(np.isfinite(b), axis=1)
        ts, b = ts[finite], b[finite]
        if len(ts) == 0:
            continue
        f = features_table(np.ascontiguousarray(b), dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, g)
        eta, phi, kappa = f[:, 0], f[:, 1], f[:, 2]
        in_palm_goal = (eta < th.k1_jpkg) & (phi < cfg.near_goal_m)
        in_catch = (phi < th.k2_m) & (kappa < th.k3_mps) & (eta < th.k4_jpkg)
        m = m.sort_values("t_ns")
        mt = m["t_ns"].to_numpy(np.int64)
        mm = m["mode"].to_numpy(np.int64)
        # a hold (no valid estimate) pauses the behaviour that was running; it does not end
        # it: carry the last behaviour over holds and drop the leading hold
        mm = _fill_holds(mm)
        keep = mm != HOLD
        mt, mm = mt[keep], mm[keep]
        t_end = int(ep["end_t_ns"])
        rest_ns = (int(ep["start_t_ns"]) + int(round(float(ep["time_to_rest_s"]) * 1e9))
                   if ep["outcome"] == "success" and np.isfinite(ep["time_to_rest_s"]) else None)
        for mode, t0, t1, nxt in _intervals(mt, mm, t_end):
            if (t1 - t0) < cfg.min_duration_s * 1e9:
                continue
            i0 = int(np.searchsorted(ts, t0, side="left"))
            # states up to one sample past the end: the switch is decided between samples
            i1 = min(int(np.searchsorted(ts, t1, side="right")) + 1, len(ts))
            if i0 >= len(ts) or i0 >= i1:
                continue
            if mode == PALM:
                ok = rest_ns is not None and t0 <= rest_ns <= t1
            elif mode == CATCH:
                ok = bool(in_palm_goal[i0:i1].any())
            else:
                ok = bool(in_catch[i0:i1].any())
            reason = f"switch to {MODE_NAMES[nxt]}" if nxt >= 0 else f"episode end ({ep['outcome']})"
            rows.append((key[0], int(key[1]), MODE_NAMES[mode], mode, t0, t1, (t1 - t0) / 1e9,
                         float(eta[i0]), float(phi[i0]), float(kappa[i0]), ok, reason, i1 - i0))
    out = pd.DataFrame(rows, columns=list(COLUMNS))
    return out.astype({"episode": "int64", "mode": "int64", "start_t_ns": "int64", "end_t_ns": "int64",
                       "success": "bool", "n_states": "int64"})


def evidence(invocations: pd.DataFrame, behaviour: str) -> dict[str, np.ndarray]:
    """The columns the fit needs for one behaviour: eta_jpkg, phi_m, kappa_mps, success."""
    sel = invocations[invocations["behaviour"] == behaviour]
    return {k: sel[k].to_numpy() for k in ("eta_jpkg", "phi_m", "kappa_mps", "success")}


__all__ = ["label_invocations", "evidence", "LabelConfig", "InvocationError", "COLUMNS", "JUGGLE", "CATCH", "PALM"]
