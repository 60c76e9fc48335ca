"""The MCAP records the scanner reads: opcodes, binary layouts, the units it yields and
the parsers of record bodies (strings, string maps, schemas, channels, statistics).

Layouts follow the MCAP specification (little-endian; a record is opcode u8, length u64,
body). ``ScanError`` is what the scanner raises: ``kind`` "truncated" (the file ends
inside a record or before its footer) or "corrupt" (a CRC mismatch or a malformed
record), with the file ``offset`` in bytes.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

from pipeline.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 256 << 20  # bytes: largest decompressed chunk accepted
MAX_RECORD_BYTES = 1 << 32  # bytes: largest record accepted (a damaged length is larger)

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
DATA_OPS = {OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA}
SUMMARY_OPS = {OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS,
                OP_METADATA_INDEX, OP_SUMMARY_OFFSET}

OPLEN = struct.Struct("<BQ")
MSG = struct.Struct("<HIQQ")
FULL_MSG = struct.Struct("<BQHIQQ")  # a message record's header and fields: 31 bytes
CHUNK_HEAD = struct.Struct("<QQQII")
U16 = struct.Struct("<H")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
HH = struct.Struct("<HH")
FOOTER = struct.Struct("<QQI")
STATS = struct.Struct("<QHIIIIQQI")


def ends_with_magic(f, size: int) -> bool:
    """True if the open binary file ``f`` of ``size`` bytes ends with the MCAP magic, i.e.
    its writer finished (wrote the footer); the file position is kept."""
    if size < 2 * len(MAGIC):
        return False
    here = f.tell()
    f.seek(size - len(MAGIC))
    tail = f.read(len(MAGIC))
    f.seek(here)
    return tail == MAGIC


class ScanError(RecordingError):
    """The file cannot be read further. ``kind``: "truncated" or "corrupt"; ``offset``:
    file offset (bytes) of the problem; ``reason``: what was found (no file name)."""

    def __init__(self, kind: str, offset: int, reason: str) -> None:
        super().__init__(f"{reason} (at byte {offset})")
        self.kind = kind
        self.offset = offset
        self.reason = reason


class Header(NamedTuple):
    profile: str
    library: str


class SchemaRec(NamedTuple):
    id: int
    name: str
    encoding: str
    data: bytes


class ChannelRec(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


class ChunkIndex:
    """The records of a chunk that holds only message records (``McapScan(index_chunks=True)``),
    as arrays in chunk order: channel id, log time (ns), payload offset and size (bytes
    into the decompressed chunk); ``u8``: the chunk's bytes as a uint8 array."""

    __slots__ = ("cid", "log_time", "offset", "size", "u8")

    def __init__(self, cid, log_time, offset, size, u8) -> None:
        self.cid, self.log_time, self.offset, self.size, self.u8 = cid, log_time, offset, size, u8

    def tuples(self) -> list:
        """The records as ``McapScan`` gives them otherwise: (channel id, log time, offset, size)."""
        return list(zip(self.cid.tolist(), self.log_time.tolist(), self.offset.tolist(), self.size.tolist()))


class ChunkUnit(NamedTuple):
    offset: int
    records: list | ChunkIndex
    data: bytes
    crc: Any = None  # McapScan(defer_chunk_crc=True): the chunk CRC still being checked (McapScan.verify)


class MessageUnit(NamedTuple):
    offset: int
    channel_id: int
    log_time_ns: int
    data: bytes


class MetadataRec(NamedTuple):
    name: str
    metadata: dict[str, str]


class AttachmentRec(NamedTuple):
    name: str
    size: int


class DataEnd(NamedTuple):
    crc_ok: bool
    offset: int = -1  # file offset (bytes) of the data-end record
    stored_crc: int = 0  # the CRC the record holds (0: the writer computed none)
    computed_crc: int = 0  # the data section's CRC as read (0 when CRCs are not validated)
    chunks: int = 0  # chunk records in the data section
    unchecked_chunks: int = 0  # of them written without a CRC of their own (0): not verified


class StatisticsRec(NamedTuple):
    channel_message_counts: dict[int, int]
    message_count: int


class FooterRec(NamedTuple):
    summary_crc_ok: bool
    offset: int = -1  # file offset (bytes) of the footer record
    stored_crc: int = 0  # the summary CRC the footer holds (0: the writer computed none)
    computed_crc: int = 0  # the summary section's CRC as read


class Malformed(Exception):
    """Internal: a record body does not parse (converted to ScanError "corrupt")."""


def parse_string(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise Malformed("string length runs past the record")
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise Malformed(f"string of {n} bytes runs past the record")
    try:
        return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError:
        raise Malformed("string is not UTF-8") from None


def parse_string_map(buf, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise Malformed("map length runs past the record")
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise Malformed(f"map of {n} bytes runs past the record")
    out: dict[str, str] = {}
    while pos < stop:
        k, pos = parse_string(buf, pos, stop)
        v, pos = parse_string(buf, pos, stop)
        out[k] = v
    return out, stop


def schema_record(buf, pos: int, end: int) -> SchemaRec:
    if pos + 2 > end:
        raise Malformed("schema record too short")
    (sid,) = U16.unpack_from(buf, pos)
    name, p = parse_string(buf, pos + 2, end)
    enc, p = parse_string(buf, p, end)
    if p + 4 > end:
        raise Malformed("schema data length runs past the record")
    (n,) = U32.unpack_from(buf, p)
    if p + 4 + n > end:
        raise Malformed(f"schema data of {n} bytes runs past the record")
    return SchemaRec(sid, name, enc, bytes(buf[p + 4:p + 4 + n]))


def channel_record(buf, pos: int, end: int) -> ChannelRec:
    if pos + 4 > end:
        raise Malformed("channel record too short")
    cid, sid = HH.unpack_from(buf, pos)
    topic, p = parse_string(buf, pos + 4, end)
    enc, p = parse_string(buf, p, end)
    meta, p = parse_string_map(buf, p, end)
    return ChannelRec(cid, sid, topic, enc, meta)


def statistics(body: bytes, length: int) -> StatisticsRec:
    """The statistics record's total and per-channel message counts; Malformed if short."""
    if length < STATS.size:
        raise Malformed("too short")
    msg_count, _s, _c, _a, _m, _ch, _t0, _t1, n = STATS.unpack_from(body, 0)
    p = STATS.size
    if p + n > length or n % 10:
        raise Malformed("channel counts run past the record")
    counts = {}
    for q in range(p, p + n, 10):
        (cid,) = U16.unpack_from(body, q)
        (cnt,) = U64.unpack_from(body, q + 2)
        counts[cid] = cnt
    return StatisticsRec(counts, msg_count)

