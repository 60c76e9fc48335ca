"""Deployment files: read one, parse it with pipeline.deployment.

``read_deployment(path)`` reads the file's bytes (UTF-8), parses and validates them with
``pipeline.deployment.load_deployment`` and returns a ``DeploymentFile``: the text, the
parsed DeploymentSpec and the sha256 of the bytes. Every error is a DeploymentError whose
message starts with the file name.
"""

from __future__ import annotations

import dataclasses
import os

from pipeline.deployment import DeploymentSpec, load_deployment
from pipeline.errors import DeploymentError

from ingest.thresholds import named, read_utf8


@dataclasses.dataclass(frozen=True)
class DeploymentFile:
    """One parsed deployment document: ``path`` ("" for text not read from a file), ``text``
    (exactly as read), ``spec`` and ``sha256`` of the UTF-8 bytes of the text."""

    path: str
    text: str
    spec: DeploymentSpec
    sha256: str

    @classmethod
    def from_text(cls, text: str, path: str = "") -> "DeploymentFile":
        """Parse deployment text (errors name ``path`` when given)."""
        with named(path, DeploymentError):
            spec, sha = load_deployment(text)
        return cls(path, text, spec, sha)


def read_deployment(path: str | os.PathLike) -> DeploymentFile:
    """Read and parse the deployment file at ``path``; DeploymentError naming the file when
    it cannot be read, is not UTF-8 or is not a valid deployment document."""
    name, text = read_utf8(path, DeploymentError, "deployment file")
    return DeploymentFile.from_text(text, name)


__all__ = ["DeploymentFile", "read_deployment"]
