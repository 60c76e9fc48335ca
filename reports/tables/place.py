"""The place task's statistics (a workspace with a cup): the cup of each run, the tosses
and their landing points, the arcs from the toss to the end, time to placed.

The cup is a solid of revolution (pipeline/receptacle.py), so a flight is drawn exactly in
its meridian half-plane: distance from the cup's axis against height above the cup's
floor, where the cup is the rectangle [0, R] x [0, rim height] whatever the bearing. A
toss's landing point is where the ball first comes down through the plane of the rim's
top after the toss began (linear interpolation between the two samples around it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ingest.recording.channels import MODE_NAMES
from pipeline.stats import wilson_interval

from .common import KEYS, histogram, quantiles

TOSS = MODE_NAMES.index("toss")
PLACE = MODE_NAMES.index("place")
CUP_COLUMNS = ["run_id", "x_m", "y_m", "z_floor_m", "inner_radius_m", "rim_height_m", "wall_m"]
LANDING_COLUMNS = ["run_id", "episode", "outcome", "t_s", "dx_m", "dy_m", "r_m"]


def run_cups(runs: pd.DataFrame) -> pd.DataFrame:
    """The cup of each run that has one (runs.config_json's workspace.cup, as dpp simulate
    records it): CUP_COLUMNS; no rows for runs without a cup."""
    rows = []
    for run_id, cj in zip(runs.get("run_id", []), runs.get("config_json", [])):
        try:
            cup = ((json.loads(str(cj or "{}")) or {}).get("workspace") or {}).get("cup")
            if not cup:
                continue
            x, y, z = (float(v) for v in cup["centre_m"])
            rows.append([str(run_id), x, y, z, float(cup["inner_radius_m"]), float(cup["rim_height_m"]),
                         float(cup.get("wall_m", 0.0))])
        except (ValueError, TypeError, KeyError, AttributeError):
            continue  # a configuration not understood: the run is shown as one without a cup
    return pd.DataFrame(rows, columns=CUP_COLUMNS)


def toss_starts(modes: pd.DataFrame) -> pd.DataFrame:
    """Per episode that tossed: run_id, episode, the first toss's start t_ns and the first
    place's start t_ns (NaN when it never placed before the toss). (The mode alternates
    around a strike and the toss mode also owns a flight falling into the cup, so entries
    into the mode do not count tosses.)"""
    cols = KEYS + ["toss_t_ns", "place_t_ns"]
    if modes is None or not len(modes):
        return pd.DataFrame(columns=cols)
    m = modes.sort_values(KEYS + ["t_ns"], kind="stable")
    rows = []
    for (run_id, ep), g in m.assign(_mode=m["mode"].to_numpy(np.int64)).groupby(KEYS, sort=True):
        tossing = g["_mode"].to_numpy() == TOSS
        if not tossing.any():
            continue
        t = g["t_ns"].to_numpy(np.int64)
        t_toss = int(t[np.argmax(tossing)])
        placing = (g["_mode"].to_numpy() == PLACE) & (t < t_toss)
        rows.append([run_id, int(ep), t_toss, float(t[np.argmax(placing)]) if placing.any() else np.nan])
    return pd.DataFrame(rows, columns=cols)


def _after_toss(ball: pd.DataFrame, starts: pd.DataFrame, cups: pd.DataFrame):
    """Per tossed episode of a run with a cup: (key, its cup's row, its ball samples from the
    first toss on, in time order)."""
    cup_of = cups.set_index("run_id")
    t0 = {(str(r), int(e)): int(t) for r, e, t in zip(starts["run_id"], starts["episode"], starts["toss_t_ns"])}
    for (run_id, ep), g in ball.groupby(KEYS, sort=True):
        key = (str(run_id), int(ep))
        if key in t0 and key[0] in cup_of.index:
            yield key, cup_of.loc[key[0]], g[g["t_ns"] >= t0[key]].sort_values("t_ns")


def landing_points(ball: pd.DataFrame, starts: pd.DataFrame, cups: pd.DataFrame,
                   episodes: pd.DataFrame) -> pd.DataFrame:
    """Where each tossed ball first came down through the rim's plane after its first toss
    began (LANDING_COLUMNS: offsets from the cup's axis and their distance r_m [m]); an
    episode whose ball never came down through it after the toss has no row."""
    if not len(starts) or ball is None or not len(ball):
        return pd.DataFrame(columns=LANDING_COLUMNS)
    outcome = {(str(r), int(e)): str(o) for r, e, o in zip(episodes["run_id"], episodes["episode"], episodes["outcome"])}
    rows = []
    for key, c, g in _after_toss(ball, starts, cups):
        z = g["z_m"].to_numpy(float) - (float(c["z_floor_m"]) + float(c["rim_height_m"]))
        down = np.flatnonzero((z[:-1] > 0) & (z[1:] <= 0))
        if not len(down):
            continue
        i = int(down[0])
        w = z[i] / (z[i] - z[i + 1])
        at = {col: float(g[col].to_numpy(float)[i] * (1 - w) + g[col].to_numpy(float)[i + 1] * w)
              for col in ("t_ns", "x_m", "y_m")}
        dx, dy = at["x_m"] - float(c["x_m"]), at["y_m"] - float(c["y_m"])
        rows.append([key[0], key[1], outcome.get(key, ""), at["t_ns"] / 1e9, dx, dy, float(np.hypot(dx, dy))])
    return pd.DataFrame(rows, columns=LANDING_COLUMNS)


def meridian_arcs(ball: pd.DataFrame, starts: pd.DataFrame, cups: pd.DataFrame
                  ) -> dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]:
    """(run_id, episode) -> (distance from the cup's axis [m], height above the cup's floor
    [m]) of the ball from its first toss to the end of the episode."""
    out = {}
    for key, c, g in _after_toss(ball, starts, cups):
        rho = np.hypot(g["x_m"].to_numpy(float) - float(c["x_m"]), g["y_m"].to_numpy(float) - float(c["y_m"]))
        out[key] = (rho, g["z_m"].to_numpy(float) - float(c["z_floor_m"]))
    return out


@dataclass
class PlaceStats:
    episodes: int                      # episodes of runs with a cup
    placed: int
    placed_interval: tuple[float, float]
    tossed: int                        # episodes that tossed at least once
    placed_after_toss: int             # ... of them placed
    tossed_interval: tuple[float, float]
    time_to_placed: dict[str, float]   # quantiles of the placed episodes' time from the throw [s]
    time_to_placed_hist: dict[str, list[float]] = field(default_factory=dict)
    carry_s: dict[str, float] = field(default_factory=dict)  # first place -> first toss [s]

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def place_stats(episodes: pd.DataFrame, starts: pd.DataFrame) -> PlaceStats:
    """Placed share (95 % Wilson), the tosses and what came of them, time to placed and the
    carry from the first place to the first toss, over ``episodes`` (of runs with a cup)."""
    n = len(episodes)
    out = episodes["outcome"].astype(str).to_numpy() if n else np.zeros(0, str)
    placed = int((out == "placed").sum())
    tossed_keys = set(zip(starts["run_id"].astype(str), starts["episode"].astype(int)))
    is_tossed = np.array([(str(r), int(e)) in tossed_keys for r, e in zip(episodes["run_id"], episodes["episode"])],
                         bool) if n else np.zeros(0, bool)
    k_t = int((is_tossed & (out == "placed")).sum())
    ttp = episodes.loc[out == "placed", "time_to_rest_s"].to_numpy(float) if n else np.zeros(0)
    q = quantiles(ttp, (0.25, 0.5, 0.75))
    carry = ((starts["toss_t_ns"].to_numpy(float) - starts["place_t_ns"].to_numpy(float)) / 1e9) if len(starts) else []
    cq = quantiles(carry, (0.25, 0.5, 0.75))
    return PlaceStats(
        episodes=n, placed=placed, placed_interval=wilson_interval(placed, n), tossed=int(is_tossed.sum()),
        placed_after_toss=k_t, tossed_interval=wilson_interval(k_t, int(is_tossed.sum())),
        time_to_placed={"n": int(len(ttp)), "q25_s": q[0], "median_s": q[1], "q75_s": q[2]},
        time_to_placed_hist=histogram(ttp, lo=0.0),
        carry_s={"n": int(np.isfinite(np.asarray(carry, float)).sum()), "q25_s": cq[0], "median_s": cq[1],
                 "q75_s": cq[2]})


def landing_summary(landing: pd.DataFrame, cups: pd.DataFrame) -> pd.DataFrame:
    """Landing distance from the cup's axis by outcome: episodes, median and 90th percentile
    of r [m], and the share that came down within the inner radius."""
    if not len(landing):
        return pd.DataFrame(columns=["outcome", "episodes", "median_r_m", "p90_r_m", "within_radius"])
    radius = landing["run_id"].map(cups.set_index("run_id")["inner_radius_m"]).to_numpy(float)
    rows = []
    for o, g in landing.assign(_in=landing["r_m"].to_numpy(float) <= radius).groupby("outcome", sort=True):
        q = quantiles(g["r_m"].to_numpy(float), (0.5, 0.9))
        rows.append([o, len(g), q[0], q[1], float(g["_in"].mean())])
    return pd.DataFrame(rows, columns=["outcome", "episodes", "median_r_m", "p90_r_m", "within_radius"])


__all__ = ["CUP_COLUMNS", "LANDING_COLUMNS", "PlaceStats", "landing_points", "landing_summary", "meridian_arcs",
           "place_stats", "run_cups", "toss_starts"]
