"""``read_info``: one verified pass over a recording, describing what it holds.

The file is read once, front to back, by the scanner ``dpp ingest`` uses
(ingest.recording.scan), every CRC and record checked; a chunk counts only when all of
its messages decode, so a damaged or cut-off file is described up to its last good
chunk, with what went wrong and what was lost (ingest.recording.info).
"""

from __future__ import annotations

import os
from typing import Any, NamedTuple

from ingest.recording import channels as ch
from ingest.recording.info import ChannelInfo, Problem, RecordingInfo, episodes_from_markers
from ingest.recording.payload import decode_payload, sample_count
from ingest.recording.scan import (ChannelRec, ChunkUnit, DataEnd, FooterRec, McapScan, MessageUnit, MetadataRec, ScanError,
                                   SchemaRec, StatisticsRec, data_crc_problem, summary_crc_problem,
                                   unverified_warning)
from pipeline.errors import RecordingError


def _counts_from_metadata(metadata: dict[str, dict[str, str]]) -> dict[str, int] | None:
    counts = metadata.get(ch.METADATA_COUNTS)
    if counts is None:
        return None
    try:
        return {k: int(v) for k, v in counts.items()}
    except ValueError:
        return None


class _Read(NamedTuple):
    """One message read and decoded, not yet accepted (its chunk may still fail)."""

    channel_id: int
    log_time_ns: int
    samples: int
    marker: dict[str, Any] | None  # the scalars of an /episode marker, else None


class _Pass:
    """What ``read_info``'s pass has accepted so far (a chunk is accepted whole or not at
    all) and the problems met: ``unit`` takes the scanner's units in file order and says
    whether to read on, ``scan_error`` takes the error that ended the scan."""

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
        self.damaged: Problem | None = None
        self.truncated: Problem | None = None
        self.stop_offset: int | None = None  # file offset where reading stopped, None if it did not
        self.data_ended = False
        self.unverified: str | None = None  # the data section carried no CRC anywhere
        self.footer = False
        self.stats: StatisticsRec | None = None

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

    def decode(self, cid: int, log_time: int, data) -> _Read:
        """One message on channel ``cid``, decoded; raises RecordingError."""
        info = self.channels.get(cid)
        if info is None:
            raise RecordingError(f"a message on channel id {cid} before its channel record")
        topic, name = info
        marker = None
        if topic == ch.EPISODE:
            marker = decode_payload(self.path, topic, name, data)[0]
            n = 1
        else:
            n = sample_count(name, data, self.path, topic)
        return _Read(cid, log_time, n, marker)

    def accept(self, items: list[_Read]) -> None:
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

    def _undecodable(self, offset: int, what: str, exc: RecordingError) -> bool:
        self.damaged = Problem(offset, f"{what} does not decode ({str(exc).removeprefix(self.path + ' ')})")
        self.stop_offset = offset
        return False

    def _chunk(self, unit: ChunkUnit) -> bool:
        items = []
        try:
            for rec in unit.records:
                if type(rec) is tuple:
                    cid, log_time, off, n = rec
                    items.append(self.decode(cid, log_time, unit.data[off:off + n]))
                elif type(rec) is SchemaRec:
                    self.schema(rec)
                else:
                    self.channel(rec)
        except RecordingError as exc:
            return self._undecodable(unit.offset, "a message of the chunk", exc)
        self.accept(items)
        return True

    def unit(self, unit) -> bool:
        """Take one unit of the scan; False: stop reading (a message does not decode)."""
        t = type(unit)
        if t is ChunkUnit:
            return self._chunk(unit)
        if t is MessageUnit:
            try:
                self.accept([self.decode(unit.channel_id, unit.log_time_ns, unit.data)])
            except RecordingError as exc:
                return self._undecodable(unit.offset, "a message", exc)
        elif t is SchemaRec:
            self.schema(unit)
        elif t is ChannelRec:
            self.channel(unit)
        elif t is MetadataRec:
            self.metadata[unit.name] = dict(unit.metadata)
        elif t is DataEnd:
            self.data_ended = True
            self.unverified = unverified_warning(unit)
            problem = data_crc_problem(unit)
            if problem is not None:
                self.damaged = Problem(unit.offset, problem)
        elif t is StatisticsRec:
            self.stats = unit
        elif t is FooterRec:
            self.footer = True
            problem = summary_crc_problem(unit)
            if problem is not None and self.damaged is None:
                self.damaged = Problem(unit.offset, problem)
        return True

    def scan_error(self, exc: ScanError) -> None:
        """The scanner's error (past the magic): a cut-off file or a damaged record."""
        problem = Problem(exc.offset, exc.reason)
        if exc.kind == "truncated":
            self.truncated = problem
        elif self.damaged is None:
            self.damaged = problem
        if not self.data_ended:
            self.stop_offset = exc.offset

    def lost(self, size: int) -> str | None:
        """One line naming what was not read, None if nothing was lost."""
        stop = self.stop_offset
        if stop is not None:
            return (f"read up to byte {stop} of {size}: kept {self.message_count} messages"
                    + (f" ({(self.end - self.start) / 1e9:.3f} s of log time)" if self.start is not None else "")
                    + f"; the last {size - stop} bytes ({100.0 * (size - stop) / max(size, 1):.1f} %) "
                    "and every message in them are lost")
        if self.damaged is not None or self.truncated is not None:
            return (f"every message kept ({self.message_count}); only the "
                    f"{'summary' if self.data_ended else 'index'} is affected")
        return None

    def info(self, size: int, sha256: str) -> RecordingInfo:
        """The RecordingInfo of the pass (the counts checked against the statistics of a
        file read to its footer)."""
        if self.footer and self.damaged is None and self.stats is not None:
            mismatch = _check_counts(self, self.stats)
            if mismatch:
                self.damaged = Problem(None, mismatch)
        chans = [ChannelInfo(topic, name, self.messages.get(cid, 0), self.samples.get(cid, 0))
                 for cid, (topic, name) in sorted(self.channels.items())]
        return RecordingInfo(
            path=self.path,
            size_bytes=size,
            complete=self.footer and self.damaged is None and self.truncated is None,
            channels=chans,
            schemas=sorted({s.name for s in self.schemas.values()}),
            start_time_ns=self.start,
            end_time_ns=self.end,
            duration_s=0.0 if self.start is None else (self.end - self.start) / 1e9,
            metadata=self.metadata,
            episodes=episodes_from_markers(self.markers),
            damaged=self.damaged,
            truncated=self.truncated,
            lost=self.lost(size),
            sha256=sha256,
            problems=self.contract,
            unverified=self.unverified,
        )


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
        acc = _Pass(path)
        try:
            for unit in scan:
                if not acc.unit(unit):
                    break
        except ScanError as exc:
            if exc.offset == 0:  # empty, shorter than the magic, or no MCAP magic: nothing to describe
                scan.close()
                raise RecordingError(f"{path}: {exc.reason}") from None
            acc.scan_error(exc)
        scan.drain()
        sha = scan.sha256_hex()
    return acc.info(size, sha)


def _check_counts(acc: _Pass, stats: StatisticsRec) -> str | None:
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
