"""One message payload of a dpp recording, decoded (for the reader and ``read_info``).

dpp messages (``dpp.*``) are decoded with ingest.recording.wire into their scalars and
columns, Foxglove messages into their generated protobuf class, anything else is left
as bytes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.foxglove import FOXGLOVE_CLASSES
from pipeline.errors import RecordingError


class DecodedMessage(NamedTuple):
    """One message of a recording: dpp messages as (scalars, columns), Foxglove messages
    as (None, protobuf message), anything else as (None, bytes)."""

    topic: str
    log_time_ns: int
    scalars: dict[str, Any] | None
    data: Any  # dict of columns (dpp), protobuf message (Foxglove) or bytes


def decode_payload(path: str, topic: str, schema_name: str, data: bytes) -> tuple[dict | None, Any]:
    """(scalars, data) of one message of ``topic`` in the recording ``path`` (see
    ``DecodedMessage``); every column of a batch is checked to hold one value a sample
    (six for ``var_diag``, reshaped to (n, 6)). RecordingError names file, topic, field."""
    if schema_name.startswith("dpp."):
        try:
            scalars, cols = wire.decode_batch(schema_name, data)
        except RecordingError as exc:
            raise RecordingError(f"{path} {topic}: {exc}") from None
        if not cols:
            return scalars, {}
        n = cols["t_ns"].size
        for name, arr in cols.items():
            want = 6 * n if name == "var_diag" else n
            if arr.size != want:
                raise RecordingError(
                    f"{path} {topic} {schema_name}.{name}: expected {want} values "
                    f"({'6 per sample, ' if name == 'var_diag' else ''}{n} samples in t_ns), got {arr.size}"
                )
        if "var_diag" in cols:
            cols["var_diag"] = cols["var_diag"].reshape(n, 6)
        return scalars, cols
    cls = FOXGLOVE_CLASSES.get(schema_name)
    if cls is None:
        return None, data
    try:
        return None, cls.FromString(data)
    except Exception as exc:  # protobuf's DecodeError
        raise RecordingError(f"{path} {topic}: cannot parse a {schema_name} message ({exc})") from None


def check_schema(path: str, topic: str, schema_name: str) -> None:
    """Refuse a contract topic whose channel has a schema the contract does not allow."""
    if topic in ch.CHANNELS and schema_name not in ch.allowed_schemas(topic):
        raise RecordingError(
            f"{path} {topic}: expected schema {' or '.join(ch.allowed_schemas(topic))}, got {schema_name!r}"
        )


_BATCH_SCHEMAS = frozenset(spec.schema_name for spec in ch.CHANNELS.values() if spec.kind == ch.KIND_BATCH)


def sample_count(schema_name: str, data: bytes, path: str, topic: str) -> int:
    """Samples in one message: the t_ns column of every dpp batch schema, else 1."""
    if schema_name in _BATCH_SCHEMAS:
        return int(decode_payload(path, topic, schema_name, data)[1]["t_ns"].size)
    return 1
