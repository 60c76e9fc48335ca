"""The static HTML statistics report (``dpp report``): the page.

``build_report(source, out_dir, ...)`` writes ``out_dir/index.html``, ``out_dir/summary.json``
(the headline numbers, machine-readable) and, once, ``out_dir/assets/`` (plotly.js's
official cartesian bundle, report.js, report.css; see reports/assets/README.md). The page needs no network: every script
and style is a file beside it, and a Content-Security-Policy forbids everything else
(no inline script runs, nothing is fetched).

The report is built in three layers: ``reports/primitives.py`` (escaping, formatting,
tables, the figure and section records: untrusted strings are escaped there, figure
data is written into ``<script type="application/json">`` blocks no string can close),
``reports/sections/`` (one module per section: overview, episode traces, mode switches
with the relabel audit, estimation error, threshold fits, comparison of deployments),
and this module (reading the inputs, the about section, rendering and writing the page).
Size: a fixed number of episodes are drawn in full (``max_traces``, chosen by rule and
listed); everything else is histograms, quantiles and binned curves, whose size does not
grow with the data; the per-episode table is capped at ``max_table_rows`` rows.
"""

from __future__ import annotations

import re
import dataclasses
import hashlib
import json
import os
import time
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Sequence

import pandas as pd

from ingest import atomic
from ingest.deploystudy import DeployStudy, read_study
from ingest.strictjson import jsonable
from ingest.thresholds import ThresholdsFile, read_thresholds
from pipeline.errors import ConfigError, ThresholdsError
from pipeline.version import __version__

from . import tables as T
from .primitives import Figure, FigureNumbers, Section, esc, json_for_script, kv_html
from .sections import (ReportContext, choose_trace_episodes, compare_section, errors_section, fits_section,
                       overview_section, place_section, search_section, switch_section, traces_section)
from .source import Source

PLOTLY_JS = "plotly-cartesian.min.js"
ASSETS = (PLOTLY_JS, "report.js", "report.css")
CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "font-src 'self'; connect-src 'none'; form-action 'none'; base-uri 'none'")
TABLES_LISTED = ("runs", "episodes", "observer", "truth", "modes", "impacts", "truth_impacts", "states",
                 "impacts_reestimated", "relabel", "invocations")
"""The tables the about section says the report used, when the source has them."""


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


def _figure_html(f: Figure) -> str:
    return (f'<figure id="{esc(f.id)}" class="fig"><h4>{esc(f.title)}</h4>'
            f'<div class="plot" data-fig="{esc(f.id)}-data" style="height:{int(f.height)}px">'
            f'<noscript>This figure needs JavaScript.</noscript></div>'
            f'<script type="application/json" id="{esc(f.id)}-data">{json_for_script(f.spec)}</script>'
            f"<figcaption><b>Figure {esc(f.id.split('-')[-1])}.</b> {esc(f.caption)}</figcaption>"
            f"</figure>")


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
        body.extend(_figure_html(b) if isinstance(b, Figure) else b for b in s.blocks)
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


def _read_json(path: str | os.PathLike, what: str) -> tuple[Path, Any]:
    """The parsed JSON file ``path`` (a ``what``, named in the errors)."""
    p = Path(path)
    try:
        return p, json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the {what} ({exc.strerror})") from None
    except ValueError as exc:
        raise ConfigError(f"{p}: not JSON ({exc})") from None


def _read_inputs(compare: Sequence[str | os.PathLike], fit: str | os.PathLike | None
                 ) -> tuple[list[tuple[str, Any]], ThresholdsFile | None, str]:
    """The comparison documents as (file name, document), each checked, and the fitted
    thresholds file, read strictly (``ingest.thresholds``: ThresholdsError naming the file
    and the key), with its label (None, "" without --fit)."""
    cmp_docs: list[tuple[str, Any]] = []
    for path in compare:
        p, doc = _read_json(path, "comparison file")
        try:
            T.deployments_from_json(doc, p.name)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        cmp_docs.append((p.name, doc))
    if fit is None:
        return cmp_docs, None, ""
    try:
        return cmp_docs, read_thresholds(fit), Path(fit).name
    except ThresholdsError as exc:  # a bad input file: a usage error of the command (exit 2)
        raise ConfigError(str(exc)) from None


def _select(source: Source, runs: Sequence[str] | None) -> tuple[list[str] | None, pd.DataFrame, pd.DataFrame]:
    """(selected run ids or None for all, their runs table, their episodes table); each
    of ``runs`` is a run id or a unique prefix of one."""
    runs_df = source.table("runs")
    if runs_df is None:
        raise ConfigError(f"{source.label}: no runs table")
    selected = None
    if runs is not None:
        known = set(runs_df["run_id"])
        sel = []
        for r in runs:
            hits = [k for k in known if k.startswith(r)]
            if len(hits) != 1:
                raise ConfigError(f"--runs {r}: {'no' if not hits else 'more than one'} run id starts with it "
                                  f"({len(known)} runs)")
            sel.append(hits[0])
        selected = sorted(set(sel))
        runs_df = runs_df[runs_df["run_id"].isin(selected)].reset_index(drop=True)
    ep = source.table("episodes", runs=selected)
    if ep is None:
        raise ConfigError(f"{source.label}: no episodes table")
    return selected, runs_df, ep


def _audit(source: Source, runs: list[str] | None) -> tuple[T.RelabelAudit | None, str]:
    """The relabel audit of the runs, or None and why there is none."""
    if not source.has("relabel"):
        return None, "No relabel table: run dpp estimate and dpp relabel to audit the online mode switches."
    rel = source.table("relabel", runs=runs)
    if rel is None or not len(rel):
        return None, "The relabel table is empty."
    try:
        return T.relabel_audit(rel), ""
    except KeyError as exc:
        return None, f"relabel table not understood: {exc}"


def _about_section(ctx: ReportContext, chosen: list, fit_label: str, cmp_docs: list[tuple[str, Any]],
                   studies: Sequence[DeployStudy] = ()) -> Section:
    source = ctx.source
    present = [n for n in TABLES_LISTED if source.has(n)]
    about = Section("about", "About this report")
    about.blocks.append(kv_html([
        ("input", f"{source.kind}: {source.path or source.label}"),
        ("tables used", ", ".join(present)),
        ("runs", f"{len(ctx.runs_df)}" + (" (selected with --runs)" if ctx.runs is not None else "")),
        ("episodes drawn in full", f"{len(chosen)} of {len(ctx.episodes):,} (rules: most spurious switches, most "
                                   "online switches, first of each failure, slowest and median success, then the "
                                   "first)"),
        ("summarised", "all other figures are histograms, quantiles or binned curves over every episode"),
        ("fitted thresholds", fit_label or "–"), ("comparison files", ", ".join(n for n, _ in cmp_docs) or "–"),
        ("deployment searches", ", ".join(st.path for st in studies) or "–"),
        ("made by", f"dpp {__version__} report")]))
    about.blocks.append("<p>Machine-readable numbers: <a href=\"summary.json\">summary.json</a>. The page works "
                        "offline: its scripts and styles are in the assets folder beside it.</p>")
    return about


REPORT_STEPS = 10
"""Steps ``build_report`` reports to ``progress``."""


def build_report(source: Source, out_dir: str | os.PathLike, *, runs: Sequence[str] | None = None,
                 compare: Sequence[str | os.PathLike] = (), fit: str | os.PathLike | None = None,
                 search: Sequence[str | os.PathLike] = (), max_traces: int = 8, max_table_rows: int = 1000, title: str | None = None,
                 progress: Callable[[int], None] | None = None) -> ReportResult:
    """Write the report of ``source`` (see the module docstring); returns what was written.
    ``progress(1)`` is called after each of the ``REPORT_STEPS`` steps (tables read, each of
    the eight figure sections, the page written). ``search``: dpp deploy output folders
    drawn in the deployment-search section."""
    tick = progress or (lambda _n: None)
    t_start = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    if max_traces < 0 or max_table_rows < 1:
        raise ConfigError("max_traces must be >= 0 and max_table_rows >= 1")
    cmp_docs, fit_file, fit_label = _read_inputs(compare, fit)
    studies: list[tuple[str, DeployStudy]] = [(Path(p).name or str(p), read_study(p)) for p in search]
    selected, runs_df, ep = _select(source, runs)
    audit, audit_note = _audit(source, selected)
    ctx = ReportContext(source, selected, runs_df, ep, FigureNumbers(), {"source": source.label, "kind": source.kind},
                        [], audit, audit_note)
    tick(1)
    sections = [overview_section(ctx)]
    tick(1)
    sections.extend(x for x in [place_section(ctx)] if x is not None)  # with a cup only
    tick(1)
    tsec, chosen = traces_section(ctx, max_traces, max_table_rows)
    sections.append(tsec)
    tick(1)
    sections.append(switch_section(ctx))
    tick(1)
    sections.append(errors_section(ctx))
    tick(1)
    sections.append(fits_section(ctx, fit_file, fit_label))
    tick(1)
    sections.append(compare_section(ctx, cmp_docs))
    tick(1)
    sections.extend(x for x in [search_section(ctx, studies)] if x is not None)  # with --search only
    tick(1)
    sections.append(_about_section(ctx, chosen, fit_label, cmp_docs, [st for _, st in studies]))
    index, size = _write(ctx, sections, out, title)
    tick(1)
    return ReportResult(str(index), str(out), size, index.stat().st_size, [s.id for s in sections],
                        ctx.summary["sections"]["missing"], ctx.summary["sections"]["figures"], chosen, len(ep),
                        time.perf_counter() - t_start, ctx.notes)


MADE_ON = re.compile(r"made by dpp [^<]* on \d{4}-\d\d-\d\d \d\d:\d\d:\d\d")
"""The page's line that says when it was made (the one part of it that is not a result)."""


def _same_page(path: Path, page: str) -> bool:
    """Whether the page at ``path`` is ``page`` but for the time it was made."""
    try:
        old = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    return MADE_ON.sub("", old) == MADE_ON.sub("", page)


def _write(ctx: ReportContext, sections: list[Section], out: Path, title: str | None) -> tuple[Path, int]:
    """Write index.html, summary.json and the assets; (the page's path, the folder's size)."""
    notes = ctx.notes
    missing = [s.id for s in sections if not s.available]
    for s in sections:
        if s.note and s.available:
            notes.append(f"{s.title}: {s.note}")
        elif not s.available:
            notes.append(f"{s.title} left out: {s.note}")
    figs = [f.id for s in sections for f in s.figures()]
    manifest = {"sections": [s.id for s in sections], "missing": missing, "figures": figs}
    ttl = title or f"dpp report: {ctx.source.label}"
    sub = (f"{len(ctx.runs_df)} run(s), {len(ctx.episodes):,} episodes — made by dpp {__version__} on "
           f"{time.strftime('%Y-%m-%d %H:%M:%S')}")
    page = _render(ttl, sub, sections, manifest)
    out.mkdir(parents=True, exist_ok=True)
    write_assets(out)
    index = out / "index.html"
    if not _same_page(index, page):  # a re-run that makes the same page writes nothing
        atomic.write_text(index, page)
    ctx.summary["notes"] = notes
    ctx.summary["sections"] = manifest
    atomic.update_text(out / "summary.json", json.dumps(jsonable(ctx.summary), indent=1, allow_nan=False, default=str))
    size = sum(p.stat().st_size for p in [index, out / "summary.json"] + [out / "assets" / a for a in ASSETS])
    return index, size


__all__ = ["REPORT_STEPS", "ReportResult", "build_report", "choose_trace_episodes", "esc", "json_for_script",
           "write_assets"]
