"""Thresholds files: read one once per command, parse it with pipeline.controller.

``read_thresholds(path)`` reads the file's bytes (UTF-8), parses and validates them with
``pipeline.controller.load_thresholds`` and returns a ``ThresholdsFile``: the text (stored
verbatim in recordings), the parsed Thresholds (what the controller and the simulator
run), the format version and the sha256 of the bytes. Every error is a ThresholdsError
whose message starts with the file name.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from typing import Iterator

from pipeline.controller import load_thresholds
from pipeline.errors import ThresholdsError
from pipeline.params import Thresholds


@dataclasses.dataclass(frozen=True)
class ThresholdsFile:
    """One parsed thresholds document: ``path`` ("" for text not read from a file),
    ``text`` (exactly as read), ``thresholds`` K1..K4, format ``version``, ``sha256`` of the
    UTF-8 bytes of the text."""

    path: str
    text: str
    thresholds: Thresholds
    version: str
    sha256: str

    @classmethod
    def from_text(cls, text: str, path: str = "") -> "ThresholdsFile":
        """Parse thresholds text (errors name ``path`` when given)."""
        with named(path, ThresholdsError):
            th, version, sha = load_thresholds(text)
        return cls(path, text, th, version, sha)


@contextlib.contextmanager
def named(path: str, error: type[Exception]) -> Iterator[None]:
    """Re-raise an ``error`` from the block with its message prefixed by ``path`` (when given)."""
    try:
        yield
    except error as exc:
        if not path:
            raise
        raise error(f"{path}: {exc}") from None


def read_utf8(path: str | os.PathLike, error: type[Exception], what: str) -> tuple[str, str]:
    """(file name, text) of the UTF-8 file at ``path``; ``error`` naming the file when it
    cannot be read or is not UTF-8 (``what``: e.g. "thresholds file")."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise error(f"{name}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        return name, data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{name}: not UTF-8 text at byte {exc.start}") from None


def read_thresholds(path: str | os.PathLike) -> ThresholdsFile:
    """Read and parse the thresholds file at ``path``; ThresholdsError naming the file when
    it cannot be read, is not UTF-8 or is not a valid thresholds document."""
    name, text = read_utf8(path, ThresholdsError, "thresholds file")
    return ThresholdsFile.from_text(text, name)


__all__ = ["ThresholdsFile", "named", "read_thresholds", "read_utf8"]
