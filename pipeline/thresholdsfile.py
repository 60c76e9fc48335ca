"""Thresholds files (JSON, versioned): K1..K4 of the palm/catch/juggle deployment.

Thresholds file::

    {"format": "dpp.thresholds", "version": 1,
     "thresholds": {"k1_jpkg": 1.5, "k2_m": 0.06, "k3_mps": 0.25, "k4_jpkg": 9.0},
     ... optional: "intervals" (object), "evidence" (object), "dataset_sha256" (64 hex
     digits), "dpp_version" (string), "note" (string)}

K1 [J/kg], K2 [m], K3 [m/s], K4 [J/kg] must be finite positive JSON numbers. Unknown or
missing keys, wrong types, duplicate keys, non-standard constants (NaN, Infinity) or
overflowing numbers (1e999) anywhere in the document, and invalid JSON are rejected with a
ThresholdsError naming the key, what was expected and what came (and the file).

``load_thresholds`` parses the text (pipeline/ does no file I/O; ingest.thresholds reads
files). Everything here is pure.
"""

from __future__ import annotations

import hashlib
import math
import os
from typing import Any

from .composition import validate_thresholds
from .errors import ThresholdsError
from .jsondoc import check_header, dump_stable, is_constant, parse_strict, scan_finite, type_name
from .params import Thresholds

FORMAT = "dpp.thresholds"
VERSION = 1
THRESHOLD_KEYS = Thresholds._fields  # ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")
OPTIONAL_KEYS = ("intervals", "evidence", "dataset_sha256", "dpp_version", "note")


def _parse(text: str) -> Thresholds:
    doc = parse_strict(text, ThresholdsError, scan=False)
    if not isinstance(doc, dict):
        raise ThresholdsError(f"top level: expected a JSON object, got {type_name(doc)}")
    allowed = ("format", "version", "thresholds", *OPTIONAL_KEYS)
    for key in doc:
        if key not in allowed:
            raise ThresholdsError(f"key {key!r} is unknown; expected only {', '.join(allowed)}")
    for key in ("format", "version", "thresholds"):
        if key not in doc:
            raise ThresholdsError(f"key {key!r} is missing; expected keys format, version, thresholds")
    check_header(doc, FORMAT, VERSION, ThresholdsError, "thresholds")
    th = doc["thresholds"]
    if not isinstance(th, dict):
        raise ThresholdsError(f"key 'thresholds': expected an object with keys {', '.join(THRESHOLD_KEYS)}, "
                              f"got {type_name(th)}")
    for key in th:
        if key not in THRESHOLD_KEYS:
            raise ThresholdsError(f"key 'thresholds.{key}' is unknown; expected only {', '.join(THRESHOLD_KEYS)}")
    values = {}
    for key in THRESHOLD_KEYS:
        where = f"thresholds.{key}"
        if key not in th:
            raise ThresholdsError(f"key {where!r} is missing; expected a finite positive number")
        v = th[key]
        if is_constant(v):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v.text} "
                                  "(a non-standard JSON constant)")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r} ({type_name(v)})")
        if not math.isfinite(v):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r} "
                                  "(number overflows float64)")
        if not v > 0:
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r}")
        values[key] = float(v)
    for key, typ in (("intervals", dict), ("evidence", dict), ("dpp_version", str), ("note", str),
                     ("dataset_sha256", str)):
        if key in doc and not isinstance(doc[key], typ):
            raise ThresholdsError(f"key {key!r}: expected {'an object' if typ is dict else 'a string'}, "
                                  f"got {doc[key]!r} ({type_name(doc[key])})")
    if "dataset_sha256" in doc:
        s = doc["dataset_sha256"]
        if len(s) != 64 or any(c not in "0123456789abcdef" for c in s):
            raise ThresholdsError(f"key 'dataset_sha256': expected 64 lower-case hex digits, got {s!r}")
    for key in OPTIONAL_KEYS:
        if key in doc:
            scan_finite(doc[key], key, ThresholdsError)
    return Thresholds(**values)


def load_thresholds(text: str) -> tuple[Thresholds, str, str]:
    """Parse and validate a thresholds document -> (Thresholds, format version "1", sha256 hex).

    ``text`` is the JSON text itself (pipeline/ does no file I/O: read a file with
    ``ingest.thresholds.read_thresholds``, which names the file in its errors). The sha256
    is of the UTF-8 bytes of the text (for a file read as UTF-8: its exact bytes)."""
    if isinstance(text, os.PathLike):
        raise ThresholdsError(f"load_thresholds: got a path ({os.fspath(text)}); pipeline/ does no file I/O: "
                              "read the file with ingest.thresholds.read_thresholds")
    if not isinstance(text, str):
        raise ThresholdsError(f"load_thresholds: expected JSON text (str), got {type(text).__name__}")
    return _parse(text), str(VERSION), hashlib.sha256(text.encode("utf-8")).hexdigest()


def dump_thresholds(th: Thresholds, extra: dict[str, Any] | None = None) -> str:
    """Thresholds document text (sorted keys, 2-space indent, trailing newline: stable output).

    ``extra`` holds optional keys (intervals, evidence, dataset_sha256, dpp_version, note);
    the result is validated by parsing it back, so only loadable documents are written."""
    validate_thresholds(th)
    extra = dict(extra or {})
    for key in extra:
        if key not in OPTIONAL_KEYS:
            raise ThresholdsError(f"dump_thresholds: key {key!r} is unknown; allowed extra keys: "
                                  f"{', '.join(OPTIONAL_KEYS)}")
    doc = {"format": FORMAT, "version": VERSION,
           "thresholds": {k: float(v) for k, v in th._asdict().items()}, **extra}
    text = dump_stable(doc, ThresholdsError, "dump_thresholds: extra")
    _parse(text)
    return text
