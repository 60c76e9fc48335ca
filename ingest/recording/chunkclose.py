"""The recorder's chunk close: the open chunk compressed, written as an MCAP Chunk record
followed by its Message Index records, and entered into the file's summary.

Written from the MCAP format specification (https://mcap.dev/spec), not from a library's
writer. What the specification fixes, and this module writes:

* a record is ``opcode (uint8) | content length (uint64) | content``, little-endian;
* Chunk (opcode 0x06): ``message_start_time uint64 | message_end_time uint64 |
  uncompressed_size uint64 | uncompressed_crc uint32 | compression String | records
  uint64-length-prefixed Bytes``, a String being ``uint32 length | UTF-8``; the CRC is the
  CRC-32 (ISO-HDLC, zlib's) of the uncompressed records, ``compression`` "zstd" or ""
  (none) here;
* Message Index (opcode 0x07), one per channel with messages in the chunk, after it:
  ``channel_id uint16 | records Array<Tuple<log_time uint64, offset uint64>>``, an Array
  being ``uint32 byte length | items``, offset the message record's position in the
  uncompressed chunk;
* the Chunk Index (opcode 0x08, summary section; the writer writes it at the end from the
  entry made here, which packs itself in one call): the chunk's times, its record's start
  offset in the file and whole length (opcode and length prefix included), each Message
  Index record's file offset by channel (a Map<uint16, uint64>: uint32 byte length, then
  the pairs), their total length, the compression and both sizes;
* the data-section CRC (the Data End record's, written at the end) is the CRC-32 of every
  byte of the file before the Data End record: the running value is carried on over the
  bytes written here.

What is the writer's own and taken as it is: the order of the Message Index records (the
order the channels first had a message in the chunk) and of their entries (the order the
messages were written), the statistics' chunk count, and the zstd frame (zstandard's
level 3, zstd's default, with the content size in the frame header: a compressor context
is made once per recording and reused, which gives the same frame as a fresh one and
saves a context's set-up per chunk). The recordings are byte for byte those of the mcap
writer's own close (tests/test_chunkclose.py compares them for several chunk sizes and
both compressions; tests/test_golden.py pins them).

It runs on the mcap 1.x Python writer's state (its stream, open chunk builder, chunk index
list, statistics and data CRC), which ``ChunkClose.of`` checks by type; for a writer of
another layout, another compression (lz4), indexes not all written, or CRCs off it gives
None and the writer closes its chunks itself (same bytes, slower). It also gives None for an
mcap release it was not tested against (``TESTED_MCAP``; review17b): a later 1.x that kept the
attribute names but changed what they mean could otherwise write a wrong file without a word.
Add a release there only after tests/test_chunkclose.py and tests/test_golden.py pass on it.
"""

from __future__ import annotations

import io
import itertools
import struct

from importlib.metadata import version as _version

import zstandard
from mcap._chunk_builder import ChunkBuilder
from mcap.records import ChunkIndex, Statistics
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ingest.recording.crc import crc32

OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x06, 0x07, 0x08
ZSTD_LEVEL = 3  # zstd's default level, the one the mcap writer's own close gives
# Chunk: opcode, length, start and end time, uncompressed size, CRC, the compression's length
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # the content's fields besides the compression's and the records' bytes
_NAMES = {CompressionType.ZSTD: b"zstd", CompressionType.NONE: b""}
TESTED_MCAP = frozenset({"1.6.0"})  # the mcap releases whose writer state this close was tested on
MCAP_VERSION = _version("mcap")


def zstd_frame(ctx: zstandard.ZstdCompressor, data) -> bytes:
    """``data`` compressed by the recording's zstd context (a function of its own, so that
    benchmarks/profile_simulate.py can time it)."""
    return ctx.compress(data)


def message_indexes(indices: dict, at: int) -> tuple[bytes, dict[int, int]]:
    """The Message Index records of a chunk's ``indices`` (channel id -> an object whose
    ``records`` are its (log time, offset) pairs), in one pack, and each record's file
    offset by channel, the first written at byte ``at`` of the file."""
    fmt, args, offsets = ["<"], [], {}
    for cid, index in indices.items():
        entries = index.records
        n = 16 * len(entries)
        offsets[cid] = at
        at += 15 + n  # opcode 1, length 8, channel id 2, the entries' byte length 4, the entries
        fmt.append(f"BQHI{2 * len(entries)}Q")
        args += (OP_MESSAGE_INDEX, 6 + n, cid, n)
        args += itertools.chain.from_iterable(entries)
    return struct.pack("".join(fmt), *args), offsets


def _seekable(stream) -> bool:
    """A stream whose ``tell`` gives the file offsets the indexes hold."""
    try:
        return bool(stream is not None and stream.seekable())
    except (AttributeError, ValueError, OSError):
        return False


class _ChunkIndex(ChunkIndex):
    """The Chunk Index record (opcode 0x08), packed whole in one call when the writer writes
    the summary: message start and end time, the chunk's start offset and length, the
    Message Index offsets (a Map<uint16, uint64>: uint32 byte length, then (channel id,
    offset) pairs), their total length, the compression (String), compressed and
    uncompressed size."""

    def write(self, stream) -> None:
        offsets = self.message_index_offsets
        name = self.compression.encode()
        k = len(offsets)
        content = struct.pack(f"<QQQQI{'HQ' * k}QI{len(name)}sQQ", self.message_start_time, self.message_end_time,
                              self.chunk_start_offset, self.chunk_length, 10 * k,
                              *itertools.chain.from_iterable(offsets.items()), self.message_index_length,
                              len(name), name, self.compressed_size, self.uncompressed_size)
        stream.write(struct.pack("<BQ", OP_CHUNK_INDEX, len(content)) + content)


class ChunkClose:
    """Closes the open chunk of ``writer`` (see the module docstring); ``of(writer)`` is
    None where it does not know the writer's layout or settings."""

    def __init__(self, writer: McapWriter, chunks: ChunkBuilder, stats: Statistics, indexes: list,
                 compression: CompressionType) -> None:
        self._writer, self._chunks, self._stats, self._indexes = writer, chunks, stats, indexes
        self._stream = writer._Writer__stream  # type: ignore[attr-defined]
        self._name = _NAMES[compression]
        self._label = self._name.decode()
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL) if compression is CompressionType.ZSTD else None
        self.closed = 0  # chunks closed here (tests check the close ran)

    @classmethod
    def of(cls, writer: McapWriter) -> "ChunkClose | None":
        if MCAP_VERSION not in TESTED_MCAP:
            return None
        g = writer.__dict__.get
        chunks, stats, indexes = g("_Writer__chunk_builder"), g("_Writer__statistics"), g("_Writer__chunk_indices")
        compression, kinds, crc = g("_Writer__compression"), g("_Writer__index_types"), g("_Writer__data_section_crc")
        pending = getattr(g("_Writer__record_builder"), "_buffer", None)
        need = IndexType.CHUNK | IndexType.MESSAGE
        if (type(writer) is not McapWriter or type(chunks) is not ChunkBuilder or type(stats) is not Statistics
                or type(indexes) is not list or compression not in _NAMES or type(crc) is not int
                or not isinstance(kinds, IndexType) or kinds & need != need
                or g("_Writer__enable_crcs") is not True or g("_Writer__enable_data_crcs") is not True
                or not isinstance(pending, io.BytesIO) or not _seekable(g("_Writer__stream"))
                or not isinstance(getattr(chunks.record_writer, "_buffer", None), io.BytesIO)):
            return None
        return cls(writer, chunks, stats, indexes, compression)

    def close(self) -> bool:
        """The open chunk into the file; False (nothing done) where the writer must close
        it itself: no message in it, or records of the writer's own not yet in the stream."""
        cb = self._chunks
        w = self._writer
        if cb.num_messages == 0 or w._Writer__record_builder._buffer.tell():  # (the builder's buffer is renewed)
            return False
        raw = cb.record_writer._buffer.getbuffer()
        try:
            size = raw.nbytes
            body = zstd_frame(self._zstd, raw) if self._zstd is not None else bytes(raw)
            head = _CHUNK_HEAD.pack(OP_CHUNK, _CHUNK_FIXED + len(self._name) + len(body), cb.message_start_time,
                                    cb.message_end_time, size, crc32(raw), len(self._name)) + self._name
        finally:
            raw.release()
        head += struct.pack("<Q", len(body))
        stream = self._stream
        at = stream.tell()
        chunk_length = len(head) + len(body)
        tail, offsets = message_indexes(cb.message_indices, at + chunk_length)
        data = b"".join((head, body, tail))
        value = crc32(data, w._Writer__data_section_crc)
        stream.write(data)  # one write: one system call for the whole
        w._Writer__data_section_crc = value
        self._indexes.append(_ChunkIndex(
            message_start_time=cb.message_start_time, message_end_time=cb.message_end_time, chunk_start_offset=at,
            chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=len(tail),
            compression=self._label, compressed_size=len(body), uncompressed_size=size))
        self._stats.chunk_count += 1
        cb.reset()
        self.closed += 1
        return True
