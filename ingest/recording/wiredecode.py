"""Decoding of the dpp protobuf messages from wire format into scalars and numpy columns.

``decode_batch`` reads a packed column with one ``numpy.frombuffer`` (fixed-width
types) or one vectorised varint pass (uint32), and accepts any valid encoding of the
message: packed or unpacked repeated fields, fields in any order, repeated occurrences
(the last scalar wins, columns concatenate), unknown fields skipped. Malformed data
raises ``RecordingError`` naming the message and field. Dtypes of the columns are listed
in ingest.recording.wire.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from ingest.recording.wirespec import OUT_DTYPE, TYPE_NAMES, U32_MAX, U64_MAX, Field, Spec, T, message_spec
from pipeline.errors import RecordingError


def _decode_varints(b: np.ndarray, where: str) -> np.ndarray:
    """uint64 values of a packed varint byte array (uint8)."""
    if b.size == 0:
        return np.zeros(0, dtype=np.uint64)
    if int(b.max()) < 0x80:
        return b.astype(np.uint64)
    ends = b < 0x80
    if not ends[-1]:
        raise RecordingError(f"{where}: packed varints end in the middle of a value")
    idx_end = np.flatnonzero(ends)
    starts = np.concatenate(([0], idx_end[:-1] + 1))
    lengths = idx_end - starts + 1
    if int(lengths.max()) > 10:
        raise RecordingError(f"{where}: varint longer than 10 bytes")
    group = np.repeat(np.arange(starts.size), lengths)
    shift = ((np.arange(b.size) - starts[group]) * 7).astype(np.uint64)
    vals = (b & 0x7F).astype(np.uint64) << shift
    return np.add.reduceat(vals, starts)


def _read_varint(data: bytes, pos: int, end: int, where: str) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise RecordingError(f"{where}: data ends inside a varint at byte {pos}")
        b = data[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift >= 70:
            raise RecordingError(f"{where}: varint longer than 10 bytes at byte {pos}")


def _skip(data: bytes, pos: int, end: int, wire_type: int, where: str) -> int:
    if wire_type == 0:
        return _read_varint(data, pos, end, where)[1]
    if wire_type == 1:
        pos += 8
    elif wire_type == 5:
        pos += 4
    elif wire_type == 2:
        length, pos = _read_varint(data, pos, end, where)
        pos += length
    else:
        raise RecordingError(f"{where}: unsupported wire type {wire_type} (groups are not used by dpp)")
    if pos > end:
        raise RecordingError(f"{where}: field runs past the end of the data ({pos} > {end} bytes)")
    return pos


def _scalar_value(f: Field, raw: int | bytes) -> Any:
    t = f.ftype
    if t == T.TYPE_DOUBLE:
        return struct.unpack("<d", raw)[0]
    if t == T.TYPE_FLOAT:
        return struct.unpack("<f", raw)[0]
    if t == T.TYPE_FIXED64:
        return struct.unpack("<Q", raw)[0]
    if t == T.TYPE_BOOL:
        return raw != 0
    if t == T.TYPE_UINT32:
        return raw & U32_MAX
    return raw & U64_MAX


def _packed(f: Field, data: bytes, pos: int, end: int, pieces: dict[str, list]) -> int:
    """Read one packed occurrence of the repeated field ``f`` (``pos``: after its key) into
    ``pieces``; returns the position after it."""
    length, pos = _read_varint(data, pos, end, f.where)
    stop = pos + length
    if stop > end:
        raise RecordingError(f"{f.where}: packed field of {length} bytes runs past the end of the data ({end} bytes)")
    size = f.itemsize
    if size:
        if length % size:
            raise RecordingError(
                f"{f.where}: packed {TYPE_NAMES[f.ftype]} field of {length} bytes, expected a multiple of {size}"
            )
        arr = np.frombuffer(data, dtype=f.dtype, count=length // size, offset=pos)
    else:
        arr = _decode_varints(np.frombuffer(data, dtype=np.uint8, count=length, offset=pos), f.where)
    lst = pieces.get(f.name)
    if lst is None:
        pieces[f.name] = [arr]
    else:
        lst.append(arr)
    return stop


def _element(f: Field, wt: int, data: bytes, pos: int, end: int, scalars: dict[str, Any],
             pieces: dict[str, list]) -> int:
    """Read one non-packed occurrence of ``f`` (a scalar, or one element of an unpacked
    repeated field); returns the position after it."""
    where = f.where
    if wt != f.wire_type:
        raise RecordingError(
            f"{where}: wire type {wt}, expected {f.wire_type} for {'repeated ' if f.repeated else ''}{TYPE_NAMES[f.ftype]}"
        )
    if wt == 0:
        raw, pos = _read_varint(data, pos, end, where)
    elif wt == 2:
        length, pos = _read_varint(data, pos, end, where)
        if pos + length > end:
            raise RecordingError(f"{where}: string of {length} bytes runs past the end of the data")
        try:
            scalars[f.name] = data[pos : pos + length].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{where}: expected UTF-8 text, got invalid bytes ({exc})") from None
        return pos + length
    else:
        size = 8 if wt == 1 else 4
        if pos + size > end:
            raise RecordingError(f"{where}: data ends inside a {size}-byte value")
        raw = data[pos : pos + size]
        pos += size
    value = _scalar_value(f, raw)
    if f.repeated:
        lst = pieces.setdefault(f.name, [])
        if lst and isinstance(lst[-1], list):
            lst[-1].append(value)
        else:
            lst.append([value])
    else:
        scalars[f.name] = value
    return pos


def _column(f: Field, parts: list | None) -> np.ndarray:
    """The decoded column of ``f`` from its pieces (arrays of packed runs, lists of
    unpacked elements), a writable copy in the dtype of ``OUT_DTYPE``."""
    if not parts:
        return np.zeros(0, dtype=OUT_DTYPE[f.ftype])
    arrays = []
    for p in parts:
        if isinstance(p, list):
            p = np.array(p, dtype=np.uint64 if f.dtype is None or f.ftype == T.TYPE_FIXED64 else f.dtype)
        arrays.append(p)
    arr = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
    if f.ftype == T.TYPE_BOOL:
        return arr != 0
    if f.ftype == T.TYPE_UINT32:
        return (arr.astype(np.uint64) & np.uint64(U32_MAX)).astype(np.uint32)
    if f.ftype == T.TYPE_FIXED64:
        return arr.astype(np.uint64, copy=False).view(np.int64).copy()
    return arr.astype(OUT_DTYPE[f.ftype], copy=True)


def decode_batch(msg_name: str, data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Parse a serialized dpp message into (scalars, columns).

    ``scalars`` maps every non-repeated field to its value (Python int/float/bool/str;
    proto3 default when absent); ``columns`` maps every repeated field to a flat numpy
    array (empty when absent); dtypes are listed in ingest.recording.wire. Accepts packed
    and unpacked repeated fields, fields in any order and unknown fields (skipped).
    Raises RecordingError naming the message and field when the data is malformed.
    """
    spec: Spec = message_spec(msg_name)
    data = bytes(data)
    end = len(data)
    scalars: dict[str, Any] = {f.name: f.default for f in spec.scalars}
    pieces: dict[str, list] = {}
    pos = 0
    name = spec.full_name
    by_number = spec.by_number
    while pos < end:
        key = data[pos]
        if key < 0x80:
            pos += 1
        else:
            key, pos = _read_varint(data, pos, end, name)
        number, wt = key >> 3, key & 7
        f = by_number.get(number)
        if f is None:
            pos = _skip(data, pos, end, wt, f"{name} unknown field {number}")
        elif f.repeated and wt == 2:
            pos = _packed(f, data, pos, end, pieces)
        else:
            pos = _element(f, wt, data, pos, end, scalars, pieces)
    return scalars, {f.name: _column(f, pieces.get(f.name)) for f in spec.columns}
