"""Reading dpp MCAP recordings: a summary (``read_info``), decoded messages
(``iter_decoded``) and one batch topic's samples as columns (``batch_columns``).

``read_info`` reads the file once with the scanner ``dpp ingest`` uses (ingest.recording.scan),
verifying every CRC and record; a file cut off by a crash or damaged is described up to
its last good chunk, with what was lost (``RecordingInfo.damaged``, ``truncated``,
``lost``); it never raises for a damaged file, only for one that is not MCAP.

The records ``read_info`` returns, and their text and JSON forms, are in
ingest.recording.info (re-exported here).

``iter_decoded`` yields ``DecodedMessage(topic, log_time_ns, scalars, data)``:

- dpp messages (``dpp.*``), decoded with ingest.recording.wire: ``scalars`` is the dict of
  non-repeated fields and ``data`` the dict of columns (numpy arrays, one entry per
  sample; ``var_diag`` reshaped to (n, 6)); events have only scalars (``data == {}``);
- Foxglove messages: ``scalars`` is None and ``data`` the generated protobuf message;
- a channel with any other schema: ``scalars`` is None and ``data`` the raw bytes.

Times are integer nanoseconds of log time; other units are in the field names.
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Schema

from ingest.recording.foxglove import FOXGLOVE_CLASSES
from ingest.recording.info import ChannelInfo, EpisodeInfo, Problem, RecordingInfo, format_info, info_dict
from ingest.recording.mcaprecords import ends_with_magic
from ingest.recording.payload import DecodedMessage, check_schema, decode_payload
from ingest.recording.readinfo import read_info
from pipeline.errors import RecordingError

_TRUNCATED = (EndOfFile, McapError, EOFError)


def _summary(reader, f):
    """The summary of a finished file, or None (no footer, or a footer without summary)."""
    if not ends_with_magic(f, os.fstat(f.fileno()).st_size):
        return None
    f.seek(0)
    try:
        return reader.get_summary()
    except _TRUNCATED:
        return None


def iter_decoded(
    path: str | os.PathLike,
    topics: list[str] | tuple[str, ...] | str | None = None,
    *,
    log_time_order: bool = True,
    salvage: bool = False,
    validate_crcs: bool = True,
) -> Iterator[DecodedMessage]:
    """Yield the decoded messages of a recording (see the module docstring for the shape).

    ``topics``: only these topics (None: all). ``log_time_order``: True yields in log
    time order via the MCAP indexes; False yields in file order with the streaming
    reader (faster, constant memory: use it for bulk ingest). ``salvage``: read a file
    whose writer never finished (no footer) in file order up to its last complete
    record instead of raising. ``validate_crcs``: check chunk (and data-section) CRCs.
    Raises RecordingError for damaged files, unexpected schemas or malformed messages.
    """
    path = os.fspath(path)
    if isinstance(topics, str):
        topics = [topics]
    wanted = None if topics is None else set(topics)
    checked: dict[int, str] = {}

    def convert(schema: Schema | None, channel: Channel, message: Message) -> DecodedMessage:
        schema_name = checked.get(channel.id)
        if schema_name is None:
            schema_name = schema.name if schema is not None else ""
            check_schema(path, channel.topic, schema_name)
            checked[channel.id] = schema_name
        scalars, data = decode_payload(path, channel.topic, schema_name, message.data)
        return DecodedMessage(channel.topic, message.log_time, scalars, data)

    with open(path, "rb") as f:
        if log_time_order:
            try:
                reader = make_reader(f, validate_crcs=validate_crcs)
            except McapError as exc:
                raise RecordingError(f"{path}: not an MCAP file ({exc})") from None
            summary = _summary(reader, f)
            if summary is not None and summary.chunk_indexes:
                try:
                    for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                        yield convert(schema, channel, message)
                except McapError as exc:
                    raise RecordingError(f"{path}: damaged recording ({type(exc).__name__}: {exc})") from None
                return
            if summary is None and not salvage:
                raise RecordingError(
                    f"{path}: the recording has no footer/summary (its writer did not finish); "
                    "pass salvage=True to read it up to its last complete chunk"
                )
            f.seek(0)
        stream = NonSeekingReader(f, validate_crcs=validate_crcs)
        try:
            for schema, channel, message in stream.iter_messages(topics=wanted, log_time_order=False):
                yield convert(schema, channel, message)
        except EndOfFile:
            if not salvage:
                raise RecordingError(
                    f"{path}: the recording ends without a footer (its writer did not finish); "
                    "pass salvage=True to read it up to its last complete chunk"
                ) from None
        except McapError as exc:
            raise RecordingError(f"{path}: damaged recording ({type(exc).__name__}: {exc})") from None


def batch_columns(path: str | os.PathLike, topic: str) -> dict[str, np.ndarray]:
    """Every sample of one batch topic of a recording, in log-time order, as columns: the
    episode of each sample (``episode``) and the topic's sample columns at the precision of
    the recording (the dataset stores some as float32, ``ingest.tables.FLOAT32_COLUMNS``;
    the control inputs read here replay the controller bit for bit). Raises RecordingError
    when the topic is not a batch of samples or is absent."""
    parts: dict[str, list[np.ndarray]] = {}
    where = f"{os.fspath(path)} {topic}"
    for m in iter_decoded(path, [topic]):
        if not isinstance(m.data, dict) or "t_ns" not in m.data:
            raise RecordingError(f"{where}: expected a batch of samples with t_ns, got {type(m.data).__name__}")
        if "episode" not in (m.scalars or {}):
            raise RecordingError(f"{where}: expected an episode field in every batch, got {sorted(m.scalars or {})}")
        if parts and set(m.data) != set(parts) - {"episode"}:
            raise RecordingError(f"{where}: expected the columns {sorted(set(parts) - {'episode'})} in every batch, "
                                 f"got {sorted(m.data)} at log time {m.log_time_ns} ns")
        n = m.data["t_ns"].size
        parts.setdefault("episode", []).append(np.full(n, m.scalars["episode"], np.int64))
        for name, col in m.data.items():
            parts.setdefault(name, []).append(col)
    if not parts:
        raise RecordingError(f"{os.fspath(path)}: expected samples on {topic}, found none")
    return {name: np.concatenate(cols) for name, cols in parts.items()}


__all__ = [
    "ChannelInfo",
    "DecodedMessage",
    "EpisodeInfo",
    "FOXGLOVE_CLASSES",
    "Problem",
    "RecordingInfo",
    "batch_columns",
    "format_info",
    "info_dict",
    "iter_decoded",
    "read_info",
]
