"""Invocations of behaviours and their outcomes, the evidence for fitting K1-K4.

An invocation is a maximal interval of one behaviour (juggle, catch or palm) in the mode
trace of an episode. A hold (the observer had no valid estimate, the paddle held still)
pauses the running behaviour without ending it. Every invocation counts, however short,
in probe and ordinary episodes alike (no survivorship: an invocation that ends in the loss
of the ball is a failure whatever its duration).

The leading hold of an episode is the observer locking on; no behaviour runs during it.
A ball lost then (the episode ends dropped or out of reach before any behaviour ran) is
one row of its own, behaviour ``hold`` (``LOCKON``): the observer's failure, never a
behaviour's. This is also how probe episodes give the observer its lock-on time: a probe's
behaviour is scored from the state at the start of its first invocation, i.e. once the
observer has locked on, not from the drawn start state.

Labels, from the ball states (re-estimated ``states`` when available, else the online
observer, else truth):

* palm succeeds when the ball reaches the task goal during it (the episode's success,
  whose rest began inside the interval);
* catch succeeds when, during it, the state reaches the palm domain near the goal
  (eta < K1 and phi < near_goal_m) and the invocation does not end in a loss;
* juggle succeeds when the state reaches the catch domain (phi < K2, kappa < K3, eta < K4)
  and the invocation does not end in a loss.

An invocation whose start state already lies inside its target (the rest region for palm,
the palm domain near the goal for catch, the catch box for juggle) is flagged
``starts_in_target``: it says nothing about the behaviour's ability to get there, and the
fit counts it apart. ``ends_in_loss`` marks the last invocation of an episode that ended
dropped or out of reach.

Its start state is the first state sample in [start, end]; when there is none (a switch
decided between two samples, or a ball lost at once) the last sample before the start,
at most ``max_start_gap_s`` earlier; ``start_dt_s`` says how far (negative: before). With
no state near it the features are NaN and the fit counts the row apart. Its outcome looks
at the states up to the first sample after its end (the switch is decided between
samples). Pure computation on pandas tables with the dataset's column names
(ingest/tables.py).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import numpy as np
import pandas as pd

from .columns import STATE_COLUMNS
from .configcheck import Range, check, positive
from .errors import DppError
from .features import CATCH, HOLD, JUGGLE, MODE_NAMES, PALM, features_table
from .outcomes import LOSS_OUTCOMES  # episode outcomes that lose the ball (defined once)
from .params import Deployment, Physics, Thresholds

COLUMNS = ("run_id", "episode", "behaviour", "mode", "start_t_ns", "end_t_ns", "duration_s",
           "eta_jpkg", "phi_m", "kappa_mps", "success", "end_reason", "n_states", "ends_in_loss",
           "starts_in_target", "start_dt_s")

#: Behaviour name of the rows that count a ball lost during the leading hold (lock-on).
LOCKON = MODE_NAMES[HOLD]


class InvocationError(DppError):
    """The tables do not allow labelling invocations."""


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    near_goal_m: float = 0.05       # catch must bring the ball this close to the goal (horizontally)
    max_start_gap_s: float = 0.1    # start state: at most this long before the start when none is inside
    rest_radius_m: float = 0.03     # palm "starts in its target": within this of the goal ...
    rest_speed_mps: float = 0.02    # ... this slow horizontally, and at rest height (eta within rest_eta_jpkg)
    rest_eta_jpkg: float = 0.05

    RANGES: ClassVar[dict[str, Range]] = {
        "near_goal_m": positive(1.0), "max_start_gap_s": positive(10.0), "rest_radius_m": positive(1.0),
        "rest_speed_mps": positive(10.0), "rest_eta_jpkg": positive(10.0)}

    def __post_init__(self) -> None:
        check(self, "invocation labels")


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


class _Episode(NamedTuple):
    """The episode facts an invocation's label needs (times ns)."""

    start_t_ns: int
    end_t_ns: int
    outcome: str
    time_to_rest_s: float


def label_invocations(modes: pd.DataFrame, states: pd.DataFrame, episodes: pd.DataFrame,
                      thresholds: Thresholds, dep: Deployment = Deployment(), phys: Physics = Physics(),
                      cfg: LabelConfig = LabelConfig()) -> pd.DataFrame:
    """One row per invocation (columns ``COLUMNS``) from the tables of a dataset, plus one
    ``LOCKON`` row per episode whose ball was lost before any behaviour ran.

    modes: run_id, episode, t_ns, mode. states: run_id, episode, t_ns, x_m..vz_mps.
    episodes: run_id, episode, end_t_ns, outcome, start_t_ns, time_to_rest_s.
    Episodes without mode samples are skipped (nothing ran); an episode without any finite
    state still gives its invocations, with NaN features."""
    for name, df, need in (("modes", modes, ("run_id", "episode", "t_ns", "mode")),
                           ("states", states, ("run_id", "episode", "t_ns", *STATE_COLUMNS)),
                           ("episodes", episodes, ("run_id", "episode", "start_t_ns", "end_t_ns", "outcome",
                                                   "time_to_rest_s"))):
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise InvocationError(f"table {name}: missing column(s) {', '.join(missing)}; has {list(df.columns)}")
    g = phys.gravity_mps2
    th = thresholds
    rest_eta = g * (phys.ball_radius_m - dep.goal_z_m) + cfg.rest_eta_jpkg
    gap_ns = int(round(cfg.max_start_gap_s * 1e9))
    rows: list[tuple] = []
    # one pass over each table: row positions per episode, columns as numpy arrays
    st_pos = states.groupby(["run_id", "episode"], sort=False).indices if len(states) else {}
    st_t = states["t_ns"].to_numpy(np.int64)
    st_b = states[list(STATE_COLUMNS)].to_numpy(np.float64)
    md_t = modes["t_ns"].to_numpy(np.int64)
    md_m = modes["mode"].to_numpy(np.int64)
    eps = {(r, int(e)): _Episode(int(s0), int(s1), str(o), float(tr)) for r, e, s0, s1, o, tr in zip(
        episodes["run_id"], episodes["episode"], episodes["start_t_ns"], episodes["end_t_ns"], episodes["outcome"],
        episodes["time_to_rest_s"])}
    for key, mpos in sorted(modes.groupby(["run_id", "episode"], sort=False).indices.items()):
        key = (key[0], int(key[1]))
        if key not in eps:
            continue
        pos = st_pos.get(key, np.zeros(0, np.int64))
        order = np.argsort(st_t[pos], kind="stable")
        ts, b = st_t[pos][order], st_b[pos][order]
        finite = np.all(np.isfinite(b), axis=1)
        ts, b = ts[finite], b[finite]
        f = features_table(np.ascontiguousarray(b), dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, g)
        eta, phi, kappa = f[:, 0], f[:, 1], f[:, 2]
        targets = {PALM: (phi < cfg.rest_radius_m) & (kappa < cfg.rest_speed_mps) & (eta < rest_eta),
                   CATCH: (eta < th.k1_jpkg) & (phi < cfg.near_goal_m),
                   JUGGLE: (phi < th.k2_m) & (kappa < th.k3_mps) & (eta < th.k4_jpkg)}
        morder = np.argsort(md_t[mpos], kind="stable")
        rows.extend(_episode_rows(key, eps[key], md_t[mpos][morder], md_m[mpos][morder], ts, (eta, phi, kappa),
                                  targets, gap_ns))
    out = pd.DataFrame(rows, columns=list(COLUMNS))
    return out.astype({"episode": "int64", "mode": "int64", "start_t_ns": "int64", "end_t_ns": "int64",
                       "eta_jpkg": "float64", "phi_m": "float64", "kappa_mps": "float64",
                       "success": "bool", "n_states": "int64", "ends_in_loss": "bool",
                       "starts_in_target": "bool", "start_dt_s": "float64"})


def _episode_rows(key: tuple, ep: _Episode, mt: np.ndarray, mm: np.ndarray, ts: np.ndarray, feats: tuple,
                  targets: dict, gap_ns: int) -> list[tuple]:
    """The rows of one episode: its mode samples (mt, mm in time order), its finite states
    at ts with their features (eta, phi, kappa) and each behaviour's target mask."""
    t_end, outcome = ep.end_t_ns, ep.outcome
    # a hold (no valid estimate) pauses the behaviour that was running; it does not end
    # it: carry the last behaviour over holds; the leading hold is the observer's lock-on
    mm = _fill_holds(mm)
    keep = mm != HOLD
    lost = outcome in LOSS_OUTCOMES
    if not keep.any():
        if not lost:
            return []
        # the ball was lost before any behaviour ran: the observer's failure
        i0 = 0 if len(ts) else -1
        return [(key[0], int(key[1]), LOCKON, HOLD, int(mt[0]), t_end, (t_end - int(mt[0])) / 1e9,
                 *(_at(v, i0) for v in feats), False,
                 f"lost during the leading hold, observer lock-on ({outcome})", len(ts), True, False,
                 (int(ts[0]) - int(mt[0])) / 1e9 if len(ts) else np.nan)]
    mt, mm = mt[keep], mm[keep]
    rest_ns = (ep.start_t_ns + int(round(ep.time_to_rest_s * 1e9))
               if outcome == "success" and np.isfinite(ep.time_to_rest_s) else None)
    spans = _intervals(mt, mm, t_end)
    rows = []
    for n_inv, (mode, t0, t1, nxt) in enumerate(spans):
        last = n_inv == len(spans) - 1
        in_loss = bool(last and lost)
        i0 = int(np.searchsorted(ts, t0, side="left"))
        # states up to one sample past the end: the switch is decided between samples
        i1 = min(int(np.searchsorted(ts, t1, side="right")) + 1, len(ts))
        if i0 >= len(ts) or ts[i0] > t1:
            # no sample inside: the last one before the start, when close enough
            i0 = i0 - 1 if i0 > 0 and t0 - ts[i0 - 1] <= gap_ns else -1
        if i0 >= 0:
            i1 = max(i1, i0 + 1)
            reached = bool(targets[mode][i0:i1].any())
            starts_in = bool(targets[mode][i0])
            dt = (int(ts[i0]) - t0) / 1e9
        else:
            reached, starts_in, dt = False, False, np.nan
        if mode == PALM:
            ok = rest_ns is not None and t0 <= rest_ns <= t1
        else:
            ok = reached and not in_loss
        reason = f"switch to {MODE_NAMES[nxt]}" if nxt >= 0 else f"episode end ({outcome})"
        rows.append((key[0], int(key[1]), MODE_NAMES[mode], mode, t0, t1, (t1 - t0) / 1e9,
                     *(_at(v, i0) for v in feats), ok, reason,
                     max(i1 - i0, 0) if i0 >= 0 else 0, in_loss, starts_in, dt))
    return rows


def _at(v: np.ndarray, i: int) -> float:
    return float(v[i]) if 0 <= i < len(v) else float("nan")


def lockon_losses(invocations: pd.DataFrame) -> pd.DataFrame:
    """The rows that count balls lost during the observer's lock-on (no behaviour ran)."""
    return invocations[invocations["behaviour"] == LOCKON]


@dataclasses.dataclass(frozen=True)
class Evidence:
    """The invocations of one behaviour that are evidence for its domain, and the counts of
    those set apart: started inside the target, no state near the start (NaN features)."""

    behaviour: str
    eta_jpkg: np.ndarray
    phi_m: np.ndarray
    kappa_mps: np.ndarray
    success: np.ndarray
    invocations: int          # all invocations of the behaviour
    starts_in_target: int     # set apart: started already inside the target
    no_state: int             # set apart: no state near the start
    ends_in_loss: int         # of the evidence: ended with the ball lost (all failures)

    def columns(self) -> dict[str, np.ndarray]:
        return {"eta_jpkg": self.eta_jpkg, "phi_m": self.phi_m, "kappa_mps": self.kappa_mps, "success": self.success}

    def counts(self) -> dict[str, int]:
        return {"invocations": self.invocations, "evidence": int(len(self.success)),
                "starts_in_target": self.starts_in_target, "no_state_at_start": self.no_state,
                "ends_in_loss": self.ends_in_loss}


def evidence(invocations: pd.DataFrame, behaviour: str) -> Evidence:
    """The evidence of one behaviour: its invocations that did not start inside their target
    and have a start state (the others are counted, not used)."""
    sel = invocations[invocations["behaviour"] == behaviour]
    feats = sel[["eta_jpkg", "phi_m", "kappa_mps"]].to_numpy(float)
    has_state = np.all(np.isfinite(feats), axis=1)
    inside = sel["starts_in_target"].to_numpy(bool) if "starts_in_target" in sel else np.zeros(len(sel), bool)
    use = has_state & ~inside
    ev = sel[use]
    loss = ev["ends_in_loss"].to_numpy(bool) if "ends_in_loss" in ev else np.zeros(len(ev), bool)
    return Evidence(behaviour, *(ev[k].to_numpy(float) for k in ("eta_jpkg", "phi_m", "kappa_mps")),
                    ev["success"].to_numpy(bool), int(len(sel)), int((has_state & inside).sum()),
                    int((~has_state).sum()), int(loss.sum()))


__all__ = ["label_invocations", "evidence", "lockon_losses", "Evidence", "LabelConfig", "InvocationError", "COLUMNS",
           "LOCKON", "LOSS_OUTCOMES", "JUGGLE", "CATCH", "PALM"]
