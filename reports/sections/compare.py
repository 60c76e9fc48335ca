"""The report's comparison of deployments: each closed-loop result given with --compare
(dpp evaluate's arms A and B with the paired tests, or dpp simulate summaries)."""

from __future__ import annotations

from typing import Any, Sequence

import pandas as pd

from .. import figures as F
from .. import tables as T
from ..primitives import Section, pct, table_html
from .context import ReportContext


def compare_section(ctx: ReportContext, compare: Sequence[tuple[str, Any]]) -> Section:
    """``compare``: (label, parsed JSON document) of each comparison file."""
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
    ctx.summary["compare"] = {"deployments": deps, "paired": paired}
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
    s.blocks.append(ctx.figure("Deployments", F.compare_deployments(deps),
                               "Left: success rate of each deployment with its 95 % Wilson interval. Right: median "
                               "time to rest of its successful episodes with the quartiles.", 360))
    return s


__all__ = ["compare_section"]
