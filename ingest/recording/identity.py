"""A recording's identity: its file's SHA-256 and the run_id the dataset gives it (defined once).

- ``file_sha256(path)``: hex SHA-256 of a file's bytes (what ``runs.sha256`` and the manifest
  hold; ``ingest.recording.scan.McapScan`` computes the same hash during its pass).
- ``run_id(file_sha256, map_sha256=None)``: a dpp recording's run_id is the first
  ``RUN_ID_HEX`` hex digits of its file's SHA-256; a ROS 2 bag read with a topic map
  (``dpp ingest --map``) gets the first ``RUN_ID_HEX`` hex digits of
  SHA-256(``"<file sha256>:<map sha256>"``), so the same bag under another map is another run.
"""

from __future__ import annotations

import hashlib

RUN_ID_HEX = 16
"""Hex digits of a run_id."""

_BLOCK = 1 << 22  # 4 MiB reads


def file_sha256(path: str) -> str:
    """Hex SHA-256 of the bytes of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(_BLOCK)
            if not b:
                return h.hexdigest()
            h.update(b)


def run_id(file_sha256: str, map_sha256: str | None = None) -> str:
    """The run_id of the recording whose file hashes to ``file_sha256`` (hex); with
    ``map_sha256``, of a ROS 2 bag file ingested with the topic map of that hash."""
    if map_sha256 is None:
        return file_sha256[:RUN_ID_HEX]
    return hashlib.sha256(f"{file_sha256}:{map_sha256}".encode()).hexdigest()[:RUN_ID_HEX]


__all__ = ["RUN_ID_HEX", "file_sha256", "run_id"]
