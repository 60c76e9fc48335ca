"""Statistics of the controller's modes: transitions, switches per episode, time in each
mode and dwell times; and the relabel audit (online against relabelled mode, disagreements
by cause, spurious switches)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ingest.recording.channels import MODE_NAMES

from .common import KEYS, group_starts, integer_histogram, pick, quantiles, sort_by_keys

@dataclass
class SwitchStats:
    n_samples: int
    n_switches: int
    transitions: list[list[int]]  # [from][to] counts, MODE_NAMES order
    per_episode: dict[str, list]  # integer histogram of switches per episode
    time_share_s: dict[str, float]
    dwell: pd.DataFrame  # per mode: n, quantiles of the dwell time (s), short dwells
    short_dwell_s: float


def switch_stats(modes: pd.DataFrame, short_dwell_s: float = 0.1) -> SwitchStats:
    """Transitions between modes, switches per episode, time in each mode and dwell times
    (the time a mode is held between switches; a short dwell is chattering)."""
    m = sort_by_keys(modes[["run_id", "episode", "t_ns", "mode"]])
    n = len(m)
    k = len(MODE_NAMES)
    if n == 0:
        return SwitchStats(0, 0, [[0] * k for _ in range(k)], integer_histogram([]), {}, pd.DataFrame(), short_dwell_s)
    mode = m["mode"].to_numpy(np.int64)
    t = m["t_ns"].to_numpy(np.int64)
    first = group_starts(m)
    change = np.zeros(n, bool)
    change[1:] = (mode[1:] != mode[:-1]) & ~first[1:]
    prev = np.roll(mode, 1)
    T = np.zeros((k, k), np.int64)
    np.add.at(T, (np.clip(prev[change], 0, k - 1), np.clip(mode[change], 0, k - 1)), 1)
    gid = np.cumsum(first) - 1
    per_ep = np.bincount(gid, weights=change.astype(float)).astype(np.int64)
    # sample durations: until the next sample of the same episode (last: the median step)
    dt = np.zeros(n)
    dt[:-1] = (t[1:] - t[:-1]) / 1e9
    last = np.zeros(n, bool)
    last[:-1] = first[1:]
    last[-1] = True
    step = float(np.median(dt[~last])) if (~last).any() else 0.0
    dt[last] = step
    share = {MODE_NAMES[i]: float(dt[mode == i].sum()) for i in range(k) if (mode == i).any()}
    # dwell intervals: runs of one mode inside one episode
    start = first | change
    rid = np.cumsum(start) - 1
    dur = np.bincount(rid, weights=dt)
    run_mode = mode[start]
    ends_episode = np.r_[first[1:], True][np.r_[start[1:], True]]  # run ends where its episode ends
    rows = []
    for i in range(k):
        sel = run_mode == i
        if not sel.any():
            continue
        d = dur[sel]
        inner = d[~ends_episode[sel]]  # interrupted by a switch, not by the episode's end
        q = quantiles(d, (0.1, 0.25, 0.5, 0.75, 0.9))
        rows.append({"mode": MODE_NAMES[i], "intervals": int(sel.sum()), "q10_s": q[0], "q25_s": q[1],
                     "median_s": q[2], "q75_s": q[3], "q90_s": q[4],
                     f"short_lt_{short_dwell_s:g}s": int((inner < short_dwell_s).sum())})
    return SwitchStats(n, int(change.sum()), T.tolist(), integer_histogram(per_ep), share, pd.DataFrame(rows),
                       short_dwell_s)


def mode_segments(t_ns: np.ndarray, mode: np.ndarray) -> list[tuple[float, float, int]]:
    """(start_s, end_s, mode) runs of a mode trace (for drawing)."""
    if len(t_ns) == 0:
        return []
    t = np.asarray(t_ns, np.int64) / 1e9
    mode = np.asarray(mode, np.int64)
    cut = np.flatnonzero(mode[1:] != mode[:-1]) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, len(t) - 1]
    return [(float(t[a]), float(t[b]), int(mode[a])) for a, b in zip(starts, ends)]


ONLINE_COLS = ("online_mode", "mode_online", "online", "mode")
RELABEL_COLS = ("relabel_mode", "mode_relabelled", "relabelled_mode", "mode_relabel", "relabelled", "mode_offline")
SPURIOUS_COLS = ("spurious",)
SWITCH_COLS = ("online_switch",)
NO_MODE = -1  # relabelled mode where there is no re-estimated state
AGREE_COLS = ("agree", "agreement", "agrees")
CAUSE_COLS = ("cause", "disagreement_cause", "reason")


@dataclass
class RelabelAudit:
    n_samples: int
    agreement: float
    confusion: list[list[int]]  # [online][relabelled]; last column: no re-estimated state
    by_cause: pd.DataFrame  # cause, samples, share of disagreements, time (s)
    spurious_per_episode: pd.DataFrame  # run_id, episode, online_switches, spurious_switches
    spurious_hist: dict[str, list]
    n_online_switches: int
    n_spurious: int
    tolerance_s: float
    columns: dict[str, str]
    spurious_at: pd.DataFrame  # run_id, episode, t_ns, from_mode, to_mode of each spurious switch


def relabel_audit(relabel: pd.DataFrame, tolerance_s: float = 2.0 / 60.0 + 0.001) -> RelabelAudit:
    """Agreement of the online and relabelled modes, disagreements by cause, and per episode
    the spurious switches. The relabel stage's own columns are used when present (``agree``:
    the online mode is supported by the re-estimate; ``spurious`` per online switch, see
    pipeline/relabel.py); otherwise agree is online == relabelled and a spurious switch is an
    online switch between behaviours (not to or from hold) to a mode that the relabelled
    trace does not take within ``tolerance_s``. Relabelled mode -1: no re-estimated state."""
    on, off = pick(relabel, ONLINE_COLS), pick(relabel, RELABEL_COLS)
    if on is None or off is None:
        raise KeyError(f"relabel table: expected an online and a relabelled mode column, got {list(relabel.columns)}")
    ag, cause = pick(relabel, AGREE_COLS), pick(relabel, CAUSE_COLS)
    sp_col, sw_col = pick(relabel, SPURIOUS_COLS), pick(relabel, SWITCH_COLS)
    r = sort_by_keys(relabel)
    n = len(r)
    a = r[on].to_numpy(np.int64)
    b = r[off].to_numpy(np.int64)
    agree = r[ag].to_numpy(bool) if ag else (a == b)
    k = len(MODE_NAMES)
    C = np.zeros((k, k + 1), np.int64)
    np.add.at(C, (np.clip(a, 0, k - 1), np.where(b < 0, k, np.clip(b, 0, k - 1))), 1)
    t = r["t_ns"].to_numpy(np.int64)
    first = group_starts(r)
    dt = np.zeros(n)
    if n > 1:
        dt[:-1] = np.where(first[1:], 0, (t[1:] - t[:-1]) / 1e9)
    dis = ~agree
    if cause:
        cs = r[cause].astype(str).where(r[cause].notna() & (r[cause].astype(str) != ""), "unattributed").to_numpy()
    else:
        cs = np.full(n, "unattributed", dtype=object)
    rows = []
    if dis.any():
        dfc = pd.DataFrame({"cause": cs[dis], "dt": dt[dis]})
        g = dfc.groupby("cause", sort=False).agg(samples=("dt", "size"), time_s=("dt", "sum"))
        g = g.sort_values("samples", ascending=False)
        for c, row in g.iterrows():
            rows.append({"cause": str(c), "samples": int(row.samples), "share": row.samples / dis.sum(),
                         "time_s": float(row.time_s)})
    by_cause = pd.DataFrame(rows, columns=["cause", "samples", "share", "time_s"])
    gid = np.cumsum(first) - 1
    if sw_col:
        change = r[sw_col].to_numpy(bool) & ~first
    else:
        change = np.zeros(n, bool)
        if n > 1:
            change[1:] = (a[1:] != a[:-1]) & ~first[1:]
    if sp_col:
        spurious = r[sp_col].to_numpy(bool)
    else:
        starts = np.flatnonzero(first)
        ends = np.r_[starts[1:], n]
        spurious = np.zeros(n, bool)
        tol = int(round(tolerance_s * 1e9))
        hold = MODE_NAMES.index("hold")
        for i in np.flatnonzero(change):
            if a[i] == hold or a[i - 1] == hold:
                continue
            g0, g1 = starts[gid[i]], ends[gid[i]]
            tg = t[g0:g1]  # sorted within the episode
            lo = g0 + np.searchsorted(tg, t[i] - tol, "left")
            hi = g0 + np.searchsorted(tg, t[i] + tol, "right")
            if not np.any(b[lo:hi] == a[i]):
                spurious[i] = True
    keys = r.loc[first, KEYS].reset_index(drop=True)
    keys["online_switches"] = np.bincount(gid, weights=change.astype(float), minlength=len(keys)).astype(np.int64)
    keys["spurious_switches"] = np.bincount(gid, weights=spurious.astype(float), minlength=len(keys)).astype(np.int64)
    cols = {"online": on, "relabelled": off, "agree": ag or "(online == relabelled)", "cause": cause or "(none)",
            "spurious": sp_col or f"(computed, ±{tolerance_s * 1000:.0f} ms)"}
    idx = np.flatnonzero(spurious)
    at = r.loc[idx, ["run_id", "episode", "t_ns"]].reset_index(drop=True)
    at["from_mode"] = a[np.maximum(idx - 1, 0)]
    at["to_mode"] = a[idx]
    return RelabelAudit(n, float(agree.mean()) if n else math.nan, C.tolist(), by_cause, keys,
                        integer_histogram(keys["spurious_switches"].to_numpy()), int(change.sum()),
                        int(spurious.sum()), tolerance_s, cols, at)


__all__ = ["AGREE_COLS", "CAUSE_COLS", "NO_MODE", "ONLINE_COLS", "RELABEL_COLS", "RelabelAudit", "SPURIOUS_COLS",
           "SWITCH_COLS", "SwitchStats", "mode_segments", "relabel_audit", "switch_stats"]
