"""The run metadata of a dpp recording: the MCAP metadata record "dpp.run".

``RunMetadata`` is written by the recorder at open and read back by ingest; every value
is a string (MCAP metadata is str -> str) and is checked when the record is built.
``FRAME_ENCODINGS`` are the ways a recording stores its camera frames.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from ingest.recording import channels as ch
from pipeline.errors import RecordingError

FRAME_ENCODINGS = ("raw", "png", "jpeg")
"""How frames are stored: foxglove.RawImage mono8, or PNG / JPEG in foxglove.CompressedImage."""


@dataclasses.dataclass(frozen=True)
class RunMetadata:
    """Description of one recording session, stored as the MCAP metadata record "dpp.run".

    All values are strings (MCAP metadata is str -> str). ``source``: "sim" or "rig".
    ``seed``: the session seed as text. ``config_json``: the rig/simulator configuration
    (JSON text). ``thresholds_json``: the thresholds file applied by the controller
    (its exact text, "" if none); ``thresholds_sha256``: hex sha256 of its UTF-8 bytes,
    filled in when left empty. ``frame_encoding``: "raw", "png" or "jpeg"; the recorder
    fills it in from ``Recorder.open``. ``created_by``: free text (tool and command).
    """

    source: str
    software_version: str = ""
    seed: str = ""
    config_json: str = "{}"
    thresholds_json: str = ""
    thresholds_sha256: str = ""
    frame_encoding: str = ""
    created_by: str = ""
    schema_version: str = ch.SCHEMA_VERSION

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, str):
                raise RecordingError(
                    f"RunMetadata.{f.name}: expected a str, got {type(value).__name__} {value!r}"
                )
        if self.source not in ("sim", "rig"):
            raise RecordingError(f"RunMetadata.source: expected 'sim' or 'rig', got {self.source!r}")
        if self.frame_encoding not in ("",) + FRAME_ENCODINGS:
            raise RecordingError(
                f"RunMetadata.frame_encoding: expected one of {FRAME_ENCODINGS}, got {self.frame_encoding!r}"
            )
        for name in ("config_json", "thresholds_json"):
            text = getattr(self, name)
            if text:
                try:
                    json.loads(text)
                except ValueError as exc:
                    raise RecordingError(f"RunMetadata.{name}: expected JSON text, got invalid JSON ({exc})") from None
        if self.thresholds_json and not self.thresholds_sha256:
            digest = hashlib.sha256(self.thresholds_json.encode("utf-8")).hexdigest()
            object.__setattr__(self, "thresholds_sha256", digest)

    def to_dict(self) -> dict[str, str]:
        """The str -> str mapping stored in the "dpp.run" record."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, str]) -> RunMetadata:
        """Inverse of ``to_dict``; unknown keys (a newer schema version) are ignored."""
        if "source" not in data:
            raise RecordingError(f"dpp.run metadata: expected a 'source' key, got keys {sorted(data)}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})
