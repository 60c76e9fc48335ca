"""Strict parsing of dpp's versioned JSON documents (thresholds, deployments).

``parse_strict(text, error)`` accepts RFC 8259 JSON only: duplicate keys, the
non-standard constants NaN / Infinity / -Infinity and numbers that overflow float64
(1e999) anywhere in the document are refused with ``error`` (a DppError subclass) naming
the key (``scan_finite``); so is invalid JSON (line and column). ``type_name`` names a value's JSON type in
messages; ``key_problem`` finds an object's first unknown or missing key. Pure computation, no file I/O.
"""

from __future__ import annotations

import json
import math
from typing import Any


class _Constant:
    """Marker for a non-standard JSON constant (NaN, Infinity, -Infinity)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def type_name(v: Any) -> str:
    """The JSON type of a parsed value (object, array, string, boolean, null, number)."""
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null",
            int: "number", float: "number"}.get(type(v), type(v).__name__)


def scan_finite(value: Any, where: str, error: type[Exception]) -> None:
    """Reject non-finite numbers and non-standard constants anywhere in ``value`` (the
    document's key ``where``, "" for the top level) with ``error`` naming the key."""
    if isinstance(value, _Constant):
        raise error(f"key {where!r}: expected a finite number, got {value.text} (a non-standard JSON constant)")
    if isinstance(value, float) and not math.isfinite(value):
        raise error(f"key {where!r}: expected a finite number, got {value!r} (number overflows float64)")
    if isinstance(value, dict):
        for k, v in value.items():
            scan_finite(v, f"{where}.{k}" if where else k, error)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            scan_finite(v, f"{where}[{i}]", error)


def parse_strict(text: str, error: type[Exception], scan: bool = True) -> Any:
    """The parsed document of JSON ``text``; ``error`` for invalid JSON and duplicate keys,
    and (``scan``) for any non-finite number or non-standard constant. Without ``scan``
    the constants stay in the document as markers (``is_constant``) for a parser that
    checks its fields itself and names them more precisely (call ``scan_finite`` after)."""
    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise error(f"key {k!r} appears twice in one JSON object; expected unique keys")
            out[k] = v
        return out

    try:
        doc = json.loads(text, object_pairs_hook=pairs, parse_constant=_Constant)
    except json.JSONDecodeError as exc:
        raise error(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno} (char {exc.pos})") from None
    if scan:
        scan_finite(doc, "", error)
    return doc


def is_constant(v: Any) -> bool:
    """True for the marker of a non-standard constant (NaN, Infinity) left by
    ``parse_strict(..., scan=False)``; its text is ``v.text``."""
    return isinstance(v, _Constant)


def key_problem(d: dict, required: tuple[str, ...], allowed: tuple[str, ...]) -> tuple[str, str] | None:
    """The first problem with the keys of the object ``d``: ("unknown", key) for a key not in
    ``allowed``, else ("missing", key) for a key of ``required`` that ``d`` lacks, else None
    (each document words its own message)."""
    for key in d:
        if key not in allowed:
            return "unknown", key
    for key in required:
        if key not in d:
            return "missing", key
    return None


def check_header(doc: dict, fmt: str, version: int, error: type[Exception], what: str) -> None:
    """``error`` unless doc["format"] is ``fmt`` and doc["version"] is the integer ``version``
    (``what``: the document kind in the message, e.g. "thresholds")."""
    if not isinstance(doc["format"], str) or doc["format"] != fmt:
        raise error(f"key 'format': expected {fmt!r}, got {doc['format']!r}")
    ver = doc["version"]
    if isinstance(ver, bool) or not isinstance(ver, int) or ver != version:
        raise error(f"key 'version': expected {version} (integer), got {ver!r}; this dpp reads "
                    f"{what} format version {version} only")


def dump_stable(doc: dict, error: type[Exception], what: str) -> str:
    """Stable document text: sorted keys, 2-space indent, UTF-8 characters, trailing
    newline; ``error`` (naming ``what``, e.g. "dump_thresholds") when a value is not plain
    finite JSON."""
    try:
        return json.dumps(doc, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise error(f"{what}: values are not plain finite JSON: {exc}") from None
