"""Fast decoders of the payloads the dpp recorder writes (the extractor's hot paths).

Each reads the recorder's canonical byte layout directly and says when a payload is laid
out otherwise, so that the caller falls back to the general decoder (protobuf, or
``ingest.recording.wire.decode_batch``), which handles every valid encoding:

- ``fast_decode_batch(msg_name, data)``: a dpp batch message -> (scalars, columns) exactly
  as ``wire.decode_batch`` returns them, or None;
- ``paddle_pose(data)`` / ``paddle_poses(data, offsets, sizes)``: the pose of a paddle
  foxglove.FrameTransform (one payload, or many payloads of one chunk in one vectorised
  pass, with a mask of those in the canonical layout);
- ``ImageFormats``: the ``format`` field of foxglove.CompressedImage payloads, per channel,
  comparing the channel's last seen message tail first (one slice comparison a frame).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from ingest.recording import channels as ch
from ingest.recording.proto import dpp_pb2
from pipeline.errors import RecordingError

class _Layout:
    """Single-byte keys of a dpp message's fields, for ``fast_decode_batch``."""

    def __init__(self, msg_name: str) -> None:
        desc = dpp_pb2.DESCRIPTOR.message_types_by_name[msg_name.removeprefix("dpp.")]
        T = FieldDescriptor
        self.by_key: dict[int, tuple[str, int]] = {}
        self.defaults: dict[str, Any] = {}
        self.empty: dict[str, np.dtype] = {}
        packed = {T.TYPE_DOUBLE: _P_F8, T.TYPE_FLOAT: _P_F4, T.TYPE_FIXED64: _P_I8, T.TYPE_BOOL: _P_BOOL,
                  T.TYPE_UINT32: _P_U32}
        scalar = {T.TYPE_UINT32: (_S_VARINT, 0), T.TYPE_UINT64: (_S_VARINT, 0), T.TYPE_BOOL: (_S_BOOL, False),
                  T.TYPE_DOUBLE: (_S_F8, 0.0), T.TYPE_FLOAT: (_S_F4, 0.0), T.TYPE_FIXED64: (_S_FIXED64, 0),
                  T.TYPE_STRING: (_S_STRING, "")}
        wire_type = {_S_VARINT: 0, _S_BOOL: 0, _S_F8: 1, _S_FIXED64: 1, _S_F4: 5, _S_STRING: 2}
        for fd in desc.fields:
            if fd.number >= 16:
                raise RecordingError(f"{desc.full_name}.{fd.name}: field number >= 16 (two-byte keys)")
            if fd.is_repeated:
                kind = packed[fd.type]
                self.by_key[fd.number << 3 | 2] = (fd.name, kind)
                self.empty[fd.name] = np.dtype(_P_DTYPES[kind])
            else:
                kind, default = scalar[fd.type]
                self.by_key[fd.number << 3 | wire_type[kind]] = (fd.name, kind)
                self.defaults[fd.name] = default


_P_F8, _P_F4, _P_I8, _P_BOOL, _P_U32 = -1, -2, -3, -4, -5
_P_DTYPES = {_P_F8: np.float64, _P_F4: np.float32, _P_I8: np.int64, _P_BOOL: np.bool_, _P_U32: np.uint32}
_P_SIZE = {_P_F8: 8, _P_F4: 4, _P_I8: 8, _P_BOOL: 1, _P_U32: 1}
_P_READ = {_P_F8: "<f8", _P_F4: "<f4", _P_I8: "<i8", _P_BOOL: np.uint8, _P_U32: np.uint8}
_S_VARINT, _S_BOOL, _S_F8, _S_F4, _S_FIXED64, _S_STRING = 1, 2, 3, 4, 5, 6
_unpack_d = struct.Struct("<d").unpack_from
_unpack_f = struct.Struct("<f").unpack_from
_unpack_q = struct.Struct("<Q").unpack_from
_LAYOUTS: dict[str, _Layout] = {}


def _layout(msg_name: str) -> _Layout:
    layout = _LAYOUTS[msg_name] = _Layout(msg_name)
    return layout


def layout(msg_name: str) -> _Layout:
    """The key bytes of a dpp message's fields (the canonical layout this module reads)."""
    return _LAYOUTS.get(msg_name) or _layout(msg_name)


def fast_decode_batch(msg_name: str, data: bytes):
    """(scalars, columns) exactly as ``ingest.recording.wire.decode_batch`` returns them (columns as
    read-only arrays over ``data``), for the canonical encoding the recorder writes: each
    field once, one-byte keys, packed columns, one-byte uint32 values. Returns None for
    anything else; the caller then uses wire.decode_batch, which handles every encoding.
    One loop over the fields, not a function per wire type: this runs for every batch
    message of every recording, and a call per field would cost more than the decoding."""
    layout = _LAYOUTS.get(msg_name) or _layout(msg_name)
    by_key = layout.by_key
    scalars = dict(layout.defaults)
    cols: dict[str, np.ndarray] = {}
    pos = 0
    end = len(data)
    while pos < end:
        f = by_key.get(data[pos])
        if f is None:
            return None
        name, kind = f
        pos += 1
        if kind < 0 or kind == _S_STRING:
            if pos >= end:
                return None
            n = data[pos]
            pos += 1
            if n >= 0x80:
                n &= 0x7F
                shift = 7
                while True:
                    if pos >= end or shift > 28:
                        return None
                    b = data[pos]
                    pos += 1
                    n |= (b & 0x7F) << shift
                    if b < 0x80:
                        break
                    shift += 7
            stop = pos + n
            if stop > end:
                return None
            if kind == _S_STRING:
                try:
                    scalars[name] = data[pos:stop].decode("utf-8")
                except UnicodeDecodeError:
                    return None
            else:
                size = _P_SIZE[kind]
                if n % size or name in cols:
                    return None
                arr = np.frombuffer(data, _P_READ[kind], n // size, pos)
                if kind == _P_BOOL:
                    arr = arr != 0
                elif kind == _P_U32:
                    if n and arr.max() >= 0x80:
                        return None
                    arr = arr.astype(np.uint32)
                cols[name] = arr
            pos = stop
        elif kind == _S_F8:
            if pos + 8 > end:
                return None
            scalars[name] = _unpack_d(data, pos)[0]
            pos += 8
        elif kind == _S_FIXED64:
            if pos + 8 > end:
                return None
            scalars[name] = _unpack_q(data, pos)[0]
            pos += 8
        elif kind == _S_F4:
            if pos + 4 > end:
                return None
            scalars[name] = _unpack_f(data, pos)[0]
            pos += 4
        else:  # varints: uint32, uint64, bool
            v = 0
            shift = 0
            while True:
                if pos >= end or shift > 63:
                    return None
                b = data[pos]
                pos += 1
                v |= (b & 0x7F) << shift
                if b < 0x80:
                    break
                shift += 7
            if kind == _S_BOOL:
                scalars[name] = v != 0
            else:
                scalars[name] = v & (0xFFFFFFFF if name in _U32_SCALARS else 0xFFFFFFFFFFFFFFFF)
    for name, dt in layout.empty.items():
        if name not in cols:
            cols[name] = np.zeros(0, dt)
    return scalars, cols


_U32_SCALARS = {"episode", "kind", "outcome"}  # the uint32 scalars of dpp.proto (seed is uint64)


_PADDLE_TAIL = struct.Struct("<BBBdBdBdBd")  # rotation field: 0x2a 36, then x, y, z, w tagged doubles
_PADDLE_FRAMES = (b"\x12" + bytes((len(ch.PADDLE_PARENT_FRAME),)) + ch.PADDLE_PARENT_FRAME.encode()
                  + b"\x1a" + bytes((len(ch.PADDLE_CHILD_FRAME),)) + ch.PADDLE_CHILD_FRAME.encode()
                  + b"\x22\x00")
_PADDLE_FRAMES_U8 = np.frombuffer(_PADDLE_FRAMES, np.uint8)


def paddle_pose(data: bytes) -> tuple | None:
    """(tx, ty, tz, qx, qy, qz, qw) of a foxglove.FrameTransform in exactly the layout the
    dpp recorder writes (timestamp, world -> paddle, zero translation, four non-zero
    quaternion components), or None for any other layout (then protobuf parses it)."""
    n = len(data)
    q = n - 38
    f = q - len(_PADDLE_FRAMES)
    if f < 2 or data[0] != 0x0A or data[1] != f - 2 or data[q] != 0x2A or data[q + 1] != 36:
        return None
    _tag, _len, t1, x, t2, y, t3, z, t4, w = _PADDLE_TAIL.unpack_from(data, q)
    if t1 != 0x09 or t2 != 0x11 or t3 != 0x19 or t4 != 0x21 or data[f:q] != _PADDLE_FRAMES:
        return None
    return (0.0, 0.0, 0.0, x, y, z, w)



def image_format(data, offset: int, size: int) -> tuple[str, int | None]:
    """(the ``format`` field (3) of the foxglove.CompressedImage at data[offset:offset+size]
    or "unknown", the offset where the message's tail starts when only the format and
    frame_id (4) fields follow the image data, else None)."""
    p, end = offset, offset + size
    fmt, tail = "unknown", None
    try:
        while p < end:
            start = p
            key = data[p]
            p += 1
            if key & 0x80:  # multi-byte key: not a CompressedImage field
                return fmt, None
            wt = key & 7
            number = key >> 3
            if wt == 2:
                n = 0
                shift = 0
                while True:
                    b = data[p]
                    p += 1
                    n |= (b & 0x7F) << shift
                    if b < 0x80:
                        break
                    shift += 7
                if number == 3:
                    fmt = bytes(data[p:p + n]).decode("ascii", "replace")
                    tail = start
                elif number != 4:
                    tail = None
                p += n
            elif wt == 0:
                while data[p] & 0x80:
                    p += 1
                p += 1
                tail = None
            elif wt == 1:
                p += 8
                tail = None
            elif wt == 5:
                p += 4
                tail = None
            else:
                return fmt, None
    except IndexError:
        return fmt, None
    return fmt, (tail if p == end else None)



def paddle_poses(data, offsets: np.ndarray, sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((n, 7) translation (m) and rotation (x, y, z, w), bool mask) of the paddle-pose
    payloads ``data[offsets[i]:offsets[i] + sizes[i]]`` (int64 arrays), parsed in one
    compiled pass (``ingest.recording.chunkkernel.paddle_poses``): the mask says which are
    in the recorder's layout (see ``paddle_pose``); the others' rows are zero, for the
    caller to parse with protobuf."""
    from ingest.recording.chunkkernel import paddle_poses as kernel  # numba: only for the readers using it

    raw, ok = kernel(np.frombuffer(data, np.uint8), np.ascontiguousarray(offsets, np.int64),
                     np.ascontiguousarray(sizes, np.int64), _PADDLE_FRAMES_U8)
    return raw.view(np.float64), ok


class ImageFormats:
    """The ``format`` of foxglove.CompressedImage payloads, per channel. A channel's last
    seen tail (format field and frame id, which end the message as protobuf writes it) is
    compared first, so the usual frame costs one slice comparison."""

    def __init__(self) -> None:
        self.tails: dict[int, tuple[bytes, str]] = {}  # channel id -> (tail bytes, format)
        self._table: tuple | None = None  # the tails as arrays (``known``), rebuilt when they change

    def known(self, data, cids: np.ndarray, offsets: np.ndarray, sizes: np.ndarray) -> tuple[list, np.ndarray,
                                                                                          np.ndarray]:
        """(the known formats, the index into them of each payload's channel (-1: none
        known), mask of the payloads longer than their channel's tail that end with it),
        for many payloads of one buffer (int64 arrays) in one compiled pass
        (``ingest.recording.chunkkernel.ends_with``)."""
        from ingest.recording.chunkkernel import ends_with  # numba: only for the readers using it

        if self._table is None:
            width = max((len(t) for t, _ in self.tails.values()), default=1)
            tails = np.zeros((max(len(self.tails), 1), width), np.uint8)
            lens = np.zeros(len(tails), np.int64)
            row_of = np.full(1 << 16, -1, np.int64)
            for r, (cid, (tail, _fmt)) in enumerate(self.tails.items()):
                tails[r, :len(tail)] = np.frombuffer(tail, np.uint8)
                lens[r] = len(tail)
                row_of[cid] = r
            self._table = ([fmt for _, fmt in self.tails.values()], row_of, tails, lens)
        fmts, row_of, tails, lens = self._table
        row = row_of[cids]
        return fmts, row, ends_with(np.frombuffer(data, np.uint8), offsets, offsets + sizes, row, tails, lens)

    def format(self, cid: int, data, off: int, size: int) -> str:
        """The format of the payload ``data[off:off + size]`` of channel ``cid``."""
        known = self.tails.get(cid)
        end = off + size
        if known is not None:
            tail, fmt = known
            if size > len(tail) and data[end - len(tail):end] == tail:
                return fmt
        fmt, tail_start = image_format(data, off, size)
        if tail_start is not None:
            self.tails[cid] = (bytes(data[tail_start:end]), fmt)
            self._table = None
        return fmt


__all__ = ["ImageFormats", "fast_decode_batch", "image_format", "paddle_pose", "paddle_poses"]
