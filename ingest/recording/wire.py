"""Fast protobuf wire-format encoding/decoding of the columnar dpp messages.

The generated protobuf classes convert every element of a repeated field to a Python
object, which costs microseconds per sample. The dpp batch messages use only
fixed-width packed columns (fixed64 times, double, float, bool, small uint32 enums), so
a column is one tag, one length and a raw little-endian array: ``encode_batch`` writes
that directly from numpy arrays and ``decode_batch`` reads it back with
``numpy.frombuffer``. Field numbers and types come from the descriptors of the
generated classes in ``ingest.recording.proto.dpp_pb2`` (looked up once per message type).

Both functions work for every message of ``dpp.proto`` (batches and events); the
output parses with ``dpp_pb2.<Msg>.FromString`` and ``decode_batch`` accepts any valid
encoding of the message (packed or unpacked repeated fields, fields in any order,
repeated occurrences, unknown fields skipped).

Returned arrays (``decode_batch``): fixed64 columns as int64 (times in ns), double as
float64, float as float32, bool as bool, uint32 as uint32; every column is a writable
copy, flat (``var_diag`` has 6 entries per sample; reshape to (n, 6) yourself).
Scalars missing from the data get their proto3 defaults (0, 0.0, False, "").

The codec is three modules: the message layouts (ingest.recording.wirespec), encoding
(here) and decoding (ingest.recording.wiredecode); this module is the one to import.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from ingest.recording.wiredecode import decode_batch
from ingest.recording.wirespec import (TYPE_NAMES, U32_MAX, U64_MAX, Field, Spec, T, length_prefix, message_class,
                                       message_fields, message_spec, varint)
from pipeline.errors import RecordingError


# ---------------------------------------------------------------------------------------
# encoding


_SCALAR_CACHE: dict[tuple[str, type, Any], bytes] = {}


def _scalar_bytes(spec: Spec, f: Field, value: Any) -> bytes:
    """_encode_scalar, memoised for ints and strings (a batch's episode, camera and
    version repeat in every message; floats are not cached: 0.0 == -0.0)."""
    kind = type(value)
    if kind is not int and kind is not str:
        return _encode_scalar(spec, f, value)
    key = (f.where, kind, value)
    raw = _SCALAR_CACHE.get(key)
    if raw is None:
        raw = _encode_scalar(spec, f, value)
        if len(_SCALAR_CACHE) < 65536:
            _SCALAR_CACHE[key] = raw
    return raw


def _encode_scalar(spec: Spec, f: Field, value: Any) -> bytes:
    t = f.ftype
    where = f"{spec.full_name}.{f.name} ({TYPE_NAMES[t]})"
    if t == T.TYPE_STRING:
        if not isinstance(value, str):
            raise RecordingError(f"{where}: expected a str, got {type(value).__name__} {value!r}")
        raw = value.encode("utf-8")
        return f.tag + varint(len(raw)) + raw if raw else b""
    if t == T.TYPE_BOOL:
        if not isinstance(value, (bool, np.bool_, int, np.integer)):
            raise RecordingError(f"{where}: expected a bool, got {type(value).__name__} {value!r}")
        return f.tag + b"\x01" if bool(value) else b""
    if t == T.TYPE_DOUBLE or t == T.TYPE_FLOAT:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise RecordingError(f"{where}: expected a number, got {type(value).__name__} {value!r}") from None
        if t == T.TYPE_DOUBLE:
            raw = struct.pack("<d", v)
        else:
            try:
                raw = struct.pack("<f", v)
            except OverflowError:
                raw = struct.pack("<f", np.float32(v))  # out of float32 range: +-inf
        return b"" if not any(raw) else f.tag + raw
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RecordingError(f"{where}: expected an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    limit = U32_MAX if t == T.TYPE_UINT32 else U64_MAX
    if not 0 <= v <= limit:
        raise RecordingError(f"{where}: expected an integer in [0, {limit}], got {v}")
    if v == 0:
        return b""
    if t == T.TYPE_FIXED64:
        return f.tag + struct.pack("<Q", v)
    return f.tag + varint(v)


def _varint_array(values: np.ndarray) -> np.ndarray:
    """Packed varint bytes (uint8 array) of a non-negative integer array."""
    v = values.astype(np.uint64)
    nbytes = np.ones(v.shape, dtype=np.int64)
    for k in range(1, 10):
        nbytes += v >= np.uint64(1 << (7 * k))
    width = int(nbytes.max())
    out = np.empty((v.size, width), dtype=np.uint8)
    for k in range(width):
        byte = (v >> np.uint64(7 * k)) & np.uint64(0x7F)
        cont = nbytes > k + 1
        out[:, k] = byte.astype(np.uint8) | (cont.astype(np.uint8) << 7)
    mask = np.arange(width)[None, :] < nbytes[:, None]
    return out[mask]


_min = np.minimum.reduce
_I8 = np.dtype("<i8")
_U8 = np.dtype("<u8")


_FLOATS = {T.TYPE_DOUBLE: np.dtype("<f8"), T.TYPE_FLOAT: np.dtype("<f4")}


def _column_payload(spec: Spec, f: Field, value: Any) -> np.ndarray:
    """Raw little-endian packed payload of a column (a contiguous array)."""
    wire_float = _FLOATS.get(f.ftype)  # (not compared when None: np.dtype("f8") == None is True)
    if wire_float is not None and type(value) is np.ndarray and value.dtype == wire_float \
            and value.flags.c_contiguous:
        return value.reshape(-1)  # already the wire's floats, in order: as it is
    a = np.asarray(value).ravel()
    kind = a.dtype.kind
    t = f.ftype
    if t == T.TYPE_DOUBLE or t == T.TYPE_FLOAT:
        if kind not in "fiub":
            raise RecordingError(
                f"{spec.full_name}.{f.name} ({TYPE_NAMES[t]}): expected a numeric array, got dtype {a.dtype}"
            )
        return np.ascontiguousarray(a.astype(f.dtype, copy=False))
    if t == T.TYPE_FIXED64:
        if kind not in "iu":
            raise RecordingError(
                f"{spec.full_name}.{f.name} (fixed64): expected an integer array, got dtype {a.dtype}"
            )
        if kind == "i" and a.size and _min(a) < 0:
            raise RecordingError(
                f"{spec.full_name}.{f.name} (fixed64): expected non-negative values, got minimum {a.min()}"
            )
        if a.dtype == _I8:
            return np.ascontiguousarray(a).view(_U8)  # non-negative: same bits, no copy
        return np.ascontiguousarray(a.astype(_U8, copy=False))
    if t == T.TYPE_BOOL:
        if kind == "b":
            return np.ascontiguousarray(a).view(np.uint8)
        if kind not in "iuf":
            raise RecordingError(
                f"{spec.full_name}.{f.name} (bool): expected a bool array, got dtype {a.dtype}"
            )
        return (a != 0).view(np.uint8)
    # uint32 / uint64 varints
    if kind not in "iub":
        raise RecordingError(
            f"{spec.full_name}.{f.name} ({TYPE_NAMES[t]}): expected an integer array, got dtype {a.dtype}"
        )
    if a.size == 0:
        return a.astype(np.uint8)
    lo, hi = int(a.min()), int(a.max())
    limit = U32_MAX if t == T.TYPE_UINT32 else U64_MAX
    if lo < 0 or hi > limit:
        raise RecordingError(
            f"{spec.full_name}.{f.name} ({TYPE_NAMES[t]}): expected values in [0, {limit}], got range [{lo}, {hi}]"
        )
    if hi < 0x80:
        return a.astype(np.uint8)
    return _varint_array(a)


def encode_batch(msg_name: str, scalars: dict[str, Any], columns: dict[str, Any]) -> bytes:
    """Serialize a dpp message from scalar values and numpy columns, in wire format.

    ``msg_name``: e.g. "JointBatch" or "dpp.JointBatch". ``scalars``: values of the
    non-repeated fields (missing ones take proto3 defaults). ``columns``: arrays (any
    shape; flattened in C order) for the repeated fields; times as integer ns, values in
    the units of the field names. Fields are written in field-number order, repeated
    fields packed, zero-length columns and default scalars omitted, so the result is
    the same bytes protobuf's own serializer would produce for equal values.
    Raises RecordingError for unknown field names, wrong dtypes or out-of-range values.
    """
    spec = message_spec(msg_name)
    if not spec.scalar_names.issuperset(scalars):
        unknown = sorted(set(scalars) - spec.scalar_names)
        kind = "repeated (pass them in columns)" if spec.column_names.intersection(unknown) else "unknown"
        raise RecordingError(
            f"{spec.full_name}: {kind} scalar field(s) {unknown}; scalar fields are {sorted(spec.scalar_names)}"
        )
    if not spec.column_names.issuperset(columns):
        unknown = sorted(set(columns) - spec.column_names)
        kind = "non-repeated (pass them in scalars)" if spec.scalar_names.intersection(unknown) else "unknown"
        raise RecordingError(
            f"{spec.full_name}: {kind} column(s) {unknown}; repeated fields are {sorted(spec.column_names)}"
        )
    parts: list[Any] = []
    for f in spec.fields:
        if f.repeated:
            value = columns.get(f.name)
            if value is None:
                continue
            payload = _column_payload(spec, f, value)
            nbytes = payload.nbytes
            if nbytes == 0:
                continue
            parts.append(f.packed_tag)
            parts.append(length_prefix(nbytes))
            parts.append(payload)
        else:
            value = scalars.get(f.name)
            if value is None:
                continue
            raw = _scalar_bytes(spec, f, value)
            if raw:
                parts.append(raw)
    return b"".join(parts)


__all__ = ["decode_batch", "encode_batch", "message_class", "message_fields", "varint"]
