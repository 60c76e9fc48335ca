"""The report's HTML primitives and page model: escaping, number formatting, tables,
key-value lists, figure and section records. Everything a section writes into the page
goes through these, so the escaping rules are spelled once:

* untrusted strings (file names, run metadata, topic names, labels) are HTML-escaped by
  ``esc`` where they are written;
* figure data sits in ``<script type="application/json">`` blocks written by
  ``json_for_script``, whose ``<``, ``>`` and ``&`` are JSON ``\\u`` escapes, so no string
  can close the block.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from ingest.strictjson import jsonable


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


def rate_with_interval(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its columns success_rate, interval_lo, interval_hi written as one text
    column "rate [lo, hi]" (percentages) in place of success_rate, the bounds dropped."""
    out = df.copy()
    out["success_rate"] = [f"{pct(r)} [{pct(a)}, {pct(b)}]" for r, a, b in
                           zip(df["success_rate"], df["interval_lo"], df["interval_hi"])]
    return out.drop(columns=["interval_lo", "interval_hi"])


RATE_HEADER = {"success_rate": "success rate [95 %]"}
"""The header of the column ``rate_with_interval`` writes."""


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


def note_html(text: str) -> str:
    """A note paragraph (the text escaped)."""
    return f'<p class="note">{esc(text)}</p>'


def pre_html(text: str, limit: int = 6000) -> str:
    """Preformatted text, cut after ``limit`` characters (saying how many more there were)."""
    t = text if len(text) <= limit else text[:limit] + f"\n… ({len(text) - limit:,} more characters)"
    return f"<pre>{esc(t)}</pre>"


def pretty_json(text: Any) -> str:
    """JSON text indented with sorted keys; anything that is not JSON as it is."""
    try:
        return json.dumps(json.loads(str(text)), indent=1, sort_keys=True)
    except (ValueError, TypeError):
        return str(text)


def flatten(d: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """A nested JSON value as (dotted key, value) rows; lists of scalars stay one row."""
    out: list[tuple[str, Any]] = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.extend(flatten(v, f"{prefix}{k}."))
        return [(k.rstrip("."), v) for k, v in out]
    if isinstance(d, list) and all(not isinstance(v, (dict, list)) for v in d):
        return [(prefix, "[" + ", ".join(fmt(v, 4) if isinstance(v, float) else str(v) for v in d) + "]")]
    if isinstance(d, list):
        for i, v in enumerate(d):
            out.extend(flatten(v, f"{prefix}{i}."))
        return out
    return [(prefix, d)]


def decimate(t: np.ndarray, *ys: np.ndarray, max_points: int = 2500):
    """(t, *ys) thinned to at most about ``max_points`` samples (every k-th)."""
    n = len(t)
    if n <= max_points:
        return (t,) + ys
    step = int(math.ceil(n / max_points))
    return (t[::step],) + tuple(y[::step] for y in ys)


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


class FigureNumbers:
    """Numbers the figures across sections: each call makes the next ``Figure``."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, title: str, spec: dict[str, Any], caption: str, height: int = 380) -> Figure:
        self.n += 1
        return Figure(f"fig-{self.n}", title, spec, caption, height)


__all__ = ["Figure", "FigureNumbers", "RATE_HEADER", "Section", "decimate", "esc", "flatten", "fmt", "json_for_script",
           "kv_html", "note_html", "pct", "pre_html", "pretty_json", "rate_with_interval", "table_html"]
