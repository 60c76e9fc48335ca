"""The report's mode switches: transitions, switches per episode, time in each mode and
dwell times; then the relabel audit (agreement of the online and relabelled modes,
disagreements by cause, spurious switches)."""

from __future__ import annotations

import math

from ingest.recording.channels import MODE_NAMES

from .. import figures as F
from .. import tables as T
from ..primitives import Section, esc, fmt, kv_html, pct, table_html
from .context import ReportContext


def switch_section(ctx: ReportContext) -> Section:
    s = Section("switches", "Mode switches and the relabel audit")
    fig = ctx.figure
    modes = ctx.load("modes", ctx.runs, ["run_id", "episode", "t_ns", "mode"])
    if modes is None or not len(modes):
        s.available = False
        s.note = "No controller modes (table modes is empty)."
        return s
    st = T.switch_stats(modes)
    ctx.summary["switches"] = {"samples": st.n_samples, "switches": st.n_switches, "transitions": st.transitions,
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
    if ctx.audit is None:
        s.blocks.append(f'<p class="note">{esc(ctx.audit_note)}</p>')
        s.note = ctx.audit_note
        return s
    s.blocks.extend(_audit_blocks(ctx, ctx.audit))
    return s


def _audit_blocks(ctx: ReportContext, audit: T.RelabelAudit) -> list:
    fig = ctx.figure
    ctx.summary["relabel"] = {"samples": audit.n_samples, "agreement": audit.agreement,
                              "online_switches": audit.n_online_switches, "spurious_switches": audit.n_spurious,
                              "by_cause": audit.by_cause.to_dict("records")}
    blocks = [kv_html([
        ("samples compared", audit.n_samples), ("online and relabelled mode agree", pct(audit.agreement, 2)),
        ("online switches", audit.n_online_switches),
        ("spurious switches", f"{audit.n_spurious} (online switches between behaviours that the re-estimated "
                              "states do not support near the switch)"),
        ("columns used", ", ".join(f"{k}={v}" for k, v in audit.columns.items()))])]
    if len(audit.by_cause):
        blocks.append(fig("Disagreements by cause", F.bars(audit.by_cause["cause"], audit.by_cause["samples"],
                                                           "cause", "samples where the modes disagree",
                                                           hover="%{x}: %{y} samples"),
                          "Samples where the online mode differs from the mode the switching rule gives on the "
                          "re-estimated states, by the cause the relabel stage assigned.", 320))
        blocks.append(table_html(audit.by_cause, formats={"share": pct}))
    blocks.append(fig("Online against relabelled mode", F.heatmap(audit.confusion, list(MODE_NAMES) + ["none"],
                                                                  MODE_NAMES, "relabelled mode", "online mode"),
                      "Samples by online mode (rows) and relabelled mode (columns; none: no re-estimated state); "
                      "off-diagonal cells are where the two differ.", 340))
    blocks.append(fig("Spurious switches per episode", F.integer_bar(audit.spurious_hist,
                                                                     "spurious switches in the episode",
                                                                     color="#d62728"),
                      "Distribution of the online switches per episode that the re-estimated states do not "
                      "support (as the second-bounce misprediction in the paper's account of Figure 1).", 300))
    return blocks


__all__ = ["switch_section"]
