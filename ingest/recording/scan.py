"""A single-pass MCAP record scanner for bulk ingest: hashes, validates and locates.

``McapScan(f, size)`` reads an MCAP file front to back exactly once and yields one item
per top-level unit of the data section, in file order:

- ``Header(profile, library)``
- ``SchemaRec(id, name, encoding, data)`` and ``ChannelRec(id, schema_id, topic,
  message_encoding, metadata)`` (records outside chunks);
- ``ChunkUnit(offset, records, data)``: one verified chunk (with ``defer_chunk_crc=True``:
  one whose CRC is being computed on a helper thread while the consumer decodes it, which
  calls ``verify(unit)`` before it keeps anything of it). ``offset`` is the file
  offset (bytes) of the chunk record's opcode; ``data`` the decompressed chunk content
  (bytes); ``records`` a list of ``SchemaRec``, ``ChannelRec`` and message tuples
  ``(channel_id, log_time_ns, data_offset, data_size)`` where the payload is
  ``data[data_offset:data_offset + data_size]`` (byte offsets into the decompressed
  chunk); with ``index_chunks=True``, a chunk holding only message records gives them as
  one ``ChunkIndex`` of arrays instead (read by a compiled kernel,
  ``ingest.recording.chunkkernel.index_chunk``; any other chunk still gives the list);
- ``MessageUnit(offset, channel_id, log_time_ns, data)``: a message outside any chunk
  (``offset``: file offset of its payload);
- ``MetadataRec(name, metadata)``; ``AttachmentRec(name, size)``;
- ``DataEnd(crc_ok, offset, stored_crc, computed_crc, chunks, unchecked_chunks)`` when the data
  section ends (``crc_ok``: its CRC matched, or the file carries none; ``unchecked_chunks``: the
  chunks written without a CRC of their own, which nothing verified); then, from the summary
  section, ``StatisticsRec(channel_message_counts, message_count)``; finally
  ``FooterRec(summary_crc_ok, offset, stored_crc, computed_crc)`` (offsets: of the record).
  ``data_crc_problem``, ``summary_crc_problem`` and ``unverified_warning`` word them for a
  report (one wording for every reader).

Everything the file holds is checked before it is yielded: record lengths against the
file size, chunk CRCs (over the decompressed bytes; with ``defer_chunk_crc=True`` a
chunk's CRC is computed on a helper thread while the consumer decodes the chunk, and the
consumer calls ``verify(unit)``, which raises the mismatch, before it keeps anything of
it), the data-section CRC and the summary CRC; chunk sizes are bounded (``MAX_CHUNK_BYTES``) so a damaged length field
cannot make the scanner allocate without limit. A problem raises ``ScanError`` whose
``kind`` is "truncated" (the file ends inside a record or before its footer: what a
crashed writer leaves) or "corrupt" (a CRC mismatch or a malformed record), with the
file ``offset`` (bytes) where it was found. Units already yielded stay valid: a
consumer that treats each unit atomically keeps an exact prefix of the recording.

The SHA-256 of the whole file and the data-section CRC are computed on the way, in a
helper thread that is handed every record as it is read (hashlib and ISA-L release the
GIL); ``sha256_hex()`` is available once ``drain()`` has read whatever the iteration left
unread. Units are produced as the file is read, so memory holds a few records at a time.

The record layouts and units are in ingest.recording.mcaprecords (re-exported here), the
hashing thread in ingest.recording.scanhash.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any, Iterator

import lz4.frame
import numpy as np
import zstandard

from ingest.recording.crc import crc32
from ingest.recording.mcaprecords import (CHUNK_HEAD, DATA_OPS, FOOTER, FULL_MSG, MAGIC, MAX_CHUNK_BYTES, MAX_RECORD_BYTES,
                                          MSG, OP_ATTACHMENT, OP_CHANNEL, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_HEADER,
                                          OP_MESSAGE, OP_MESSAGE_INDEX, OP_METADATA, OP_SCHEMA, OP_STATISTICS, OPLEN,
                                          SUMMARY_OPS, U32, U64, AttachmentRec, ChannelRec, ChunkIndex, ChunkUnit, DataEnd, FooterRec,
                                          Header, Malformed, MessageUnit, MetadataRec, ScanError, SchemaRec,
                                          StatisticsRec, channel_record, ends_with_magic, parse_string, parse_string_map,
                                          schema_record, statistics)
from ingest.recording.scanhash import Hasher

_CRC = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="dpp-chunk-crc")  # crc32 releases the GIL


class McapScan:
    """Iterate the units of an open binary file of ``size`` bytes (see the module docstring).
    Call ``drain()`` when done (it also stops the hashing thread)."""

    def __init__(self, f, size: int, *, validate_crcs: bool = True, index_chunks: bool = False,
                 defer_chunk_crc: bool = False) -> None:
        self._f = f
        self._defer_crc = defer_chunk_crc
        self._index = None
        if index_chunks:  # numba loaded only by the readers that use it
            from ingest.recording.chunkkernel import OK, index_chunk

            self._index, self._index_ok = index_chunk, OK
        self.size = size
        self.pos = 0  # bytes consumed
        self._validate = validate_crcs
        self._zstd = zstandard.ZstdDecompressor()
        self.finished = False  # the footer and trailing magic were read
        self.chunks = 0  # chunk records read
        self.unchecked_chunks = 0  # of them stored with CRC 0 (allowed by MCAP: nothing to verify)
        self.ends_with_magic = ends_with_magic(f, size)
        self._hasher = Hasher()  # SHA-256 of the file, CRC of the data section
        self._peek = getattr(f, "peek", None)  # buffered files: runs of message indexes read at once

    # -- reading ----------------------------------------------------------------------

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

    def _skip_indexes(self) -> None:
        """Read and hash, in one read, the message-index records that follow whole in the
        file's read buffer (a chunk is followed by one per channel; a full pass needs none of
        them). Whatever does not fit, or is not a message index, is left for the loop."""
        buf = self._peek(1)
        n, p, room = len(buf), 0, self.size - self.pos
        unpack = U64.unpack_from
        while p + 9 <= n and buf[p] == OP_MESSAGE_INDEX:
            e = p + 9 + unpack(buf, p + 1)[0]
            if e > n or e > room:
                break
            p = e
        if p:
            self._hasher.feed(self._read(p), True)

    def _truncated_or_corrupt(self, where: int, what: str) -> ScanError:
        # A record that does not fit in the file is what a cut-off file looks like; if the
        # file still ends with the MCAP magic its writer finished, so a length is damaged.
        if self.ends_with_magic:
            return ScanError("corrupt", where, f"{what}, although the file has its footer magic (a damaged length)")
        return ScanError("truncated", where, what)

    def _next_record(self) -> tuple[int, bytes, int, int]:
        """(file offset, 9-byte header, opcode, body length) of the next record, checked
        to fit in the file (its body not read yet)."""
        start = self.pos
        if start + 9 > self.size:
            if start == self.size:
                raise self._truncated_or_corrupt(start, "the file ends before its footer (the writer did not finish)")
            raise self._truncated_or_corrupt(start, "the file ends inside a record header")
        head = self._read(9)
        op, length = OPLEN.unpack(head)
        if length > MAX_RECORD_BYTES or start + 9 + length > self.size:
            self._hasher.feed(head, False)
            raise self._truncated_or_corrupt(start, f"record (opcode 0x{op:02x}) of {length} bytes runs past the end of the file")
        return start, head, op, length

    # -- iteration --------------------------------------------------------------------

    def __iter__(self) -> Iterator[Any]:
        self._read_magic()
        while True:  # the data section
            start, head, op, length = self._next_record()
            if op == OP_DATA_END:
                yield self._data_end(start, head, length)
                break
            unit = self._data_unit(start, op, self._body(head, length, True, True), length)
            if unit is not None:
                yield unit
            elif op == OP_MESSAGE_INDEX and self._peek is not None:
                self._skip_indexes()
        summary_crc = 0
        while True:  # the summary section
            start, head, op, length = self._next_record()
            body = self._body(head, length, False, False)
            if op == OP_FOOTER:
                yield self._footer(start, head, body, length, summary_crc)
                return
            if op not in SUMMARY_OPS:
                raise ScanError("corrupt", start, f"unexpected record opcode 0x{op:02x} in the summary section")
            summary_crc = crc32(body, crc32(head, summary_crc))
            if op == OP_STATISTICS:
                try:
                    yield statistics(body, length)
                except Malformed as exc:
                    raise ScanError("corrupt", start, f"malformed statistics record: {exc}") from None

    def _read_magic(self) -> None:
        if self.size == 0:
            raise ScanError("corrupt", 0, "empty file (0 bytes)")
        head = self._f.read(len(MAGIC))
        self._hasher.feed(head, True)
        self.pos = len(head)
        if head != MAGIC:
            if MAGIC.startswith(head):
                raise ScanError("truncated", 0, f"the file ends inside the MCAP magic ({len(head)} bytes)")
            raise ScanError("corrupt", 0, "not an MCAP file (no MCAP magic at the start)")

    def _data_end(self, start: int, head: bytes, length: int) -> DataEnd:
        """The data-end record, its CRC checked against the CRC of the data section so far."""
        crc_before = self._hasher.crc() if self._validate else 0
        body = self._body(head, length, False, False)
        if length < 4:
            raise ScanError("corrupt", start, "data-end record too short")
        (want,) = U32.unpack_from(body, 0)
        return DataEnd((not self._validate) or want == 0 or want == crc_before, start, want, crc_before,
                       self.chunks, self.unchecked_chunks)

    def _data_unit(self, start: int, op: int, body: bytes, length: int) -> Any:
        """The unit of one record of the data section, None for a message index."""
        if op == OP_HEADER:
            if start != len(MAGIC):
                raise ScanError("corrupt", start, "a second header record")
            try:
                profile, p = parse_string(body, 0, length)
                library, _ = parse_string(body, p, length)
            except Malformed as exc:
                raise ScanError("corrupt", start, f"malformed header record ({exc})") from None
            return Header(profile, library)
        if start == len(MAGIC):
            raise ScanError("corrupt", start, f"expected a header record first, got opcode 0x{op:02x}")
        if op not in DATA_OPS:
            raise ScanError("corrupt", start, f"unexpected record opcode 0x{op:02x} in the data section")
        if op == OP_CHUNK:
            return self._chunk(start, body)
        if op == OP_MESSAGE_INDEX:
            return None  # indexes are not needed for a full pass
        try:
            if op == OP_MESSAGE:
                if length < 22:
                    raise Malformed(f"message record of {length} bytes (< 22)")
                cid, _seq, log_time, _pub = MSG.unpack_from(body, 0)
                return MessageUnit(start + 9 + 22, cid, log_time, body[22:])
            if op == OP_SCHEMA:
                return schema_record(body, 0, length)
            if op == OP_CHANNEL:
                return channel_record(body, 0, length)
            if op == OP_METADATA:
                name, p = parse_string(body, 0, length)
                meta, _ = parse_string_map(body, p, length)
                return MetadataRec(name, meta)
            if op == OP_ATTACHMENT:
                # log_time u64, create_time u64, name str, media_type str, data u64+bytes, crc u32
                name, _ = parse_string(body, 16, length)
                return AttachmentRec(name, length)
        except Malformed as exc:
            raise ScanError("corrupt", start, f"malformed record (opcode 0x{op:02x}): {exc}") from None
        return None

    def _footer(self, start: int, head: bytes, body: bytes, length: int, summary_crc: int) -> FooterRec:
        """The footer, its summary CRC checked, and the trailing magic."""
        if length < 20:
            raise ScanError("corrupt", start, "footer record too short")
        _ss, _sos, want = FOOTER.unpack_from(body, 0)
        summary_crc = crc32(head + body[:16], summary_crc)
        ok = (not self._validate) or want == 0 or want == summary_crc
        tail = self._f.read(len(MAGIC))
        self._hasher.feed(tail, False)
        self.pos += len(tail)
        if tail != MAGIC:
            raise ScanError("corrupt", self.pos, "the footer is not followed by the MCAP magic")
        self.finished = True
        return FooterRec(ok, start, want, summary_crc)

    def _chunk(self, start: int, body: bytes) -> ChunkUnit:
        length = len(body)
        if length < CHUNK_HEAD.size:
            raise ScanError("corrupt", start, "chunk record too short")
        _t0, _t1, usize, ucrc, clen = CHUNK_HEAD.unpack_from(body, 0)
        p = CHUNK_HEAD.size
        if p + clen + 8 > length:
            raise ScanError("corrupt", start, "chunk compression name runs past the record")
        try:
            compression = body[p:p + clen].decode("ascii")
        except UnicodeDecodeError:
            compression = repr(body[p:p + clen])
        p += clen
        (dlen,) = U64.unpack_from(body, p)
        p += 8
        if p + dlen > length:
            raise ScanError("corrupt", start, f"chunk data of {dlen} bytes runs past the record")
        if usize > MAX_CHUNK_BYTES:
            raise ScanError("corrupt", start, f"chunk of {usize} bytes decompressed exceeds the limit of {MAX_CHUNK_BYTES}")
        payload = memoryview(body)[p:p + dlen]  # (not copied: the decompressors read it in place)
        data = self._decompress(start, compression, payload, usize)
        crc = None
        self.chunks += 1
        self.unchecked_chunks += ucrc == 0
        if self._validate and ucrc != 0:
            if getattr(self, "_defer_crc", False):  # computed while the consumer decodes the chunk
                crc = (_CRC.submit(crc32, data), ucrc, start)
            else:
                _check_crc(crc32(data), ucrc, start)
        if self._index is not None:
            u8 = np.frombuffer(data, np.uint8)
            status, cid, t, off, size = self._index(u8)
            if status == self._index_ok:
                return ChunkUnit(start, ChunkIndex(cid, t, off, size, u8), data, crc)
        try:
            records = self._chunk_records(start, data)
        except ScanError:  # a damaged chunk is a CRC mismatch first, as when the CRC is checked at once
            self.verify(ChunkUnit(start, None, data, crc))
            raise
        return ChunkUnit(start, records, data, crc)

    @staticmethod
    def verify(unit: ChunkUnit) -> None:
        """Raise the ScanError of a chunk CRC mismatch for ``unit`` (its CRC computed on the
        helper thread: ``defer_chunk_crc``); nothing to do for a chunk checked already."""
        if unit.crc is not None:
            fut, want, start = unit.crc
            _check_crc(fut.result(), want, start)

    def _decompress(self, start: int, compression: str, payload: memoryview, usize: int) -> bytes:
        try:
            if compression == "":
                data = bytes(payload)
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
        oplen = OPLEN.unpack_from
        full = FULL_MSG.unpack_from
        last = n - FULL_MSG.size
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
                    raise Malformed("record header runs past the chunk")
                op, ln = oplen(data, p)
                q = p + 9
                e = q + ln
                if e > n:
                    raise Malformed(f"record (opcode 0x{op:02x}) of {ln} bytes runs past the chunk")
                if op == OP_MESSAGE:
                    if ln < 22:
                        raise Malformed(f"message record of {ln} bytes (< 22)")
                    cid, _seq, log_time, _pub = MSG.unpack_from(data, q)
                    append((cid, log_time, q + 22, ln - 22))
                elif op == OP_SCHEMA:
                    append(schema_record(data, q, e))
                elif op == OP_CHANNEL:
                    append(channel_record(data, q, e))
                else:
                    raise Malformed(f"unexpected record opcode 0x{op:02x} inside a chunk")
                p = e
        except Malformed as exc:
            raise ScanError("corrupt", start, f"malformed chunk content at chunk byte {p}: {exc}") from None
        return records


def data_crc_problem(rec: DataEnd) -> str | None:
    """What a data-section CRC mismatch means, with both values (None when it matched)."""
    if rec.crc_ok:
        return None
    head = f"data section CRC mismatch (stored 0x{rec.stored_crc:08x}, computed 0x{rec.computed_crc:08x})"
    if rec.unchecked_chunks:
        return (f"{head}: {rec.unchecked_chunks} of the {rec.chunks} chunks were written without a CRC of their "
                "own, so the damage may be in their rows, or in a record outside the chunks")
    return (f"{head}: every chunk's own CRC verified, so the damage is in a record outside the chunks "
            "(e.g. a message index or a metadata record)")


def summary_crc_problem(rec: FooterRec) -> str | None:
    """What a summary CRC mismatch means, with both values (None when it matched)."""
    if rec.summary_crc_ok:
        return None
    return (f"summary section CRC mismatch (stored 0x{rec.stored_crc:08x}, computed 0x{rec.computed_crc:08x}): "
            "the rows come from the data section, not from the summary")


def unverified_warning(rec: DataEnd) -> str | None:
    """A warning for a data section nothing of which could be verified: no CRC of its own and
    none in any of its chunks (allowed by MCAP). None otherwise."""
    if rec.stored_crc == 0 and rec.chunks and rec.unchecked_chunks == rec.chunks:
        return f"no CRCs in the data section nor in any of its {rec.chunks} chunks: nothing in it was verified"
    return None


def _check_crc(got: int, want: int, start: int) -> None:
    if got != want:
        raise ScanError("corrupt", start, f"chunk CRC mismatch (stored 0x{want:08x}, computed 0x{got:08x})")


def read_chunk_data(f, chunk_offset: int, size_limit: int = MAX_CHUNK_BYTES) -> bytes:
    """Decompressed content of the chunk record at file offset ``chunk_offset`` (bytes) of
    an open binary file, CRC-checked; used to read frames lazily. Raises ScanError."""
    f.seek(chunk_offset)
    head = f.read(9)
    if len(head) < 9:
        raise ScanError("truncated", chunk_offset, "no chunk record at this offset (file too short)")
    op, length = OPLEN.unpack(head)
    if op != OP_CHUNK:
        raise ScanError("corrupt", chunk_offset, f"expected a chunk record, found opcode 0x{op:02x}")
    if length > size_limit + 4096:
        raise ScanError("corrupt", chunk_offset, f"chunk record of {length} bytes exceeds the limit")
    body = f.read(length)
    if len(body) < length:
        raise ScanError("truncated", chunk_offset, "the file ends inside the chunk")
    scanner = McapScan.__new__(McapScan)
    scanner._validate = True
    scanner._index = None
    scanner._peek = None
    scanner._zstd = zstandard.ZstdDecompressor()
    scanner.chunks = scanner.unchecked_chunks = 0
    return scanner._chunk(chunk_offset, body).data


__all__ = [
    "AttachmentRec", "ChannelRec", "ChunkIndex", "ChunkUnit", "DataEnd", "FooterRec", "Header", "McapScan", "MessageUnit",
    "MetadataRec", "SchemaRec", "ScanError", "StatisticsRec", "read_chunk_data", "MAX_CHUNK_BYTES",
    "data_crc_problem", "summary_crc_problem", "unverified_warning",
]
