"""A single-pass MCAP record scanner for bulk ingest: hashes, validates and locates.

``McapScan(f, size)`` reads an MCAP file front to back exactly once and yields one item
per top-level unit of the data section, in file order:

- ``Header(profile, library)``
- ``SchemaRec(id, name, encoding, data)`` and ``ChannelRec(id, schema_id, topic,
  message_encoding, metadata)`` (records outside chunks);
- ``ChunkUnit(offset, records, data)``: one verified chunk. ``offset`` is the file
  offset (bytes) of the chunk record's opcode; ``data`` the decompressed chunk content
  (bytes); ``records`` a list of ``SchemaRec``, ``ChannelRec`` and message tuples
  ``(channel_id, log_time_ns, data_offset, data_size)`` where the payload is
  ``data[data_offset:data_offset + data_size]`` (byte offsets into the decompressed
  chunk);
- ``MessageUnit(offset, channel_id, log_time_ns, data)``: a message outside any chunk
  (``offset``: file offset of its payload);
- ``MetadataRec(name, metadata)``; ``AttachmentRec(name, size)``;
- ``DataEnd(crc_ok, offset)`` when the data section ends (``crc_ok``: its CRC matched, or
  the file carries none); then, from the summary section, ``StatisticsRec(channel_message_counts,
  message_count)``; finally ``FooterRec(summary_crc_ok, offset)`` (offsets: of the record).

Everything the file holds is checked before it is yielded: record lengths against the
file size, chunk CRCs (over the decompressed bytes), the data-section CRC and the
summary CRC; chunk sizes are bounded (``MAX_CHUNK_BYTES``) so a damaged length field
cannot make the scanner allocate without limit. A problem raises ``ScanError`` whose
``kind`` is "truncated" (the file ends inside a record or before its footer: what a
crashed writer leaves) or "corrupt" (a CRC mismatch or a malformed record), with the
file ``offset`` (bytes) where it was found. Units already yielded stay valid: a
consumer that treats each unit atomically keeps an exact prefix of the recording.

The SHA-256 of the whole file and the data-section CRC are computed on the way, in a
helper thread that is handed every record as it is read (hashlib and zlib release the
GIL); ``sha256_hex()`` is available once ``drain()`` has read whatever the iteration left
unread. Units are produced as the file is read, so memory holds a few records at a time.
"""

from __future__ import annotations

import hashlib
import queue
import struct
import threading
import zlib
from typing import Any, Iterator, NamedTuple

import lz4.frame
import zstandard

from pipeline.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 256 << 20  # bytes: largest decompressed chunk accepted
MAX_RECORD_BYTES = 1 << 32  # bytes: largest record accepted (a damaged length is larger)

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_DATA_OPS = {OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA}
_SUMMARY_OPS = {OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS,
                OP_METADATA_INDEX, OP_SUMMARY_OFFSET}

_U8 = struct.Struct("<B")
_OPLEN = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_FULL_MSG = struct.Struct("<BQHIQQ")  # a message record's header and fields: 31 bytes
_CHUNK_HEAD = struct.Struct("<QQQII")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_HH = struct.Struct("<HH")
_FOOTER = struct.Struct("<QQI")
_STATS = struct.Struct("<QHIIIIQQI")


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


class ChunkUnit(NamedTuple):
    offset: int
    records: list
    data: bytes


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


class StatisticsRec(NamedTuple):
    channel_message_counts: dict[int, int]
    message_count: int


class FooterRec(NamedTuple):
    summary_crc_ok: bool
    offset: int = -1  # file offset (bytes) of the footer record


class _Malformed(Exception):
    """Internal: a record body does not parse (converted to ScanError "corrupt")."""


def _string(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Malformed("string length runs past the record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Malformed(f"string of {n} bytes runs past the record")
    try:
        return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError:
        raise _Malformed("string is not UTF-8") from None


def _string_map(buf, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise _Malformed("map length runs past the record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Malformed(f"map of {n} bytes runs past the record")
    out: dict[str, str] = {}
    while pos < stop:
        k, pos = _string(buf, pos, stop)
        v, pos = _string(buf, pos, stop)
        out[k] = v
    return out, stop


def _schema(buf, pos: int, end: int) -> SchemaRec:
    if pos + 2 > end:
        raise _Malformed("schema record too short")
    (sid,) = _U16.unpack_from(buf, pos)
    name, p = _string(buf, pos + 2, end)
    enc, p = _string(buf, p, end)
    if p + 4 > end:
        raise _Malformed("schema data length runs past the record")
    (n,) = _U32.unpack_from(buf, p)
    if p + 4 + n > end:
        raise _Malformed(f"schema data of {n} bytes runs past the record")
    return SchemaRec(sid, name, enc, bytes(buf[p + 4:p + 4 + n]))


def _channel(buf, pos: int, end: int) -> ChannelRec:
    if pos + 4 > end:
        raise _Malformed("channel record too short")
    cid, sid = _HH.unpack_from(buf, pos)
    topic, p = _string(buf, pos + 4, end)
    enc, p = _string(buf, p, end)
    meta, p = _string_map(buf, p, end)
    return ChannelRec(cid, sid, topic, enc, meta)


class _Hasher:
    """SHA-256 of every byte fed and CRC32 of the bytes fed with ``crc=True``, computed in
    a helper thread (hashlib and zlib release the GIL, so this overlaps the parsing). At
    most ``depth`` records wait in its queue."""

    BATCH_BYTES = 2 << 20  # bytes handed over at a time: few thread switches, a short wait at the end

    def __init__(self, depth: int = 8) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._batch: list = []
        self._batch_bytes = 0
        self._sha = hashlib.sha256()
        self._crc = 0
        self._hex: str | None = None
        self._thread = threading.Thread(target=self._run, name="dpp-scan-hash", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        update, crc32 = self._sha.update, zlib.crc32
        crc = 0
        get = self._queue.get
        while True:
            item = get()
            if item is None:
                break
            if type(item) is threading.Event:  # a request for the CRC so far
                self._crc = crc
                item.set()
                continue
            for head, head_crc, body, body_crc in item:
                update(head)
                if head_crc:
                    crc = crc32(head, crc)
                if body:
                    update(body)
                    if body_crc:
                        crc = crc32(body, crc)
        self._crc = crc

    def feed(self, head: bytes, head_crc: bool, body: bytes = b"", body_crc: bool = False) -> None:
        self._batch.append((head, head_crc, body, body_crc))
        self._batch_bytes += len(body) + len(head)
        if self._batch_bytes >= self.BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if self._batch:
            self._queue.put(self._batch)
            self._batch = []
            self._batch_bytes = 0

    def crc(self) -> int:
        """The CRC32 of every crc=True byte fed so far (waits for the thread)."""
        self._flush()
        done = threading.Event()
        self._queue.put(done)
        done.wait()
        return self._crc

    def finish(self) -> str:
        """Stop the thread; returns the hex SHA-256 (idempotent)."""
        if self._hex is None:
            self._flush()
            self._queue.put(None)
            self._thread.join()
            self._hex = self._sha.hexdigest()
        return self._hex


class McapScan:
    """Iterate the units of an open binary file of ``size`` bytes (see the module docstring).
    Call ``drain()`` when done (it also stops the hashing thread)."""

    def __init__(self, f, size: int, *, validate_crcs: bool = True) -> None:
        self._f = f
        self.size = size
        self.pos = 0  # bytes consumed
        self._validate = validate_crcs
        self._zstd = zstandard.ZstdDecompressor()
        self.finished = False  # the footer and trailing magic were read
        self.ends_with_magic = self._peek_tail()
        self._hasher = _Hasher()  # SHA-256 of the file, CRC of the data section

    # -- reading ----------------------------------------------------------------------

    def _peek_tail(self) -> bool:
        if self.size < 2 * len(MAGIC):
            return False
        here = self._f.tell()
        self._f.seek(self.size - len(MAGIC))
        tail = self._f.read(len(MAGIC))
        self._f.seek(here)
        return tail == MAGIC

    def _read(self, n: int) -> bytes:
        """Exactly ``n`` bytes (not yet hashed: the caller feeds them to the hasher)."""
        b = self._f.read(n)
        self.pos += len(b)
        if len(b) < n:
            self._hasher.feed(b, False)
            raise ScanError("truncated", self.pos, f"the file ends inside a record ({n - len(b)} bytes missing)")
        return b

    def _body(self, head: bytes, length: int, head_crc: bool, body_crc: bool) -> bytes:
        """Read a record's body and feed header and body to the hasher."""
        body = self._f.read(length)
        self.pos += len(body)
        self._hasher.feed(head, head_crc, body, body_crc)
        if len(body) < length:
            raise ScanError("truncated", self.pos, f"the file ends inside a record ({length - len(body)} bytes missing)")
        return body

    def drain(self) -> None:
        """Read (and hash) whatever is left of the file and finish the hash."""
        while True:
            b = self._f.read(1 << 22)
            if not b:
                break
            self._hasher.feed(b, False)
            self.pos += len(b)
        self._hasher.finish()

    def close(self) -> None:
        """Stop the hashing thread without reading further (after an unexpected error)."""
        self._hasher.finish()

    def sha256_hex(self) -> str:
        """Hex SHA-256 of the whole file, once the scan has ended and ``drain()`` was called."""
        return self._hasher.finish()

    def _truncated_or_corrupt(self, where: int, what: str) -> ScanError:
        # A record that does not fit in the file is what a cut-off file looks like; if the
        # file still ends with the MCAP magic its writer finished, so a length is damaged.
        if self.ends_with_magic:
            return ScanError("corrupt", where, f"{what}, although the file has its footer magic (a damaged length)")
        return ScanError("truncated", where, what)

    # -- iteration --------------------------------------------------------------------

    def __iter__(self) -> Iterator[Any]:
        if self.size == 0:
            raise ScanError("corrupt", 0, "empty file (0 bytes)")
        head = self._f.read(len(MAGIC))
        self._hasher.feed(head, True)
        self.pos = len(head)
        if head != MAGIC:
            if MAGIC.startswith(head):
                raise ScanError("truncated", 0, f"the file ends inside the MCAP magic ({len(head)} bytes)")
            raise ScanError("corrupt", 0, "not an MCAP file (no MCAP magic at the start)")
        in_data = True
        summary_crc = 0
        hasher = self._hasher
        while True:
            start = self.pos
            if start + 9 > self.size:
                if start == self.size:
                    raise self._truncated_or_corrupt(start, "the file ends before its footer (the writer did not finish)")
                raise self._truncated_or_corrupt(start, "the file ends inside a record header")
            head = self._read(9)
            op, length = _OPLEN.unpack(head)
            if length > MAX_RECORD_BYTES or start + 9 + length > self.size:
                hasher.feed(head, False)
                raise self._truncated_or_corrupt(start, f"record (opcode 0x{op:02x}) of {length} bytes runs past the end of the file")
            if in_data:
                if op == OP_DATA_END:
                    crc_before = hasher.crc() if self._validate else 0
                    body = self._body(head, length, False, False)
                    if length < 4:
                        raise ScanError("corrupt", start, "data-end record too short")
                    (want,) = _U32.unpack_from(body, 0)
                    ok = (not self._validate) or want == 0 or want == crc_before
                    in_data = False
                    summary_crc = 0
                    yield DataEnd(ok, start)
                    continue
                body = self._body(head, length, True, True)
                if op == OP_HEADER:
                    if start != len(MAGIC):
                        raise ScanError("corrupt", start, "a second header record")
                    try:
                        profile, p = _string(body, 0, length)
                        library, _ = _string(body, p, length)
                    except _Malformed as exc:
                        raise ScanError("corrupt", start, f"malformed header record ({exc})") from None
                    yield Header(profile, library)
                    continue
                if start == len(MAGIC):
                    raise ScanError("corrupt", start, f"expected a header record first, got opcode 0x{op:02x}")
                if op not in _DATA_OPS:
                    raise ScanError("corrupt", start, f"unexpected record opcode 0x{op:02x} in the data section")
                if op == OP_CHUNK:
                    yield self._chunk(start, body)
                    continue
                if op == OP_MESSAGE_INDEX:
                    continue  # indexes are not needed for a full pass
                try:
                    if op == OP_MESSAGE:
                        if length < 22:
                            raise _Malformed(f"message record of {length} bytes (< 22)")
                        cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
                        yield MessageUnit(start + 9 + 22, cid, log_time, body[22:])
                    elif op == OP_SCHEMA:
                        yield _schema(body, 0, length)
                    elif op == OP_CHANNEL:
                        yield _channel(body, 0, length)
                    elif op == OP_METADATA:
                        name, p = _string(body, 0, length)
                        meta, _ = _string_map(body, p, length)
                        yield MetadataRec(name, meta)
                    elif op == OP_ATTACHMENT:
                        # log_time u64, create_time u64, name str, media_type str, data u64+bytes, crc u32
                        name, _ = _string(body, 16, length)
                        yield AttachmentRec(name, length)
                except _Malformed as exc:
                    raise ScanError("corrupt", start, f"malformed record (opcode 0x{op:02x}): {exc}") from None
                continue
            # summary section
            body = self._body(head, length, False, False)
            if op == OP_FOOTER:
                if length < 20:
                    raise ScanError("corrupt", start, "footer record too short")
                _ss, _sos, want = _FOOTER.unpack_from(body, 0)
                summary_crc = zlib.crc32(head + body[:16], summary_crc)
                ok = (not self._validate) or want == 0 or want == summary_crc
                tail = self._f.read(len(MAGIC))
                hasher.feed(tail, False)
                self.pos += len(tail)
                if tail != MAGIC:
                    raise ScanError("corrupt", self.pos, "the footer is not followed by the MCAP magic")
                self.finished = True
                yield FooterRec(ok, start)
                return
            if op not in _SUMMARY_OPS:
                raise ScanError("corrupt", start, f"unexpected record opcode 0x{op:02x} in the summary section")
            summary_crc = zlib.crc32(body, zlib.crc32(head, summary_crc))
            if op == OP_STATISTICS:
                try:
                    yield self._statistics(body, length)
                except _Malformed as exc:
                    raise ScanError("corrupt", start, f"malformed statistics record: {exc}") from None

    @staticmethod
    def _statistics(body: bytes, length: int) -> StatisticsRec:
        if length < _STATS.size:
            raise _Malformed("too short")
        msg_count, _s, _c, _a, _m, _ch, _t0, _t1, n = _STATS.unpack_from(body, 0)
        p = _STATS.size
        if p + n > length or n % 10:
            raise _Malformed("channel counts run past the record")
        counts = {}
        for q in range(p, p + n, 10):
            (cid,) = _U16.unpack_from(body, q)
            (cnt,) = _U64.unpack_from(body, q + 2)
            counts[cid] = cnt
        return StatisticsRec(counts, msg_count)

    def _chunk(self, start: int, body: bytes) -> ChunkUnit:
        length = len(body)
        if length < _CHUNK_HEAD.size:
            raise ScanError("corrupt", start, "chunk record too short")
        _t0, _t1, usize, ucrc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        p = _CHUNK_HEAD.size
        if p + clen + 8 > length:
            raise ScanError("corrupt", start, "chunk compression name runs past the record")
        try:
            compression = body[p:p + clen].decode("ascii")
        except UnicodeDecodeError:
            compression = repr(body[p:p + clen])
        p += clen
        (dlen,) = _U64.unpack_from(body, p)
        p += 8
        if p + dlen > length:
            raise ScanError("corrupt", start, f"chunk data of {dlen} bytes runs past the record")
        if usize > MAX_CHUNK_BYTES:
            raise ScanError("corrupt", start, f"chunk of {usize} bytes decompressed exceeds the limit of {MAX_CHUNK_BYTES}")
        payload = body[p:p + dlen]
        data = self._decompress(start, compression, payload, usize)
        if self._validate and ucrc != 0:
            got = zlib.crc32(data)
            if got != ucrc:
                raise ScanError("corrupt", start, f"chunk CRC mismatch (stored 0x{ucrc:08x}, computed 0x{got:08x})")
        return ChunkUnit(start, self._chunk_records(start, data), data)

    def _decompress(self, start: int, compression: str, payload: bytes, usize: int) -> bytes:
        try:
            if compression == "":
                data = payload
            elif compression == "zstd":
                declared = zstandard.frame_content_size(payload)
                if declared > usize:
                    raise ScanError("corrupt", start, f"zstd frame declares {declared} bytes, the chunk {usize}")
                if declared >= 0:
                    data = self._zstd.decompress(payload)
                else:
                    data = self._zstd.decompress(payload, max_output_size=usize)
            elif compression == "lz4":
                data = lz4.frame.LZ4FrameDecompressor().decompress(payload, max_length=usize)
            else:
                raise ScanError("corrupt", start, f"unknown chunk compression {compression!r}")
        except ScanError:
            raise
        except Exception as exc:  # zstd / lz4 errors
            raise ScanError("corrupt", start, f"chunk does not decompress as {compression} ({exc})") from None
        if len(data) != usize:
            raise ScanError("corrupt", start, f"chunk decompressed to {len(data)} bytes, expected {usize}")
        return data

    @staticmethod
    def _chunk_records(start: int, data: bytes) -> list:
        records: list = []
        append = records.append
        n = len(data)
        p = 0
        oplen = _OPLEN.unpack_from
        full = _FULL_MSG.unpack_from
        last = n - _FULL_MSG.size
        try:
            while p < n:
                if p <= last:  # room for a whole message header: read it with the record header
                    op, ln, cid, _seq, log_time, _pub = full(data, p)
                    e = p + 9 + ln
                    if op == OP_MESSAGE and ln >= 22 and e <= n:
                        append((cid, log_time, p + 31, ln - 22))
                        p = e
                        continue
                if p + 9 > n:
                    raise _Malformed("record header runs past the chunk")
                op, ln = oplen(data, p)
                q = p + 9
                e = q + ln
                if e > n:
                    raise _Malformed(f"record (opcode 0x{op:02x}) of {ln} bytes runs past the chunk")
                if op == OP_MESSAGE:
                    if ln < 22:
                        raise _Malformed(f"message record of {ln} bytes (< 22)")
                    cid, _seq, log_time, _pub = _MSG.unpack_from(data, q)
                    append((cid, log_time, q + 22, ln - 22))
                elif op == OP_SCHEMA:
                    append(_schema(data, q, e))
                elif op == OP_CHANNEL:
                    append(_channel(data, q, e))
                else:
                    raise _Malformed(f"unexpected record opcode 0x{op:02x} inside a chunk")
                p = e
        except _Malformed as exc:
            raise ScanError("corrupt", start, f"malformed chunk content at chunk byte {p}: {exc}") from None
        return records


def read_chunk_data(f, chunk_offset: int, size_limit: int = MAX_CHUNK_BYTES) -> bytes:
    """Decompressed content of the chunk record at file offset ``chunk_offset`` (bytes) of
    an open binary file, CRC-checked; used to read frames lazily. Raises ScanError."""
    f.seek(chunk_offset)
    head = f.read(9)
    if len(head) < 9:
        raise ScanError("truncated", chunk_offset, "no chunk record at this offset (file too short)")
    op, length = _OPLEN.unpack(head)
    if op != OP_CHUNK:
        raise ScanError("corrupt", chunk_offset, f"expected a chunk record, found opcode 0x{op:02x}")
    if length > size_limit + 4096:
        raise ScanError("corrupt", chunk_offset, f"chunk record of {length} bytes exceeds the limit")
    body = f.read(length)
    if len(body) < length:
        raise ScanError("truncated", chunk_offset, "the file ends inside the chunk")
    scanner = McapScan.__new__(McapScan)
    scanner._validate = True
    scanner._zstd = zstandard.ZstdDecompressor()
    return scanner._chunk(chunk_offset, body).data


__all__ = [
    "AttachmentRec", "ChannelRec", "ChunkUnit", "DataEnd", "FooterRec", "Header", "McapScan", "MessageUnit",
    "MetadataRec", "SchemaRec", "ScanError", "StatisticsRec", "read_chunk_data", "MAX_CHUNK_BYTES",
]
