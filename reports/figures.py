"""Plotly figure specifications ({"data": [...], "layout": {...}}) built from the
statistics of ``reports.tables``; plain dicts, rendered in the page by plotly.js.

Plotly interprets a small subset of HTML in text (``<br>``, ``<b>``, links), so every
string that may come from a recording (run ids, paths, labels, causes) goes through
``text()`` (HTML-escaped) before it is put in a figure. Numbers are rounded to what the
eye can tell apart, which keeps the page small.
"""

from __future__ import annotations

import html
import math
from typing import Any, Sequence

import numpy as np

from ingest.recording.channels import MODE_NAMES

MODE_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#7f7f7f", "#d62728", "#9467bd")  # MODE_NAMES order (toss, place last)
OUTCOME_COLORS = {"success": "#2ca02c", "dropped": "#d62728", "out_of_reach": "#9467bd", "timeout": "#8c564b",
                  "hit_obstacle": "#e377c2", "paddle_collision": "#bcbd22", "placed": "#17becf", "none": "#7f7f7f"}
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")

Fig = dict[str, Any]


def text(s: Any) -> str:
    """A string safe to show in a plotly text field (escaped; plotly decodes the entities)."""
    return html.escape(str(s), quote=True)


def num(x: Any, digits: int = 4) -> Any:
    """Round for JSON; NaN/inf become None (JSON null, a gap in plotly)."""
    if x is None:
        return None
    if isinstance(x, (list, tuple, np.ndarray)) or np.ndim(x) > 0:
        a = np.asarray(x, dtype=float)
        r = np.round(a, digits)
        return [None if not math.isfinite(v) else (int(v) if digits == 0 else float(v)) for v in r.tolist()]
    v = float(x)
    return None if not math.isfinite(v) else round(v, digits)


def _layout(title: str | None = None, **kw: Any) -> dict[str, Any]:
    lay: dict[str, Any] = {"margin": {"l": 60, "r": 20, "t": 30 if title else 10, "b": 50},
                           "font": {"size": 12}, "hovermode": "closest", "plot_bgcolor": "#ffffff",
                           "paper_bgcolor": "#ffffff", "legend": {"orientation": "h", "y": -0.2}}
    if title:
        lay["title"] = {"text": text(title), "font": {"size": 13}}
    for k, v in kw.items():
        lay[k] = v
    return lay


def _axis(title: str, **kw: Any) -> dict[str, Any]:
    a = {"title": {"text": title}, "gridcolor": "#e5e5e5", "zerolinecolor": "#cccccc"}
    a.update(kw)
    return a


# --------------------------------------------------------------------------------------
# overview


def outcomes_bar(outcomes: dict[str, int]) -> Fig:
    names = list(outcomes)
    return {"data": [{"type": "bar", "x": [text(n) for n in names], "y": [outcomes[n] for n in names],
                      "marker": {"color": [OUTCOME_COLORS.get(n, "#7f7f7f") for n in names]},
                      "hovertemplate": "%{x}: %{y} episodes<extra></extra>"}],
            "layout": _layout(xaxis=_axis("outcome"), yaxis=_axis("episodes"), showlegend=False)}


def histogram_bar(hist: dict[str, list[float]], xtitle: str, ytitle: str = "episodes", color: str = "#1f77b4",
                  unit: str = "") -> Fig:
    e = np.asarray(hist.get("edges", []), float)
    c = hist.get("counts", [])
    if len(e) < 2:
        return {"data": [], "layout": _layout(xaxis=_axis(xtitle), yaxis=_axis(ytitle))}
    mid = (e[:-1] + e[1:]) / 2
    return {"data": [{"type": "bar", "x": num(mid), "y": list(c), "width": num(np.diff(e)),
                      "marker": {"color": color, "line": {"width": 0}},
                      "customdata": [[num(a), num(b)] for a, b in zip(e[:-1], e[1:])],
                      "hovertemplate": f"%{{customdata[0]}}-%{{customdata[1]}} {unit}: %{{y}}<extra></extra>"}],
            "layout": _layout(xaxis=_axis(xtitle), yaxis=_axis(ytitle), bargap=0.02, showlegend=False)}


def integer_bar(hist: dict[str, list], xtitle: str, ytitle: str = "episodes", color: str = "#1f77b4") -> Fig:
    x = list(hist.get("values", []))
    labels = [str(v) for v in x]
    if hist.get("pooled_above") is not None and labels:
        labels[-1] = f"{labels[-1]}+"
    return {"data": [{"type": "bar", "x": x, "y": list(hist.get("counts", [])), "marker": {"color": color},
                      "text": labels, "hovertemplate": "%{text}: %{y}<extra></extra>", "textposition": "none"}],
            "layout": _layout(xaxis=_axis(xtitle, dtick=1 if len(x) <= 20 else None), yaxis=_axis(ytitle),
                              showlegend=False, bargap=0.1)}


def rate_with_interval(labels: Sequence[str], rate: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                       xtitle: str, n: Sequence[int] | None = None, horizontal_line: float | None = None) -> Fig:
    r = np.asarray(rate, float)
    up = np.asarray(hi, float) - r
    dn = r - np.asarray(lo, float)
    cd = [[text(lb), int(k) if n is not None else 0] for lb, k in zip(labels, n if n is not None else [0] * len(r))]
    data = [{"type": "scatter", "mode": "markers", "x": [text(s) for s in labels], "y": num(r),
             "error_y": {"type": "data", "symmetric": False, "array": num(up), "arrayminus": num(dn)},
             "marker": {"size": 8, "color": "#1f77b4"}, "customdata": cd,
             "hovertemplate": "%{customdata[0]}<br>rate %{y:.3f} (n=%{customdata[1]})<extra></extra>"}]
    lay = _layout(xaxis=_axis(xtitle, type="category"), yaxis=_axis("success rate", range=[0, 1.02]),
                  showlegend=False)
    if horizontal_line is not None:
        lay["shapes"] = [{"type": "line", "xref": "paper", "x0": 0, "x1": 1, "y0": horizontal_line,
                          "y1": horizontal_line, "line": {"dash": "dot", "color": "#d62728", "width": 1}}]
    return {"data": data, "layout": lay}


# --------------------------------------------------------------------------------------
# per-episode trace (the paper's Figure 1)


def episode_trace(z_lines: dict[str, tuple[np.ndarray, np.ndarray]], mode_lines: dict[str, tuple[np.ndarray,
                  np.ndarray]], markers: dict[str, tuple[np.ndarray, np.ndarray]], t0_s: float = 0.0,
                  bands: Sequence[tuple[str, float, float, float, float]] = ()) -> Fig:
    """Ball height against time (top) and the mode trace beneath (bottom), shared time axis.

    z_lines: name -> (t_s, z_m); mode_lines: name -> (t_s, mode id); markers: name ->
    (t_s, z_m) of impacts (z None: drawn on the panel's floor); bands: (obstacle, t start,
    t end [s], min z, max z [m]) drawn as shaded boxes (the obstacle's height range while
    the ball is over it)."""
    data: list[dict[str, Any]] = []
    for k, name in enumerate(dict.fromkeys(b[0] for b in bands)):
        xs: list[Any] = []
        ys: list[Any] = []
        for _n, a, e, lo, hi in (b for b in bands if b[0] == name):
            xs += [a - t0_s, e - t0_s, e - t0_s, a - t0_s, a - t0_s, None]
            ys += [lo, lo, hi, hi, lo, None]
        data.append({"type": "scatter", "mode": "lines", "name": text(f"obstacle {name} (ball over it)"),
                     "x": [None if v is None else round(v, 3) for v in xs], "y": ys, "fill": "toself",
                     "line": {"color": PALETTE[(k + 3) % len(PALETTE)], "width": 0.5}, "opacity": 0.25,
                     "hovertemplate": "obstacle " + text(name) + "<extra></extra>"})
    styles = {"observer (online)": ("#1f77b4", "solid", 1.5), "truth": ("#000000", "dot", 1.2),
              "re-estimated": ("#d62728", "solid", 1.2)}
    zmin = math.inf
    for i, (name, (t, z)) in enumerate(z_lines.items()):
        color, dash, width = styles.get(name, (PALETTE[i % len(PALETTE)], "solid", 1.2))
        zz = np.asarray(z, float)
        if zz.size and np.isfinite(zz).any():
            zmin = min(zmin, float(np.nanmin(zz)))
        data.append({"type": "scatter", "mode": "lines", "name": text(name), "x": num(np.asarray(t) - t0_s, 3),
                     "y": num(zz, 4), "line": {"color": color, "dash": dash, "width": width},
                     "hovertemplate": "t %{x:.3f} s, z %{y:.3f} m<extra>" + text(name) + "</extra>"})
    floor = (zmin if math.isfinite(zmin) else 0.0) - 0.03
    msym = {"microphone impacts": ("triangle-up", "#9467bd"), "true impacts": ("x", "#000000"),
            "re-estimated impacts": ("diamond-open", "#d62728")}
    for i, (name, (t, z)) in enumerate(markers.items()):
        sym, color = msym.get(name, ("circle", PALETTE[i % len(PALETTE)]))
        zz = np.full(len(t), floor) if z is None else np.asarray(z, float)
        data.append({"type": "scatter", "mode": "markers", "name": text(name), "x": num(np.asarray(t) - t0_s, 3),
                     "y": num(zz, 4), "marker": {"symbol": sym, "size": 7, "color": color},
                     "hovertemplate": "t %{x:.3f} s<extra>" + text(name) + "</extra>"})
    mstyle = {"online mode": ("#1f77b4", "solid"), "relabelled mode": ("#d62728", "dash")}
    for i, (name, (t, m)) in enumerate(mode_lines.items()):
        color, dash = mstyle.get(name, (PALETTE[i % len(PALETTE)], "solid"))
        mm = np.asarray(m, float)
        data.append({"type": "scatter", "mode": "lines", "name": text(name), "x": num(np.asarray(t) - t0_s, 3),
                     "y": num(mm + (0.06 * i), 2), "line": {"shape": "hv", "color": color, "dash": dash,
                                                            "width": 1.5},
                     "yaxis": "y2", "customdata": [MODE_NAMES[int(v)] if np.isfinite(v) and 0 <= v < 4 else "none"
                                                   for v in mm],
                     "hovertemplate": "t %{x:.3f} s: %{customdata}<extra>" + text(name) + "</extra>"})
    lay = _layout(
        xaxis=_axis("time since episode start (s)", anchor="y2"),
        yaxis=_axis("ball height z (m)", domain=[0.36, 1.0]),
        yaxis2=_axis("mode", domain=[0.0, 0.26], tickvals=[0, 1, 2, 3], ticktext=list(MODE_NAMES),
                     range=[-0.3, 3.4]),
        hovermode="x", legend={"orientation": "h", "y": -0.25},
    )
    return {"data": data, "layout": lay}


# --------------------------------------------------------------------------------------
# switches and relabel


def heatmap(matrix: Sequence[Sequence[int]], xlabels: Sequence[str], ylabels: Sequence[str], xtitle: str,
            ytitle: str) -> Fig:
    z = np.asarray(matrix, float)
    txt = [[str(int(v)) for v in row] for row in z]
    return {"data": [{"type": "heatmap", "z": z.tolist(), "x": [text(s) for s in xlabels],
                      "y": [text(s) for s in ylabels], "text": txt, "texttemplate": "%{text}",
                      "colorscale": [[0, "#ffffff"], [1, "#6baed6"]], "showscale": False,
                      "textfont": {"color": "#111111"}, "xgap": 1, "ygap": 1,
                      "hovertemplate": f"{text(ytitle)} %{{y}} -> {text(xtitle)} %{{x}}: %{{z}}<extra></extra>"}],
            "layout": _layout(xaxis=_axis(xtitle), yaxis=_axis(ytitle, autorange="reversed"))}


def mode_time_and_dwell(share_s: dict[str, float], dwell_rows: list[dict[str, Any]]) -> Fig:
    modes = list(share_s)
    total = sum(share_s.values()) or 1.0
    data = [{"type": "bar", "x": [text(m) for m in modes], "y": [num(share_s[m] / total, 4) for m in modes],
             "marker": {"color": [MODE_COLORS[MODE_NAMES.index(m)] if m in MODE_NAMES else "#777" for m in modes]},
             "name": "share of time", "hovertemplate": "%{x}: %{y:.1%} of the time<extra></extra>"}]
    if dwell_rows:
        data.append({"type": "box", "name": "dwell time (s)", "x": [text(r["mode"]) for r in dwell_rows],
                     "q1": [num(r["q25_s"]) for r in dwell_rows], "median": [num(r["median_s"]) for r in dwell_rows],
                     "q3": [num(r["q75_s"]) for r in dwell_rows],
                     "lowerfence": [num(r["q10_s"]) for r in dwell_rows],
                     "upperfence": [num(r["q90_s"]) for r in dwell_rows], "yaxis": "y2", "xaxis": "x2",
                     "marker": {"color": "#444"}, "boxpoints": False})
    lay = _layout(xaxis=_axis("mode", domain=[0, 0.45]), yaxis=_axis("share of time", tickformat=".0%"),
                  xaxis2=_axis("mode", domain=[0.55, 1.0], anchor="y2"),
                  yaxis2=_axis("dwell time (s), box 25-75 %, whiskers 10-90 %", anchor="x2", type="log"),
                  showlegend=False)
    return {"data": data, "layout": lay}


def bars(labels: Sequence[str], values: Sequence[float], xtitle: str, ytitle: str, color: str = "#d62728",
         hover: str = "%{x}: %{y}") -> Fig:
    return {"data": [{"type": "bar", "x": [text(s) for s in labels], "y": num(values, 5), "marker": {"color": color},
                      "hovertemplate": hover + "<extra></extra>"}],
            "layout": _layout(xaxis=_axis(xtitle), yaxis=_axis(ytitle), showlegend=False)}


# --------------------------------------------------------------------------------------
# estimation error


def error_curves(edges_s: Sequence[float], curves: dict[str, dict[str, list[float]]]) -> Fig:
    e = np.asarray(edges_s, float)
    mid = (e[:-1] + e[1:]) / 2 * 1000
    data = []
    for i, (name, c) in enumerate(curves.items()):
        color = PALETTE[i % len(PALETTE)]
        data.append({"type": "scatter", "mode": "lines+markers", "name": text(f"{name}: position"), "x": num(mid, 1),
                     "y": num(np.asarray(c["pos"]) * 1000, 2), "line": {"color": color}, "marker": {"size": 4},
                     "customdata": c["n"], "hovertemplate": "%{x:.0f} ms: %{y:.2f} mm (n=%{customdata})<extra>"
                     + text(name) + "</extra>"})
        data.append({"type": "scatter", "mode": "lines", "name": text(f"{name}: velocity"), "x": num(mid, 1),
                     "y": num(np.asarray(c["vel"]) * 1000, 1), "yaxis": "y2", "line": {"color": color, "dash": "dot"},
                     "hovertemplate": "%{x:.0f} ms: %{y:.0f} mm/s<extra>" + text(name) + "</extra>"})
    lay = _layout(xaxis=_axis("time since the last impact (ms)"), yaxis=_axis("position RMSE (mm)", rangemode="tozero"),
                  yaxis2=_axis("velocity RMSE (mm/s), dotted", overlaying="y", side="right", rangemode="tozero",
                               showgrid=False))
    lay["margin"]["r"] = 70
    return {"data": data, "layout": lay}


def ecdf(curves: dict[str, dict[str, list[float]]], key: str = "pos_m", scale: float = 1000.0,
         xtitle: str = "position error (mm)") -> Fig:
    data = []
    for i, (name, c) in enumerate(curves.items()):
        data.append({"type": "scatter", "mode": "lines", "name": text(name), "x": num(np.asarray(c[key]) * scale, 3),
                     "y": num(c["p"], 3), "line": {"color": PALETTE[i % len(PALETTE)], "shape": "hv"},
                     "hovertemplate": "%{y:.0%} below %{x:.2f}<extra>" + text(name) + "</extra>"})
    return {"data": data, "layout": _layout(xaxis=_axis(xtitle, type="log"),
                                            yaxis=_axis("fraction of samples", tickformat=".0%"))}


# --------------------------------------------------------------------------------------
# threshold fits


def fit_curves_grid(curves: dict[str, dict[str, Any]], target: float | None) -> Fig:
    keys = list(curves)
    data: list[dict[str, Any]] = []
    shapes: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    cols = 2
    rows = max(1, math.ceil(len(keys) / cols))
    lay = _layout(showlegend=True, hovermode="x")
    for i, key in enumerate(keys):
        c = curves[key]
        r, col = divmod(i, cols)
        ax = "" if i == 0 else str(i + 1)
        xa, ya = f"x{ax}", f"y{ax}"
        x0, x1 = col / cols + 0.06, (col + 1) / cols - 0.04
        y1 = 1 - r / rows - 0.08
        y0 = 1 - (r + 1) / rows + 0.1
        lay[f"xaxis{ax}"] = _axis(f"{c['label']} ({c['unit']}): bound on {c['feature']}", domain=[x0, x1],
                                  anchor=ya)
        lay[f"yaxis{ax}"] = _axis("success rate", domain=[y0, y1], anchor=xa, range=[0, 1.02])
        first = i == 0
        data.append({"type": "scatter", "mode": "lines", "x": num(c["x"], 5), "y": num(c["hi"], 4), "xaxis": xa,
                     "yaxis": ya, "line": {"width": 0}, "showlegend": False, "hoverinfo": "skip"})
        data.append({"type": "scatter", "mode": "lines", "x": num(c["x"], 5), "y": num(c["lo"], 4), "xaxis": xa,
                     "yaxis": ya, "line": {"width": 0}, "fill": "tonexty", "fillcolor": "rgba(31,119,180,0.2)",
                     "name": "95 % interval", "showlegend": first, "legendgroup": "band", "hoverinfo": "skip"})
        data.append({"type": "scatter", "mode": "lines", "x": num(c["x"], 5), "y": num(c["rate"], 4), "xaxis": xa,
                     "yaxis": ya, "line": {"color": "#1f77b4"}, "name": "success rate in the domain",
                     "showlegend": first, "legendgroup": "rate", "customdata": c["n"],
                     "hovertemplate": "K=%{x:.4g}: %{y:.3f} (n=%{customdata})<extra></extra>"})
        data.append({"type": "scatter", "mode": "lines", "x": num(c["x"], 5), "y": num(c["shell_rate"], 4),
                     "xaxis": xa, "yaxis": ya, "line": {"color": "#ff7f0e", "dash": "dot"},
                     "name": "success rate in the outer shell (0.8 K..K)", "showlegend": first,
                     "legendgroup": "shell", "customdata": c["n_shell"],
                     "hovertemplate": "shell at K=%{x:.4g}: %{y:.3f} (n=%{customdata})<extra></extra>"})
        shapes.append({"type": "line", "xref": xa, "yref": f"{ya} domain", "x0": c["chosen"], "x1": c["chosen"],
                       "y0": 0, "y1": 1, "line": {"color": "#d62728", "width": 2}})
        annotations.append({"xref": xa, "yref": f"{ya} domain", "x": c["chosen"], "y": 1.0, "yanchor": "bottom",
                            "text": text(f"{c['label']} = {c['chosen']:.4g}"), "showarrow": False,
                            "font": {"color": "#d62728", "size": 11}})
        if target is not None:
            shapes.append({"type": "line", "xref": f"{xa} domain", "yref": ya, "x0": 0, "x1": 1, "y0": target,
                           "y1": target, "line": {"color": "#2ca02c", "dash": "dash", "width": 1}})
    lay["shapes"] = shapes
    lay["annotations"] = annotations
    lay["legend"] = {"orientation": "h", "y": -0.12}
    return {"data": data, "layout": lay}


def compare_deployments(deps: list[dict[str, Any]]) -> Fig:
    labels = [text(d["label"]) for d in deps]
    r = np.asarray([d["success_rate"] for d in deps], float)
    lo = np.asarray([d["interval_lo"] for d in deps], float)
    hi = np.asarray([d["interval_hi"] for d in deps], float)
    med = np.asarray([d["median_time_to_rest_s"] for d in deps], float)
    q1 = np.asarray([d["ttr_q25_s"] for d in deps], float)
    q3 = np.asarray([d["ttr_q75_s"] for d in deps], float)
    data = [
        {"type": "scatter", "mode": "markers", "x": labels, "y": num(r), "name": "success rate (95 % interval)",
         "error_y": {"type": "data", "symmetric": False, "array": num(hi - r), "arrayminus": num(r - lo)},
         "marker": {"size": 9, "color": "#1f77b4"}, "hovertemplate": "%{x}: %{y:.3f}<extra></extra>"},
        {"type": "scatter", "mode": "markers", "x": labels, "y": num(med, 3), "xaxis": "x2", "yaxis": "y2",
         "name": "median time to rest (quartiles)", "marker": {"size": 9, "color": "#ff7f0e", "symbol": "square"},
         "error_y": {"type": "data", "symmetric": False, "array": num(q3 - med), "arrayminus": num(med - q1)},
         "hovertemplate": "%{x}: %{y:.2f} s<extra></extra>"},
    ]
    lay = _layout(xaxis=_axis("deployment", domain=[0, 0.45], type="category"),
                  yaxis=_axis("success rate", range=[0, 1.02]),
                  xaxis2=_axis("deployment", domain=[0.55, 1], anchor="y2", type="category"),
                  yaxis2=_axis("time to rest (s)", anchor="x2", rangemode="tozero"))
    return {"data": data, "layout": lay}


__all__ = ["MODE_COLORS", "bars", "compare_deployments", "ecdf", "episode_trace", "error_curves",
           "fit_curves_grid", "heatmap", "histogram_bar", "integer_bar", "mode_time_and_dwell", "num",
           "outcomes_bar", "rate_with_interval", "text"]
