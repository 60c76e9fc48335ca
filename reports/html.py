"""The static HTML statistics report (``dpp report``).

``build_report(source, out_dir, ...)`` writes ``out_dir/index.html``, ``out_dir/summary.json``
(the headline numbers, machine-readable) and, once, ``out_dir/assets/`` (plotly.js's
official cartesian bundle, report.js, report.css; see reports/assets/README.md). The page needs no network: every script
and style is a file beside it, and a Content-Security-Policy forbids everything else
(no inline script runs, nothing is fetched).

Untrusted strings (file names, run metadata, topic names, labels) are HTML-escaped where
they are written into the page; figure data sits in ``<script type="application/json">``
blocks whose ``<``, ``>`` and ``&`` are written as JSON ``\\u`` escapes, so no string can
close the block; plotly text goes through ``figures.text`` too.

Sections: overview, episode traces, mode switches (with the relabel audit), estimation
error, threshold fits, comparison of deployments, about. A section whose tables are
missing is kept with a note saying what is missing and which stage makes it.
Size: a fixed number of episodes are drawn in full (``max_traces``, chosen by rule and
listed); everything else is histograms, quantiles and binned curves, whose size does not
grow with the data; the per-episode table is capped at ``max_table_rows`` rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
import json
import math
import os
import time
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from ingest import atomic
from ingest.recording.channels import MODE_NAMES
from ingest.strictjson import jsonable
from pipeline.errors import ConfigError, DppError
from pipeline.support import supported_mask

from . import figures as F
from . import tables as T
from .source import Source

PLOTLY_JS = "plotly-cartesian.min.js"
ASSETS = (PLOTLY_JS, "report.js", "report.css")
CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "font-src 'self'; connect-src 'none'; form-action 'none'; base-uri 'none'")


def esc(x: Any) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def json_for_script(obj: Any) -> str:
    """JSON text that is safe inside <script type="application/json">: no '<', '>', '&'
    (written as \\u escapes, which JSON.parse turns back), NaN as null."""
    s = json.dumps(jsonable(obj), separators=(",", ":"), allow_nan=False, ensure_ascii=False)
    return (s.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e")
            .replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if not math.isfinite(v):
            return "–"
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 10 ** -(digits)):
            return f"{v:.{digits}g}"
        return f"{v:.{digits}f}"
    try:
        if pd.isna(x):
            return "–"
    except (TypeError, ValueError):
        pass
    return str(x)


def pct(x: float, digits: int = 1) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.{digits}f} %"


def table_html(df: pd.DataFrame, formats: dict[str, Callable[[Any], str]] | None = None,
               headers: dict[str, str] | None = None, cls: str = "data", table_id: str | None = None,
               max_chars: int = 80) -> str:
    """An escaped HTML table of a DataFrame (cells formatted by ``formats`` or ``fmt``)."""
    formats = formats or {}
    headers = headers or {}
    cols = list(df.columns)
    out = [f'<table class="{cls}"' + (f' id="{esc(table_id)}"' if table_id else "") + "><thead><tr>"]
    out.extend(f"<th>{esc(headers.get(c, c))}</th>" for c in cols)
    out.append("</tr></thead><tbody>")
    for row in df.itertuples(index=False, name=None):
        out.append("<tr>")
        for c, v in zip(cols, row):
            s = formats[c](v) if c in formats else fmt(v)
            full = s
            if len(s) > max_chars:
                s = s[: max_chars - 1] + "…"
            title = f' title="{esc(full)}"' if full != s else ""
            num = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            out.append(f'<td{" class=num" if num else ""}{title}>{esc(s)}</td>')
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def kv_html(items: Sequence[tuple[str, Any]]) -> str:
    rows = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v if isinstance(v, str) else fmt(v))}</td></tr>"
                   for k, v in items)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


# --------------------------------------------------------------------------------------
# page model


@dataclasses.dataclass
class Figure:
    id: str
    title: str
    spec: dict[str, Any]
    caption: str  # plain text; escaped when written
    height: int = 380


@dataclasses.dataclass
class Section:
    id: str
    title: str
    blocks: list[Any] = dataclasses.field(default_factory=list)  # str (trusted HTML built here) or Figure
    available: bool = True
    note: str = ""  # plain text shown when not (fully) available

    def figures(self) -> list[Figure]:
        return [b for b in self.blocks if isinstance(b, Figure)]


@dataclasses.dataclass
class ReportResult:
    index: str
    out_dir: str
    size_bytes: int  # whole report folder (page, summary, assets)
    page_bytes: int
    sections: list[str]
    missing_sections: list[str]
    figures: list[str]
    traced_episodes: list[tuple[str, int, str]]
    n_episodes: int
    build_s: float
    notes: list[str]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class _Figs:
    """Numbers figures across sections."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, title: str, spec: dict[str, Any], caption: str, height: int = 380) -> Figure:
        self.n += 1
        return Figure(f"fig-{self.n}", title, spec, caption, height)


# --------------------------------------------------------------------------------------
# helpers on tables


def _load(src: Source, name: str, runs, columns=None, episodes=None) -> pd.DataFrame | None:
    if not src.has(name):
        return None
    return src.table(name, runs=runs, episodes=episodes, columns=columns)


def _thresholds_of(text: str) -> dict[str, float] | None:
    try:
        doc = json.loads(text)
        th = doc.get("thresholds", doc)
        vals = {k: float(th[k]) for k in T.THRESHOLD_KEYS}
        return vals if all(math.isfinite(v) and v > 0 for v in vals.values()) else None
    except (ValueError, TypeError, KeyError, AttributeError):
        return None


def _deployment_of(config_json: str):
    from pipeline.params import Deployment, Physics

    try:
        doc = json.loads(config_json or "{}")
        dep = Deployment(**{k: float(v) for k, v in (doc.get("deployment") or {}).items()
                            if k in Deployment._fields})
        phys = Physics(**{k: float(v) for k, v in (doc.get("physics") or {}).items() if k in Physics._fields})
        return dep, phys
    except (ValueError, TypeError, AttributeError):
        return Deployment(), Physics()


def _deployment_key(config_json: str) -> str:
    dep, phys = _deployment_of(config_json)
    return json.dumps([list(dep), list(phys)])


def choose_trace_episodes(episodes: pd.DataFrame, spurious: pd.DataFrame | None, k: int
                          ) -> list[tuple[str, int, str]]:
    """Up to k (run_id, episode, why) to draw in full: the most spurious switches, the most
    online switches, the first of each failure outcome, the slowest and a median success,
    then the first episodes."""
    chosen: list[tuple[str, int, str]] = []
    seen: set[tuple[str, int]] = set()

    def add(row, why: str) -> None:
        key = (str(row["run_id"]), int(row["episode"]))
        if key not in seen and len(chosen) < k:
            seen.add(key)
            chosen.append((key[0], key[1], why))

    if not len(episodes):
        return chosen
    ep = episodes.sort_values(["run_id", "episode"], kind="stable").reset_index(drop=True)
    if spurious is not None and len(spurious):
        sp = spurious[spurious["spurious_switches"] > 0].sort_values(
            ["spurious_switches", "run_id", "episode"], ascending=[False, True, True], kind="stable")
        for _, r in sp.head(2).iterrows():
            add(r, f"{int(r['spurious_switches'])} spurious switch(es) (most in the data)")
    if "n_switches" in ep and ep["n_switches"].notna().any():
        r = ep.loc[ep["n_switches"].astype(float).idxmax()]
        add(r, f"most online switches ({int(r['n_switches'])})")
    out = ep["outcome"].astype(str)
    for o in [o for o in T._outcome_order(out.unique()) if o != "success"]:
        if (out == o).any():
            add(ep[out == o].iloc[0], f"first episode with outcome {o}")
    succ = ep[out == "success"]
    if len(succ):
        ttr = succ["time_to_rest_s"].astype(float)
        if ttr.notna().any():
            add(succ.loc[ttr.idxmax()], f"slowest success (time to rest {ttr.max():.2f} s)")
            med = ttr.median()
            add(succ.loc[(ttr - med).abs().idxmin()], f"median success (time to rest near {med:.2f} s)")
    for _, r in ep.iterrows():
        if len(chosen) >= k:
            break
        add(r, "first episodes")
    return chosen


def _decimate(t: np.ndarray, *ys: np.ndarray, max_points: int = 2500):
    n = len(t)
    if n <= max_points:
        return (t,) + ys
    step = int(math.ceil(n / max_points))
    return (t[::step],) + tuple(y[::step] for y in ys)


# --------------------------------------------------------------------------------------
# sections


def _overview_section(src: Source, runs_df: pd.DataFrame, ep: pd.DataFrame, fig: _Figs,
                      summary: dict[str, Any]) -> Section:
    s = Section("overview", "Overview")
    primary, what = T.primary_runs(runs_df)
    ov = T.overview(runs_df, ep, primary)
    lo, hi = ov.success_interval
    tt = ov.time_to_rest
    summary["overview"] = {"of": what, "runs": ov.n_runs, "episodes": ov.n_episodes, "sources": ov.sources,
                           "outcomes": ov.outcomes, "success_rate": ov.success_rate, "success_interval": [lo, hi],
                           "time_to_rest_s": tt, "recorded_s": ov.duration_s}
    src_txt = ", ".join(f"{v} {k}" for k, v in ov.sources.items()) or "–"
    if what != "all runs":
        s.blocks.append(f"<p>The numbers and the first two figures are of the {esc(what)}: "
                        f"{ov.n_runs} of {len(runs_df)} runs; every run is in the tables below.</p>")
    items = [("runs (recordings)", ov.n_runs), ("episodes", ov.n_episodes),
             ("complete episodes", ov.n_complete), ("source", src_txt),
             ("recorded time", f"{ov.duration_s:,.1f} s"),
             ("success rate", f"{pct(ov.success_rate)}  (95 % Wilson interval {pct(lo)} – {pct(hi)}, "
                              f"{ov.successes} of {ov.n_episodes})"),
             ("time to rest (successes)", f"median {fmt(tt['median_s'], 2)} s, quartiles {fmt(tt['q25_s'], 2)} – "
                                          f"{fmt(tt['q75_s'], 2)} s, max {fmt(tt['max_s'], 2)} s")]
    items += [(f"outcome: {k}", f"{v}  ({pct(v / ov.n_episodes if ov.n_episodes else math.nan)})")
              for k, v in ov.outcomes.items()]
    s.blocks.append(kv_html(items))
    prim = runs_df[runs_df["run_id"].isin(list(primary))] if len(runs_df) else runs_df
    boxes = T.workspace_boxes(prim)
    if len(boxes):  # a workspace with obstacles: why episodes failed, per obstacle
        fails = T.failures_by_cause(prim, ep[ep["run_id"].isin(list(primary))])
        summary["overview"]["failures_by_cause"] = fails.to_dict("records")
        summary["overview"]["obstacles"] = boxes.to_dict("records")
        s.blocks.append("<h3>Failures by cause</h3><p>Episodes that did not succeed, by outcome; an episode that "
                        "ended on a workspace obstacle (hit_obstacle: the ball touched it; paddle_collision: the "
                        "blade or the arm did) names the obstacle.</p>"
                        + table_html(fails, formats={"share": pct}))
        s.blocks.append("<h3>Workspace obstacles</h3>" + table_html(boxes.drop_duplicates(
            subset=[c for c in boxes.columns if c != "run_id"]).drop(columns=["run_id"])))
        cells = T.success_by_cell(ep[ep["run_id"].isin(list(primary))])
        summary["overview"]["success_by_cell"] = cells.to_dict("records")
        cells = cells.assign(success_rate=[f"{pct(r)} [{pct(a)}, {pct(b)}]" for r, a, b in
                                           zip(cells["success_rate"], cells["interval_lo"], cells["interval_hi"])])
        s.blocks.append("<h3>Success per cell of the workspace</h3><p>Episodes by the throw's start position "
                        "(10 cm cells, lower corner x, y); on_obstacle: ended by hit_obstacle or "
                        "paddle_collision.</p>" + table_html(cells.drop(columns=["interval_lo", "interval_hi"]),
                                                             headers={"success_rate": "success rate [95 %]"}))
    if len(ov.by_kind) > 1:
        bk = ov.by_kind.copy()
        bk["success_rate"] = [f"{pct(r)} [{pct(a)}, {pct(b)}]" for r, a, b in
                              zip(bk["success_rate"], bk["interval_lo"], bk["interval_hi"])]
        s.blocks.append("<h3>By kind of run</h3><p>Probe experiments start one behaviour from states drawn widely "
                        "over the features, so their outcomes are not those of ordinary throws.</p>"
                        + table_html(bk.drop(columns=["interval_lo", "interval_hi"]),
                                     headers={"success_rate": "success rate [95 %]"}))
        summary["overview"]["by_kind"] = ov.by_kind.to_dict("records")
    s.blocks.append(fig("Outcomes", F.outcomes_bar(ov.outcomes),
                        "Number of episodes by outcome: success (ball brought to rest on the paddle at the goal), "
                        "dropped, out of reach, timeout.", 300))
    s.blocks.append(fig("Time to rest", F.histogram_bar(ov.time_to_rest_hist, "time to rest (s)", unit="s"),
                        f"Distribution of the time from the throw to rest at the goal over the {tt['n']} successful "
                        f"episodes (median {fmt(tt['median_s'], 2)} s).", 300))
    if ov.n_runs > 1:
        pr = ov.per_run
        s.blocks.append(fig("Success rate per run", F.rate_with_interval(
            [f"{str(r)[:12]} ({k})" for r, k in zip(pr["run_id"], pr["kind"])], pr["success_rate"],
            pr["interval_lo"], pr["interval_hi"], "run", pr["episodes"], ov.success_rate),
            f"Success rate of each run (recording) with its 95 % Wilson interval; the dotted line is the rate "
            f"over the {what}. A run far from the line deserves a look at its metadata below.", 320))
    s.blocks.append("<h3>Runs</h3>")
    pr = ov.per_run.copy()
    if len(pr):
        pr["success_rate"] = [f"{pct(r)} [{pct(a)}, {pct(b)}]" for r, a, b in
                              zip(pr["success_rate"], pr["interval_lo"], pr["interval_hi"])]
        pr = pr.drop(columns=["interval_lo", "interval_hi"])
        shown = pr.head(200)
        s.blocks.append('<div class="scroll">' + table_html(shown, headers={"success_rate": "success rate [95 %]"})
                        + "</div>")
        if len(pr) > len(shown):
            s.blocks.append(f'<p class="note">First {len(shown)} of {len(pr)} runs listed.</p>')
        order = runs_df.assign(_p=~runs_df["run_id"].isin(primary)).sort_values("_p", kind="stable")
        s.blocks.append(_run_details(order.drop(columns="_p"), max_runs=20))
    return s


def _pre(text: str, limit: int = 6000) -> str:
    t = text if len(text) <= limit else text[:limit] + f"\n… ({len(text) - limit:,} more characters)"
    return f"<pre>{esc(t)}</pre>"


def _pretty(text: Any) -> str:
    try:
        return json.dumps(json.loads(str(text)), indent=1, sort_keys=True)
    except (ValueError, TypeError):
        return str(text)


def _run_details(runs_df: pd.DataFrame, max_runs: int) -> str:
    """Per run, its recorded metadata (every string escaped): the audit trail of a run."""
    out = ["<h3>Run metadata</h3>"]
    for _, r in runs_df.head(max_runs).iterrows():
        items = [(k, str(r.get(k, ""))) for k in ("path", "source", "seed", "software_version", "schema_version",
                                                    "frame_encoding", "thresholds_sha256", "created_by", "status")]
        body = [kv_html(items)]
        body.append("<h4>configuration</h4>" + _pre(_pretty(r.get("config_json", ""))))
        if str(r.get("thresholds_json", "")):
            body.append("<h4>thresholds file in force</h4>" + _pre(_pretty(r.get("thresholds_json", ""))))
        try:
            md = json.loads(str(r.get("metadata_json", "") or "{}"))
        except ValueError:
            md = {}
        if isinstance(md, dict):
            for name, rec in md.items():
                if name in ("dpp.run", "dpp.calibration"):
                    continue  # shown above / used for the cameras
                if isinstance(rec, dict):
                    body.append(f"<h4>metadata record {esc(name)}</h4>"
                                + kv_html([(str(k), str(v)[:2000]) for k, v in rec.items()]))
        out.append(f'<details class="run"><summary>run {esc(r["run_id"])}: {esc(r.get("path", ""))}</summary>'
                   + "".join(body) + "</details>")
    if len(runs_df) > max_runs:
        out.append(f'<p class="note">Metadata of the first {max_runs} of {len(runs_df)} runs shown.</p>')
    return "".join(out)


def _traces_section(src: Source, run_ids, ep: pd.DataFrame, audit: T.RelabelAudit | None, fig: _Figs,
                    max_traces: int, max_rows: int, summary: dict[str, Any], notes: list[str]
                    ) -> tuple[Section, list[tuple[str, int, str]]]:
    s = Section("traces", "Episode traces")
    spurious = audit.spurious_per_episode if audit is not None else None
    runs_df = src.table("runs", runs=run_ids) if run_ids is not None else src.table("runs")
    primary, what = T.primary_runs(runs_df)
    chosen = choose_trace_episodes(ep[ep["run_id"].isin(primary)], spurious, max_traces)
    s.blocks.append(
        f"<p>Ball height against time with the controller's mode beneath, as in the paper's Figure 1, for "
        f"{len(chosen)} of {len(ep):,} episodes chosen by rule among the {esc(what)} (the reason is in each "
        f"caption); the other episodes are summarised in the table below and in the statistics of the other "
        f"sections.</p>")
    keys = [(r, e) for r, e, _ in chosen]
    rsel = sorted({r for r, _ in keys})
    want = {
        "observer": ["run_id", "episode", "t_ns", "z_m", "valid"],
        "truth": ["run_id", "episode", "t_ns", "z_m"],
        "states": ["run_id", "episode", "t_ns", "z_m"] + (["support"] if src.has("states") and
                                                          "support" in src.columns("states") else []),
        "modes": ["run_id", "episode", "t_ns", "mode"],
        "impacts": ["run_id", "episode", "t_ns"],
        "truth_impacts": ["run_id", "episode", "t_ns", "z_m", "kind"],
        "impacts_reestimated": ["run_id", "episode", "t_ns", "z_m", "rejected"],
    }
    data = {n: _load(src, n, rsel, cols, keys) if keys else None for n, cols in want.items()}
    rel = None
    if src.has("relabel") and keys:
        rel = src.table("relabel", runs=rsel, episodes=keys)
    epi = ep.set_index(["run_id", "episode"])

    def rows(df: pd.DataFrame | None, key) -> pd.DataFrame | None:
        if df is None or not len(df):
            return None
        m = df[(df["run_id"] == key[0]) & (df["episode"] == key[1])]
        return m.sort_values("t_ns") if len(m) else None

    for run_id, episode, why in chosen:
        key = (run_id, episode)
        e = epi.loc[key] if key in epi.index else None
        t0 = float(e["start_t_ns"]) / 1e9 if e is not None and pd.notna(e["start_t_ns"]) else 0.0
        z_lines, m_lines, marks = {}, {}, {}
        o = rows(data["observer"], key)
        if o is not None:
            zz = o["z_m"].to_numpy(float).copy()
            if "valid" in o:
                zz[~o["valid"].to_numpy(bool)] = np.nan
            t, zz = _decimate(o["t_ns"].to_numpy(np.int64) / 1e9, zz)
            z_lines["observer (online)"] = (t, zz)
        tr = rows(data["truth"], key)
        if tr is not None:
            t, zz = _decimate(tr["t_ns"].to_numpy(np.int64) / 1e9, tr["z_m"].to_numpy(float))
            z_lines["truth"] = (t, zz)
        st = rows(data["states"], key)
        if st is not None:
            zz = st["z_m"].to_numpy(float).copy()
            if "support" in st:
                zz[~supported_mask(st)] = np.nan  # extrapolated states are not drawn
            t, zz = _decimate(st["t_ns"].to_numpy(np.int64) / 1e9, zz)
            z_lines["re-estimated"] = (t, zz)
        md = rows(data["modes"], key)
        if md is not None:
            t, mm = _decimate(md["t_ns"].to_numpy(np.int64) / 1e9, md["mode"].to_numpy(float), max_points=5000)
            m_lines["online mode"] = (t, mm)
        rl = rows(rel, key)
        if rl is not None:
            col = T.pick(rl, T.RELABEL_COLS)
            if col:
                mm = rl[col].to_numpy(float)
                mm[mm < 0] = np.nan  # no re-estimated state
                t, mm = _decimate(rl["t_ns"].to_numpy(np.int64) / 1e9, mm, max_points=5000)
                m_lines["relabelled mode"] = (t, mm)
        im = rows(data["impacts"], key)
        if im is not None:
            marks["microphone impacts"] = (im["t_ns"].to_numpy(np.int64) / 1e9, None)
        ti = rows(data["truth_impacts"], key)
        if ti is not None:
            ti = ti[ti["kind"].astype(int) == 0] if "kind" in ti else ti
            marks["true impacts"] = (ti["t_ns"].to_numpy(np.int64) / 1e9, ti["z_m"].to_numpy(float))
        ri = rows(data["impacts_reestimated"], key)
        if ri is not None:
            if "rejected" in ri:
                ri = ri[~ri["rejected"].astype(bool)]
            marks["re-estimated impacts"] = (ri["t_ns"].to_numpy(np.int64) / 1e9,
                                             ri["z_m"].to_numpy(float) if "z_m" in ri else None)
        outcome = str(e["outcome"]) if e is not None else "?"
        ttr = float(e["time_to_rest_s"]) if e is not None and pd.notna(e["time_to_rest_s"]) else math.nan
        have = ", ".join(list(z_lines) + list(m_lines) + list(marks)) or "no samples"
        cap = (f"Run {run_id}, episode {episode} ({why}); outcome {outcome}"
               + (f", time to rest {ttr:.2f} s" if math.isfinite(ttr) else "")
               + f". Top: ball height z of the ball centre; bottom: controller mode. Shown: {have}. "
               "Impact markers of the microphone sit on the panel's floor. Zoom with the mouse; "
               "double-click to reset.")
        s.blocks.append(fig(f"Episode {episode} of run {run_id}", F.episode_trace(z_lines, m_lines, marks, t0), cap,
                            440))
    summary["traced_episodes"] = [{"run_id": r, "episode": e, "why": w} for r, e, w in chosen]
    extra = None
    if spurious is not None:
        extra = spurious[["run_id", "episode", "spurious_switches"]]
    kinds = {r: T.run_kind(c, so) for r, c, so in zip(runs_df["run_id"], runs_df["config_json"], runs_df["source"])}
    tab, total = T.episode_table(ep.assign(kind=ep["run_id"].map(kinds)), extra, max_rows)
    s.blocks.append("<h3>All episodes</h3>")
    s.blocks.append('<p><label>Filter rows: <input id="episode-filter" type="search" '
                    'placeholder="run id, outcome, ..." autocomplete="off"></label></p>')
    s.blocks.append('<div class="scroll tall">' + table_html(tab, table_id="episode-table") + "</div>")
    if total > len(tab):
        msg = (f"The table lists {len(tab):,} of {total:,} episodes (ordinary runs before probes, failures "
               "first, then in run order); the dataset holds them all.")
        s.blocks.append(f'<p class="note">{esc(msg)}</p>')
        notes.append(msg)
    return s, chosen


def _switch_section(src: Source, runs, fig: _Figs, summary: dict[str, Any], audit: T.RelabelAudit | None,
                    audit_note: str) -> Section:
    s = Section("switches", "Mode switches and the relabel audit")
    modes = _load(src, "modes", runs, ["run_id", "episode", "t_ns", "mode"])
    if modes is None or not len(modes):
        s.available = False
        s.note = "No controller modes (table modes is empty)."
        return s
    st = T.switch_stats(modes)
    summary["switches"] = {"samples": st.n_samples, "switches": st.n_switches, "transitions": st.transitions,
                           "time_share_s": st.time_share_s}
    n_ep = int(sum(st.per_episode["counts"])) if st.per_episode["counts"] else 0
    s.blocks.append(kv_html([("mode samples", st.n_samples), ("online switches", st.n_switches),
                             ("switches per episode", fmt(st.n_switches / n_ep if n_ep else math.nan, 2))]))
    s.blocks.append(fig("Transitions", F.heatmap(st.transitions, MODE_NAMES, MODE_NAMES, "to mode", "from mode"),
                        "Number of online switches from each mode (rows) to each mode (columns). Backchaining "
                        "predicts juggle -> catch -> palm; other entries are recoveries or spurious switches.",
                        340))
    s.blocks.append(fig("Switches per episode", F.integer_bar(st.per_episode, "online switches in the episode"),
                        "Distribution of the number of online mode switches per episode"
                        + (f" (the last bar pools {st.per_episode['pooled_above']} and more)"
                           if st.per_episode.get("pooled_above") is not None else "") + ".", 300))
    dw = st.dwell.to_dict("records") if len(st.dwell) else []
    s.blocks.append(fig("Time in each mode and dwell times", F.mode_time_and_dwell(st.time_share_s, dw),
                        "Left: share of the recorded time spent in each mode. Right: time a mode is held between "
                        "switches (box: quartiles, whiskers: 10 % and 90 %, log scale); very short dwells mean "
                        "chattering between modes.", 340))
    if len(st.dwell):
        s.blocks.append(table_html(st.dwell))
    s.blocks.append('<h3 id="relabel">Relabel audit</h3>')
    if audit is None:
        s.blocks.append(f'<p class="note">{esc(audit_note)}</p>')
        s.note = audit_note
        return s
    summary["relabel"] = {"samples": audit.n_samples, "agreement": audit.agreement,
                          "online_switches": audit.n_online_switches, "spurious_switches": audit.n_spurious,
                          "by_cause": audit.by_cause.to_dict("records")}
    s.blocks.append(kv_html([
        ("samples compared", audit.n_samples), ("online and relabelled mode agree", pct(audit.agreement, 2)),
        ("online switches", audit.n_online_switches),
        ("spurious switches", f"{audit.n_spurious} (online switches between behaviours that the re-estimated "
                              "states do not support near the switch)"),
        ("columns used", ", ".join(f"{k}={v}" for k, v in audit.columns.items()))]))
    if len(audit.by_cause):
        s.blocks.append(fig("Disagreements by cause", F.bars(audit.by_cause["cause"], audit.by_cause["samples"],
                                                              "cause", "samples where the modes disagree",
                                                              hover="%{x}: %{y} samples"),
                            "Samples where the online mode differs from the mode the switching rule gives on the "
                            "re-estimated states, by the cause the relabel stage assigned.", 320))
        s.blocks.append(table_html(audit.by_cause, formats={"share": pct}))
    s.blocks.append(fig("Online against relabelled mode", F.heatmap(audit.confusion, list(MODE_NAMES) + ["none"],
                                                                    MODE_NAMES, "relabelled mode", "online mode"),
                        "Samples by online mode (rows) and relabelled mode (columns; none: no re-estimated state); "
                        "off-diagonal cells are where the two differ.", 340))
    s.blocks.append(fig("Spurious switches per episode", F.integer_bar(audit.spurious_hist,
                                                                       "spurious switches in the episode",
                                                                       color="#d62728"),
                        "Distribution of the online switches per episode that the re-estimated states do not "
                        "support (as the second-bounce misprediction in the paper's account of Figure 1).", 300))
    return s


def _errors_section(src: Source, runs, runs_df: pd.DataFrame, fig: _Figs, summary: dict[str, Any]) -> Section:
    s = Section("errors", "Observer and re-estimation error")
    sim = runs_df.loc[runs_df["source"].astype(str) == "sim", "run_id"].tolist() if len(runs_df) else []
    if not sim or not src.has("truth"):
        s.available = False
        s.note = ("No simulated runs with ground truth: errors against truth need simulator runs "
                  "(rig recordings have no truth channel).")
        return s
    cols = ["run_id", "episode", "t_ns", *T.STATE, *T.VEL]
    truth = src.table("truth", runs=sim, columns=cols)
    if truth is None or not len(truth):
        s.available = False
        s.note = "The simulated runs have no truth rows."
        return s
    est = {"online observer": src.table("observer", runs=sim, columns=cols + ["valid"])}
    has_states = src.has("states")
    if has_states:
        st_cols = cols + [c for c in ("epoch_kind", "support") if c in src.columns("states")]
        est["re-estimated"] = src.table("states", runs=sim, columns=st_cols)
    imp = _load(src, "truth_impacts", sim, ["run_id", "episode", "t_ns", "kind"])
    source = "true impacts"
    if imp is not None and len(imp):
        imp = imp[imp["kind"].astype(int) == 0]
    else:
        imp, source = _load(src, "impacts", sim, ["run_id", "episode", "t_ns"]), "microphone impacts"
    kinds = {str(r): T.run_kind(c, so) for r, c, so in zip(runs_df["run_id"], runs_df["config_json"],
                                                            runs_df["source"])}
    es = T.estimate_errors(truth, est, imp, source, run_kinds=kinds)
    if not len(es.summary):
        s.available = False
        s.note = "No estimate sample could be aligned with the truth."
        return s
    summary["errors"] = es.summary.to_dict("records")
    summary["errors_breakdown"] = es.breakdown.to_dict("records")
    n_common = int(es.summary["samples"].iloc[0])
    owns = "; ".join(f"{esc(k)}: {v:,} usable rows" for k, v in es.own_samples.items())
    s.blocks.append(f"<p>Errors of the ball state against the simulator's truth (interpolated at each estimate's "
                    f"time) over {es.n_runs} simulated run(s), on the same {n_common:,} samples for every "
                    f"estimator: the frame times where each has a usable state ({owns}; usable: a valid observer "
                    f"estimate, a re-estimated state measured or bridged, not extrapolated). "
                    f"'After impact' is within {int(T.AFTER_IMPACT_S * 1000)} ms after an impact "
                    f"({esc(es.impact_source)}).</p>")
    if not has_states:
        s.blocks.append('<p class="note">No re-estimated states (table states): run dpp estimate to compare '
                        'the offline estimate with the online observer.</p>')
        s.note = "re-estimated states missing"
    s.blocks.append(table_html(es.summary, formats={c: (lambda v: fmt(v * 1000, 2))
                                                    for c in es.summary.columns if c.endswith(("_m", "_mps"))},
                               headers={"pos_rmse_m": "position RMSE (mm)", "vel_rmse_mps": "velocity RMSE (mm/s)",
                                        "pos_rmse_after_impact_m": "position RMSE after impact (mm)",
                                        "vel_rmse_after_impact_mps": "velocity RMSE after impact (mm/s)",
                                        "pos_p95_m": "position p95 (mm)", "vel_p95_mps": "velocity p95 (mm/s)",
                                        "samples": "common samples", "own_samples": "usable rows of its own"}))
    if len(es.breakdown):
        s.blocks.append("<p>The same figures by kind of run and by epoch kind (the re-estimate's flight or "
                        "contact epoch at the sample; none: outside its epochs).</p>")
        s.blocks.append(table_html(es.breakdown, formats={c: (lambda v: fmt(v * 1000, 2))
                                                          for c in es.breakdown.columns if c.endswith(("_m", "_mps"))},
                                   headers={"pos_rmse_m": "position RMSE (mm)", "vel_rmse_mps": "velocity RMSE (mm/s)",
                                            "pos_rmse_after_impact_m": "position RMSE after impact (mm)",
                                            "vel_rmse_after_impact_mps": "velocity RMSE after impact (mm/s)"}))
    s.blocks.append(fig("Error against time since impact", F.error_curves(es.curve_edges_s, es.curve),
                        "Root-mean-square position (solid) and velocity (dotted, right axis) error against the time "
                        "since the last impact, in 10 ms bins: the online observer needs a few frames to recover "
                        "the velocity after each bounce.", 380))
    s.blocks.append(fig("Distribution of the position error", F.ecdf(es.ecdf),
                        "Cumulative distribution of the position error over all samples (log scale).", 320))
    s.blocks.append(fig("Distribution of the velocity error", F.ecdf(es.ecdf, "vel_mps", 1000.0,
                                                                     "velocity error (mm/s)"),
                        "Cumulative distribution of the velocity error over all samples (log scale).", 320))
    return s


def _graph_svg(behaviours, graph: dict[str, list[str]], order: list[str], title: str,
               status: dict[str, str] | None = None) -> str:
    """The prepares graph as inline SVG: behaviours left to right from the first reached by
    backchaining last (juggle) to the task goal (palm), an arrow b -> c when b prepares c;
    ``status`` marks behaviours ("bypassed", "unreachable") in their box."""
    status = status or {}
    names = list(reversed(order)) + [b.name for b in behaviours if b.name not in order]
    by = {b.name: b for b in behaviours}
    w, h, bw, bh = 300, 210, 220, 78
    width = w * len(names) + 40
    pos = {n: (20 + i * w + (w - bw) / 2, 90) for i, n in enumerate(names)}
    parts = [f'<svg class="graph" role="img" viewBox="0 0 {width} {h}" width="{width}" height="{h}" '
             f'xmlns="http://www.w3.org/2000/svg"><title>{esc(title)}</title>',
             '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" markerHeight="7" '
             'orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#333"/></marker></defs>']
    for a, targets in graph.items():
        for b in targets:
            if a not in pos or b not in pos:
                continue
            (x1, y1), (x2, y2) = pos[a], pos[b]
            ia, ib = names.index(a), names.index(b)
            if abs(ia - ib) == 1:
                if ia < ib:
                    d = f"M{x1 + bw},{y1 + bh / 2 - 8} L{x2},{y2 + bh / 2 - 8}"
                else:
                    d = f"M{x1},{y1 + bh / 2 + 8} L{x2 + bw},{y2 + bh / 2 + 8}"
            else:
                ya = y1 - 10 if ia < ib else y1 + bh + 10
                yc = 15 if ia < ib else h - 5
                d = f"M{x1 + bw / 2},{ya} C{x1 + bw / 2},{yc} {x2 + bw / 2},{yc} {x2 + bw / 2},{ya}"
            parts.append(f'<path d="{d}" fill="none" stroke="#333" stroke-width="1.5" marker-end="url(#arrow)">'
                         f"<title>{esc(a)} prepares {esc(b)}</title></path>")
    for n in names:
        x, y = pos[n]
        b = by[n]
        dom = []
        for v, lab, feat in zip(b.domain.upper(), b.domain.labels, ("η", "φ", "κ")):
            if math.isfinite(v):
                dom.append(f"{feat} < {lab + '=' if lab else ''}{v:.3g}")
        dom_txt = ", ".join(dom) if dom else "everything"
        lines = [dom_txt] if len(dom_txt) <= 30 else [", ".join(dom[:2]) + ",", ", ".join(dom[2:])]
        prio = order.index(n) + 1 if n in order else None
        fill = "#e8f4e8" if b.is_task_goal else ("#fdecea" if prio is None or n in status else "#eef3fb")
        tag = f" ({status[n]})" if n in status else (f" (priority {prio})" if prio else " (unreached)")
        parts.append(f'<g><rect x="{x}" y="{y}" width="{bw}" height="{bh}" rx="8" fill="{fill}" stroke="#333"/>'
                     f'<text x="{x + bw / 2}" y="{y + 22}" text-anchor="middle" font-weight="bold">{esc(n)}'
                     f'{esc(tag)}</text>'
                     + "".join(f'<text x="{x + bw / 2}" y="{y + 44 + 15 * k}" text-anchor="middle" font-size="11">'
                               f'{"D: " if k == 0 else ""}{esc(line)}</text>' for k, line in enumerate(lines))
                     + "</g>")
    parts.append("</svg>")
    return "".join(parts)


def _prepares_block(th: dict[str, float], config_json: str, title: str) -> tuple[str, list[str]]:
    from pipeline.composition import backchain_partial, chain_report, default_behaviours, prepares_graph
    from pipeline.params import Thresholds

    dep, phys = _deployment_of(config_json)
    try:
        behs = default_behaviours(Thresholds(**th), dep, phys)
    except DppError as exc:
        return f'<p class="note">{esc(title)}: cannot build the composition ({esc(exc)})</p>', [str(exc)]
    graph = prepares_graph(behs)
    ordered, _unreached = backchain_partial(behs)
    chain = chain_report(behs)
    status = {**{n: "bypassed" for n in chain.bypassed}, **{n: "unreachable" for n in chain.unreachable}}
    svg = _graph_svg(behs, graph, [b.name for b in ordered], title, status)
    edges = "; ".join(f"{a} prepares {', '.join(t)}" for a, t in graph.items() if t) or "no edges"
    hand = "; ".join(f"{a} hands the ball to {b}" for a, b in chain.handovers.items() if b) or "no handover"
    txt = (f'<figure class="svg"><div class="svgwrap">{svg}</div><figcaption><b>{esc(title)}.</b> '
           f"The prepares graph of palm, catch and juggle with these thresholds: an arrow b → c when the goal of b "
           f"lies inside the domain of c ({esc(edges)}). Priority comes from backchaining from the task goal "
           f"(palm); at each goal the first behaviour in priority whose domain contains it runs ({esc(hand)}).")
    warn = [line for line in chain.sentences()
            if any(line.startswith(f"{n} is ") for n in status)] + list(chain.problems)
    if warn:
        txt += " <span class=bad>" + esc(". ".join(w[0].upper() + w[1:] for w in warn)) + ".</span>"
    else:
        txt += " The chain holds: every behaviour hands the ball to the next one down to the task goal."
    return txt + "</figcaption></figure>", warn


def _flatten(d: Any, prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.extend(_flatten(v, f"{prefix}{k}." if not isinstance(v, (dict,)) else f"{prefix}{k}."))
        return [(k.rstrip("."), v) for k, v in out]
    if isinstance(d, list) and all(not isinstance(v, (dict, list)) for v in d):
        return [(prefix, "[" + ", ".join(fmt(v, 4) if isinstance(v, float) else str(v) for v in d) + "]")]
    if isinstance(d, list):
        for i, v in enumerate(d):
            out.extend(_flatten(v, f"{prefix}{i}."))
        return out
    return [(prefix, d)]


def _fits_section(src: Source, runs, runs_df: pd.DataFrame, fig: _Figs, fit_doc: dict | None, fit_label: str,
                  summary: dict[str, Any]) -> Section:
    s = Section("fits", "Threshold fits")
    notes = []
    # thresholds in force
    in_force = []
    if len(runs_df):
        dep_key = runs_df["config_json"].astype(str).map(_deployment_key)
        for (text, _dk), g in runs_df.groupby([runs_df["thresholds_json"].astype(str), dep_key], sort=False):
            th = _thresholds_of(text)
            if th is not None:
                in_force.append((th, str(g["config_json"].iloc[0]), len(g), str(g["thresholds_sha256"].iloc[0])[:12]))
    rows = [{"thresholds": f"in force ({n} run(s), sha256 {sha})", **th} for th, _, n, sha in in_force]
    fitted = _thresholds_of(json.dumps(fit_doc)) if fit_doc is not None else None
    if fit_doc is not None and fitted is None:
        notes.append(f"{fit_label}: no valid thresholds in the file")
    if fitted is not None:
        rows.append({"thresholds": f"fitted ({fit_label})", **fitted})
    if rows:
        df = pd.DataFrame(rows)
        df.columns = ["thresholds", "K1 (J/kg)", "K2 (m)", "K3 (m/s)", "K4 (J/kg)"]
        s.blocks.append(table_html(df, formats={c: (lambda v: fmt(v, 4)) for c in df.columns[1:]}))
    if fit_doc is not None and isinstance(fit_doc.get("intervals"), dict) and fit_doc["intervals"]:
        iv = fit_doc["intervals"]
        s.blocks.append("<h3>Intervals of the fitted thresholds</h3>" + kv_html(
            [(k, "[" + ", ".join(fmt(v, 4) for v in (vals if isinstance(vals, list) else [vals])) + "]")
             for k, vals in iv.items()]))
    if fit_doc is not None and fit_doc.get("evidence") is not None:
        s.blocks.append("<h3>Evidence</h3>" + '<div class="scroll">' + kv_html(_flatten(fit_doc["evidence"]))
                        + "</div>")
        for key in ("dataset_sha256", "dpp_version", "note"):
            if key in fit_doc:
                s.blocks.append(kv_html([(key, fit_doc[key])]))
    if fit_doc is None:
        msg = "No fitted thresholds given (dpp report --fit thresholds.json, from dpp fit)"
        s.blocks.append(f'<p class="note">{esc(msg)}.</p>')
        notes.append(msg)
    # prepares graphs
    s.blocks.append("<h3>Prepares graph</h3>")
    shown = 0
    for th, cfg, _n, sha in in_force[:3]:
        block, _p = _prepares_block(th, cfg, f"Thresholds in force (sha256 {sha})")
        s.blocks.append(block)
        shown += 1
    if fitted is not None:
        cfg = in_force[0][1] if in_force else "{}"
        block, _p = _prepares_block(fitted, cfg, f"Fitted thresholds ({fit_label})")
        s.blocks.append(block)
        shown += 1
    if not shown:
        s.blocks.append('<p class="note">No thresholds known: the runs carry no thresholds file.</p>')
    # curves from the invocations
    inv = _load(src, "invocations", runs)
    chosen = fitted or (in_force[0][0] if in_force else None)
    target = None
    if fit_doc is not None:
        for path in (("target",), ("evidence", "target"), ("evidence", "config", "target"), ("config", "target")):
            v: Any = fit_doc
            for p in path:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                target = float(v)
                break
    if inv is None or not len(inv):
        msg = ("No invocations table: the success rate against each threshold needs the invocations of each "
               "behaviour (made by the fit stage, dpp fit)")
        s.blocks.append(f'<p class="note">{esc(msg)}.</p>')
        notes.append(msg)
    elif chosen is not None:
        summ = T.invocation_summary(inv)
        s.blocks.append("<h3>Invocations</h3>" + table_html(summ, formats={"success_rate": pct, "interval_lo": pct,
                                                                           "interval_hi": pct},
                                                            headers={"interval_lo": "95 % interval from",
                                                                     "interval_hi": "to"}))
        curves = T.fit_curves(inv, chosen)
        summary["fit_curves"] = {k: {"chosen": c["chosen"], "invocations": c["invocations"]} for k, c in curves.items()}
        if curves:
            which = "fitted" if fitted else "in force"
            s.blocks.append(fig("Success rate against each threshold", F.fit_curves_grid(curves, target),
                                f"Success rate of the invocations that start inside the domain as one threshold "
                                f"varies and the others stay at the {which} values (K1: palm domain eta < K1; "
                                "K2, K3, K4: catch box), with its 95 % Wilson band (shaded) and the rate in the outer "
                                "shell 0.8 K..K (dotted); the red line is the chosen K"
                                + (f", the dashed line the target {target:g}" if target is not None else "") + ".",
                                560))
    s.available = bool(rows)
    s.note = "; ".join(notes)
    return s


def _compare_section(compare: Sequence[tuple[str, Any]], fig: _Figs, summary: dict[str, Any]) -> Section:
    s = Section("compare", "Comparison of deployments")
    if not compare:
        s.available = False
        s.note = ("No deployments to compare: pass the results of the closed-loop evaluation "
                  "(dpp report ... --compare evaluation.json [more.json]).")
        return s
    deps, paired = [], []
    for label, doc in compare:
        d, p = T.deployments_from_json(doc, label)
        deps.extend(d)
        if p is not None:
            paired.append(p)
    summary["compare"] = {"deployments": deps, "paired": paired}
    df = pd.DataFrame([{"deployment": d["label"], "name": d["name"], "thresholds": d["thresholds"],
                        "episodes": d["episodes"],
                        "success rate [95 %]": f"{pct(d['success_rate'])} [{pct(d['interval_lo'])}, "
                                               f"{pct(d['interval_hi'])}]",
                        "median time to rest (s)": d["median_time_to_rest_s"],
                        "switches per episode": d["switches_per_episode"],
                        "outcomes": ", ".join(f"{k} {v}" for k, v in d["outcomes"].items())} for d in deps])
    s.blocks.append('<div class="scroll">' + table_html(df) + "</div>")
    if paired:
        pdf = pd.DataFrame([{k: v for k, v in p.items()} for p in paired])
        front = ["label"] + [c for c in pdf.columns if c != "label"]
        s.blocks.append("<h3>Paired tests</h3>" + '<div class="scroll">' + table_html(pdf[front]) + "</div>"
                        "<p>Each evaluation runs the same seeded throws under both deployments: a_only_success / "
                        "b_only_success count the throws only one of them brought to rest (exact McNemar test, "
                        "mcnemar_p); median_rest_diff_s is the median difference A − B of the time to rest where both "
                        "succeeded (exact sign test, sign_test_p).</p>")
    s.blocks.append(fig("Deployments", F.compare_deployments(deps),
                        "Left: success rate of each deployment with its 95 % Wilson interval. Right: median time "
                        "to rest of its successful episodes with the quartiles.", 360))
    return s


# --------------------------------------------------------------------------------------
# page


def _asset(name: str):
    """A packaged asset (reports/assets, found with importlib.resources in a wheel too)."""
    return resources.files("reports.assets").joinpath(name)


def write_assets(out_dir: Path) -> list[str]:
    """Copy the page's assets into out_dir/assets once (skipped when identical)."""
    d = out_dir / "assets"
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for name in ASSETS:
        data = _asset(name).read_bytes()
        dst = d / name
        if not (dst.is_file() and dst.stat().st_size == len(data)
                and hashlib.sha256(dst.read_bytes()).digest() == hashlib.sha256(data).digest()):
            atomic.write_bytes(dst, data)
            written.append(name)
    return written


def _render(title: str, subtitle: str, sections: list[Section], manifest: dict[str, Any]) -> str:
    toc = []
    body = []
    for s in sections:
        na = "" if s.available else ' <span class="na">(not available)</span>'
        sub = "".join(f'<li><a href="#{esc(f.id)}">{esc(f.title)}</a></li>' for f in s.figures())
        toc.append(f'<li><a href="#{esc(s.id)}">{esc(s.title)}</a>{na}' + (f"<ol>{sub}</ol>" if sub else "") + "</li>")
        body.append(f'<section id="{esc(s.id)}" class="{"" if s.available else "missing"}"><h2>{esc(s.title)}</h2>')
        if not s.available and s.note:
            body.append(f'<p class="note">{esc(s.note)}</p>')
        for b in s.blocks:
            if isinstance(b, Figure):
                body.append(f'<figure id="{esc(b.id)}" class="fig"><h4>{esc(b.title)}</h4>'
                            f'<div class="plot" data-fig="{esc(b.id)}-data" style="height:{int(b.height)}px">'
                            f'<noscript>This figure needs JavaScript.</noscript></div>'
                            f'<script type="application/json" id="{esc(b.id)}-data">{json_for_script(b.spec)}</script>'
                            f"<figcaption><b>Figure {esc(b.id.split('-')[-1])}.</b> {esc(b.caption)}</figcaption>"
                            f"</figure>")
            else:
                body.append(b)
        body.append("</section>")
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<meta name="referrer" content="no-referrer">'
        f"<title>{esc(title)}</title>"
        '<link rel="stylesheet" href="assets/report.css"></head><body>'
        f'<header><h1>{esc(title)}</h1><p class="sub">{esc(subtitle)}</p></header>'
        f'<nav id="toc"><h2>Contents</h2><ol>{"".join(toc)}</ol></nav><main>'
        + "".join(body)
        + f'</main><script type="application/json" id="report-manifest">{json_for_script(manifest)}</script>'
        f'<script src="assets/{PLOTLY_JS}"></script><script src="assets/report.js"></script></body></html>\n'
    )


REPORT_STEPS = 8
"""Steps ``build_report`` reports to ``progress``."""


def build_report(source: Source, out_dir: str | os.PathLike, *, runs: Sequence[str] | None = None,
                 compare: Sequence[str | os.PathLike] = (), fit: str | os.PathLike | None = None,
                 max_traces: int = 8, max_table_rows: int = 1000, title: str | None = None,
                 progress: Callable[[int], None] | None = None) -> ReportResult:
    """Write the report of ``source`` (see the module docstring); returns what was written.
    ``progress(1)`` is called after each of the ``REPORT_STEPS`` steps (tables read, each of
    the six figure sections, the page written)."""
    tick = progress or (lambda _n: None)
    t_start = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    if max_traces < 0 or max_table_rows < 1:
        raise ConfigError("max_traces must be >= 0 and max_table_rows >= 1")
    cmp_docs: list[tuple[str, Any]] = []
    for p in compare:
        p = Path(p)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read the comparison file ({exc.strerror})") from None
        except ValueError as exc:
            raise ConfigError(f"{p}: not JSON ({exc})") from None
        try:
            T.deployments_from_json(doc, p.name)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        cmp_docs.append((p.name, doc))
    fit_doc, fit_label = None, ""
    if fit is not None:
        fp = Path(fit)
        try:
            fit_doc = json.loads(fp.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{fp}: cannot read the thresholds file ({exc.strerror})") from None
        except ValueError as exc:
            raise ConfigError(f"{fp}: not JSON ({exc})") from None
        if not isinstance(fit_doc, dict):
            raise ConfigError(f"{fp}: expected a JSON object (a thresholds file)")
        fit_label = fp.name

    runs_df = source.table("runs")
    if runs_df is None:
        raise ConfigError(f"{source.label}: no runs table")
    if runs is not None:
        known = set(runs_df["run_id"])
        sel = []
        for r in runs:
            hits = [k for k in known if k.startswith(r)]
            if len(hits) != 1:
                raise ConfigError(f"--runs {r}: {'no' if not hits else 'more than one'} run id starts with it "
                                  f"({len(known)} runs)")
            sel.append(hits[0])
        runs = sorted(set(sel))
        runs_df = runs_df[runs_df["run_id"].isin(runs)].reset_index(drop=True)
    ep = source.table("episodes", runs=runs)
    if ep is None:
        raise ConfigError(f"{source.label}: no episodes table")

    fig = _Figs()
    summary: dict[str, Any] = {"source": source.label, "kind": source.kind}
    notes: list[str] = []
    audit, audit_note = None, ""
    if source.has("relabel"):
        rel = source.table("relabel", runs=runs)
        if rel is not None and len(rel):
            try:
                audit = T.relabel_audit(rel)
            except KeyError as exc:
                audit_note = f"relabel table not understood: {exc}"
        else:
            audit_note = "The relabel table is empty."
    else:
        audit_note = "No relabel table: run dpp estimate and dpp relabel to audit the online mode switches."
    tick(1)
    sections = [_overview_section(source, runs_df, ep, fig, summary)]
    tick(1)
    tsec, chosen = _traces_section(source, runs, ep, audit, fig, max_traces, max_table_rows, summary, notes)
    sections.append(tsec)
    tick(1)
    sections.append(_switch_section(source, runs, fig, summary, audit, audit_note))
    tick(1)
    sections.append(_errors_section(source, runs, runs_df, fig, summary))
    tick(1)
    sections.append(_fits_section(source, runs, runs_df, fig, fit_doc, fit_label, summary))
    tick(1)
    sections.append(_compare_section(cmp_docs, fig, summary))
    tick(1)
    from dpp import __version__

    present = [n for n in ("runs", "episodes", "observer", "truth", "modes", "impacts", "truth_impacts", "states",
                           "impacts_reestimated", "relabel", "invocations") if source.has(n)]
    about = Section("about", "About this report")
    about.blocks.append(kv_html([
        ("input", f"{source.kind}: {source.path or source.label}"),
        ("tables used", ", ".join(present)),
        ("runs", f"{len(runs_df)}" + (" (selected with --runs)" if runs is not None else "")),
        ("episodes drawn in full", f"{len(chosen)} of {len(ep):,} (rules: most spurious switches, most online "
                                   "switches, first of each failure, slowest and median success, then the first)"),
        ("summarised", "all other figures are histograms, quantiles or binned curves over every episode"),
        ("fitted thresholds", fit_label or "–"), ("comparison files", ", ".join(n for n, _ in cmp_docs) or "–"),
        ("made by", f"dpp {__version__} report")]))
    about.blocks.append("<p>Machine-readable numbers: <a href=\"summary.json\">summary.json</a>. The page works "
                        "offline: its scripts and styles are in the assets folder beside it.</p>")
    sections.append(about)

    missing = [s.id for s in sections if not s.available]
    for s in sections:
        if s.note and s.available:
            notes.append(f"{s.title}: {s.note}")
        elif not s.available:
            notes.append(f"{s.title} left out: {s.note}")
    figs = [f.id for s in sections for f in s.figures()]
    manifest = {"sections": [s.id for s in sections], "missing": missing, "figures": figs}
    ttl = title or f"dpp report: {source.label}"
    sub = (f"{len(runs_df)} run(s), {len(ep):,} episodes — made by dpp {__version__} on "
           f"{time.strftime('%Y-%m-%d %H:%M:%S')}")
    page = _render(ttl, sub, sections, manifest)
    out.mkdir(parents=True, exist_ok=True)
    write_assets(out)
    index = out / "index.html"
    atomic.write_text(index, page)
    summary["notes"] = notes
    summary["sections"] = manifest
    atomic.write_text(out / "summary.json", json.dumps(jsonable(summary), indent=1, allow_nan=False, default=str))
    size = sum(p.stat().st_size for p in [index, out / "summary.json"] + [out / "assets" / a for a in ASSETS])
    tick(1)
    return ReportResult(str(index), str(out), size, index.stat().st_size, [s.id for s in sections], missing, figs,
                        chosen, len(ep), time.perf_counter() - t_start, notes)


__all__ = ["REPORT_STEPS", "ReportResult", "build_report", "choose_trace_episodes", "esc", "json_for_script", "write_assets"]
