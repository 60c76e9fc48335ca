"""Reading dpp MCAP recordings: a summary (``read_info``) and decoded messages (``iter_decoded``).

``read_info`` reads the file once with the scanner ``dpp ingest`` uses (ingest.recording.scan),
verifying every CRC and record; a file cut off by a crash or damaged is described up to
its last good chunk, with what was lost (``RecordingInfo.damaged``, ``truncated``,
``lost``); it never raises for a damaged file, only for one that is not MCAP.

``iter_decoded`` yields ``DecodedMessage(topic, log_time_ns, scalars, data)``:

- dpp messages (``dpp.*``), decoded with ingest.recording.wire: ``scalars`` is the dict of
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

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Schema

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.foxglove import FOXGLOVE_CLASSES
from ingest.recording.scan import (ChannelRec, ChunkUnit, DataEnd, FooterRec, McapScan, MessageUnit, MetadataRec, ScanError,
                         SchemaRec, StatisticsRec)
from pipeline.errors import RecordingError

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
    outcome: str | None  # a name of pipeline.outcomes.OUTCOMES; None without end
    time_to_rest_s: float  # s, NaN if none


@dataclasses.dataclass
class RecordingInfo:
    """What a recording holds. Times in ns of log time, ``duration_s`` in s, sizes in bytes.

    ``complete``: read to its footer with every CRC and record verified and the counts
    matching the file's statistics. ``damaged``: the first CRC or structure error,
    {"offset": file offset in bytes (None for a count mismatch), "reason": ...}, else None;
    ``truncated``: where a file cut off by a crash ends ({"offset", "reason"}), else None;
    ``lost``: one line naming what was not read (None when nothing was lost). The counts,
    times and episodes are those of the chunks before the first problem. ``metadata``:
    MCAP metadata records, name -> {key: value} ("dpp.run", "dpp.counts", ...).
    ``sha256``: of the whole file (its first 16 hex digits are the dataset's run_id).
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
    damaged: dict[str, Any] | None = None
    truncated: dict[str, Any] | None = None
    lost: str | None = None
    sha256: str = ""
    problems: list[str] = dataclasses.field(default_factory=list)

    @property
    def run_id(self) -> str:
        """The run_id ``dpp ingest`` gives this file (first 16 hex digits of its SHA-256)."""
        return self.sha256[:16]

    def warning(self) -> str | None:
        """One line saying what is wrong and what was lost, or None for a sound file."""
        if self.damaged is not None:
            at = f" at byte {self.damaged['offset']}" if self.damaged["offset"] is not None else ""
            return f"damaged{at}: {self.damaged['reason']}; {self.lost}"
        if self.truncated is not None:
            return f"incomplete (the writer did not finish: {self.truncated['reason']}); {self.lost}"
        return None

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


_BATCH_SCHEMAS = frozenset(spec.schema_name for spec in ch.CHANNELS.values() if spec.kind == ch.KIND_BATCH)


def _sample_count(schema_name: str, data: bytes, path: str, topic: str) -> int:
    """Samples in one message: the t_ns column of every dpp batch schema, else 1."""
    if schema_name in _BATCH_SCHEMAS:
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


def _counts_from_metadata(metadata: dict[str, dict[str, str]]) -> dict[str, int] | None:
    counts = metadata.get(ch.METADATA_COUNTS)
    if counts is None:
        return None
    try:
        return {k: int(v) for k, v in counts.items()}
    except ValueError:
        return None


class _Scanned:
    """What ``read_info``'s pass has accepted so far (a chunk is accepted whole or not at all)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
        self.metadata: dict[str, dict[str, str]] = {}
        self.messages: dict[int, int] = {}
        self.samples: dict[int, int] = {}
        self.markers: list[dict[str, Any]] = []
        self.start: int | None = None
        self.end: int | None = None
        self.contract: list[str] = []  # channels whose schema breaks the dpp contract

    def schema(self, rec: SchemaRec) -> None:
        self.schemas[rec.id] = rec

    def channel(self, rec: ChannelRec) -> None:
        if rec.id in self.channels:
            return
        schema = self.schemas.get(rec.schema_id)
        name = schema.name if schema is not None else ""
        if rec.topic in ch.CHANNELS and name not in ch.allowed_schemas(rec.topic):
            self.contract.append(f"{rec.topic} has schema {name!r}, the dpp contract expects "
                                 f"{' or '.join(ch.allowed_schemas(rec.topic))}")
        self.channels[rec.id] = (rec.topic, name)

    def decode(self, cid: int, log_time: int, data) -> tuple:
        """(channel id, log time, samples, episode marker or None); raises RecordingError."""
        info = self.channels.get(cid)
        if info is None:
            raise RecordingError(f"a message on channel id {cid} before its channel record")
        topic, name = info
        marker = None
        if topic == ch.EPISODE:
            marker = _decode(self.path, topic, name, data)[0]
            n = 1
        else:
            n = _sample_count(name, data, self.path, topic)
        return cid, log_time, n, marker

    def accept(self, items: list[tuple]) -> None:
        for cid, t, n, marker in items:
            self.messages[cid] = self.messages.get(cid, 0) + 1
            self.samples[cid] = self.samples.get(cid, 0) + n
            if marker is not None:
                self.markers.append(marker)
            self.start = t if self.start is None else min(self.start, t)
            self.end = t if self.end is None else max(self.end, t)

    @property
    def message_count(self) -> int:
        return sum(self.messages.values())


def read_info(path: str | os.PathLike) -> RecordingInfo:
    """Summarize a recording: channels with message and sample counts, schemas, time
    range, metadata records and episodes (with outcome names).

    The file is read once, front to back, by the scanner ``dpp ingest`` uses
    (``ingest.recording.scan.McapScan``): every chunk is decompressed and its CRC checked, as are
    the data-section and summary CRCs and every record's structure. A chunk counts only
    when all of its messages decode, so a damaged file is described up to its last good
    chunk: ``damaged`` gives the first CRC or structure error (offset and reason),
    ``truncated`` where a file cut off by a crash ends, ``lost`` one line naming what was
    not read; ``problems`` lists dpp channels with an unexpected schema. Raises
    RecordingError only when the file cannot be opened or is not MCAP (no MCAP magic)."""
    path = os.fspath(path)
    try:
        f = open(path, "rb", buffering=1 << 16)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open the recording ({exc.strerror})") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        scan = McapScan(f, size)
        acc = _Scanned(path)
        damaged = truncated = None
        data_ended = footer = False
        stop_offset: int | None = None
        stats: StatisticsRec | None = None
        try:
            for unit in scan:
                t = type(unit)
                if t is ChunkUnit:
                    items = []
                    try:
                        for rec in unit.records:
                            if type(rec) is tuple:
                                cid, log_time, off, n = rec
                                items.append(acc.decode(cid, log_time, unit.data[off:off + n]))
                            elif type(rec) is SchemaRec:
                                acc.schema(rec)
                            else:
                                acc.channel(rec)
                    except RecordingError as exc:
                        damaged = {"offset": unit.offset, "reason": f"a message of the chunk does not decode "
                                   f"({str(exc).removeprefix(path + ' ')})"}
                        stop_offset = unit.offset
                        break
                    acc.accept(items)
                elif t is MessageUnit:
                    try:
                        acc.accept([acc.decode(unit.channel_id, unit.log_time_ns, unit.data)])
                    except RecordingError as exc:
                        damaged = {"offset": unit.offset, "reason": f"a message does not decode "
                                   f"({str(exc).removeprefix(path + ' ')})"}
                        stop_offset = unit.offset
                        break
                elif t is SchemaRec:
                    acc.schema(unit)
                elif t is ChannelRec:
                    acc.channel(unit)
                elif t is MetadataRec:
                    acc.metadata[unit.name] = dict(unit.metadata)
                elif t is DataEnd:
                    data_ended = True
                    if not unit.crc_ok:
                        damaged = {"offset": unit.offset, "reason": "data section CRC mismatch (every chunk's own "
                                   "CRC matched: a record outside the chunks is damaged)"}
                elif t is StatisticsRec:
                    stats = unit
                elif t is FooterRec:
                    footer = True
                    if not unit.summary_crc_ok and damaged is None:
                        damaged = {"offset": unit.offset, "reason": "summary section CRC mismatch"}
        except ScanError as exc:
            if exc.offset == 0:  # empty, shorter than the magic, or no MCAP magic: nothing to describe
                scan.close()
                raise RecordingError(f"{path}: {exc.reason}") from None
            problem = {"offset": exc.offset, "reason": exc.reason}
            if exc.kind == "truncated":
                truncated = problem
            elif damaged is None:
                damaged = problem
            if not data_ended:
                stop_offset = exc.offset
        scan.drain()
        sha = scan.sha256_hex()
    if footer and damaged is None and stats is not None:
        mismatch = _check_counts(acc, stats)
        if mismatch:
            damaged = {"offset": None, "reason": mismatch}
    if stop_offset is not None:
        lost = (f"read up to byte {stop_offset} of {size}: kept {acc.message_count} messages"
                + (f" ({(acc.end - acc.start) / 1e9:.3f} s of log time)" if acc.start is not None else "")
                + f"; the last {size - stop_offset} bytes ({100.0 * (size - stop_offset) / max(size, 1):.1f} %) "
                "and every message in them are lost")
    elif damaged is not None or truncated is not None:
        lost = f"every message kept ({acc.message_count}); only the {'summary' if data_ended else 'index'} is affected"
    else:
        lost = None
    chans = [ChannelInfo(topic, name, acc.messages.get(cid, 0), acc.samples.get(cid, 0))
             for cid, (topic, name) in sorted(acc.channels.items())]
    return RecordingInfo(
        path=path,
        size_bytes=size,
        complete=footer and damaged is None and truncated is None,
        channels=chans,
        schemas=sorted({s.name for s in acc.schemas.values()}),
        start_time_ns=acc.start,
        end_time_ns=acc.end,
        duration_s=0.0 if acc.start is None else (acc.end - acc.start) / 1e9,
        metadata=acc.metadata,
        episodes=_episodes(acc.markers),
        damaged=damaged,
        truncated=truncated,
        lost=lost,
        sha256=sha,
        problems=acc.contract,
    )


def _check_counts(acc: _Scanned, stats: StatisticsRec) -> str | None:
    """A disagreement between what was read and what the file declares (its statistics
    record and the "dpp.counts" metadata), or None."""
    problems = []
    for cid, n in sorted(stats.channel_message_counts.items()):
        got = acc.messages.get(cid, 0)
        if got != n:
            topic = acc.channels.get(cid, (f"channel id {cid}", ""))[0]
            problems.append(f"{topic}: {got} messages read, the statistics record counts {n}")
    declared = _counts_from_metadata(acc.metadata)
    if declared is not None:
        by_topic = {topic: acc.samples.get(cid, 0) for cid, (topic, _n) in acc.channels.items()}
        for topic, n in sorted(declared.items()):
            if topic in ch.CHANNELS and by_topic.get(topic, 0) != n:
                problems.append(f"{topic}: {by_topic.get(topic, 0)} samples read, {ch.METADATA_COUNTS} says {n}")
    return "; ".join(problems[:3]) if problems else None


def info_dict(info: RecordingInfo) -> dict[str, Any]:
    """JSON-ready dict of a RecordingInfo (NaN becomes None)."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return {
        "path": info.path,
        "size_bytes": info.size_bytes,
        "sha256": info.sha256,
        "run_id": info.run_id,
        "complete": info.complete,
        "damaged": info.damaged,
        "truncated": info.truncated,
        "lost": info.lost,
        "problems": list(info.problems),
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
        f"size       {info.size_bytes / 1e6:.3f} MB, run_id {info.run_id}, " + (
            "complete (every CRC verified)" if info.complete else
            f"DAMAGED at byte {info.damaged['offset']}" if info.damaged is not None and info.damaged["offset"] is not None
            else "DAMAGED" if info.damaged is not None else "INCOMPLETE (salvaged up to the last complete chunk)"),
    ]
    if info.damaged is not None:
        lines.append(f"damaged    {info.damaged['reason']}")
    if info.lost:
        lines.append(f"lost       {info.lost}")
    for p in info.problems:
        lines.append(f"contract   {p}")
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
    ros2 = bool(info.channels) and run is None and all("/msg/" in c.schema_name for c in info.channels)
    if ros2:  # ROS 2 message types on every channel: a rosbag2 bag, not a dpp recording
        lines.append("ros2 bag   not a dpp recording: ingest it with a topic map, dpp ingest --map MAP.toml "
                     "(README, 'ROS 2 bags')")
    elif missing:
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
