"""Plotly figures of the place task (the cup) and of the deployment search, built like
``reports.figures`` (plain dicts; every recorded string through ``text``)."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .figures import OUTCOME_COLORS, PALETTE, Fig, _axis, _layout, num, text


def _cup_outline(radius_m: float, rim_m: float, wall_m: float) -> dict[str, Any]:
    """The cup's cross-section in the meridian half-plane (floor at 0, axis at 0)."""
    r, h, w = radius_m, rim_m, max(wall_m, 0.002)
    return {"type": "scatter", "mode": "lines", "x": num([0, r, r, r + w, r + w, 0], 4),
            "y": num([0, 0, h, h, -w, -w], 4), "fill": "toself", "fillcolor": "rgba(120,120,120,0.35)",
            "line": {"color": "#555555", "width": 1}, "name": "cup (cross-section)", "hoverinfo": "skip"}


def cup_arcs(arcs: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]], outcomes: dict[tuple[str, int], str],
             radius_m: float, rim_m: float, wall_m: float) -> Fig:
    """The ball from its first toss to the end of the episode, in the cup's meridian
    half-plane (distance from the axis, height above the floor), one line per episode
    coloured by outcome; the cup's cross-section shaded."""
    data: list[dict[str, Any]] = [_cup_outline(radius_m, rim_m, wall_m)]
    shown: set[str] = set()
    for key, (rho, z) in arcs.items():
        o = outcomes.get(key, "")
        step = max(1, len(rho) // 400)
        data.append({"type": "scatter", "mode": "lines", "x": num(rho[::step], 4), "y": num(z[::step], 4),
                     "line": {"color": OUTCOME_COLORS.get(o, "#7f7f7f"), "width": 1}, "name": text(o),
                     "legendgroup": text(o), "showlegend": o not in shown,
                     "hovertemplate": text(f"run {key[0][:12]} episode {key[1]}: {o}")
                     + "<br>%{x:.3f} m from the axis, %{y:.3f} m up<extra></extra>"})
        shown.add(o)
    lay = _layout(xaxis=_axis("distance from the cup's axis (m)", rangemode="tozero"),
                  yaxis=_axis("height above the cup's floor (m)"))
    return {"data": data, "layout": lay}


def landing_scatter(landing: pd.DataFrame, radius_m: float) -> Fig:
    """Where each toss came down through the rim's plane, relative to the cup's axis
    (top view), coloured by the episode's outcome; the circle is the inner radius."""
    data: list[dict[str, Any]] = []
    for o, g in landing.groupby("outcome", sort=True):
        data.append({"type": "scatter", "mode": "markers", "x": num(g["dx_m"], 4), "y": num(g["dy_m"], 4),
                     "name": text(o), "marker": {"size": 5, "color": OUTCOME_COLORS.get(str(o), "#7f7f7f"),
                                                 "opacity": 0.7},
                     "customdata": [[text(str(r)[:12]), int(e)] for r, e in zip(g["run_id"], g["episode"])],
                     "hovertemplate": "run %{customdata[0]} episode %{customdata[1]}: dx %{x:.3f} m, "
                                      "dy %{y:.3f} m<extra>" + text(o) + "</extra>"})
    a = np.linspace(0, 2 * math.pi, 73)
    data.append({"type": "scatter", "mode": "lines", "x": num(radius_m * np.cos(a), 4),
                 "y": num(radius_m * np.sin(a), 4), "line": {"color": "#555555"}, "name": "inner radius",
                 "hoverinfo": "skip"})
    return {"data": data, "layout": _layout(xaxis=_axis("x from the cup's axis (m)"),
                                            yaxis=_axis("y from the cup's axis (m)", scaleanchor="x", scaleratio=1))}


def search_progress(progress: pd.DataFrame) -> Fig:
    """Each candidate's value and success rate against its trial number, with the best
    value so far (the search's progress)."""
    data = [
        {"type": "scatter", "mode": "markers", "x": num(progress["trial"], 0), "y": num(progress["value"], 5),
         "name": "candidate's value", "marker": {"size": 6, "color": "#1f77b4"},
         "customdata": [[num(r, 4), num(m, 3)] for r, m in zip(progress["rate"], progress["median_time_s"])],
         "hovertemplate": "trial %{x}: value %{y:.4f}, success %{customdata[0]}, median time "
                          "%{customdata[1]} s<extra></extra>"},
        {"type": "scatter", "mode": "lines", "x": num(progress["trial"], 0), "y": num(progress["best_value"], 5),
         "name": "best so far", "line": {"color": "#d62728", "shape": "hv"}, "hoverinfo": "skip"},
        {"type": "scatter", "mode": "markers", "x": num(progress["trial"], 0), "y": num(progress["rate"], 4),
         "name": "candidate's success rate", "xaxis": "x2", "yaxis": "y2",
         "marker": {"size": 6, "color": "#2ca02c"}, "hovertemplate": "trial %{x}: %{y:.3f}<extra></extra>"},
    ]
    lay = _layout(xaxis=_axis("trial", domain=[0, 0.47]), yaxis=_axis("value (success first, then time)"),
                  xaxis2=_axis("trial", domain=[0.55, 1], anchor="y2"),
                  yaxis2=_axis("success rate", anchor="x2", range=[0, 1.02]))
    return {"data": data, "layout": lay}


def parameter_slices(cand: pd.DataFrame, params: Sequence[str]) -> Fig:
    """One panel per searched parameter: each candidate's value against that parameter
    (darker: later trials), the chosen candidate ringed."""
    cols = 3
    rows = max(1, math.ceil(len(params) / cols))
    lay = _layout(showlegend=False)
    data: list[dict[str, Any]] = []
    best = int(cand["value"].to_numpy(float).argmax()) if len(cand) else -1
    for i, p in enumerate(params):
        r, c = divmod(i, cols)
        ax = "" if i == 0 else str(i + 1)
        lay[f"xaxis{ax}"] = _axis(text(p), domain=[c / cols + 0.05, (c + 1) / cols - 0.03], anchor=f"y{ax}")
        lay[f"yaxis{ax}"] = _axis("value" if c == 0 else "", domain=[1 - (r + 1) / rows + 0.3 / rows,
                                                                      1 - r / rows - 0.02 / rows], anchor=f"x{ax}")
        data.append({"type": "scatter", "mode": "markers", "x": num(cand[p], 5), "y": num(cand["value"], 5),
                     "xaxis": f"x{ax}", "yaxis": f"y{ax}",
                     "marker": {"size": 6, "color": num(cand["trial"], 0), "colorscale": "Blues",
                                "line": {"width": 0}},
                     "customdata": num(cand["trial"], 0),
                     "hovertemplate": "trial %{customdata}: " + text(p) + " %{x:.4g}, value %{y:.4f}<extra></extra>"})
        if best >= 0:
            data.append({"type": "scatter", "mode": "markers", "x": num([cand[p].iloc[best]], 5),
                         "y": num([cand["value"].iloc[best]], 5), "xaxis": f"x{ax}", "yaxis": f"y{ax}",
                         "marker": {"size": 11, "color": "rgba(0,0,0,0)", "line": {"color": "#d62728", "width": 2}},
                         "hoverinfo": "skip"})
    return {"data": data, "layout": lay}


def importance_bars(importance: dict[str, float]) -> Fig:
    names = sorted(importance, key=lambda k: importance[k])
    lay = _layout(xaxis=_axis("importance (share)", rangemode="tozero"), yaxis=_axis(""), showlegend=False)
    lay["margin"]["l"] = 20 + 7 * max((len(n) for n in names), default=10)
    return {"data": [{"type": "bar", "orientation": "h", "y": [text(n) for n in names],
                      "x": num([importance[n] for n in names], 4), "marker": {"color": PALETTE[0]},
                      "hovertemplate": "%{y}: %{x:.3f}<extra></extra>"}], "layout": lay}


__all__ = ["cup_arcs", "importance_bars", "landing_scatter", "parameter_slices", "search_progress"]
