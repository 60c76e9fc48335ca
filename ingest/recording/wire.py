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
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from ingest.recording.proto import dpp_pb2
from pipeline.errors import RecordingError

_T = FieldDescriptor
# protobuf field type -> (wire type of one element, numpy dtype for columns, default)
_TYPES: dict[int, tuple[int, str | None, Any]] = {
    _T.TYPE_DOUBLE: (1, "<f8", 0.0),
    _T.TYPE_FLOAT: (5, "<f4", 0.0),
    _T.TYPE_FIXED64: (1, "<u8", 0),
    _T.TYPE_UINT64: (0, None, 0),
    _T.TYPE_UINT32: (0, None, 0),
    _T.TYPE_BOOL: (0, None, False),
    _T.TYPE_STRING: (2, None, ""),
}
_TYPE_NAMES = {
    _T.TYPE_DOUBLE: "double",
    _T.TYPE_FLOAT: "float",
    _T.TYPE_FIXED64: "fixed64",
    _T.TYPE_UINT64: "uint64",
    _T.TYPE_UINT32: "uint32",
    _T.TYPE_BOOL: "bool",
    _T.TYPE_STRING: "string",
}
# dtype of decoded columns
_OUT_DTYPE = {
    _T.TYPE_DOUBLE: np.float64,
    _T.TYPE_FLOAT: np.float32,
    _T.TYPE_FIXED64: np.int64,
    _T.TYPE_UINT64: np.uint64,
    _T.TYPE_UINT32: np.uint32,
    _T.TYPE_BOOL: np.bool_,
}
_U32_MAX = 0xFFFFFFFF
_U64_MAX = 0xFFFFFFFFFFFFFFFF


@dataclass(frozen=True)
class _Field:
    name: str
    number: int
    ftype: int
    repeated: bool
    wire_type: int  # wire type of one element
    dtype: str | None  # little-endian dtype of a fixed-width element
    tag: bytes  # key of one element (scalars, unpacked repeated)
    packed_tag: bytes  # key of a packed (length-delimited) repeated field
    default: Any
    itemsize: int  # bytes of a fixed-width element (0 for varints and strings)
    where: str  # "dpp.Msg.field", for error messages


@dataclass(frozen=True)
class _Spec:
    full_name: str
    fields: tuple[_Field, ...]  # in field-number order
    scalars: tuple[_Field, ...]
    columns: tuple[_Field, ...]
    by_number: dict[int, _Field]
    scalar_names: frozenset[str]
    column_names: frozenset[str]


_SPECS: dict[str, _Spec] = {}


def _varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative int."""
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


varint = _varint

_LENGTH_CACHE: dict[int, bytes] = {}


def _length(value: int) -> bytes:
    """Varint of a length, memoised (batches repeat the same few lengths)."""
    b = _LENGTH_CACHE.get(value)
    if b is None:
        b = _varint(value)
        if len(_LENGTH_CACHE) < 65536:
            _LENGTH_CACHE[value] = b
    return b


def _spec(msg_name: str) -> _Spec:
    spec = _SPECS.get(msg_name)
    if spec is not None:
        return spec
    short = msg_name.removeprefix("dpp.")
    desc = dpp_pb2.DESCRIPTOR.message_types_by_name.get(short)
    if desc is None:
        known = sorted(dpp_pb2.DESCRIPTOR.message_types_by_name)
        raise RecordingError(f"unknown dpp message {msg_name!r}: expected one of {known}")
    fields = []
    for fd in sorted(desc.fields, key=lambda f: f.number):
        if fd.type not in _TYPES:
            raise RecordingError(
                f"field {desc.full_name}.{fd.name} has protobuf type {fd.type}, which "
                f"ingest.recording.wire does not support (only {sorted(_TYPE_NAMES.values())})"
            )
        wire_type, dtype, default = _TYPES[fd.type]
        repeated = fd.is_repeated
        if repeated and fd.type in (_T.TYPE_STRING, _T.TYPE_UINT64):
            raise RecordingError(
                f"repeated field {desc.full_name}.{fd.name} of type {_TYPE_NAMES[fd.type]} "
                "is not supported by ingest.recording.wire"
            )
        fields.append(
            _Field(
                name=fd.name,
                number=fd.number,
                ftype=fd.type,
                repeated=repeated,
                wire_type=wire_type,
                dtype=dtype,
                tag=_varint(fd.number << 3 | wire_type),
                packed_tag=_varint(fd.number << 3 | 2),
                default=default,
                itemsize=np.dtype(dtype).itemsize if dtype else 0,
                where=f"{desc.full_name}.{fd.name}",
            )
        )
    fields_t = tuple(fields)
    spec = _Spec(
        full_name=desc.full_name,
        fields=fields_t,
        scalars=tuple(f for f in fields_t if not f.repeated),
        columns=tuple(f for f in fields_t if f.repeated),
        by_number={f.number: f for f in fields_t},
        scalar_names=frozenset(f.name for f in fields_t if not f.repeated),
        column_names=frozenset(f.name for f in fields_t if f.repeated),
    )
    _SPECS[msg_name] = spec
    return spec


def message_fields(msg_name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(scalar field names, repeated column names) of a dpp message, in field-number order.

    ``msg_name`` may be given with or without the ``dpp.`` prefix.
    """
    spec = _spec(msg_name)
    return tuple(f.name for f in spec.scalars), tuple(f.name for f in spec.columns)


# ---------------------------------------------------------------------------------------
# encoding


def _encode_scalar(spec: _Spec, f: _Field, value: Any) -> bytes:
    t = f.ftype
    where = f"{spec.full_name}.{f.name} ({_TYPE_NAMES[t]})"
    if t == _T.TYPE_STRING:
        if not isinstance(value, str):
            raise RecordingError(f"{where}: expected a str, got {type(value).__name__} {value!r}")
        raw = value.encode("utf-8")
        return f.tag + _varint(len(raw)) + raw if raw else b""
    if t == _T.TYPE_BOOL:
        if not isinstance(value, (bool, np.bool_, int, np.integer)):
            raise RecordingError(f"{where}: expected a bool, got {type(value).__name__} {value!r}")
        return f.tag + b"\x01" if bool(value) else b""
    if t == _T.TYPE_DOUBLE or t == _T.TYPE_FLOAT:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise RecordingError(f"{where}: expected a number, got {type(value).__name__} {value!r}") from None
        if t == _T.TYPE_DOUBLE:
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
    limit = _U32_MAX if t == _T.TYPE_UINT32 else _U64_MAX
    if not 0 <= v <= limit:
        raise RecordingError(f"{where}: expected an integer in [0, {limit}], got {v}")
    if v == 0:
        return b""
    if t == _T.TYPE_FIXED64:
        return f.tag + struct.pack("<Q", v)
    return f.tag + _varint(v)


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


def _column_payload(spec: _Spec, f: _Field, value: Any) -> np.ndarray:
    """Raw little-endian packed payload of a column (a contiguous array)."""
    a = np.asarray(value).ravel()
    kind = a.dtype.kind
    t = f.ftype
    if t == _T.TYPE_DOUBLE or t == _T.TYPE_FLOAT:
        if kind not in "fiub":
            raise RecordingError(
                f"{spec.full_name}.{f.name} ({_TYPE_NAMES[t]}): expected a numeric array, got dtype {a.dtype}"
            )
        return np.ascontiguousarray(a.astype(f.dtype, copy=False))
    if t == _T.TYPE_FIXED64:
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
    if t == _T.TYPE_BOOL:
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
            f"{spec.full_name}.{f.name} ({_TYPE_NAMES[t]}): expected an integer array, got dtype {a.dtype}"
        )
    if a.size == 0:
        return a.astype(np.uint8)
    lo, hi = int(a.min()), int(a.max())
    limit = _U32_MAX if t == _T.TYPE_UINT32 else _U64_MAX
    if lo < 0 or hi > limit:
        raise RecordingError(
            f"{spec.full_name}.{f.name} ({_TYPE_NAMES[t]}): expected values in [0, {limit}], got range [{lo}, {hi}]"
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
    spec = _spec(msg_name)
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
            parts.append(_length(nbytes))
            parts.append(payload)
        else:
            value = scalars.get(f.name)
            if value is None:
                continue
            raw = _encode_scalar(spec, f, value)
            if raw:
                parts.append(raw)
    return b"".join(parts)


# ---------------------------------------------------------------------------------------
# decoding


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


def _scalar_value(f: _Field, raw: int | bytes) -> Any:
    t = f.ftype
    if t == _T.TYPE_DOUBLE:
        return struct.unpack("<d", raw)[0]
    if t == _T.TYPE_FLOAT:
        return struct.unpack("<f", raw)[0]
    if t == _T.TYPE_FIXED64:
        return struct.unpack("<Q", raw)[0]
    if t == _T.TYPE_BOOL:
        return raw != 0
    if t == _T.TYPE_UINT32:
        return raw & _U32_MAX
    return raw & _U64_MAX


def decode_batch(msg_name: str, data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Parse a serialized dpp message into (scalars, columns).

    ``scalars`` maps every non-repeated field to its value (Python int/float/bool/str;
    proto3 default when absent); ``columns`` maps every repeated field to a flat numpy
    array (empty when absent); dtypes are listed in the module docstring. Accepts packed
    and unpacked repeated fields, fields in any order and unknown fields (skipped).
    Raises RecordingError naming the message and field when the data is malformed.
    """
    spec = _spec(msg_name)
    data = bytes(data)
    end = len(data)
    scalars: dict[str, Any] = {f.name: f.default for f in spec.scalars}
    pieces: dict[str, list] = {}
    pos = 0
    name = spec.full_name
    while pos < end:
        key = data[pos]
        if key < 0x80:
            pos += 1
        else:
            key, pos = _read_varint(data, pos, end, name)
        number, wt = key >> 3, key & 7
        f = spec.by_number.get(number)
        if f is None:
            pos = _skip(data, pos, end, wt, f"{name} unknown field {number}")
            continue
        if f.repeated and wt == 2:
            length, pos = _read_varint(data, pos, end, f.where)
            stop = pos + length
            if stop > end:
                raise RecordingError(
                    f"{f.where}: packed field of {length} bytes runs past the end of the data ({end} bytes)"
                )
            size = f.itemsize
            if size:
                if length % size:
                    raise RecordingError(
                        f"{f.where}: packed {_TYPE_NAMES[f.ftype]} field of {length} bytes, expected a multiple of {size}"
                    )
                arr = np.frombuffer(data, dtype=f.dtype, count=length // size, offset=pos)
            else:
                arr = _decode_varints(np.frombuffer(data, dtype=np.uint8, count=length, offset=pos), f.where)
            lst = pieces.get(f.name)
            if lst is None:
                pieces[f.name] = [arr]
            else:
                lst.append(arr)
            pos = stop
            continue
        where = f.where
        if wt != f.wire_type:
            raise RecordingError(
                f"{where}: wire type {wt}, expected {f.wire_type} for {'repeated ' if f.repeated else ''}{_TYPE_NAMES[f.ftype]}"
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
            pos += length
            continue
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
    columns: dict[str, np.ndarray] = {}
    for f in spec.columns:
        out_dtype = _OUT_DTYPE[f.ftype]
        parts = pieces.get(f.name)
        if not parts:
            columns[f.name] = np.zeros(0, dtype=out_dtype)
            continue
        arrays = []
        for p in parts:
            if isinstance(p, list):
                p = np.array(p, dtype=np.uint64 if f.dtype is None or f.ftype == _T.TYPE_FIXED64 else f.dtype)
            arrays.append(p)
        arr = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
        if f.ftype == _T.TYPE_BOOL:
            arr = arr != 0
        elif f.ftype == _T.TYPE_UINT32:
            arr = (arr.astype(np.uint64) & np.uint64(_U32_MAX)).astype(np.uint32)
        elif f.ftype == _T.TYPE_FIXED64:
            arr = arr.astype(np.uint64, copy=False).view(np.int64).copy()
        else:
            arr = arr.astype(out_dtype, copy=True)
        columns[f.name] = arr
    return scalars, columns


def message_class(msg_name: str):
    """The generated protobuf class of a dpp message ("JointBatch" or "dpp.JointBatch")."""
    return getattr(dpp_pb2, _spec(msg_name).full_name.removeprefix("dpp."))
