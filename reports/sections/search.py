"""The report's deployment search (``dpp report --search OUT``, OUT a ``dpp deploy``
folder): the budget and wall time, the search's progress, the best candidates against the
base deployment, each parameter's slice and, where optuna gives it, its importance."""

from __future__ import annotations

from typing import Sequence

from ingest.deploystudy import DeployStudy

from .. import taskfigures as TF
from ..primitives import Section, esc, fmt, kv_html, pct, table_html
from ..tables import search as S
from .context import ReportContext


def search_section(ctx: ReportContext, studies: Sequence[tuple[str, DeployStudy]]) -> Section | None:
    """``studies``: (label, the study read by ingest.deploystudy.read_study) of each --search;
    None (no section) without any."""
    if not studies:
        return None
    s = Section("search", "Deployment search")
    ctx.summary["search"] = []
    for label, st in studies:
        cand = st.candidates
        ev = st.evidence
        prog = S.search_progress(cand)
        best = S.best_candidates(cand, 10, int(ev["base_trial"]) if ev.get("base_trial") is not None else -1)
        base = cand[cand["trial"] == ev.get("base_trial", -1)] if ev.get("base_trial") is not None else cand.iloc[0:0]
        rec = {"label": label, "candidates": len(cand), "throws": ev.get("throws"), "seed": ev.get("seed"),
               "search": ev.get("search"), "wall_s": float(cand["wall_s"].sum()),
               "best_trial": int(prog["best_trial"].iloc[-1]) if len(prog) else None,
               "best_rate": float(cand["rate"].max()) if len(cand) else None,
               "base_rate": float(base["rate"].iloc[0]) if len(base) else None,
               "importance": st.importance}
        ctx.summary["search"].append(rec)
        s.blocks.append(f"<h3>{esc(label)}</h3>")
        b_txt = (f"{pct(rec['base_rate'])} (trial {int(base['trial'].iloc[0])}), median time "
                 f"{fmt(base['median_time_s'].iloc[0], 2)} s" if len(base) else
                 "not in the study (its values lie outside the search ranges)")
        top = cand.loc[cand["value"].idxmax()] if len(cand) else None
        s.blocks.append(kv_html([
            ("search", f"{ev.get('search', '–')}, seed {ev.get('seed', '–')}"),
            ("budget", f"{len(cand)} candidates of {ev.get('throws', '–')} throws each "
                       f"({int(cand['n'].sum()):,} closed-loop throws)"),
            ("wall time", f"{rec['wall_s']:.1f} s of candidate scoring (sum over candidates)"),
            ("base deployment", b_txt),
            ("best candidate", f"trial {int(top['trial'])}: success {pct(top['rate'])}, median time "
                               f"{fmt(top['median_time_s'], 2)} s, value {fmt(top['value'], 4)}"
             if top is not None else "–"),
            ("importance", st.importance_note or "–")]))
        s.blocks.append('<div class="scroll">' + table_html(best, formats={"rate": pct}) + "</div>"
                        "<p>The ten best candidates by value (success first, then the median time to the goal; "
                        "every candidate scored on the same throws), and the base deployment's candidate.</p>")
        s.blocks.append(ctx.figure(f"Search progress: {label}", TF.search_progress(prog),
                                   "Left: each candidate's value by trial and the best so far. Right: each "
                                   "candidate's success rate on the search's throws.", 340))
        if st.parameters:
            rows = -(-len(st.parameters) // 3)
            s.blocks.append(ctx.figure(f"Parameter slices: {label}", TF.parameter_slices(cand, st.parameters),
                                       "Each candidate's value against each searched parameter (darker: later "
                                       "trials); ringed: the best candidate.", 260 * rows + 60))
        if st.importance:
            s.blocks.append(ctx.figure(f"Parameter importance: {label}", TF.importance_bars(st.importance),
                                       f"Importance of each parameter for the value over {len(cand)} candidates: "
                                       f"{st.importance_note}. A model-based estimate: with few candidates, or "
                                       "candidates the sampler concentrated near the best, read it beside the "
                                       "slices.", 60 + 26 * len(st.importance)))
    return s


__all__ = ["search_section"]
