"""One recording -> rows of the dataset tables, in one streaming pass (the per-file task).

``extract(path, out_dir, token)`` scans the MCAP file once with ``ingest.recording.scan.McapScan``
(hashing it on the way), decodes the dpp batch messages with ``ingest.recording.wire`` into numpy
columns, indexes the frames (where each payload lives, no pixels) and writes every table
with rows for this recording to a temporary Parquet file ``<out_dir>/<table>/.<table>.
<token>.parquet.tmp`` (zstd; names starting with "." are ignored by pyarrow.dataset,
pandas and DuckDB globs). Rows are flushed to Parquet row groups whenever a table holds
``FLUSH_ROWS`` rows, so memory stays bounded whatever the recording length. The caller
(``ingest.ingest``) decides whether and under which final name the files become visible.

Chunks are the unit of acceptance: a chunk's rows are added only once every message in
it has decoded, so whatever stops the pass (the end of a truncated file, a CRC mismatch,
an undecodable message) leaves an exact prefix of the recording's messages per channel.

Returns an ``Extraction``: status ("ingested", "partial" or "failed"), run_id, the file's
SHA-256, per-channel message and sample counts beside what the recording declares
("dpp.counts" samples, summary-statistics messages), rows per table, the temporary files,
errors and warnings (one line each, without the file name).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import math
import os
import struct
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from google.protobuf.descriptor import FieldDescriptor

from ingest.recording import channels as ch
from ingest import manifest as mf
from ingest import tables as tb
from ingest.recording import wire
from ingest.recording.proto import dpp_pb2
from ingest.recording.recorder import RunMetadata
from ingest.recording.scan import (AttachmentRec, ChannelRec, ChunkUnit, DataEnd, FooterRec, Header, McapScan, MessageUnit,
                         MetadataRec, ScanError, SchemaRec, StatisticsRec)
from pipeline.errors import RecordingError

FLUSH_ROWS = 131072  # rows per table buffered before a row group is written
_WRITERS = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="dpp-parquet")
RUN_ID_HEX = 16  # run_id = first 16 hex digits of the file's SHA-256

# handler kinds
K_STATE, K_MODE, K_BLOB, K_CONTROL, K_JOINT, K_IMPACT, K_TRUTH_IMPACT, K_POKE, K_EPISODE, K_FRAME, K_PADDLE, K_CALIB, K_OTHER = range(13)
K_CAMERA_TF = 13

_TOPIC_KIND = {
    ch.OBSERVER_STATE: K_STATE, ch.TRUTH_STATE: K_STATE, ch.CONTROLLER_MODE: K_MODE, ch.CONTROL_INPUT: K_CONTROL,
    ch.LEFT_BLOBS: K_BLOB, ch.RIGHT_BLOBS: K_BLOB, ch.ROBOT_JOINTS: K_JOINT,
    ch.MIC_IMPACTS: K_IMPACT, ch.TRUTH_IMPACTS: K_TRUTH_IMPACT, ch.TRUTH_POKES: K_POKE, ch.EPISODE: K_EPISODE,
    ch.LEFT_IMAGE: K_FRAME, ch.RIGHT_IMAGE: K_FRAME, ch.ROBOT_PADDLE: K_PADDLE,
    ch.LEFT_CALIBRATION: K_CALIB, ch.RIGHT_CALIBRATION: K_CALIB,
    ch.LEFT_TRANSFORM: K_CAMERA_TF, ch.RIGHT_TRANSFORM: K_CAMERA_TF,
}
TOPIC_TABLE = {
    ch.OBSERVER_STATE: "observer", ch.TRUTH_STATE: "truth", ch.CONTROLLER_MODE: "modes",
    ch.CONTROL_INPUT: "control_inputs",
    ch.LEFT_BLOBS: "blobs", ch.RIGHT_BLOBS: "blobs", ch.ROBOT_JOINTS: "joints",
    ch.MIC_IMPACTS: "impacts", ch.TRUTH_IMPACTS: "truth_impacts", ch.TRUTH_POKES: "pokes",
    ch.EPISODE: "episodes", ch.LEFT_IMAGE: "frames", ch.RIGHT_IMAGE: "frames", ch.ROBOT_PADDLE: "paddle",
    ch.LEFT_CALIBRATION: "calibrations", ch.RIGHT_CALIBRATION: "calibrations",
    ch.LEFT_TRANSFORM: "camera_transforms", ch.RIGHT_TRANSFORM: "camera_transforms",
}
_CAMERA_OF = {ch.LEFT_BLOBS: 0, ch.RIGHT_BLOBS: 1, ch.LEFT_IMAGE: 0, ch.RIGHT_IMAGE: 1,
              ch.LEFT_CALIBRATION: 0, ch.RIGHT_CALIBRATION: 1, ch.LEFT_TRANSFORM: 0, ch.RIGHT_TRANSFORM: 1}

REQUIRED_DPP_TOPICS = ch.REQUIRED_TOPICS
"""Topics every complete dpp recording has (ingest.recording.channels.REQUIRED_TOPICS)."""

_STATE_COLS = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
_VAR_COLS = ("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")
_MODE_COLS = ("mode", "eta_jpkg", "phi_m", "kappa_mps", "switched")
_BLOB_COLS = ("u_px", "v_px", "mass", "found", "window_u_px", "window_v_px", "window_half_px")
_JOINT_COLS = tb.columns("joints")[3:]
_BATCH_COLUMNS = {
    ch.BALL_STATE_BATCH: ("t_ns",) + _STATE_COLS + ("var_diag", "valid", "contact"),
    ch.MODE_BATCH: ("t_ns",) + _MODE_COLS,
    ch.BLOB_BATCH: ("t_ns",) + _BLOB_COLS,
    ch.JOINT_BATCH: ("t_ns",) + _JOINT_COLS,
    ch.CONTROL_INPUT_BATCH: tb.columns("control_inputs")[2:],
}


class _Layout:
    """Single-byte keys of a dpp message's fields, for ``_fast_decode``."""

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


def _fast_decode(msg_name: str, data: bytes):
    """(scalars, columns) exactly as ``ingest.recording.wire.decode_batch`` returns them (columns as
    read-only arrays over ``data``), for the canonical encoding the recorder writes: each
    field once, one-byte keys, packed columns, one-byte uint32 values. Returns None for
    anything else; the caller then uses wire.decode_batch, which handles every encoding."""
    layout = _LAYOUTS.get(msg_name)
    if layout is None:
        layout = _LAYOUTS[msg_name] = _Layout(msg_name)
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


class _Undecodable(Exception):
    """Internal: a message of a dpp channel does not decode (its chunk is rejected)."""


class _Contract(Exception):
    """Internal: the file breaks the recording contract (the file fails, nothing kept)."""


@dataclasses.dataclass
class Extraction:
    """What one pass over one recording produced (see the module docstring)."""

    path: str
    size_bytes: int
    mtime_ns: int
    sha256: str | None = None
    run_id: str | None = None
    status: str = "failed"  # "ingested" | "partial" | "failed"
    complete: bool = False  # the data section ended (the writer finished)
    messages_kept: int = 0
    simulated_s: float = 0.0  # s of log time covered by the kept messages
    channels: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    rows: dict[str, int] = dataclasses.field(default_factory=dict)
    files: dict[str, str] = dataclasses.field(default_factory=dict)  # table -> temp file, relative to out_dir
    errors: list[str] = dataclasses.field(default_factory=list)
    warnings: list[str] = dataclasses.field(default_factory=list)
    recording_schema_version: str | None = None
    stopped: str | None = None  # why the pass stopped early (truncation or damage), else None
    map_sha256: str | None = None  # ROS 2 bags (dpp ingest --map): the topic map's hash, part of the run_id

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class _Rows:
    """Buffered rows of one table and its temporary Parquet file."""

    __slots__ = ("name", "schema", "pieces", "n", "written", "writer", "rel", "path")

    def __init__(self, name: str) -> None:
        self.name = name
        self.schema = tb.schema(name)
        self.pieces: list = []
        self.n = 0
        self.written = 0
        self.writer: pq.ParquetWriter | None = None
        self.rel: str | None = None
        self.path: str | None = None


def _const_string(value: str, n: int) -> pa.Array:
    return pc.take(pa.array([value], pa.string()), pa.array(np.zeros(n, np.int32)))


def _fit(values: list[int]) -> np.ndarray:
    return np.asarray(values, dtype=np.int64)


class _Extractor:
    def __init__(self, path: str, out_dir: str, token: str, size: int, mtime_ns: int) -> None:
        self.path = path
        self.out_dir = out_dir
        self.token = token
        self.res = Extraction(path=path, size_bytes=size, mtime_ns=mtime_ns)
        self.scan: McapScan | None = None
        self._early_sha: str | None = None
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, tuple] = {}  # id -> (topic, schema_name, kind)
        self.topic_of: dict[int, str] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.stats: StatisticsRec | None = None
        self.msg_count: dict[str, int] = {}  # topic -> messages accepted
        self.samples: dict[str, int] = {}  # topic -> samples (rows) accepted
        self.t0: int | None = None  # log time of the first message (recording start), ns
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.tables = {name: _Rows(name) for name in tb.TABLES if name not in ("runs", "episodes")}
        self.current_episode = -1
        self.episodes: dict[int, dict[str, Any]] = {}
        self.ep_counts: dict[int, np.ndarray] = {}
        self.pending_writes: list = []  # futures of Parquet writes on the writer threads
        self.frame_index = [0, 0]
        self.encoding_codes: dict[str, int] = {}
        self.frame_tails: dict[int, tuple[bytes, str]] = {}
        self.last_t: dict[str, int] = {}
        self.backwards: dict[str, list] = {}  # topic -> [count, first (t_prev, t) pair]
        self.nonfinite: dict[str, int] = {}
        self.other: dict[str, int] = {}  # topics outside the contract -> messages
        self.run_meta: RunMetadata | None = None
        self.attachments = 0
        self.data_crc_ok = True
        self.summary_crc_ok = True
        self.footer = False
        self.profile = ""

    # -- channel bookkeeping ----------------------------------------------------------------

    def _register_schema(self, rec: SchemaRec) -> None:
        self.schemas[rec.id] = rec

    def _register_channel(self, rec: ChannelRec) -> None:
        if rec.id in self.channels:
            return
        schema = self.schemas.get(rec.schema_id)
        schema_name = schema.name if schema is not None else ""
        topic = rec.topic
        spec = ch.CHANNELS.get(topic)
        if spec is None:
            kind = K_OTHER
        else:
            if schema_name not in ch.allowed_schemas(topic):
                raise _Contract(f"channel {topic} has schema {schema_name!r}, the dpp contract expects "
                                f"{' or '.join(ch.allowed_schemas(topic))}")
            if rec.message_encoding != "protobuf":
                raise _Contract(f"channel {topic} has message encoding {rec.message_encoding!r}, expected 'protobuf'")
            version = rec.metadata.get("dpp_schema_version")
            if version is not None and version != ch.SCHEMA_VERSION:
                raise _Contract(f"unknown schema version {version!r} on channel {topic} "
                                f"(this dpp reads recording schema version {ch.SCHEMA_VERSION})")
            kind = _TOPIC_KIND[topic]
        self.channels[rec.id] = (topic, schema_name, kind, _CAMERA_OF.get(topic, -1))
        self.topic_of[rec.id] = topic

    def _metadata(self, rec: MetadataRec) -> None:
        self.metadata[rec.name] = rec.metadata
        if rec.name == ch.METADATA_RUN:
            version = rec.metadata.get("schema_version", "")
            self.res.recording_schema_version = version
            if version != ch.SCHEMA_VERSION:
                raise _Contract(f"unknown schema version {version!r} in the {ch.METADATA_RUN} metadata "
                                f"(this dpp reads recording schema version {ch.SCHEMA_VERSION})")
            try:
                self.run_meta = RunMetadata.from_dict(rec.metadata)
            except RecordingError as exc:
                raise _Contract(f"invalid {ch.METADATA_RUN} metadata: {exc}") from None

    # -- decoding (phase 1: may raise, nothing is kept yet) -----------------------------------

    def _decode(self, cid: int, log_time: int, data, where: str):
        info = self.channels.get(cid)
        if info is None:
            raise _Undecodable(f"message on channel id {cid} before its channel record ({where})")
        topic, schema_name, kind, _cam = info
        if kind <= K_EPISODE:
            try:
                fast = _fast_decode(schema_name, data)
                scalars, cols = fast if fast is not None else wire.decode_batch(schema_name, data)
            except RecordingError as exc:
                raise _Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns: {exc}") from None
            if kind <= K_JOINT:
                n = cols["t_ns"].size
                for name in _BATCH_COLUMNS[schema_name]:
                    size = cols[name].size
                    want = 6 * n if name == "var_diag" else n
                    if size != want:
                        raise _Undecodable(
                            f"undecodable {schema_name} message on {topic} at log time {log_time} ns: column {name} "
                            f"has {size} values, expected {want} ({n} samples in t_ns)")
                return (kind, topic, scalars, cols, log_time)
            return (kind, topic, scalars, None, log_time)
        if kind == K_FRAME:
            return (kind, topic, schema_name, None, log_time)
        if kind == K_PADDLE:
            values = _paddle_fast(data)
            if values is None:
                try:
                    msg = FrameTransform.FromString(data)
                except Exception as exc:
                    raise _Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns "
                                       f"({exc})") from None
                t, r = msg.translation, msg.rotation
                values = (t.x, t.y, t.z, r.x, r.y, r.z, r.w)
            return (kind, topic, values, None, log_time)
        if kind == K_CAMERA_TF:
            try:
                msg = FrameTransform.FromString(data)
            except Exception as exc:
                raise _Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns "
                                   f"({exc})") from None
            return (kind, topic, msg, None, log_time)
        if kind == K_CALIB:
            try:
                msg = CameraCalibration.FromString(data)
            except Exception as exc:
                raise _Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns ({exc})") from None
            return (kind, topic, msg, None, log_time)
        return (K_OTHER, topic, None, None, log_time)

    # -- accepting (phase 2: cannot fail) --------------------------------------------------------

    def _time(self, t: int) -> None:
        if self.t0 is None:
            self.t0 = self.t_min = self.t_max = t
        elif t < self.t_min:
            self.t_min = t
        elif t > self.t_max:
            self.t_max = t

    def _check_order(self, topic: str, t: np.ndarray | int) -> None:
        if isinstance(t, np.ndarray):
            if t.size == 0:
                return
            first, last = int(t[0]), int(t[-1])
            inner = int(np.count_nonzero(t[1:] < t[:-1])) if t.size > 1 else 0
        else:
            first = last = t
            inner = 0
        prev = self.last_t.get(topic)
        back = inner + (1 if prev is not None and first < prev else 0)
        if back:
            entry = self.backwards.setdefault(topic, [0, None])
            if entry[1] is None:
                if prev is not None and first < prev:
                    entry[1] = (prev, first)
                else:
                    i = int(np.argmax(t[1:] < t[:-1]))
                    entry[1] = (int(t[i]), int(t[i + 1]))
            entry[0] += back
        self.last_t[topic] = max(last, prev) if prev is not None else last

    def _count(self, e: int, slot: int, n: int) -> None:
        c = self.ep_counts.get(e)
        if c is None:
            c = self.ep_counts[e] = np.zeros(_N_COUNTS, np.int64)
        c[slot] += n

    def _accept(self, item, chunk_offset: int, data_offset: int, size: int, buf, buf_offset: int) -> None:
        """Add one decoded message's rows. The payload is ``buf[buf_offset:buf_offset + size]``;
        ``chunk_offset``/``data_offset`` locate it in the file for the frame index."""
        kind, topic, scalars, cols, log_time = item
        self._time(log_time)
        self.msg_count[topic] = self.msg_count.get(topic, 0) + 1
        t0 = self.t0
        if kind <= K_JOINT:
            e = int(scalars["episode"])
            t = cols["t_ns"]
            n = t.size
            if t0:
                t = t - t0
                cols["t_ns"] = t
            self._check_order(topic, t)
            self.samples[topic] = self.samples.get(topic, 0) + n
            if kind == K_STATE:
                v = cols.pop("var_diag").reshape(n, 6)
                finite = np.isfinite(cols["x_m"])
                for name in _STATE_COLS[1:]:
                    finite &= np.isfinite(cols[name])
                finite &= np.isfinite(v).all(axis=1)
                bad = n - int(np.count_nonzero(finite))
                if bad:
                    self.nonfinite[topic] = self.nonfinite.get(topic, 0) + bad
                for j, name in enumerate(_VAR_COLS):
                    cols[name] = v[:, j]
                cols["finite"] = finite
                table = self.tables["observer" if topic == ch.OBSERVER_STATE else "truth"]
                self._count(e, C_OBSERVER if topic == ch.OBSERVER_STATE else C_TRUTH, n)
            elif kind == K_MODE:
                cols["mode"] = cols["mode"].astype(np.int8)
                table = self.tables["modes"]
                cols["_scalars"] = (scalars["thresholds_version"], scalars["k1_jpkg"], scalars["k2_m"],
                                    scalars["k3_mps"], scalars["k4_jpkg"])
                self._count(e, C_MODES, n)
                self._count(e, C_SWITCHES, int(np.count_nonzero(cols["switched"])))
            elif kind == K_BLOB:
                cols["_camera"] = _CAMERA_OF[topic]
                table = self.tables["blobs"]
            elif kind == K_CONTROL:
                est = cols["estimate_t_ns"]
                if t0:
                    cols["estimate_t_ns"] = est - t0
                table = self.tables["control_inputs"]
            else:
                table = self.tables["joints"]
                self._count(e, C_JOINTS, n)
            table.pieces.append((e, n, cols))
            table.n += n
            if table.n >= FLUSH_ROWS:
                self._flush(table)
            return
        self.samples[topic] = self.samples.get(topic, 0) + 1
        if kind == K_IMPACT or kind == K_TRUTH_IMPACT or kind == K_POKE or kind == K_EPISODE:
            e = int(scalars["episode"])
            t = int(scalars["t_ns"]) - (t0 or 0)
            if kind == K_EPISODE:
                self._marker(e, t, scalars)
                self._check_order(topic, t)
                return
            self._check_order(topic, t)
            if kind == K_IMPACT:
                row = (e, t, scalars["amplitude"])
                table = self.tables["impacts"]
                self._count(e, C_MIC, 1)
            elif kind == K_TRUTH_IMPACT:
                row = (e, t, scalars["amplitude"], scalars["x_m"], scalars["y_m"], scalars["z_m"],
                       scalars["vn_rel_mps"], scalars["kind"])
                table = self.tables["truth_impacts"]
                self._count(e, C_TRUTH_IMPACTS, 1)
            else:
                row = (e, t, scalars["dvx_mps"], scalars["dvy_mps"], scalars["dvz_mps"])
                table = self.tables["pokes"]
                self._count(e, C_POKES, 1)
        else:
            t = log_time - (t0 or 0)
            self._check_order(topic, t)
            e = self.current_episode
            if kind == K_FRAME:  # a frame outside any chunk: message_offset is its file offset
                raise AssertionError("frames outside chunks go through _frames")
            elif kind == K_PADDLE:  # a pose outside any chunk
                self.msg_count[topic] -= 1
                self.samples[topic] -= 1
                self._paddles([(0, log_time, 0, 0)], np.array([e], np.int64), np.array([scalars], np.float64))
                return
            elif kind == K_CALIB:
                msg = scalars
                row = (_CAMERA_OF[topic], t, msg.frame_id, msg.width, msg.height, msg.distortion_model,
                       list(msg.D), list(msg.K), list(msg.R), list(msg.P))
                table = self.tables["calibrations"]
            elif kind == K_CAMERA_TF:
                msg = scalars
                tr, q = msg.translation, msg.rotation
                row = (_CAMERA_OF[topic], t, msg.parent_frame_id, msg.child_frame_id, tr.x, tr.y, tr.z,
                       q.x, q.y, q.z, q.w)
                table = self.tables["camera_transforms"]
            else:
                self.other[topic] = self.other.get(topic, 0) + 1
                return
        table.pieces.append(row)
        table.n += 1
        if table.n >= FLUSH_ROWS:
            self._flush(table)

    def channels_by_topic_schema(self, topic: str) -> str:
        for info in self.channels.values():
            if info[0] == topic:
                return info[1]
        return ""

    def _marker(self, e: int, t: int, s: dict) -> None:
        ep = self.episodes.get(e)
        if ep is None:
            ep = self.episodes[e] = {"start": None, "end": None, "outcome": None, "ttr": math.nan,
                                     "seed": None, "init": (math.nan,) * 6}
        if s["kind"] == ch.EPISODE_MARKER_START:
            ep["start"] = t
            ep["seed"] = int(s["seed"])
            ep["init"] = (s["x_m"], s["y_m"], s["z_m"], s["vx_mps"], s["vy_mps"], s["vz_mps"])
            self.current_episode = e
        elif s["kind"] == ch.EPISODE_MARKER_END:
            ep["end"] = t
            ep["outcome"] = int(s["outcome"])
            ep["ttr"] = float(s["time_to_rest_s"])
            if self.current_episode == e:
                self.current_episode = -1

    # -- writing ------------------------------------------------------------------------------

    def _run_id(self) -> str:
        """The run_id, needed for rows flushed before the pass ends (long recordings): then
        the file is hashed separately (a second read), and checked against the pass's hash."""
        if self.res.sha256 is not None:
            return self.res.sha256[:RUN_ID_HEX]
        if self._early_sha is None:
            self._early_sha = file_sha256(self.path)
        return self._early_sha[:RUN_ID_HEX]

    def _open(self, table: _Rows) -> None:
        table.rel, table.path = self._temp(table.name)
        table.writer = pq.ParquetWriter(table.path, table.schema, **tb.parquet_options(table.schema))

    def _flush(self, table: _Rows) -> None:
        if not table.pieces:
            return
        arrow = self._build(table)
        if table.writer is None:
            self._open(table)
        table.writer.write_table(arrow, row_group_size=max(arrow.num_rows, 1))
        table.written += arrow.num_rows
        table.pieces = []
        table.n = 0

    def _build(self, table: _Rows) -> pa.Table:
        name = table.name
        n = table.n
        run = _const_string(self._run_id(), n)
        pieces = table.pieces
        if name in ("observer", "truth", "modes", "blobs", "joints", "control_inputs"):
            ep = np.concatenate([np.full(k, e, np.int64) for e, k, _ in pieces])
            def col(key, pcs=pieces):
                return np.concatenate([c[key] for _, _, c in pcs]) if len(pcs) > 1 else pcs[0][2][key]
            if name in ("observer", "truth"):
                arrays = [run, ep, col("t_ns")] + [col(c) for c in _STATE_COLS + _VAR_COLS] + \
                         [col("valid"), col("contact"), col("finite")]
            elif name == "modes":
                sc = [c["_scalars"] for _, _, c in pieces]
                lens = [k for _, k, _ in pieces]
                ver = pa.array([s[0] for s in sc], pa.string())
                idx = np.repeat(np.arange(len(sc), dtype=np.int32), lens)
                arrays = [run, ep, col("t_ns")] + [col(c) for c in _MODE_COLS] + [pc.take(ver, pa.array(idx))] + \
                         [np.repeat(np.array([s[j] for s in sc], np.float64), lens) for j in range(1, 5)]
            elif name == "blobs":
                cams = np.concatenate([np.full(k, c["_camera"], np.int32) for _, k, c in pieces])
                camera = pc.take(pa.array(list(ch.CAMERAS), pa.string()), pa.array(cams))
                arrays = [run, ep, camera, col("t_ns")] + [col(c) for c in _BLOB_COLS]
            elif name == "control_inputs":
                arrays = [run, ep] + [col(c) for c in tb.columns("control_inputs")[2:]]
            else:
                arrays = [run, ep, col("t_ns")] + [col(c) for c in _JOINT_COLS]
            return pa.Table.from_arrays(arrays, schema=table.schema)
        def cat(key):
            return np.concatenate([p[key] for p in pieces])
        if name == "paddle":
            pose = cat("pose")
            arrays = [run, cat("episode"), cat("t_ns")] + [pose[:, j] for j in range(7)]
            return pa.Table.from_arrays(arrays, schema=table.schema)
        if name == "frames":
            camera = pc.take(pa.array(list(ch.CAMERAS), pa.string()), pa.array(cat("camera")))
            names = pa.array(sorted(self.encoding_codes, key=self.encoding_codes.get), pa.string())
            encoding = pc.take(names, pa.array(cat("encoding")))
            arrays = [run, cat("episode"), camera, cat("t_ns"), cat("frame_index"), encoding, cat("chunk_offset"),
                      cat("message_offset"), cat("size_bytes")]
            return pa.Table.from_arrays(arrays, schema=table.schema)
        cols = list(zip(*pieces))
        if name == "camera_transforms":
            cam, t, parent, child, *values = cols
            camera = pc.take(pa.array(list(ch.CAMERAS), pa.string()), pa.array(np.asarray(cam, np.int32)))
            arrays = [run, camera, _fit(t), pa.array(parent, pa.string()), pa.array(child, pa.string())] + \
                     [np.asarray(v, np.float64) for v in values]
            return pa.Table.from_arrays(arrays, schema=table.schema)
        if name == "calibrations":
            cam, t, fid, w, h, dm, d, k, r, p = cols
            camera = pc.take(pa.array(list(ch.CAMERAS), pa.string()), pa.array(np.asarray(cam, np.int32)))
            arrays = [run, camera, _fit(t), pa.array(fid, pa.string()), _fit(w), _fit(h), pa.array(dm, pa.string()),
                      pa.array(d, tb._LIST), pa.array(k, tb._LIST), pa.array(r, tb._LIST), pa.array(p, tb._LIST)]
        else:
            fields = table.schema.names[1:]
            arrays = [run]
            for f, values in zip(fields, cols):
                dtype = np.dtype(table.schema.field(f).type.to_pandas_dtype())
                wide = np.int64 if dtype.kind in "iu" else dtype
                arrays.append(pa.array(np.asarray(values, dtype=wide).astype(dtype, copy=False)))
        return pa.Table.from_arrays(arrays, schema=table.schema)

    def _episodes_table(self) -> pa.Table | None:
        if not self.episodes:
            return None
        keys = sorted(self.episodes)
        rows: dict[str, list] = {name: [] for name in tb.columns("episodes")}
        for e in keys:
            ep = self.episodes[e]
            c = self.ep_counts.get(e, np.zeros(_N_COUNTS, np.int64))
            start, end = ep["start"], ep["end"]
            code = ep["outcome"]
            rows["episode"].append(e)
            rows["seed"].append(ep["seed"])
            rows["start_t_ns"].append(start)
            rows["end_t_ns"].append(end)
            rows["duration_s"].append((end - start) / 1e9 if start is not None and end is not None else math.nan)
            rows["outcome"].append(None if code is None else (ch.OUTCOME_NAMES[code] if code < len(ch.OUTCOME_NAMES)
                                                             else f"unknown({code})"))
            rows["outcome_code"].append(None if code is None else min(code, 127))
            rows["time_to_rest_s"].append(ep["ttr"])
            rows["complete"].append(start is not None and end is not None)
            for name, v in zip(("x0_m", "y0_m", "z0_m", "vx0_mps", "vy0_mps", "vz0_mps"), ep["init"]):
                rows[name].append(v)
            for slot, name in _COUNT_NAMES:
                rows[name].append(int(c[slot]))
        n = len(keys)
        rows["run_id"] = [self.res.run_id] * n
        schema = tb.schema("episodes")
        return pa.Table.from_pydict(rows, schema=schema)

    def _runs_table(self) -> pa.Table:
        meta = self.run_meta
        run = self.metadata.get(ch.METADATA_RUN, {})
        calib = self.metadata.get(ch.METADATA_CALIBRATION, {}).get("stereo_json", "")
        others = {k: v for k, v in self.metadata.items() if k != ch.METADATA_COUNTS}
        row = {
            "run_id": self.res.run_id, "path": self.path, "rel_path": mf.relative_path(self.path, self.out_dir),
            "size_bytes": self.res.size_bytes,
            "sha256": self.res.sha256, "status": self.res.status, "complete": self.res.complete,
            "source": run.get("source", ""), "seed": run.get("seed", ""),
            "software_version": run.get("software_version", ""), "schema_version": run.get("schema_version", ""),
            "frame_encoding": meta.frame_encoding if meta else run.get("frame_encoding", ""),
            "thresholds_sha256": meta.thresholds_sha256 if meta else run.get("thresholds_sha256", ""),
            "config_json": run.get("config_json", ""), "thresholds_json": run.get("thresholds_json", ""),
            "created_by": run.get("created_by", ""), "calibration_json": calib,
            "metadata_json": json.dumps(others, sort_keys=True),
            "start_log_time_ns": self.t0 if self.t0 is not None else 0,
            "duration_s": self.res.simulated_s, "n_episodes": len(self.episodes),
            "n_messages": self.res.messages_kept,
        }
        return pa.Table.from_pylist([row], schema=tb.schema("runs"))

    def _temp(self, name: str) -> tuple[str, str]:
        folder = os.path.join(self.out_dir, name)
        os.makedirs(folder, exist_ok=True)
        rel = f"{name}/.{name}.{self.token}.parquet.tmp"
        return rel, os.path.join(self.out_dir, rel)

    def _write_whole(self, name: str, arrow: pa.Table) -> None:
        """Write a whole table (one row group) to its temporary file, on the writer threads
        (Parquet encoding releases the GIL, so it overlaps building the next table); the
        committer fsyncs it with the run's other files."""
        rel, path = self._temp(name)
        self.res.files[name] = rel
        self.res.rows[name] = arrow.num_rows
        self.pending_writes.append(_WRITERS.submit(
            pq.write_table, arrow, path, **tb.parquet_options(arrow.schema)))

    def _finish_tables(self) -> None:
        try:
            self._finish_all()
        finally:
            for fut in self.pending_writes:  # every write ends before the files are used or removed
                fut.exception()
        for fut in self.pending_writes:
            fut.result()  # raises the first write error
        self.pending_writes = []

    def _finish_all(self) -> None:
        for table in self.tables.values():
            if table.writer is None:  # everything still in memory: one write, one row group
                if table.pieces:
                    arrow = self._build(table)
                    self._write_whole(table.name, arrow)
                    table.written = arrow.num_rows
                    table.pieces = []
                self.res.rows[table.name] = table.written
                continue
            self._flush(table)
            table.writer.close()
            table.writer = None
            # (fsynced by the committer)
            self.res.files[table.name] = table.rel
            self.res.rows[table.name] = table.written
        episodes = self._episodes_table()
        if episodes is not None:
            self._write_whole("episodes", episodes)
        else:
            self.res.rows["episodes"] = 0
        self._write_whole("runs", self._runs_table())

    def discard(self) -> None:
        """Remove the temporary files (after a failure)."""
        for table in self.tables.values():
            if table.writer is not None:
                try:
                    table.writer.close()
                except Exception:
                    pass
                table.writer = None
        for table in self.tables.values():
            if table.path and os.path.exists(table.path):
                os.remove(table.path)
        for rel in self.res.files.values():
            p = os.path.join(self.out_dir, rel)
            if os.path.exists(p):
                os.remove(p)
        self.res.files = {}

    # -- the pass -----------------------------------------------------------------------------

    def run(self, f) -> Extraction:
        res = self.res
        scan = self.scan = McapScan(f, res.size_bytes)
        stop: ScanError | None = None
        undecodable: str | None = None
        try:
            try:
                for unit in scan:
                    t = type(unit)
                    if t is ChunkUnit:
                        err = self._chunk(unit)
                        if err is not None:
                            undecodable = err
                            break
                    elif t is MetadataRec:
                        self._metadata(unit)
                    elif t is MessageUnit:
                        info = self.channels.get(unit.channel_id)
                        if info is not None and info[2] == K_FRAME:
                            self._frames(-1, [(unit.channel_id, unit.log_time_ns, 0, len(unit.data))],
                                         np.array([self.current_episode], np.int64), unit.data)
                            self.tables["frames"].pieces[-1]["message_offset"][:] = unit.offset
                            continue
                        try:
                            item = self._decode(unit.channel_id, unit.log_time_ns, unit.data, f"file byte {unit.offset}")
                        except _Undecodable as exc:
                            undecodable = str(exc)
                            break
                        self._accept(item, -1, unit.offset, len(unit.data), unit.data, 0)
                    elif t is SchemaRec:
                        self._register_schema(unit)
                    elif t is ChannelRec:
                        self._register_channel(unit)
                    elif t is DataEnd:
                        res.complete = True
                        self.data_crc_ok = unit.crc_ok
                    elif t is StatisticsRec:
                        self.stats = unit
                    elif t is FooterRec:
                        self.footer = True
                        self.summary_crc_ok = unit.summary_crc_ok
                    elif t is AttachmentRec:
                        self.attachments += 1
                    elif t is Header:
                        self.profile = unit.profile
            except ScanError as exc:
                stop = exc
            scan.drain()
            res.sha256 = scan.sha256_hex()
            res.run_id = res.sha256[:RUN_ID_HEX]
            if self._early_sha is not None and self._early_sha != res.sha256:
                raise _Contract("the file changed while it was being ingested (its hash differs between two reads)")
            self._conclude(stop, undecodable)
        except _Contract as exc:
            self._fail(str(exc))
        except BaseException:
            self.discard()
            scan.close()
            raise
        return res

    def _chunk(self, unit: ChunkUnit) -> str | None:
        """Decode every message of a chunk, then (only if all decoded) accept their rows.
        Returns an error line if a message does not decode (nothing of the chunk is kept)."""
        data = unit.data
        decoded = []
        frames = []  # (channel id, log_time, payload offset, size) of frames: indexed, not decoded
        paddles = []  # the same for paddle poses: parsed together
        marks = [(0, 0, self.current_episode)]  # (frames, paddles, episode) where the open episode changes
        new_channels = []
        channels = self.channels
        episode = self.current_episode  # provisional: markers are applied in phase 2
        t0_was_unset = self.t0 is None
        try:
            for rec in unit.records:
                if type(rec) is tuple:
                    info = channels.get(rec[0])
                    if info is not None:
                        kind = info[2]
                        if kind == K_FRAME:
                            frames.append(rec)
                            continue
                        if kind == K_PADDLE:
                            paddles.append(rec)
                            continue
                    cid, log_time, off, size = rec
                    item = self._decode(cid, log_time, data[off:off + size], f"chunk at byte {unit.offset}")
                    if item[0] == K_EPISODE:
                        sc = item[2]
                        if sc["kind"] == ch.EPISODE_MARKER_START:
                            episode = int(sc["episode"])
                        elif sc["kind"] == ch.EPISODE_MARKER_END and episode == int(sc["episode"]):
                            episode = -1
                        marks.append((len(frames), len(paddles), episode))
                    decoded.append((item, off, size))
                elif type(rec) is SchemaRec:
                    self._register_schema(rec)
                else:
                    if rec.id not in channels:
                        new_channels.append(rec.id)
                    self._register_channel(rec)
            poses = self._parse_paddles(paddles, data) if paddles else None
        except _Undecodable as exc:
            for cid in new_channels:
                channels.pop(cid, None)
            return f"{exc} (chunk at byte {unit.offset})"
        if t0_was_unset and unit.records:  # the recording starts with this chunk's first message
            first = next((r for r in unit.records if type(r) is tuple), None)
            if first is not None:
                self._time(first[1])
        offset = unit.offset
        accept = self._accept
        for item, off, size in decoded:
            accept(item, offset, off, size, data, off)
        if frames:
            self._frames(offset, frames, _episodes(marks, 0, len(frames)), data)
        if paddles:
            self._paddles(paddles, _episodes(marks, 1, len(paddles)), poses)
        return None

    def _parse_paddles(self, recs: list, data) -> np.ndarray:
        """(n, 7) translation (m) and rotation (x, y, z, w) of paddle-pose payloads; the
        recorder's exact layout is parsed in one vectorised pass, anything else by protobuf."""
        arr = np.array(recs, dtype=np.int64)
        offs, sizes = arr[:, 2], arr[:, 3]
        n = len(recs)
        out = np.zeros((n, 7))
        buf = np.frombuffer(data, np.uint8)
        q = offs + sizes - 38  # the rotation field: 0x2a 36, then 4 tagged doubles
        f = q - len(_PADDLE_FRAMES)
        ok = f - offs >= 2
        sel = np.flatnonzero(ok)
        if sel.size:
            qs, fs, os_ = q[sel], f[sel], offs[sel]
            tail = buf[qs[:, None] + np.arange(38)]
            good = (tail[:, :3] == (0x2A, 36, 0x09)).all(axis=1) & (tail[:, 11] == 0x11) & (tail[:, 20] == 0x19) \
                & (tail[:, 29] == 0x21)
            good &= (buf[os_] == 0x0A) & (buf[os_ + 1] == fs - os_ - 2)
            good &= (buf[fs[:, None] + np.arange(len(_PADDLE_FRAMES))] == _PADDLE_FRAMES_U8).all(axis=1)
            for j, start in enumerate((3, 12, 21, 30)):
                out[sel, 3 + j] = np.ascontiguousarray(tail[:, start:start + 8]).view("<f8")[:, 0]
            ok[sel] = good
        for i in np.flatnonzero(~ok).tolist():
            cid, log_time, off, size = recs[i]
            out[i] = self._decode(cid, log_time, data[off:off + size], "")[2]
        return out

    def _paddles(self, recs: list, eps: np.ndarray, poses: np.ndarray) -> None:
        """Accept the paddle poses of one chunk (``poses`` from ``_parse_paddles``)."""
        table = self.tables["paddle"]
        times = np.fromiter((r[1] for r in recs), np.int64, len(recs))
        if self.t0 is None:
            self._time(int(times[0]))
        t0 = self.t0
        self._time(int(times.min()))
        self._time(int(times.max()))
        topic = ch.ROBOT_PADDLE
        k = len(recs)
        self.msg_count[topic] = self.msg_count.get(topic, 0) + k
        self.samples[topic] = self.samples.get(topic, 0) + k
        t = times - t0
        self._check_order(topic, t)
        table.pieces.append({"episode": eps, "t_ns": t, "pose": poses})
        table.n += k
        if table.n >= FLUSH_ROWS:
            self._flush(table)

    def _frames(self, chunk_offset: int, frames: list, eps: np.ndarray, data) -> None:
        """Index the frames of one chunk (vectorised per channel): ``frames`` holds
        (channel id, log time, payload offset, size), ``eps`` the open episode of each."""
        table = self.tables["frames"]
        arr = np.array(frames, dtype=np.int64)
        cids, times, offs, sizes = arr.T
        if self.t0 is None:
            self._time(int(times[0]))
        t0 = self.t0
        n = len(frames)
        self._time(int(times.min()))
        self._time(int(times.max()))
        t = times - t0
        cam = np.empty(n, np.int32)
        enc = np.empty(n, np.int32)
        index = np.empty(n, np.int64)
        for cid in np.unique(cids).tolist():
            topic, schema_name, _kind, camera = self.channels[cid]
            sel = np.flatnonzero(cids == cid)
            k = sel.size
            self.msg_count[topic] = self.msg_count.get(topic, 0) + k
            self.samples[topic] = self.samples.get(topic, 0) + k
            self._check_order(topic, t[sel])
            cam[sel] = camera
            index[sel] = np.arange(self.frame_index[camera], self.frame_index[camera] + k)
            self.frame_index[camera] += k
            if schema_name == ch.RAW_IMAGE:
                enc[sel] = self._encoding_code("raw")
                continue
            # the usual case: every payload ends with the channel's known tail (format, frame id)
            rest = sel
            known = self.frame_tails.get(cid)
            if known is not None:
                tail, fmt = known
                ends = offs[sel] + sizes[sel]
                ok = sizes[sel] > len(tail)
                if ok.all():
                    buf = np.frombuffer(data, np.uint8)
                    got = buf[ends[:, None] - len(tail) + np.arange(len(tail))]
                    ok = (got == np.frombuffer(tail, np.uint8)).all(axis=1)
                enc[sel[ok]] = self._encoding_code(fmt)
                rest = sel[~ok]
            for i in rest.tolist():
                enc[i] = self._encoding_code(self._frame_format(cid, data, int(offs[i]), int(sizes[i])))
        for e, c in zip(*np.unique(np.stack([eps, cam]), axis=1)):
            if e >= 0:
                self._count(int(e), C_FRAMES_LEFT + int(c), int(np.count_nonzero((eps == e) & (cam == c))))
        table.pieces.append({"episode": eps, "camera": cam, "t_ns": t, "frame_index": index, "encoding": enc,
                             "chunk_offset": np.full(n, chunk_offset, np.int64), "message_offset": offs,
                             "size_bytes": sizes})
        table.n += n
        if table.n >= FLUSH_ROWS:
            self._flush(table)

    def _encoding_code(self, name: str) -> int:
        code = self.encoding_codes.get(name)
        if code is None:
            code = self.encoding_codes[name] = len(self.encoding_codes)
        return code

    def _frame_format(self, cid: int, data, off: int, size: int) -> str:
        """The format of a foxglove.CompressedImage payload; the channel's last seen tail
        (format field and frame id, which end the message as protobuf writes it) is
        compared first, so the usual frame costs one slice comparison."""
        known = self.frame_tails.get(cid)
        end = off + size
        if known is not None:
            tail, fmt = known
            if size > len(tail) and data[end - len(tail):end] == tail:
                return fmt
        fmt, tail_start = _format_field(data, off, size)
        if tail_start is not None:
            self.frame_tails[cid] = (bytes(data[tail_start:end]), fmt)
        return fmt

    def _fail(self, error: str) -> None:
        self.discard()
        res = self.res
        res.status = "failed"
        res.errors.append(error)
        res.rows = {}
        res.messages_kept = 0
        if self.scan is not None and res.sha256 is None:
            try:
                self.scan.drain()
                res.sha256 = self.scan.sha256_hex()
                res.run_id = res.sha256[:RUN_ID_HEX]
            except Exception:
                pass

    def _conclude(self, stop: ScanError | None, undecodable: str | None) -> None:
        res = self.res
        res.messages_kept = sum(self.msg_count.values())
        if self.t0 is not None:
            res.simulated_s = (self.t_max - self.t_min) / 1e9
        damaged = None  # why the data section could not be read to its end (an error)
        if undecodable is not None:
            damaged = undecodable
            res.complete = False
        elif stop is not None:
            where = f" at byte {stop.offset}" if stop.offset else ""
            if stop.kind == "truncated":
                if res.complete:  # the data section ended; only the summary (index) is cut off
                    res.warnings.append(f"the summary section is cut off ({stop.reason}{where}); "
                                        "the data section is complete")
                else:
                    res.stopped = f"truncated: {stop.reason}{where}"
            elif res.complete:
                res.errors.append(f"damaged summary section: {stop.reason}{where} "
                                  "(the data section is complete and verified)")
            else:
                damaged = f"{stop.reason}{where}"
        if damaged is not None:
            res.stopped = f"damaged: {damaged}"
        if res.messages_kept == 0 and (damaged is not None or res.stopped is not None):
            # nothing to salvage: the first problem is the file's error
            raise _Contract(damaged if damaged is not None else
                            f"{res.stopped.removeprefix('truncated: ')}: no complete chunk to keep")
        seen = set(self.topic_of.values())
        if ch.METADATA_RUN not in self.metadata and self.profile == "ros2":
            raise _Contract("a ROS 2 bag (MCAP profile 'ros2'), not a dpp recording: ingest it with a topic map, "
                            "dpp ingest --map MAP.toml (README, 'ROS 2 bags'; example fixtures/ros2_map.toml)")
        if ch.METADATA_RUN not in self.metadata:
            missing = [t for t in REQUIRED_DPP_TOPICS if t not in seen]
            what = f"missing required channels {', '.join(missing)}" if missing else "it has the dpp channels"
            raise _Contract(f"not a dpp recording: no {ch.METADATA_RUN} metadata record; {what}")
        if res.complete:
            missing = [t for t in REQUIRED_DPP_TOPICS if t not in seen]
            if missing:
                raise _Contract(f"not a dpp recording: missing required channels {', '.join(missing)}")
        if res.messages_kept == 0:
            raise _Contract("the recording holds no messages")
        if damaged is not None:
            res.errors.append(f"{damaged}; kept the {res.messages_kept} messages before it")
        if not self.data_crc_ok:
            res.errors.append("data section CRC mismatch (every chunk's own CRC verified: the damage is in a "
                              "record outside the chunks, e.g. a message index or a metadata record)")
        if not self.summary_crc_ok:
            res.errors.append("summary section CRC mismatch (the data section verified)")
        if res.complete and not self.footer and stop is None:
            res.warnings.append("no footer after the data section")
        self._reconcile()
        res.status = "ingested" if res.complete else "partial"
        self._finish_tables()
        self._check_rows()
        self._report_quality()

    def _reconcile(self) -> None:
        res = self.res
        counts = self.metadata.get(ch.METADATA_COUNTS) if res.complete else None
        declared_samples: dict[str, int] | None = None
        if counts is not None:
            try:
                declared_samples = {k: int(v) for k, v in counts.items()}
            except ValueError:
                raise _Contract(f"reconciliation: {ch.METADATA_COUNTS} holds a non-integer count") from None
        declared_msgs: dict[str, int] | None = None
        if self.stats is not None and res.complete and self.summary_crc_ok:  # a damaged summary is not evidence
            declared_msgs = {}
            for cid, n in self.stats.channel_message_counts.items():
                topic = self.topic_of.get(cid, f"channel id {cid}")
                declared_msgs[topic] = declared_msgs.get(topic, 0) + n
        topics = sorted(set(self.msg_count) | set(self.topic_of.values()) | set(declared_samples or {})
                        | set(declared_msgs or {}))
        mismatches = []
        for topic in topics:
            schema = self.channels_by_topic_schema(topic)
            entry = {"schema": schema, "messages": self.msg_count.get(topic, 0), "samples": self.samples.get(topic, 0),
                     "declared_messages": None, "declared_samples": None, "table": TOPIC_TABLE.get(topic)}
            if declared_msgs is not None:
                entry["declared_messages"] = declared_msgs.get(topic, 0)
                if entry["declared_messages"] != entry["messages"]:
                    mismatches.append(f"{topic} {entry['messages']} messages read, the summary counts "
                                      f"{entry['declared_messages']}")
            if declared_samples is not None and topic in ch.CHANNELS:
                entry["declared_samples"] = declared_samples.get(topic, 0)
                if entry["declared_samples"] != entry["samples"]:
                    mismatches.append(f"{topic} {entry['samples']} samples read, {ch.METADATA_COUNTS} says "
                                      f"{entry['declared_samples']}")
            res.channels[topic] = entry
        if mismatches:
            raise _Contract("reconciliation failed: " + "; ".join(mismatches))

    def _check_rows(self) -> None:
        res = self.res
        want: dict[str, int] = {}
        for topic, entry in res.channels.items():
            table = entry["table"]
            if table and table != "episodes":
                want[table] = want.get(table, 0) + entry["samples"]
        for table, n in want.items():
            if res.rows.get(table, 0) != n:
                raise _Contract(f"reconciliation failed: table {table} has {res.rows.get(table, 0)} rows, "
                                f"the recording {n} samples")
        markers = res.channels.get(ch.EPISODE, {}).get("samples", 0)
        n_markers = sum((ep["start"] is not None) + (ep["end"] is not None) for ep in self.episodes.values())
        if markers != n_markers:
            raise _Contract(f"reconciliation failed: {markers} episode markers read, {n_markers} used "
                            "(a repeated start or end marker)")

    def _report_quality(self) -> None:
        res = self.res
        for topic, n in sorted(self.nonfinite.items()):
            res.warnings.append(f"{topic}: {n} samples with NaN/inf state values (kept, flagged finite=False)")
        for topic, (n, pair) in sorted(self.backwards.items()):
            prev, t = pair
            res.warnings.append(f"{topic}: time goes backwards {n} time(s) (first: t_ns {t} after {prev})")
        for topic, n in sorted(self.other.items()):
            if topic in ch.VISUAL_TOPICS:
                continue  # dpp's own drawing of data the dataset has otherwise (the workspace scene)
            res.warnings.append(f"{topic}: {n} messages on a channel outside the dpp contract (counted, not ingested)")
        if self.attachments:
            res.warnings.append(f"{self.attachments} attachment(s) (not ingested)")


# per-episode counters
C_OBSERVER, C_TRUTH, C_MODES, C_SWITCHES, C_JOINTS, C_MIC, C_TRUTH_IMPACTS, C_POKES, C_FRAMES_LEFT, C_FRAMES_RIGHT = range(10)
_N_COUNTS = 10
_COUNT_NAMES = {C_OBSERVER: "n_observer", C_MODES: "n_modes", C_SWITCHES: "n_switches", C_JOINTS: "n_joints",
                C_MIC: "n_mic_impacts", C_TRUTH_IMPACTS: "n_truth_impacts", C_POKES: "n_pokes",
                C_FRAMES_LEFT: "n_frames_left", C_FRAMES_RIGHT: "n_frames_right"}
_COUNT_NAMES = [(slot, name) for slot, name in sorted(_COUNT_NAMES.items())]


def _format_field(data, offset: int, size: int) -> tuple[str, int | None]:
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


def _episodes(marks: list, which: int, n: int) -> np.ndarray:
    """Episode of each of ``n`` items from the (frames, paddles, episode) change marks."""
    out = np.empty(n, np.int64)
    for (start, ep), nxt in zip([(m[which], m[2]) for m in marks], [m[which] for m in marks[1:]] + [n]):
        out[start:nxt] = ep
    return out


_PADDLE_TAIL = struct.Struct("<BBBdBdBdBd")  # rotation field: 0x2a 36, then x, y, z, w tagged doubles
_PADDLE_FRAMES = (b"\x12" + bytes((len(ch.PADDLE_PARENT_FRAME),)) + ch.PADDLE_PARENT_FRAME.encode()
                  + b"\x1a" + bytes((len(ch.PADDLE_CHILD_FRAME),)) + ch.PADDLE_CHILD_FRAME.encode()
                  + b"\x22\x00")
_PADDLE_FRAMES_U8 = np.frombuffer(_PADDLE_FRAMES, np.uint8)


def _paddle_fast(data: bytes) -> tuple | None:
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


def file_sha256(path: str) -> str:
    """Hex SHA-256 of a file's bytes, read in 4 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(1 << 22)
            if not b:
                return h.hexdigest()
            h.update(b)


def _split_columns(schema: pa.Schema) -> list[str]:
    """Float columns, written with the BYTE_STREAM_SPLIT encoding (smaller and faster to
    read than plain for measured values)."""
    return [f.name for f in schema if f.type in (pa.float64(), pa.float32())]


def _dictionary_columns(schema: pa.Schema) -> list[str]:
    """Columns worth dictionary encoding: strings and the episode number (few distinct values);
    trying it on float columns only costs time."""
    return [f.name for f in schema if f.type == pa.string() or f.name == "episode"]


def extract(path: str, out_dir: str, token: str) -> Extraction:
    """Read the recording at ``path`` once and write its tables' rows to temporary files
    under ``out_dir`` (names contain ``token``). Never raises for a bad recording: the
    problem is in ``Extraction.errors`` (and ``status`` is "failed" when nothing is kept)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return Extraction(path=path, size_bytes=0, mtime_ns=0, errors=[f"cannot read the file ({exc.strerror})"])
    ex = _Extractor(path, out_dir, token, st.st_size, st.st_mtime_ns)
    try:
        f = open(path, "rb", buffering=1 << 16)  # large records bypass the buffer: one copy
    except OSError as exc:
        ex.res.errors.append(f"cannot open the file ({exc.strerror})")
        return ex.res
    with f:
        return ex.run(f)


__all__ = ["Extraction", "FLUSH_ROWS", "RUN_ID_HEX", "TOPIC_TABLE", "extract"]
