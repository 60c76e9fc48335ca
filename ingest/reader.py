"""Reading dpp MCAP recordings: a summary (``read_info``) and decoded messages (``iter_decoded``).

``read_info`` uses the MCAP summary (statistics, channel and metadata indexes) and the
"dpp.counts" record when the file is complete; a file whose writer never finished (a
crash) has no footer, and is then scanned from the start up to its last complete
record, which is how its content is salvaged (``RecordingInfo.complete`` is False).

``iter_decoded`` yields ``DecodedMessage(topic, log_time_ns, scalars, data)``:

- dpp messages (``dpp.*``), decoded with ingest.wire: ``scalars`` is the dict of
  non-repeated fields and ``data`` the dict of columns (numpy arrays, one entry per
  sample; ``var_diag`` reshaped to (n, 6)); events have only scalars (``data == {}``);
- Foxglove messages: ``scalars`` is None and ``data`` the generated protobuf message;
- a channel with any other schema: ``scalars`` is None and ``data`` the raw bytes.

Times are integer nanoseconds of log time; other units are in the field names.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Iterator, NamedTuple

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ingest import channels as ch
from ingest import wire
from pipeline.errors import RecordingError

FOXGLOVE_CLASSES = {
    ch.RAW_IMAGE: RawImage,
    ch.COMPRESSED_IMAGE: CompressedImage,
    ch.CAMERA_CALIBRATION: CameraCalibration,
    ch.FRAME_TRANSFORM: FrameTransform,
}
_TRUNCATED = (EndOfFile, McapError, EOFError)
_MAGIC = b"\x89MCAP0\r\n"


def _ends_with_magic(f) -> bool:
    """True if the stream ends with the MCAP magic, i.e. its writer finished (footer)."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size < 2 * len(_MAGIC):
        return False
    f.seek(size - len(_MAGIC))
    tail = f.read(len(_MAGIC))
    f.seek(0)
    return tail == _MAGIC


def _summary(reader, f):
    """The summary of a finished file, or None (no footer, or a footer without summary)."""
    if not _ends_with_magic(f):
        return None
    try:
        return reader.get_summary()
    except _TRUNCATED:
        return None


class ChannelInfo(NamedTuple):
    topic: str
    schema_name: str
    message_count: int
    sample_count: int  # rows: samples for batch channels, messages otherwise


class EpisodeInfo(NamedTuple):
    episode: int
    start_t_ns: int | None  # ns, None if the start marker is missing
    end_t_ns: int | None  # ns, None if the episode never ended (or the file was cut)
    outcome: str | None  # "none", "success", "dropped", "out_of_reach", "timeout"; None without end
    time_to_rest_s: float  # s, NaN if none


@dataclasses.dataclass
class RecordingInfo:
    """What a recording holds. Times in ns of log time, ``duration_s`` in s, sizes in bytes.

    ``complete``: the file has its footer and summary (False: salvaged by scanning, its
    content ends at the last complete chunk). ``metadata``: MCAP metadata records,
    name -> {key: value} ("dpp.run", "dpp.counts", ...).
    """

    path: str
    size_bytes: int
    complete: bool
    channels: list[ChannelInfo]
    schemas: list[str]
    start_time_ns: int | None
    end_time_ns: int | None
    duration_s: float
    metadata: dict[str, dict[str, str]]
    episodes: list[EpisodeInfo]

    @property
    def message_count(self) -> int:
        return sum(c.message_count for c in self.channels)

    def channel(self, topic: str) -> ChannelInfo | None:
        """The entry of ``topic``, or None if the file has no such channel."""
        for c in self.channels:
            if c.topic == topic:
                return c
        return None


class DecodedMessage(NamedTuple):
    topic: str
    log_time_ns: int
    scalars: dict[str, Any] | None
    data: Any  # dict of columns (dpp), protobuf message (Foxglove) or bytes


# ---------------------------------------------------------------------------------------
# decoding


def _decode(path: str, topic: str, schema_name: str, data: bytes) -> tuple[dict | None, Any]:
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


def _check_schema(path: str, topic: str, schema_name: str) -> None:
    if topic in ch.CHANNELS and schema_name not in ch.allowed_schemas(topic):
        raise RecordingError(
            f"{path} {topic}: expected schema {' or '.join(ch.allowed_schemas(topic))}, got {schema_name!r}"
        )


def _sample_count(schema_name: str, data: bytes, path: str, topic: str) -> int:
    if schema_name in (ch.BALL_STATE_BATCH, ch.MODE_BATCH, ch.BLOB_BATCH, ch.JOINT_BATCH):
        return int(_decode(path, topic, schema_name, data)[1]["t_ns"].size)
    return 1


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
            _check_schema(path, channel.topic, schema_name)
            checked[channel.id] = schema_name
        scalars, data = _decode(path, channel.topic, schema_name, message.data)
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


# ---------------------------------------------------------------------------------------
# info


def _episodes(markers: list[dict[str, Any]]) -> list[EpisodeInfo]:
    table: dict[int, dict[str, Any]] = {}
    for m in markers:
        e = table.setdefault(m["episode"], {"start": None, "end": None, "outcome": None, "ttr": math.nan})
        if m["kind"] == ch.EPISODE_MARKER_START:
            e["start"] = m["t_ns"]
        elif m["kind"] == ch.EPISODE_MARKER_END:
            e["end"] = m["t_ns"]
            o = m["outcome"]
            e["outcome"] = ch.OUTCOME_NAMES[o] if o < len(ch.OUTCOME_NAMES) else f"unknown({o})"
            e["ttr"] = m["time_to_rest_s"]
    return [EpisodeInfo(k, v["start"], v["end"], v["outcome"], v["ttr"]) for k, v in sorted(table.items())]


def _counts_from_metadata(metadata: dict[str, dict[str, str]], path: str) -> dict[str, int] | None:
    counts = metadata.get(ch.METADATA_COUNTS)
    if counts is None:
        return None
    try:
        return {k: int(v) for k, v in counts.items()}
    except ValueError:
        raise RecordingError(f"{path}: metadata {ch.METADATA_COUNTS} holds a non-integer count: {counts}") from None


def _info_from_summary(path: str, f, summary) -> RecordingInfo:
    reader = make_reader(f)
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    samples = _counts_from_metadata(metadata, path)
    stats = summary.statistics
    msg_counts = dict(stats.channel_message_counts) if stats is not None else {}
    chans = []
    for cid, channel in sorted(summary.channels.items()):
        schema = summary.schemas.get(channel.schema_id)
        schema_name = schema.name if schema is not None else ""
        _check_schema(path, channel.topic, schema_name)
        n_msg = int(msg_counts.get(cid, 0))
        chans.append([channel.topic, schema_name, n_msg, None])
    if samples is None:  # not written by the dpp recorder: count by decoding
        counted: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            name = schema.name if schema is not None else ""
            counted[channel.topic] = counted.get(channel.topic, 0) + _sample_count(name, message.data, path, channel.topic)
        samples = counted
    for c in chans:
        c[3] = samples.get(c[0], 0) if c[1] != "" else c[2]
    markers = []
    if any(c[0] == ch.EPISODE for c in chans):
        for schema, channel, message in reader.iter_messages(topics=[ch.EPISODE], log_time_order=True):
            markers.append(_decode(path, ch.EPISODE, ch.EPISODE_MARKER, message.data)[0])
    start = end = None
    if stats is not None and stats.message_count:
        start, end = int(stats.message_start_time), int(stats.message_end_time)
    return RecordingInfo(
        path=path,
        size_bytes=os.path.getsize(path),
        complete=True,
        channels=[ChannelInfo(*c) for c in chans],
        schemas=sorted({s.name for s in summary.schemas.values()}),
        start_time_ns=start,
        end_time_ns=end,
        duration_s=0.0 if start is None else (end - start) / 1e9,
        metadata=metadata,
        episodes=_episodes(markers),
    )


def _info_by_scan(path: str, f) -> tuple[RecordingInfo, bool]:
    """Scan the file record by record; returns (info, reached the footer)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    msg_counts: dict[int, int] = {}
    samples: dict[int, int] = {}
    markers = []
    start = end = None
    footer = False
    try:
        for record in StreamReader(f, validate_crcs=False).records:
            if isinstance(record, Message):
                cid = record.channel_id
                channel = channels.get(cid)
                if channel is None:
                    raise RecordingError(f"{path}: message on channel id {cid} before its channel record")
                schema = schemas.get(channel.schema_id)
                name = schema.name if schema is not None else ""
                msg_counts[cid] = msg_counts.get(cid, 0) + 1
                samples[cid] = samples.get(cid, 0) + _sample_count(name, record.data, path, channel.topic)
                if channel.topic == ch.EPISODE:
                    markers.append(_decode(path, ch.EPISODE, name, record.data)[0])
                t = record.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                if record.id not in channels:
                    schema = schemas.get(record.schema_id)
                    _check_schema(path, record.topic, schema.name if schema is not None else "")
                channels[record.id] = record
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
        footer = True
    except _TRUNCATED:
        footer = False
    chans = []
    for cid, channel in sorted(channels.items()):
        schema = schemas.get(channel.schema_id)
        chans.append(ChannelInfo(channel.topic, schema.name if schema else "", msg_counts.get(cid, 0),
                                 samples.get(cid, 0)))
    info = RecordingInfo(
        path=path,
        size_bytes=os.path.getsize(path),
        complete=footer,
        channels=chans,
        schemas=sorted({s.name for s in schemas.values()}),
        start_time_ns=start,
        end_time_ns=end,
        duration_s=0.0 if start is None else (end - start) / 1e9,
        metadata=metadata,
        episodes=_episodes(markers),
    )
    return info, footer


def read_info(path: str | os.PathLike) -> RecordingInfo:
    """Summarize a recording: channels with message and sample counts, schemas, time
    range, metadata records and episodes (with outcome names). Uses the MCAP summary
    when present; otherwise (a crashed writer) scans up to the last complete record and
    reports ``complete=False``. Raises RecordingError if the file is not MCAP or a
    channel has an unexpected schema."""
    path = os.fspath(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open the recording ({exc.strerror})") from None
    with f:
        try:
            reader = make_reader(f)
        except McapError as exc:
            raise RecordingError(f"{path}: not an MCAP file ({exc})") from None
        summary = _summary(reader, f)
        if summary is not None:
            try:
                return _info_from_summary(path, f, summary)
            except McapError as exc:
                raise RecordingError(f"{path}: damaged recording ({type(exc).__name__}: {exc})") from None
        f.seek(0)
        try:
            info, _ = _info_by_scan(path, f)
        except McapError as exc:
            raise RecordingError(f"{path}: damaged recording ({type(exc).__name__}: {exc})") from None
        return info


def info_dict(info: RecordingInfo) -> dict[str, Any]:
    """JSON-ready dict of a RecordingInfo (NaN becomes None)."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return {
        "path": info.path,
        "size_bytes": info.size_bytes,
        "complete": info.complete,
        "start_time_ns": info.start_time_ns,
        "end_time_ns": info.end_time_ns,
        "duration_s": info.duration_s,
        "message_count": info.message_count,
        "schemas": list(info.schemas),
        "channels": [c._asdict() for c in info.channels],
        "metadata": {k: dict(v) for k, v in info.metadata.items()},
        "episodes": [{k: clean(v) for k, v in e._asdict().items()} for e in info.episodes],
    }


def format_info(info: RecordingInfo, max_episodes: int = 50) -> str:
    """A readable multi-line summary: header, channel table, episode table."""
    lines = [
        f"recording  {info.path}",
        f"size       {info.size_bytes / 1e6:.3f} MB, {'complete' if info.complete else 'INCOMPLETE (salvaged up to the last complete chunk)'}",
    ]
    if info.start_time_ns is not None:
        lines.append(
            f"time       {info.start_time_ns / 1e9:.3f} s .. {info.end_time_ns / 1e9:.3f} s  (duration {info.duration_s:.3f} s)"
        )
    run = info.metadata.get(ch.METADATA_RUN)
    if run:
        keys = ("source", "seed", "software_version", "schema_version", "frame_encoding", "thresholds_sha256", "created_by")
        lines.append("run        " + "  ".join(f"{k}={run[k][:16] if k == 'thresholds_sha256' else run[k]}"
                                             for k in keys if run.get(k)))
    missing = [t for t in ch.REQUIRED_TOPICS if info.channel(t) is None]
    if missing:
        lines.append(f"missing    {', '.join(missing)}")
    width = max([len(c.topic) for c in info.channels] + [5])
    swidth = max([len(c.schema_name) for c in info.channels] + [6])
    lines.append("")
    lines.append(f"{'topic':<{width}}  {'schema':<{swidth}}  {'messages':>9}  {'samples':>9}")
    for c in info.channels:
        lines.append(f"{c.topic:<{width}}  {c.schema_name:<{swidth}}  {c.message_count:>9}  {c.sample_count:>9}")
    lines.append(f"{'total':<{width}}  {'':<{swidth}}  {info.message_count:>9}  {sum(c.sample_count for c in info.channels):>9}")
    lines.append("")
    outcomes: dict[str, int] = {}
    for e in info.episodes:
        key = e.outcome or "not ended"
        outcomes[key] = outcomes.get(key, 0) + 1
    lines.append(f"episodes   {len(info.episodes)}" + (
        "  (" + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + ")" if outcomes else ""))
    if info.episodes:
        lines.append(f"{'episode':>8}  {'start_s':>10}  {'end_s':>10}  {'outcome':<12}  {'time_to_rest_s':>14}")
        for e in info.episodes[:max_episodes]:
            start = "-" if e.start_t_ns is None else f"{e.start_t_ns / 1e9:.3f}"
            end = "-" if e.end_t_ns is None else f"{e.end_t_ns / 1e9:.3f}"
            ttr = "-" if not math.isfinite(e.time_to_rest_s) else f"{e.time_to_rest_s:.3f}"
            lines.append(f"{e.episode:>8}  {start:>10}  {end:>10}  {e.outcome or '-':<12}  {ttr:>14}")
        if len(info.episodes) > max_episodes:
            lines.append(f"... {len(info.episodes) - max_episodes} more")
    return "\n".join(lines)


__all__ = [
    "ChannelInfo",
    "DecodedMessage",
    "EpisodeInfo",
    "FOXGLOVE_CLASSES",
    "RecordingInfo",
    "format_info",
    "info_dict",
    "iter_decoded",
    "read_info",
]
