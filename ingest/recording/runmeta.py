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


_DEPLOYMENT_FIELDS = ("deployment_json", "deployment_sha256", "behaviour_names")


@dataclasses.dataclass(frozen=True)
class RunMetadata:
    """Description of one recording session, stored as the MCAP metadata record "dpp.run".

    All values are strings (MCAP metadata is str -> str). ``source``: "sim" or "rig".
    ``seed``: the session seed as text. ``config_json``: the rig/simulator configuration
    (JSON text). ``thresholds_json``: the thresholds file applied by the controller
    (its exact text, "" if none); ``thresholds_sha256``: hex sha256 of its UTF-8 bytes,
    filled in when left empty. ``frame_encoding``: "raw", "png" or "jpeg"; the recorder
    fills it in from ``Recorder.open``. ``created_by``: free text (tool and command).
    ``deployment_json``: the deployment file of N behaviours the controller ran (its exact
    text; "" when it ran the palm/catch/juggle of the thresholds file), with its
    ``deployment_sha256`` (filled in) and ``behaviour_names`` (a JSON list: the behaviours
    in the backchained priority order, then "hold": what the ``mode`` of the
    /controller/behaviour samples indexes). The three are left out of the record when
    there is no deployment, so such recordings are as before.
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
    deployment_json: str = ""
    deployment_sha256: str = ""
    behaviour_names: str = ""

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
        for name in ("config_json", "thresholds_json", "deployment_json", "behaviour_names"):
            text = getattr(self, name)
            if text:
                try:
                    json.loads(text)
                except ValueError as exc:
                    raise RecordingError(f"RunMetadata.{name}: expected JSON text, got invalid JSON ({exc})") from None
        for text, sha in (("thresholds_json", "thresholds_sha256"), ("deployment_json", "deployment_sha256")):
            if getattr(self, text) and not getattr(self, sha):
                digest = hashlib.sha256(getattr(self, text).encode("utf-8")).hexdigest()
                object.__setattr__(self, sha, digest)
        if self.behaviour_names:
            names = json.loads(self.behaviour_names)
            if not (isinstance(names, list) and len(names) >= 2 and all(isinstance(n, str) for n in names)
                    and names[-1] == "hold"):
                raise RecordingError("RunMetadata.behaviour_names: expected a JSON list of behaviour names "
                                     f"ending with \"hold\", got {self.behaviour_names[:200]!r}")
        if bool(self.deployment_json) != bool(self.behaviour_names):
            raise RecordingError("RunMetadata: deployment_json and behaviour_names go together; got "
                                 f"{'only deployment_json' if self.deployment_json else 'only behaviour_names'}")

    def to_dict(self) -> dict[str, str]:
        """The str -> str mapping stored in the "dpp.run" record (without the deployment
        fields when there is no deployment)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in _DEPLOYMENT_FIELDS or self.deployment_json}

    @classmethod
    def from_dict(cls, data: dict[str, str]) -> RunMetadata:
        """Inverse of ``to_dict``; unknown keys (a newer schema version) are ignored."""
        if "source" not in data:
            raise RecordingError(f"dpp.run metadata: expected a 'source' key, got keys {sorted(data)}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})
