"""The MCAP side of the recorder: one mcap Writer with the dpp channel registry.

``McapOut`` registers each channel once, with its protobuf schema (a FileDescriptorSet,
ingest.recording.foxglove) and the metadata ``dpp_schema_version`` / ``dpp_kind``,
numbers the messages of each topic, counts the rows (samples) written per topic for
the "dpp.counts" record, and checks a channel's schema against the contract
(``channels.allowed_schemas``). Every chunk carries CRCs, the file a full index and
statistics, so that the scanner (ingest.recording.scan) can verify all of it.

Messages take a short path into the current chunk (``_ChunkFastPath``): the same record,
index entry and statistics that mcap's ``Writer.add_message`` writes, packed with one
``struct`` call instead of a record object and five, which was a third of the recorder's
time for the simulator's many small messages. It reaches into the mcap 1.x writer's chunk
builder and statistics; with any other writer layout the recorder uses
``Writer.add_message`` (same bytes either way; tests/test_golden.py pins them).

The chunks are closed by ``ingest.recording.chunkclose`` (written from the MCAP
specification: one zstd context per recording, ISA-L's CRC-32, the Chunk and Message Index
records laid out in one pass), with the same bytes as the mcap writer's own close, which
runs instead where that module does not know the writer's layout or settings (lz4, say).

``zstd_level``: None or 3, zstd's default level and the mcap writer's (an earlier chunk
close of this project's at zstd's fast level -1 was removed: it followed mcap's private
close too closely to count as this project's code; the close now is written from the
specification and keeps level 3, so the recordings keep their bytes).
"""

from __future__ import annotations

import io
import itertools
import struct
from typing import Any, BinaryIO

from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ingest.recording import channels as ch
from ingest.recording.chunkclose import ChunkClose
from ingest.recording.foxglove import file_descriptor_set, schema_descriptor
from pipeline.errors import RecordingError

RECORDER_LIBRARY = f"dpp-recorder/{ch.SCHEMA_VERSION} {LIBRARY_IDENTIFIER}"
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
ZSTD_LEVELS = range(3, 4)  # the levels a recording may ask for: mcap's writer closes chunks at 3
# dpp simulate without frames: mcap's level (None). Level -1 would compress the simulator's
# ~100 kB chunk 2.9x faster for 4.9 % more bytes (benchmarks/bench_recorder.py), but mcap's
# writer has no level option and the chunk close of our own that set it was removed
SIM_ZSTD_LEVEL = None


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log and publish time
_MESSAGE_FIELDS = 2 + 4 + 8 + 8


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex record, packed whole in one call (same bytes; the MCAP
    specification's layout: opcode, record length, channel id, the entries' byte length,
    then (log time, offset) pairs)."""

    def write(self, stream: RecordBuilder) -> None:
        recs = self.records
        n = 16 * len(recs)
        stream.write(struct.pack(f"<BQHI{2 * len(recs)}Q", Opcode.MESSAGE_INDEX, 6 + n, self.channel_id, n,
                                 *itertools.chain.from_iterable(recs)))



def _book(st: Statistics, cb: ChunkBuilder, channel_id: int, log_time: int, offset: int) -> None:
    """One message's statistics and its message index entry (at ``offset`` in the chunk),
    as mcap's own add_message keeps them."""
    if st.message_count == 0 or log_time < st.message_start_time:
        st.message_start_time = log_time
    if log_time > st.message_end_time:
        st.message_end_time = log_time
    st.channel_message_counts[channel_id] += 1
    st.message_count += 1
    if cb.num_messages == 0 or log_time < cb.message_start_time:
        cb.message_start_time = log_time
    if log_time > cb.message_end_time:
        cb.message_end_time = log_time
    index = cb.message_indices.get(channel_id)
    if not index:
        index = cb.message_indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
    index.records.append((log_time, offset))
    cb.num_messages += 1

class _ChunkFastPath:
    """``Writer.add_message`` of a chunked mcap 1.x writer, on its own chunk builder and
    statistics (see the module docstring); ``of(writer)`` is None for another layout."""

    def __init__(self, writer: McapWriter, stats: Statistics, chunks: ChunkBuilder, chunk_size: int) -> None:
        self._writer, self._stats, self._chunks = writer, stats, chunks
        self._mcap_check = writer._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        self.close: ChunkClose | None = None  # the close of our own (McapOut sets it)
        # mcap closes the chunk once its builder holds more than chunk_size bytes (the
        # builder's count is its buffer's position); below that its check is not called
        self._chunk_size = chunk_size

    @classmethod
    def of(cls, writer: McapWriter) -> "_ChunkFastPath | None":
        stats = getattr(writer, "_Writer__statistics", None)
        chunks = getattr(writer, "_Writer__chunk_builder", None)
        chunk_size = getattr(writer, "_Writer__chunk_size", None)
        if (type(writer) is not McapWriter or type(stats) is not Statistics or type(chunks) is not ChunkBuilder
                or not callable(getattr(writer, "_Writer__maybe_finalize_chunk", None))
                or type(chunk_size) is not int
                or not isinstance(getattr(chunks.record_writer, "_buffer", None), io.BytesIO)):
            return None
        return cls(writer, stats, chunks, chunk_size)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        cb = self._chunks
        buf = cb.record_writer._buffer
        _book(self._stats, cb, channel_id, log_time, buf.tell())
        buf.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time,
                                     publish_time))
        buf.write(data)
        if buf.tell() > self._chunk_size:
            self._maybe_finalize()

    def _maybe_finalize(self) -> None:
        """The chunk is past chunk_size: closed (by our close, else by mcap's check)."""
        close = self.close
        if close is None or not close.close():
            self._mcap_check()

    def add_records(self, data: memoryview, msgs: list, cids: list) -> None:
        """Message records already laid out (ingest.recording.segmentchunk), one run of
        them into the chunk in one write: ``msgs`` rows (slot, log time, start and end in
        ``data``, rows), ``cids[slot]`` the channel id; the statistics and the message index
        as ``add_message`` keeps them, message by message. mcap's chunk check is the
        caller's (it knows where the chunk fills: ``finalize_full``)."""
        st = self._stats
        cb = self._chunks
        buf = cb.record_writer._buffer
        p0 = msgs[0][2]
        base = buf.tell() - p0
        buf.write(data[p0:msgs[-1][3]])
        for slot, t, a, _b, _r in msgs:
            _book(st, cb, cids[slot], t, base + a)

    def finalize_full(self) -> None:
        """mcap's chunk check after a message (the chunk is closed past chunk_size)."""
        if self._chunks.record_writer._buffer.tell() > self._chunk_size:
            self._maybe_finalize()


class McapOut:
    """The writer of one recording on ``stream`` (``compression`` a key of
    ``COMPRESSIONS``, chunks closed past ``chunk_size`` bytes). ``rows``: topic -> rows
    written so far (the recorder's "dpp.counts")."""

    def __init__(self, stream: BinaryIO, compression: str, chunk_size: int, zstd_level: int | None = None) -> None:
        self._writer = McapWriter(
            stream,
            chunk_size=int(chunk_size),
            compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._fast = _ChunkFastPath.of(self._writer)
        self._close = ChunkClose.of(self._writer)
        if self._fast is not None:
            self._fast.close = self._close
        if zstd_level is not None and zstd_level not in ZSTD_LEVELS:
            raise RecordingError(f"expected zstd level None or 3 (mcap's writer closes the chunks), got {zstd_level!r}")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.rows: dict[str, int] = {}

    def start(self, path: str, run: dict[str, str], extra_metadata: dict[str, dict[str, str]] | None) -> None:
        """The MCAP header, the "dpp.run" record ``run``, the extra metadata records and
        every channel the contract requires (so that a complete recording with no message
        on one of them, no impact heard say, is still valid); flushed to the OS."""
        self._writer.start(profile="", library=RECORDER_LIBRARY)
        self._writer.add_metadata(ch.METADATA_RUN, run)
        for name, record in (extra_metadata or {}).items():
            if not (isinstance(name, str) and isinstance(record, dict)
                    and all(isinstance(k, str) and isinstance(v, str) for k, v in record.items())):
                raise RecordingError(f"{path}: extra metadata {name!r}: expected a str -> str mapping")
            self._writer.add_metadata(name, record)
        for topic in ch.REQUIRED_TOPICS:
            self.channel(topic, ch.CHANNELS[topic].schema_name)
            self.rows.setdefault(topic, 0)
        self._writer.flush()

    def channel(self, topic: str, schema_name: str) -> int:
        """The channel id of ``topic``, registered (with its schema) on first use."""
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        spec = ch.CHANNELS.get(topic)
        if spec is not None and schema_name not in ch.allowed_schemas(topic):
            raise RecordingError(f"{topic}: expected schema {ch.allowed_schemas(topic)}, got {schema_name}")
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding="protobuf", data=file_descriptor_set(schema_descriptor(schema_name))
            )
            self._schema_ids[schema_name] = sid
        meta = {"dpp_schema_version": ch.SCHEMA_VERSION, "dpp_kind": spec.kind if spec else ""}
        cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid, metadata=meta)
        self._channel_ids[topic] = cid
        return cid

    def write(self, topic: str, schema_name: str, t_ns: int, data: bytes, rows: int) -> None:
        """One message at log and publish time ``t_ns`` holding ``rows`` samples."""
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self.channel(topic, schema_name)
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        fast = self._fast
        if fast is not None:
            fast.add_message(cid, t_ns, data, t_ns, seq & 0xFFFFFFFF)
        else:
            self._writer.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns,
                                     sequence=seq & 0xFFFFFFFF)
        self.rows[topic] = self.rows.get(topic, 0) + rows

    def metadata(self, name: str, record: dict[str, Any]) -> None:
        self._writer.add_metadata(name, record)

    def flush(self) -> None:
        """Close the current chunk and hand the bytes to the OS."""
        if self._close is not None:
            self._close.close()
        self._writer.flush()

    def finish(self) -> None:
        """The summary section and footer (the stream stays open)."""
        if self._close is not None:
            self._close.close()
        self._writer.finish()
