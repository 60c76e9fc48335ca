"""Batch messages packed straight from rows of a structured array, in one compiled call.

The recorder's general path (``Recorder.add_*``) takes one array per argument, checks and
copies each (ingest.recording.samples), keeps a dict of wire columns per batch piece and
encodes a message column by column (``wire.encode_batch``): some fifteen numpy calls per
message, which for the simulator's ~20 batch messages per simulated second was most of the
recording's time. ``RowLayout`` describes once how the fields of a structured dtype (the
simulator's segment streams, ``pipeline.segments``) map onto the wire columns of a batch
message; ``Rows`` is a run of such rows with their log times, which the batching keeps as a
piece (sliced and joined as one array); ``Rows.encode`` writes the message in one call of
``_pack``, giving the bytes ``wire.encode_batch`` gives for the columns ``Rows.columns()``
(the same columns the general path builds; tests/test_rowpack.py compares them).

Column sources (``RowLayout`` spec values):

- ``("time",)``: the rows' log times (int64 ns, the ``t_ns`` handed with the rows);
- ``("f8", field)`` or ``("f8", field, j)``: a float64 field (element j of a sub-array
  field), written as the wire's double or float (float32, rounded as numpy's cast);
  ``("f8", field, None)`` every element of a sub-array field, in row order (var_diag);
- ``("bool", field)``: a bool field;
- ``("ns", field)``: an int64 ns field plus the rows' time offset (``Rows.t0_ns``),
  non-negative, as fixed64;
- ``("enum", field, limit)``: an int64 field in [0, limit) (limit <= 128: one varint
  byte each), as uint32;
- ``("const", value)`` or ``("const", value, k)``: the same value in every row (float or
  bool; k values a row, as the general path's (n, k) zeros of the truth's var_diag).

Anything out of range (a negative time, an enum outside its range) is reported by the
kernel and raised as RecordingError naming the topic and the column.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from numba import njit

from ingest.recording import wire
from ingest.recording.wirespec import T, message_spec
from pipeline.errors import RecordingError

# column ops of the kernel
OP_TIME, OP_F8, OP_F8_F4, OP_BOOL, OP_NS, OP_ENUM, OP_CONST8, OP_CONST4, OP_CONST1 = range(9)
_WIDTH = {OP_TIME: 8, OP_F8: 8, OP_F8_F4: 4, OP_BOOL: 1, OP_NS: 8, OP_ENUM: 1, OP_CONST8: 8, OP_CONST4: 4,
          OP_CONST1: 1}
# layout row: tag, op, elements per row, source byte offset, source stride between elements, parameter
L_TAG, L_OP, L_K, L_OFF, L_STRIDE, L_PAR = range(6)


# The kernel indexes with unsigned integers throughout: numba checks a signed index for a
# negative value (counted from the end) at every access, which kept LLVM from merging the
# byte loads and stores of an element (3.7x slower); mixing signed and unsigned integers would
# make numba compute in floats, so every index below is a uint64.
@njit(cache=True, nogil=True, inline="always")
def _load8(b, i, o):
    """The 8 bytes at b[i, o:o + 8] as a little-endian uint64 (one unaligned load once
    LLVM has combined the byte loads)."""
    x = np.uint64(0)
    for k in range(np.uint64(8)):
        x |= np.uint64(b[i, o + k]) << (k * np.uint64(8))
    return x


@njit(cache=True, nogil=True, inline="always")
def _store(out, pos, x, width):
    """The low ``width`` bytes of the uint64 x at out[pos:pos + width], little-endian."""
    for k in range(width):
        out[pos + k] = np.uint8((x >> (k * np.uint64(8))) & np.uint64(0xFF))


@njit(cache=True, nogil=True, inline="always")
def col_width(op):
    """Bytes of one value of a column op."""
    if op == 0 or op == 1 or op == 4 or op == 6:
        return np.uint64(8)
    if op == 2 or op == 7:
        return np.uint64(4)
    return np.uint64(1)


@njit(cache=True, nogil=True, inline="always")
def put_varint(out, pos, v):
    """The varint of the uint64 v at out[pos:]; returns the position after it."""
    while v >= np.uint64(0x80):
        out[pos] = np.uint8((v & np.uint64(0x7F)) | np.uint64(0x80))
        v >>= np.uint64(7)
        pos += np.uint64(1)
    out[pos] = np.uint8(v)
    return pos + np.uint64(1)


@njit(cache=True, nogil=True, inline="always")
def col_values(out, pos, rows, t_ns, t0_ns, lay, c, i0, i1):
    """The values of column ``c`` of ``lay`` for rows[i0:i1] (uint8 (n, itemsize), their log
    times t_ns) at out[pos:]; returns the position after them, or 2**64 - 1 where a value is
    out of range."""
    bad = np.uint64(0xFFFFFFFFFFFFFFFF)
    op = lay[c, 1]
    k, off, stride = np.uint64(lay[c, 2]), np.uint64(lay[c, 3]), np.uint64(lay[c, 4])
    par = lay[c, 5]
    w8, w4, w1 = np.uint64(8), np.uint64(4), np.uint64(1)
    if op == 0:  # the log times
        for i in range(i0, i1):
            if t_ns[i] < 0:
                return bad
            _store(out, pos, np.uint64(t_ns[i]), w8)
            pos += w8
    elif op == 1:  # float64 as double
        for i in range(i0, i1):
            o = off
            for e in range(k):
                _store(out, pos, _load8(rows, i, o), w8)
                pos += w8
                o += stride
    elif op == 2:  # float64 as float
        f8 = np.empty(1, np.float64)
        f8u = f8.view(np.uint64)
        f4 = np.empty(1, np.float32)
        f4u = f4.view(np.uint32)
        for i in range(i0, i1):
            o = off
            for e in range(k):
                f8u[0] = _load8(rows, i, o)
                f4[0] = np.float32(f8[0])
                _store(out, pos, np.uint64(f4u[0]), w4)
                pos += w4
                o += stride
    elif op == 3:  # bool
        for i in range(i0, i1):
            out[pos] = np.uint8(1) if rows[i, off] != 0 else np.uint8(0)
            pos += w1
    elif op == 4:  # int64 ns + the offset
        for i in range(i0, i1):
            x = np.int64(_load8(rows, i, off)) + t0_ns
            if x < 0:
                return bad
            _store(out, pos, np.uint64(x), w8)
            pos += w8
    elif op == 5:  # small enum as one varint byte
        for i in range(i0, i1):
            x = np.int64(_load8(rows, i, off))
            if x < 0 or x >= par:
                return bad
            out[pos] = np.uint8(x)
            pos += w1
    else:  # constants: par holds the value's bits
        x = np.uint64(par)
        width = col_width(op)
        for i in range((i1 - i0) * k):
            _store(out, pos, x, width)
            pos += width
    return pos


@njit(cache=True, nogil=True)
def _pack(out, rows, t_ns, t0_ns, lay):
    """Write the packed columns of ``lay`` for the rows (uint8 (n, itemsize)) into ``out``;
    returns the bytes written, or -(1 + column) where a value is out of range."""
    n = np.uint64(rows.shape[0])
    pos = np.uint64(0)
    zero = np.uint64(0)
    for c in range(lay.shape[0]):
        pos = put_varint(out, pos, np.uint64(lay[c, 0]))
        pos = put_varint(out, pos, n * np.uint64(lay[c, 2]) * col_width(lay[c, 1]))
        pos = col_values(out, pos, rows, t_ns, t0_ns, lay, c, zero, n)
        if pos == np.uint64(0xFFFFFFFFFFFFFFFF):
            return -(1 + c)
    return np.int64(pos)


class RowLayout:
    """How the rows of ``dtype`` fill the columns of the batch message ``schema_name``
    (``spec``: wire column name -> source, see the module docstring; every column of the
    message given once). ``topic`` names the channel in errors."""

    def __init__(self, topic: str, schema_name: str, dtype: np.dtype, spec: dict[str, tuple]) -> None:
        self.topic, self.schema_name, self.dtype = topic, schema_name, np.dtype(dtype)
        self.msg = message_spec(schema_name)
        cols = self.msg.columns
        if set(spec) != {f.name for f in cols}:
            raise ValueError(f"{topic}: layout columns {sorted(spec)} are not the columns of {schema_name} "
                             f"{sorted(f.name for f in cols)}")
        first, last = cols[0].number, cols[-1].number
        if any(not f.repeated and first < f.number < last for f in self.msg.fields):
            raise ValueError(f"{schema_name}: a scalar field between its columns (not supported)")
        self.before = tuple(f for f in self.msg.scalars if f.number < first)
        self.after = tuple(f for f in self.msg.scalars if f.number > last)
        self.spec = dict(spec)
        rows = []
        for f in cols:
            rows.append(self._row(f, spec[f.name]))
        self.table = np.array(rows, dtype=np.int64).reshape(-1, 6)
        self.names = tuple(f.name for f in cols)
        self._bound = sum(_WIDTH[int(r[L_OP])] * int(r[L_K]) for r in self.table)
        # the field of the mode / behaviour index (its last value: Recorder's switch tracking)
        mode = spec.get("mode")
        self.mode_field = mode[1] if mode is not None and mode[0] == "enum" else None
        self._ends: dict[tuple, tuple[bytes, bytes]] = {}  # exact scalars -> (head, tail) bytes

    def _row(self, f, src: tuple) -> list[int]:
        tag = f.packed_tag
        if len(tag) != 1:
            raise ValueError(f"{f.where}: field number too large for a one-byte key")
        kind = src[0]
        want = {T.TYPE_DOUBLE: "double", T.TYPE_FLOAT: "float", T.TYPE_FIXED64: "fixed64", T.TYPE_BOOL: "bool",
                T.TYPE_UINT32: "uint32"}.get(f.ftype)
        bad = ValueError(f"{self.topic} {f.where} ({want}): source {src!r} does not fit")
        if kind == "time":
            if want != "fixed64":
                raise bad
            return [tag[0], OP_TIME, 1, 0, 0, 0]
        if kind == "const":
            value, k = src[1], int(src[2]) if len(src) > 2 else 1
            if want == "double":
                return [tag[0], OP_CONST8, k, 0, 0, int(np.array(float(value), "<f8").view("<i8"))]
            if want == "float":
                return [tag[0], OP_CONST4, k, 0, 0, int(np.array(float(value), "<f4").view("<i4")) & 0xFFFFFFFF]
            if want == "bool":
                return [tag[0], OP_CONST1, k, 0, 0, 1 if value else 0]
            raise bad
        name = src[1]
        ftype, off = self.dtype.fields[name][:2]
        base = ftype.base
        shape = ftype.shape
        if kind == "f8":
            if base != np.dtype("<f8") or want not in ("double", "float"):
                raise bad
            op = OP_F8 if want == "double" else OP_F8_F4
            j = src[2] if len(src) > 2 else 0
            if j is None:  # every element, in row order
                k = int(np.prod(shape)) if shape else 1
                return [tag[0], op, k, off, 8, 0]
            if shape:
                if not 0 <= j < shape[0] or len(shape) != 1:
                    raise bad
                return [tag[0], op, 1, off + 8 * j, 8, 0]
            return [tag[0], op, 1, off, 8, 0]
        if shape:
            raise bad
        if kind == "bool":
            if base != np.dtype("?") or want != "bool":
                raise bad
            return [tag[0], OP_BOOL, 1, off, 1, 0]
        if kind == "ns":
            if base != np.dtype("<i8") or want != "fixed64":
                raise bad
            return [tag[0], OP_NS, 1, off, 8, 0]
        if kind == "enum":
            limit = int(src[2])
            if base != np.dtype("<i8") or want != "uint32" or not 0 < limit <= 0x80:
                raise bad
            return [tag[0], OP_ENUM, 1, off, 8, limit]
        raise bad

    def ends(self, scalars: dict[str, Any]) -> tuple[bytes, bytes]:
        """The bytes of a message's scalar fields before and after its columns."""
        key = _exact(scalars)
        ends = self._ends.get(key) if key is not None else None
        if ends is None:
            spec = self.msg
            ends = (b"".join([_scalar(spec, f, scalars) for f in self.before]),
                    b"".join([_scalar(spec, f, scalars) for f in self.after]))
            if key is not None and len(self._ends) < 4096:
                self._ends[key] = ends
        return ends

    def rows(self, rows: np.ndarray, t_ns: np.ndarray, t0_ns: int = 0) -> "Rows":
        """The rows (an array of ``dtype``) with their log times (int64 ns)."""
        if rows.dtype != self.dtype:
            raise RecordingError(f"{self.topic}: expected rows of dtype {self.dtype}, got {rows.dtype}")
        return Rows(self, rows, t_ns, int(t0_ns))


class Rows:
    """Rows of one ``RowLayout`` with their log times, a piece of a batch (see the module
    docstring): ``rows[i0:i1]`` slices both, ``Rows.join`` concatenates pieces."""

    __slots__ = ("layout", "rows", "t_ns", "t0_ns")

    def __init__(self, layout: RowLayout, rows: np.ndarray, t_ns: np.ndarray, t0_ns: int) -> None:
        if rows.ndim != 1 or t_ns.ndim != 1 or rows.shape[0] != t_ns.shape[0]:  # the kernel checks no index
            raise RecordingError(f"batch rows: expected one log time per row, got {rows.shape} rows "
                                 f"and {t_ns.shape} log times")
        self.layout, self.rows, self.t_ns, self.t0_ns = layout, rows, t_ns, t0_ns

    def __len__(self) -> int:
        return self.t_ns.size

    def __getitem__(self, s: slice) -> "Rows":
        return Rows(self.layout, self.rows[s], self.t_ns[s], self.t0_ns)

    @staticmethod
    def join(pieces: list["Rows"]) -> "Rows | None":
        """One run of consecutive pieces, or None when they have other layouts or time
        offsets (then join their ``columns()``)."""
        p0 = pieces[0]
        if any(p.layout is not p0.layout or p.t0_ns != p0.t0_ns for p in pieces):
            return None
        return Rows(p0.layout, np.concatenate([p.rows for p in pieces]),
                    np.concatenate([p.t_ns for p in pieces]), p0.t0_ns)

    def encode(self, scalars: dict[str, Any]) -> bytes:
        """The batch message of these rows and the batch's ``scalars`` (wire bytes)."""
        lay = self.layout
        rows = self.rows if self.rows.flags.c_contiguous else np.ascontiguousarray(self.rows)
        n = rows.shape[0]
        head, tail = lay.ends(scalars)
        h = len(head)
        out = np.empty(h + lay._bound * n + 11 * len(lay.names) + len(tail), dtype=np.uint8)
        t = self.t_ns if self.t_ns.dtype == np.int64 and self.t_ns.flags.c_contiguous \
            else np.ascontiguousarray(self.t_ns, dtype=np.int64)
        pos = _pack(out[h:], rows.view(np.uint8).reshape(n, lay.dtype.itemsize), t, self.t0_ns, lay.table)
        if pos < 0:
            name = lay.names[-pos - 1]
            raise RecordingError(f"{lay.topic}: column {name} out of range: {self.columns()[name]!r}")
        if h:
            out[:h] = np.frombuffer(head, np.uint8)
        end = h + pos
        if tail:
            out[end:end + len(tail)] = np.frombuffer(tail, np.uint8)
            end += len(tail)
        return out[:end].tobytes()

    def columns(self) -> dict[str, np.ndarray]:
        """The wire columns of these rows as arrays (what the general path's
        ``wire.encode_batch`` takes), computed in numpy."""
        lay, r = self.layout, self.rows
        n = len(self)
        out: dict[str, np.ndarray] = {}
        for f in lay.msg.columns:
            src = lay.spec[f.name]
            kind = src[0]
            if kind == "time":
                out[f.name] = self.t_ns.astype(np.int64)
            elif kind == "const":
                k = int(src[2]) if len(src) > 2 else 1
                dt = bool if f.ftype == T.TYPE_BOOL else np.float32 if f.ftype == T.TYPE_FLOAT else np.float64
                out[f.name] = np.full((n, k) if k > 1 else n, src[1], dtype=dt)
            elif kind == "f8":
                a = r[src[1]]
                j = src[2] if len(src) > 2 else 0
                if j is None:
                    a = a.reshape(n, -1)
                elif a.ndim > 1:
                    a = a[:, j]
                out[f.name] = a.astype(np.float32 if f.ftype == T.TYPE_FLOAT else np.float64)
            elif kind == "bool":
                out[f.name] = r[src[1]].astype(bool)
            elif kind == "ns":
                out[f.name] = r[src[1]].astype(np.int64) + self.t0_ns
            elif kind == "enum":
                out[f.name] = r[src[1]].astype(np.int64)
        return out


def _exact(scalars: dict[str, Any]) -> tuple | None:
    """A key equal for two scalar dicts only when their values encode the same: ints and
    strings by value, floats by their bits (0.0 == -0.0 and NaN != NaN as numbers, but
    not as bytes); None (not memoised) for any other type."""
    key = []
    for name, value in scalars.items():
        kind = type(value)
        if kind is float:
            key.append((name, _F8(value)))
        elif kind is int or kind is str:
            key.append((name, kind, value))
        else:
            return None
    return tuple(key)


_F8 = struct.Struct("<d").pack


def _scalar(spec, f, scalars: dict[str, Any]) -> bytes:
    value = scalars.get(f.name)
    return b"" if value is None else wire._scalar_bytes(spec, f, value)


__all__ = ["RowLayout", "Rows"]
