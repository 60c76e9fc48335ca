"""The field layout of the dpp protobuf messages, for the fast wire codec.

``spec(msg_name)`` describes one message of ``dpp.proto`` (looked up once from the
descriptors of the generated classes in ``ingest.recording.proto.dpp_pb2``): each field's
number, protobuf type, wire type, the numpy dtype of a fixed-width element, its
precomputed keys (tags) and its proto3 default; scalars (non-repeated fields) and
columns (repeated, packed) apart. The codec supports double, float, fixed64, uint64,
uint32, bool and string fields (no repeated strings or uint64s: dpp has none).
Encoding is in ingest.recording.wire, decoding in ingest.recording.wiredecode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from ingest.recording.proto import dpp_pb2
from pipeline.errors import RecordingError

T = FieldDescriptor
# protobuf field type -> (wire type of one element, numpy dtype for columns, default)
TYPES: dict[int, tuple[int, str | None, Any]] = {
    T.TYPE_DOUBLE: (1, "<f8", 0.0),
    T.TYPE_FLOAT: (5, "<f4", 0.0),
    T.TYPE_FIXED64: (1, "<u8", 0),
    T.TYPE_UINT64: (0, None, 0),
    T.TYPE_UINT32: (0, None, 0),
    T.TYPE_BOOL: (0, None, False),
    T.TYPE_STRING: (2, None, ""),
}
TYPE_NAMES = {
    T.TYPE_DOUBLE: "double",
    T.TYPE_FLOAT: "float",
    T.TYPE_FIXED64: "fixed64",
    T.TYPE_UINT64: "uint64",
    T.TYPE_UINT32: "uint32",
    T.TYPE_BOOL: "bool",
    T.TYPE_STRING: "string",
}
# dtype of decoded columns
OUT_DTYPE = {
    T.TYPE_DOUBLE: np.float64,
    T.TYPE_FLOAT: np.float32,
    T.TYPE_FIXED64: np.int64,
    T.TYPE_UINT64: np.uint64,
    T.TYPE_UINT32: np.uint32,
    T.TYPE_BOOL: np.bool_,
}
U32_MAX = 0xFFFFFFFF
U64_MAX = 0xFFFFFFFFFFFFFFFF


@dataclass(frozen=True)
class Field:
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
class Spec:
    full_name: str
    fields: tuple[Field, ...]  # in field-number order
    scalars: tuple[Field, ...]
    columns: tuple[Field, ...]
    by_number: dict[int, Field]
    scalar_names: frozenset[str]
    column_names: frozenset[str]


_SPECS: dict[str, Spec] = {}


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative int."""
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_LENGTH_CACHE: dict[int, bytes] = {}


def length_prefix(value: int) -> bytes:
    """Varint of a length, memoised (batches repeat the same few lengths)."""
    b = _LENGTH_CACHE.get(value)
    if b is None:
        b = varint(value)
        if len(_LENGTH_CACHE) < 65536:
            _LENGTH_CACHE[value] = b
    return b


def message_spec(msg_name: str) -> Spec:
    """The layout of a dpp message ("JointBatch" or "dpp.JointBatch"); RecordingError if unknown."""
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
        if fd.type not in TYPES:
            raise RecordingError(
                f"field {desc.full_name}.{fd.name} has protobuf type {fd.type}, which "
                f"ingest.recording.wire does not support (only {sorted(TYPE_NAMES.values())})"
            )
        wire_type, dtype, default = TYPES[fd.type]
        repeated = fd.is_repeated
        if repeated and fd.type in (T.TYPE_STRING, T.TYPE_UINT64):
            raise RecordingError(
                f"repeated field {desc.full_name}.{fd.name} of type {TYPE_NAMES[fd.type]} "
                "is not supported by ingest.recording.wire"
            )
        fields.append(
            Field(
                name=fd.name,
                number=fd.number,
                ftype=fd.type,
                repeated=repeated,
                wire_type=wire_type,
                dtype=dtype,
                tag=varint(fd.number << 3 | wire_type),
                packed_tag=varint(fd.number << 3 | 2),
                default=default,
                itemsize=np.dtype(dtype).itemsize if dtype else 0,
                where=f"{desc.full_name}.{fd.name}",
            )
        )
    fields_t = tuple(fields)
    spec = Spec(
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
    spec = message_spec(msg_name)
    return tuple(f.name for f in spec.scalars), tuple(f.name for f in spec.columns)


def message_class(msg_name: str):
    """The generated protobuf class of a dpp message ("JointBatch" or "dpp.JointBatch")."""
    return getattr(dpp_pb2, message_spec(msg_name).full_name.removeprefix("dpp."))
