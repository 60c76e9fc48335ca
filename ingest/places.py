"""Where things of a dataset are: an input's key, its recording's place, a run's own files.

An input is named in the manifest by its *key* (``entry_key``: its path relative to the
dataset folder, ``rel_path``, when there is one, else its absolute ``path``), so that a
dataset moved together with its recordings still knows them; ``locate`` finds an entry's
recording (relative path first, then the absolute path as ingested). A table file is a
run's own (``<table>/<run_id>.parquet``, ``own_file``) or a compacted file holding many
runs (``c-*.parquet``, ``compacted_name``, written only by ingest.compact).
"""

from __future__ import annotations

import os
from typing import Any


def relative_path(path: str, root: str) -> str | None:
    """``path`` relative to the dataset folder ``root`` ('/'-separated, both resolved through
    symbolic links), or None when no relative path exists: another drive, or the two share
    no folder but the filesystem root (a relative path through the root would break as soon
    as either moves, so the absolute path is kept)."""
    a, r = os.path.realpath(path), os.path.realpath(root)
    try:
        common = os.path.commonpath([a, r])
        rel = os.path.relpath(a, r)
    except ValueError:  # different drives (Windows)
        return None
    if os.path.dirname(common) == common:  # only the filesystem root in common
        return None
    return rel.replace(os.sep, "/")


def entry_key(e: dict) -> str:
    """The name of an entry's input in the state: its ``rel_path``, else its ``path``."""
    return e.get("rel_path") or e["path"]


def input_key(path: str, root: str) -> str:
    """The key an input at ``path`` (absolute) has in the dataset at ``root``."""
    return relative_path(path, root) or path


def key_location(e: dict, root: str) -> str:
    """The file an entry's key names in the dataset at ``root`` (its current place)."""
    rel = e.get("rel_path")
    if rel:
        return os.path.normpath(os.path.join(os.path.realpath(root), *rel.split("/")))
    return e["path"]


def _holds(path: str, size: Any) -> bool:
    try:
        return os.path.getsize(path) == size
    except OSError:
        return False


def locate(e: dict, root: str) -> tuple[str | None, list[str]]:
    """(the recording of entry ``e`` of the dataset at ``root``, or None; the places looked
    at). The relative path is tried first (the dataset and its recordings moved together),
    then the absolute path as ingested (the dataset moved alone); a place holds the
    recording when a file of the ingested size is there."""
    tried = []
    for p in (key_location(e, root), e["path"]):
        if p in tried:
            continue
        tried.append(p)
        if _holds(p, e.get("size_bytes")):
            return p, tried
    return None, tried


def at_key(e: dict, root: str) -> bool:
    """Whether the recording of ``e`` is where its key says (the key is not stale)."""
    return _holds(key_location(e, root), e.get("size_bytes"))


def compacted_name(rel: str) -> bool:
    """Whether the dataset file ``rel`` (``<table>/<name>.parquet``) is a compacted file
    (``c-*.parquet``, rows of many runs, written only by ``ingest.compact``) rather than the
    file of one run (``<run_id>.parquet``)."""
    return rel.rsplit("/", 1)[-1].startswith("c-")


def own_file(rel: str, run_id: str) -> bool:
    """Whether ``rel`` is the per-run file of ``run_id`` (the only kind ingest may remove)."""
    return rel.rsplit("/", 1)[-1] == f"{run_id}.parquet"


__all__ = ["at_key", "compacted_name", "entry_key", "input_key", "key_location", "locate", "own_file",
           "relative_path"]
