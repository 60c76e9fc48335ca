"""The report's threshold fits: the thresholds in force and the fitted ones, the fit's
intervals and evidence, the prepares graph of each (inline SVG, with the chain's
problems), and the success rate of the invocations against each threshold."""

from __future__ import annotations

import hashlib
import json
import math
from typing import TYPE_CHECKING, Any

import pandas as pd

from ingest.tables import run_deployment
from pipeline.errors import DppError, ThresholdsError
from pipeline.thresholdsfile import load_thresholds

from .. import figures as F
from .. import tables as T
from ..primitives import Section, esc, flatten, fmt, kv_html, pct, table_html
from .context import ReportContext

if TYPE_CHECKING:
    from ingest.thresholds import ThresholdsFile


def thresholds_of(text: str) -> tuple[dict[str, float] | None, str]:
    """(K1-K4, "") of a recorded thresholds document, or (None, why not) when it is not a
    valid one: the one strict parser of thresholds documents
    (``pipeline.thresholdsfile.load_thresholds``) decides."""
    try:
        th, _version, _sha = load_thresholds(text)
    except ThresholdsError as exc:
        return None, str(exc)
    return {k: float(v) for k, v in th._asdict().items()}, ""


def deployment_of(config_json: str):
    """(Deployment, Physics) of a run's recorded configuration (the defaults where it has none)."""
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
    dep, phys = deployment_of(config_json)
    return json.dumps([list(dep), list(phys)])


def graph_svg(behaviours, graph: dict[str, list[str]], order: list[str], title: str,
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


def prepares_block(th: dict[str, float], config_json: str, title: str) -> tuple[str, list[str]]:
    """The prepares graph of these thresholds under the run's deployment, as a captioned
    SVG figure, and the warnings of its chain (bypassed or unreachable behaviours, problems)."""
    from pipeline.composition import default_behaviours
    from pipeline.params import Thresholds

    dep, phys = deployment_of(config_json)
    try:
        behs = default_behaviours(Thresholds(**th), dep, phys)
    except DppError as exc:
        return f'<p class="note">{esc(title)}: cannot build the composition ({esc(exc)})</p>', [str(exc)]
    return _graph_figure(behs, title, "The prepares graph of palm, catch and juggle with these thresholds", "palm")


def deployment_block(text: str, config_json: str, title: str) -> tuple[str, list[str]]:
    """The prepares graph of a deployment file of N behaviours (its recorded text), as a
    captioned SVG figure, and the warnings of its chain."""
    from pipeline.deployment import load_deployment

    _dep, phys = deployment_of(config_json)
    try:
        spec = load_deployment(text)[0]
        behs = spec.behaviours_for(phys)
    except DppError as exc:
        return f'<p class="note">{esc(title)}: cannot build the composition ({esc(exc)})</p>', [str(exc)]
    contain = [b.name for b in spec.behaviours if b.contain]
    intro = (f"The prepares graph of the deployment's {len(behs)} behaviours, each about its own goal point"
             + (f" (containing, run first whenever the ball is escaping the reach, not in the chain: "
                f"{', '.join(contain)})" if contain else ""))
    return _graph_figure([b for b in behs if b.name not in contain], title, intro, spec.task_goal.name)


def _graph_figure(behs, title: str, intro: str, task: str) -> tuple[str, list[str]]:
    from pipeline.composition import backchain_partial, chain_report, prepares_graph

    graph = prepares_graph(behs)
    ordered, _unreached = backchain_partial(behs)
    chain = chain_report(behs)
    status = {**{n: "bypassed" for n in chain.bypassed}, **{n: "unreachable" for n in chain.unreachable}}
    svg = graph_svg(behs, graph, [b.name for b in ordered], title, status)
    edges = "; ".join(f"{a} prepares {', '.join(t)}" for a, t in graph.items() if t) or "no edges"
    hand = "; ".join(f"{a} hands the ball to {b}" for a, b in chain.handovers.items() if b) or "no handover"
    txt = (f'<figure class="svg"><div class="svgwrap">{svg}</div><figcaption><b>{esc(title)}.</b> '
           f"{esc(intro)}: an arrow b → c when the goal of b "
           f"lies inside the domain of c ({esc(edges)}). Priority comes from backchaining from the task goal "
           f"({esc(task)}); at each goal the first behaviour in priority whose domain contains it runs ({esc(hand)}).")
    warn = [line for line in chain.sentences()
            if any(line.startswith(f"{n} is ") for n in status)] + list(chain.problems)
    if warn:
        txt += " <span class=bad>" + esc(". ".join(w[0].upper() + w[1:] for w in warn)) + ".</span>"
    else:
        txt += " The chain holds: every behaviour hands the ball to the next one down to the task goal."
    return txt + "</figcaption></figure>", warn


def _in_force(runs_df: pd.DataFrame, notes: list[str]) -> list[tuple[dict[str, float], str, int, str]]:
    """The distinct thresholds in force (per thresholds file and deployment): (K1-K4, a
    run's config_json, number of runs, sha256 prefix). Runs whose recorded thresholds are
    not a valid document (a rig bag without them) are counted in ``notes``, with the reason."""
    in_force = []
    runs_df = runs_df[~_deployment_texts(runs_df).astype(bool)] if len(runs_df) else runs_df  # theirs are not applied
    if len(runs_df):
        dep_key = runs_df["config_json"].astype(str).map(_deployment_key)
        for (text, _dk), g in runs_df.groupby([runs_df["thresholds_json"].astype(str), dep_key], sort=False):
            th, why = thresholds_of(text)
            if th is not None:
                in_force.append((th, str(g["config_json"].iloc[0]), len(g), str(g["thresholds_sha256"].iloc[0])[:12]))
            else:
                notes.append(f"{len(g)} run(s) record no valid thresholds ({why or 'none'})")
    return in_force


def _deployment_texts(runs_df: pd.DataFrame) -> pd.Series:
    """Per run, the deployment file its controller ran ("" for a thresholds file's)."""
    col = runs_df["metadata_json"] if "metadata_json" in runs_df else pd.Series([""] * len(runs_df), runs_df.index)
    return col.map(run_deployment)


def _deployments_in_force(runs_df: pd.DataFrame) -> list[tuple[str, str, int]]:
    """The distinct deployment files the runs ran: (text, a run's config_json, number of runs)."""
    if not len(runs_df):
        return []
    texts = _deployment_texts(runs_df)
    return [(text, str(runs_df["config_json"][g.index[0]]), len(g)) for text, g in texts.groupby(texts, sort=False)
            if text]


def _fit_doc_blocks(fit_doc: dict) -> list[str]:
    """The fitted file's intervals, evidence and provenance."""
    blocks = []
    if isinstance(fit_doc.get("intervals"), dict) and fit_doc["intervals"]:
        iv = fit_doc["intervals"]
        blocks.append("<h3>Intervals of the fitted thresholds</h3>" + kv_html(
            [(k, "[" + ", ".join(fmt(v, 4) for v in (vals if isinstance(vals, list) else [vals])) + "]")
             for k, vals in iv.items()]))
    if fit_doc.get("evidence") is not None:
        blocks.append("<h3>Evidence</h3>" + '<div class="scroll">' + kv_html(flatten(fit_doc["evidence"]))
                      + "</div>")
        for key in ("dataset_sha256", "dpp_version", "note"):
            if key in fit_doc:
                blocks.append(kv_html([(key, fit_doc[key])]))
    return blocks


def _fit_target(fit_doc: dict | None) -> float | None:
    """The target success rate the fit was made for, wherever the file keeps it."""
    if fit_doc is None:
        return None
    for path in (("target",), ("evidence", "target"), ("evidence", "config", "target"), ("config", "target")):
        v: Any = fit_doc
        for p in path:
            v = v.get(p) if isinstance(v, dict) else None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return None


def fits_section(ctx: ReportContext, fit_file: ThresholdsFile | None, fit_label: str) -> Section:
    """The section; ``fit_file`` is the fitted thresholds file (``dpp report --fit``), read
    and validated by ``ingest.thresholds.read_thresholds``."""
    s = Section("fits", "Threshold fits")
    notes: list[str] = []
    in_force = _in_force(ctx.runs_df, notes)
    rows = [{"thresholds": f"in force ({n} run(s), sha256 {sha})", **th} for th, _, n, sha in in_force]
    fit_doc = json.loads(fit_file.text) if fit_file is not None else None
    fitted = ({k: float(v) for k, v in fit_file.thresholds._asdict().items()} if fit_file is not None else None)
    if fitted is not None:
        rows.append({"thresholds": f"fitted ({fit_label})", **fitted})
    if rows:
        df = pd.DataFrame(rows)
        df.columns = ["thresholds", "K1 (J/kg)", "K2 (m)", "K3 (m/s)", "K4 (J/kg)"]
        s.blocks.append(table_html(df, formats={c: (lambda v: fmt(v, 4)) for c in df.columns[1:]}))
    if fit_doc is not None:
        s.blocks.extend(_fit_doc_blocks(fit_doc))
    else:
        msg = "No fitted thresholds given (dpp report --fit thresholds.json, from dpp fit)"
        s.blocks.append(f'<p class="note">{esc(msg)}.</p>')
        notes.append(msg)
    s.blocks.append("<h3>Prepares graph</h3>")
    for th, cfg, _n, sha in in_force[:3]:
        s.blocks.append(prepares_block(th, cfg, f"Thresholds in force (sha256 {sha})")[0])
    if fitted is not None:
        cfg = in_force[0][1] if in_force else "{}"
        s.blocks.append(prepares_block(fitted, cfg, f"Fitted thresholds ({fit_label})")[0])
    for text, cfg, n in _deployments_in_force(ctx.runs_df)[:3]:
        sha = hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]
        s.blocks.append(deployment_block(text, cfg, f"Deployment file in force ({n} run(s), sha256 {sha})")[0])
    if not in_force[:3] and fitted is None and not _deployments_in_force(ctx.runs_df):
        s.blocks.append('<p class="note">No thresholds known: the runs carry no thresholds file.</p>')
    s.blocks.extend(_curve_blocks(ctx, fitted or (in_force[0][0] if in_force else None), fitted is not None,
                                  _fit_target(fit_doc), notes))
    s.available = bool(rows) or bool(_deployments_in_force(ctx.runs_df))
    s.note = "; ".join(notes)
    return s


def _curve_blocks(ctx: ReportContext, chosen: dict[str, float] | None, is_fitted: bool, target: float | None,
                  notes: list[str]) -> list:
    """The invocations per behaviour and the success rate against each threshold around
    ``chosen`` (the fitted thresholds, else the first in force)."""
    inv = ctx.load("invocations", ctx.runs)
    if inv is None or not len(inv):
        msg = ("No invocations table: the success rate against each threshold needs the invocations of each "
               "behaviour (made by the fit stage, dpp fit)")
        notes.append(msg)
        return [f'<p class="note">{esc(msg)}.</p>']
    if chosen is None:
        return []
    summ = T.invocation_summary(inv)
    blocks: list = ["<h3>Invocations</h3>" + table_html(summ, formats={"success_rate": pct, "interval_lo": pct,
                                                                       "interval_hi": pct},
                                                        headers={"interval_lo": "95 % interval from",
                                                                 "interval_hi": "to"})]
    curves = T.fit_curves(inv, chosen)
    ctx.summary["fit_curves"] = {k: {"chosen": c["chosen"], "invocations": c["invocations"]} for k, c in curves.items()}
    if curves:
        which = "fitted" if is_fitted else "in force"
        blocks.append(ctx.figure("Success rate against each threshold", F.fit_curves_grid(curves, target),
                                 f"Success rate of the invocations that start inside the domain as one threshold "
                                 f"varies and the others stay at the {which} values (K1: palm domain eta < K1; "
                                 "K2, K3, K4: catch box), with its 95 % Wilson band (shaded) and the rate in the "
                                 "outer shell 0.8 K..K (dotted); the red line is the chosen K"
                                 + (f", the dashed line the target {target:g}" if target is not None else "") + ".",
                                 560))
    return blocks


__all__ = ["deployment_block", "deployment_of", "fits_section", "graph_svg", "prepares_block", "thresholds_of"]
