"""The report's estimation error: the online observer and the re-estimate against the
simulator's truth, on the same samples for both; overall, after impacts, by kind of run
and epoch, against the time since the last impact, and as distributions."""

from __future__ import annotations

from ingest.tables import run_kinds
from pipeline.support import supported_mask

from .. import figures as F
from .. import tables as T
from ..primitives import Section, esc, fmt, table_html
from .context import ReportContext

RMSE_HEADERS = {"pos_rmse_m": "position RMSE (mm)", "vel_rmse_mps": "velocity RMSE (mm/s)",
                "pos_rmse_after_impact_m": "position RMSE after impact (mm)",
                "vel_rmse_after_impact_mps": "velocity RMSE after impact (mm/s)"}
SUMMARY_HEADERS = {**RMSE_HEADERS, "pos_p95_m": "position p95 (mm)", "vel_p95_mps": "velocity p95 (mm/s)",
                   "samples": "common samples", "own_samples": "usable rows of its own"}
BATCH_RUNS = 256  # simulated runs whose tables are loaded at once


def _mm_table(df, headers: dict[str, str]) -> str:
    """The table with its metre and metre-per-second columns written in mm and mm/s."""
    return table_html(df, formats={c: (lambda v: fmt(v * 1000, 2)) for c in df.columns if c.endswith(("_m", "_mps"))},
                      headers=headers)


def _stream_errors(ctx: ReportContext, sim: list[str]) -> T.ErrorStats | None:
    """The errors of the simulated runs, ``BATCH_RUNS`` runs at a time (no table is loaded
    whole); None when they have no truth rows."""
    src = ctx.source
    cols = ["run_id", "episode", "t_ns", *T.STATE, *T.VEL]
    st_cols = cols + [c for c in ("epoch_kind", "support") if c in src.columns("states")] if src.has("states") else []
    # impacts are events (a few an episode): loaded once, the true ones where the runs have them
    imp = ctx.load("truth_impacts", sim, ["run_id", "episode", "t_ns", "kind"])
    source = "true impacts"
    if imp is not None and len(imp):
        imp = imp[imp["kind"].astype(int) == 0]
    else:
        imp, source = ctx.load("impacts", sim, ["run_id", "episode", "t_ns"]), "microphone impacts"
    # the re-estimate is compared where it exists: every compared sample has both estimators
    # (runs without states add none), unless no simulated run has a supported state at all
    if st_cols:
        with_states = src.table("states", runs=sim, columns=["run_id"] + (["support"] if "support" in st_cols else []))
        if (with_states is None or not len(with_states)
                or ("support" in with_states.columns and not supported_mask(with_states).any())):
            st_cols = []
    names = ["online observer"] + (["re-estimated"] if st_cols else [])
    acc, any_truth, kinds = T.ErrorAccumulator(source, estimators=names), False, run_kinds(ctx.runs_df)
    sim = sorted(sim)  # compacted files are sorted by run_id: a batch reads only its own row groups
    for i in range(0, len(sim), BATCH_RUNS):
        runs = sim[i:i + BATCH_RUNS]
        truth = src.table("truth", runs=runs, columns=cols)
        if truth is None or not len(truth):
            continue
        any_truth = True
        est = {"online observer": src.table("observer", runs=runs, columns=cols + ["valid"])}
        if st_cols:
            est["re-estimated"] = src.table("states", runs=runs, columns=st_cols)
        acc.add(truth, est, None if imp is None else imp[imp["run_id"].isin(runs)], kinds)
    return acc.result() if any_truth else None


def errors_section(ctx: ReportContext) -> Section:
    s = Section("errors", "Observer and re-estimation error")
    src, runs_df, fig = ctx.source, ctx.runs_df, ctx.figure
    sim = runs_df.loc[runs_df["source"].astype(str) == "sim", "run_id"].tolist() if len(runs_df) else []
    if not sim or not src.has("truth"):
        s.available = False
        s.note = ("No simulated runs with ground truth: errors against truth need simulator runs "
                  "(rig recordings have no truth channel).")
        return s
    es = _stream_errors(ctx, sim)
    if es is None:
        s.available = False
        s.note = "The simulated runs have no truth rows."
        return s
    has_states = src.has("states")
    if not len(es.summary):
        s.available = False
        s.note = "No estimate sample could be aligned with the truth."
        return s
    ctx.summary["errors"] = es.summary.to_dict("records")
    ctx.summary["errors_breakdown"] = es.breakdown.to_dict("records")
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
    s.blocks.append(_mm_table(es.summary, SUMMARY_HEADERS))
    if len(es.breakdown):
        s.blocks.append("<p>The same figures by kind of run and by epoch kind (the re-estimate's flight or "
                        "contact epoch at the sample; none: outside its epochs).</p>")
        s.blocks.append(_mm_table(es.breakdown, RMSE_HEADERS))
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


__all__ = ["errors_section"]
