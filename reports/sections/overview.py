"""The report's overview: runs, episodes, success rate with its interval, time to rest,
outcomes; with a workspace, failures by cause and success per cell; by kind of run; the
runs table and each run's recorded metadata (its audit trail)."""

from __future__ import annotations

import json
import math
from typing import Any

import pandas as pd

from .. import figures as F
from .. import tables as T
from ..primitives import (RATE_HEADER, Section, esc, fmt, kv_html, pct, pre_html, pretty_json, rate_with_interval,
                          table_html)
from .context import ReportContext


def overview_section(ctx: ReportContext) -> Section:
    s = Section("overview", "Overview")
    runs_df, ep, fig = ctx.runs_df, ctx.episodes, ctx.figure
    primary, what = T.primary_runs(runs_df)
    ov = T.overview(runs_df, ep, primary)
    lo, hi = ov.success_interval
    tt = ov.time_to_rest
    ctx.summary["overview"] = {"of": what, "runs": ov.n_runs, "episodes": ov.n_episodes, "sources": ov.sources,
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
    s.blocks.extend(_workspace_blocks(ctx, primary))
    if len(ov.by_kind) > 1:
        s.blocks.append("<h3>By kind of run</h3><p>Probe experiments start one behaviour from states drawn widely "
                        "over the features, so their outcomes are not those of ordinary throws.</p>"
                        + table_html(rate_with_interval(ov.by_kind), headers=RATE_HEADER))
        ctx.summary["overview"]["by_kind"] = ov.by_kind.to_dict("records")
    s.blocks.append(fig("Outcomes", F.outcomes_bar(ov.outcomes),
                        "Number of episodes by outcome: success (ball brought to rest on the paddle at the goal; "
                        "with a cup, placed: at rest in the cup), dropped, out of reach, timeout.", 300))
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
    if len(ov.per_run):
        pr = rate_with_interval(ov.per_run)
        shown = pr.head(200)
        s.blocks.append('<div class="scroll">' + table_html(shown, headers=RATE_HEADER) + "</div>")
        if len(pr) > len(shown):
            s.blocks.append(f'<p class="note">First {len(shown)} of {len(pr)} runs listed.</p>')
        order = runs_df.assign(_p=~runs_df["run_id"].isin(primary)).sort_values("_p", kind="stable")
        s.blocks.append(_run_details(order.drop(columns="_p"), max_runs=20))
    return s


def _workspace_blocks(ctx: ReportContext, primary: list[str]) -> list[str]:
    """With a workspace of obstacles: failures by cause (per obstacle), the obstacles, and
    the success per cell of the throw's start position; nothing without one."""
    runs_df, ep, summary = ctx.runs_df, ctx.episodes, ctx.summary
    prim = runs_df[runs_df["run_id"].isin(list(primary))] if len(runs_df) else runs_df
    boxes = T.workspace_boxes(prim)
    if not len(boxes):
        return []
    fails = T.failures_by_cause(prim, ep[ep["run_id"].isin(list(primary))])
    summary["overview"]["failures_by_cause"] = fails.to_dict("records")
    summary["overview"]["obstacles"] = boxes.to_dict("records")
    blocks = ["<h3>Failures by cause</h3><p>Episodes that did not succeed, by outcome; an episode that "
              "ended on a workspace obstacle (hit_obstacle: the ball touched it; paddle_collision: the "
              "blade or the arm did) names the obstacle.</p>" + table_html(fails, formats={"share": pct}),
              "<h3>Workspace obstacles</h3>" + table_html(boxes.drop_duplicates(
                  subset=[c for c in boxes.columns if c != "run_id"]).drop(columns=["run_id"]))]
    cells = T.success_by_cell(ep[ep["run_id"].isin(list(primary))])
    summary["overview"]["success_by_cell"] = cells.to_dict("records")
    blocks.append("<h3>Success per cell of the workspace</h3><p>Episodes by the throw's start position "
                  "(10 cm cells, lower corner x, y); on_obstacle: ended by hit_obstacle or "
                  "paddle_collision.</p>" + table_html(rate_with_interval(cells), headers=RATE_HEADER))
    return blocks


def _run_details(runs_df: pd.DataFrame, max_runs: int) -> str:
    """Per run, its recorded metadata (every string escaped): the audit trail of a run."""
    out = ["<h3>Run metadata</h3>"]
    for _, r in runs_df.head(max_runs).iterrows():
        items = [(k, str(r.get(k, ""))) for k in ("path", "source", "seed", "software_version", "schema_version",
                                                    "frame_encoding", "thresholds_sha256", "created_by", "status")]
        body = [kv_html(items)]
        body.append("<h4>configuration</h4>" + pre_html(pretty_json(r.get("config_json", ""))))
        if str(r.get("thresholds_json", "")):
            body.append("<h4>thresholds file in force</h4>" + pre_html(pretty_json(r.get("thresholds_json", ""))))
        try:
            md: Any = json.loads(str(r.get("metadata_json", "") or "{}"))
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


__all__ = ["overview_section"]
