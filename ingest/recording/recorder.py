"""MCAP recorder of the dpp recording contract, used by the simulator and by rig code.

One ``Recorder`` writes one MCAP file (one session, one or more episodes)::

    with Recorder.open("run.mcap", RunMetadata(source="sim", seed="7"), calibration) as rec:
        rec.episode_start(0, t_ns, seed=7, pos_m=p0, vel_mps=v0)
        rec.add_ball_states(channels.OBSERVER_STATE, 0, t_ns, pos, vel, var_diag, valid, contact)
        rec.write_frame("left", t_ns, image)
        rec.episode_end(0, t_ns, "success", time_to_rest_s=2.5)

Times are integer nanoseconds of log time (``t_ns``); every other quantity is in SI
units named in the argument (``_m``, ``_mps``, ``_rad``, ``_radps``, ``_px``, ``_jpkg``,
``_s``).

Batching: samples of the high-rate channels (ball states, modes, blobs, joints), added
in bulk or one at a time, are buffered per channel and written as one columnar message
(``dpp.*Batch``, see ingest/recording/wire.py) per channel and batch window: windows are aligned
to multiples of ``batch_s`` of log time and never straddle a ``flush_s`` boundary, a
batch holds one episode and one set of batch scalars (thresholds), and the buffered
batches are written at episode end and at close. A batch's log time and publish time
are the time of its last sample. Events (impacts, pokes, episode markers), frames,
calibrations and paddle poses are one message each, written immediately.

Crash safety: whenever any added sample/event reaches the next multiple of ``flush_s``
(log time), the batches holding earlier samples are written and the MCAP chunk is
closed and flushed to the OS, so a crashed process leaves a file whose complete chunks
(everything up to about ``flush_s`` before the crash) can be salvaged with mcap's
NonSeekingReader (see ingest/recording/reader.py). The file is written in place, never renamed.

Determinism: identical calls give a byte-identical file; nothing reads the clock.
At close the recorder writes the metadata record "dpp.counts" (topic -> number of
samples, i.e. rows, written) next to "dpp.run" (RunMetadata, written at open).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import struct
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.proto import dpp_pb2
from pipeline.errors import RecordingError

RECORDER_LIBRARY = f"dpp-recorder/{ch.SCHEMA_VERSION} {LIBRARY_IDENTIFIER}"
FRAME_ENCODINGS = ("raw", "png", "jpeg")
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
METADATA_ABORTED = "dpp.aborted"

_FOXGLOVE_CLASSES = {
    ch.RAW_IMAGE: RawImage,
    ch.COMPRESSED_IMAGE: CompressedImage,
    ch.CAMERA_CALIBRATION: CameraCalibration,
    ch.FRAME_TRANSFORM: FrameTransform,
    ch.SCENE_UPDATE: SceneUpdate,
}
_CALIBRATION_KEYS = {"width", "height", "distortion_model", "D", "K", "R", "P", "frame_id"}
_CALIBRATION_REQUIRED = ("width", "height", "K", "P")
_CALIBRATION_LENGTHS = {"K": 9, "R": 9, "P": 12}


# ---------------------------------------------------------------------------------------
# run metadata


@dataclasses.dataclass(frozen=True)
class RunMetadata:
    """Description of one recording session, stored as the MCAP metadata record "dpp.run".

    All values are strings (MCAP metadata is str -> str). ``source``: "sim" or "rig".
    ``seed``: the session seed as text. ``config_json``: the rig/simulator configuration
    (JSON text). ``thresholds_json``: the thresholds file applied by the controller
    (its exact text, "" if none); ``thresholds_sha256``: hex sha256 of its UTF-8 bytes,
    filled in when left empty. ``frame_encoding``: "raw", "png" or "jpeg"; the recorder
    fills it in from ``Recorder.open``. ``created_by``: free text (tool and command).
    """

    source: str
    software_version: str = ""
    seed: str = ""
    config_json: str = "{}"
    thresholds_json: str = ""
    thresholds_sha256: str = ""
    frame_encoding: str = ""
    created_by: str = ""
    schema_version: str = ch.SCHEMA_VERSION

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, str):
                raise RecordingError(
                    f"RunMetadata.{f.name}: expected a str, got {type(value).__name__} {value!r}"
                )
        if self.source not in ("sim", "rig"):
            raise RecordingError(f"RunMetadata.source: expected 'sim' or 'rig', got {self.source!r}")
        if self.frame_encoding not in ("",) + FRAME_ENCODINGS:
            raise RecordingError(
                f"RunMetadata.frame_encoding: expected one of {FRAME_ENCODINGS}, got {self.frame_encoding!r}"
            )
        for name in ("config_json", "thresholds_json"):
            text = getattr(self, name)
            if text:
                try:
                    json.loads(text)
                except ValueError as exc:
                    raise RecordingError(f"RunMetadata.{name}: expected JSON text, got invalid JSON ({exc})") from None
        if self.thresholds_json and not self.thresholds_sha256:
            digest = hashlib.sha256(self.thresholds_json.encode("utf-8")).hexdigest()
            object.__setattr__(self, "thresholds_sha256", digest)

    def to_dict(self) -> dict[str, str]:
        """The str -> str mapping stored in the "dpp.run" record."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, str]) -> RunMetadata:
        """Inverse of ``to_dict``; unknown keys (a newer schema version) are ignored."""
        if "source" not in data:
            raise RecordingError(f"dpp.run metadata: expected a 'source' key, got keys {sorted(data)}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


# ---------------------------------------------------------------------------------------
# helpers


def file_descriptor_set(descriptor) -> bytes:
    """Serialized FileDescriptorSet of a message descriptor's file and its dependencies
    (dependencies first), the schema data of a protobuf MCAP channel."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(descriptor.file)
    return fds.SerializeToString()


def _schema_descriptor(schema_name: str):
    if schema_name.startswith("dpp."):
        return dpp_pb2.DESCRIPTOR.message_types_by_name[schema_name.removeprefix("dpp.")]
    return _FOXGLOVE_CLASSES[schema_name].DESCRIPTOR


def _t_scalar(t_ns: Any, what: str) -> int:
    if isinstance(t_ns, (bool, np.bool_)) or not isinstance(t_ns, (int, np.integer)):
        raise RecordingError(f"{what}: expected t_ns as integer nanoseconds, got {type(t_ns).__name__} {t_ns!r}")
    t = int(t_ns)
    if t < 0:
        raise RecordingError(f"{what}: expected t_ns >= 0, got {t}")
    return t


_INT64 = np.dtype(np.int64)


def _t_array(t_ns: Any, what: str) -> np.ndarray:
    """A copy of ``t_ns`` as int64 ns, checked to be 1-D, non-negative and non-decreasing."""
    t = t_ns if type(t_ns) is np.ndarray else np.asarray(t_ns)
    if t.ndim != 1:
        raise RecordingError(f"{what}: expected t_ns of shape (n,), got shape {t.shape}")
    if t.dtype == _INT64:
        t = t.copy()
    else:
        if t.dtype.kind not in "iu":
            raise RecordingError(f"{what}: expected t_ns as integer nanoseconds, got dtype {t.dtype}")
        if t.dtype.kind == "u" and t.size and t.max() > np.iinfo(np.int64).max:
            raise RecordingError(f"{what}: expected t_ns < 2**63, got {t.max()}")
        t = t.astype(np.int64)
    n = t.size
    if n:
        if t[0] < 0:
            raise RecordingError(f"{what}: expected t_ns >= 0, got {t[0]}")
        if n > 1:
            back = t[1:] < t[:-1]
            if back.any():
                i = int(back.argmax())
                raise RecordingError(
                    f"{what}: expected non-decreasing t_ns, got t_ns[{i + 1}]={t[i + 1]} < t_ns[{i}]={t[i]}"
                )
    return t


def _int_array(value: Any, n: int, what: str, name: str, unit: str = "integers") -> np.ndarray:
    """``value`` checked to be an (n,) array of integers (any int/uint dtype), returned as
    given (callers convert); ``unit`` names what the integers are in the error."""
    a = value if type(value) is np.ndarray else np.asarray(value)
    if a.shape != (n,) or a.dtype.kind not in "iu":
        raise RecordingError(f"{what}: expected {name} as (n,)={n} {unit}, got shape {a.shape} dtype {a.dtype}")
    return a


def _col(value: Any, n: int, width: int | None, dtype: Any, what: str, name: str) -> np.ndarray:
    """A copy of ``value`` as a (n,) or (n, width) array of ``dtype`` (bool or a numeric type)."""
    a = value if type(value) is np.ndarray else np.asarray(value)
    shape = (n,) if width is None else (n, width)
    if a.shape != shape:
        raise RecordingError(f"{what}: expected {name} of shape {shape}, got shape {a.shape}")
    kind = a.dtype.kind
    if dtype is bool:
        if kind not in "biu":
            raise RecordingError(f"{what}: expected {name} as bools, got dtype {a.dtype}")
        return a.astype(np.bool_)
    if kind not in "fiub":
        raise RecordingError(f"{what}: expected {name} as numbers, got dtype {a.dtype}")
    return a.astype(dtype)  # a copy: the caller may reuse its arrays


def _episode(episode: Any, what: str) -> int:
    if isinstance(episode, (bool, np.bool_)) or not isinstance(episode, (int, np.integer)):
        raise RecordingError(f"{what}: expected episode as an integer, got {type(episode).__name__} {episode!r}")
    e = int(episode)
    if not 0 <= e <= 0xFFFFFFFF:
        raise RecordingError(f"{what}: expected episode in [0, 2**32), got {e}")
    return e


def _vec(value: Any, n: int, what: str, name: str) -> list[float]:
    a = np.asarray(value, dtype=float).ravel()
    if a.shape != (n,):
        raise RecordingError(f"{what}: expected {name} of {n} numbers, got shape {np.shape(value)}")
    return [float(x) for x in a]


_PADDLE_FRAMES = (
    b"\x12" + wire.varint(len(ch.PADDLE_PARENT_FRAME)) + ch.PADDLE_PARENT_FRAME.encode()
    + b"\x1a" + wire.varint(len(ch.PADDLE_CHILD_FRAME)) + ch.PADDLE_CHILD_FRAME.encode()
    + b"\x22\x00"  # translation: an empty foxglove.Vector3, i.e. (0, 0, 0)
)
_QUATERNION_TAGS = (b"\x09", b"\x11", b"\x19", b"\x21")
_ZERO8 = bytes(8)
_pack_d = struct.Struct("<d").pack
_pack_quaternion = struct.Struct("<BdBdBdBd").pack


def frame_transform_bytes(t_ns: int, x: float, y: float, z: float, w: float) -> bytes:
    """Serialized foxglove.FrameTransform world -> paddle at ``t_ns`` (ns) with zero
    translation and rotation quaternion (x, y, z, w); the same bytes as protobuf's
    serializer, written directly because this runs at 10 Hz of simulated time."""
    seconds, nanos = divmod(t_ns, 1_000_000_000)
    ts = (b"\x08" + wire.varint(seconds) if seconds else b"") + (b"\x10" + wire.varint(nanos) if nanos else b"")
    if x and y and z and w:  # the usual case: no zero component (protobuf omits zeros)
        rot = _pack_quaternion(9, x, 17, y, 25, z, 33, w)
    else:
        rot = b"".join(tag + raw for tag, raw in zip(_QUATERNION_TAGS, map(_pack_d, (x, y, z, w))) if raw != _ZERO8)
    return b"\x0a" + bytes((len(ts),)) + ts + _PADDLE_FRAMES + b"\x2a" + bytes((len(rot),)) + rot


def scene_update(obstacles: list[tuple]) -> SceneUpdate:
    """foxglove.SceneUpdate of static boxes (name, min_m (3,), max_m (3,)) in the world frame:
    one entity per box (id its name, lifetime 0 = until replaced), a translucent grey
    CubePrimitive at the box centre with its size, and the name above it."""
    msg = SceneUpdate()
    for name, lo, hi in obstacles:
        lo3 = _vec(lo, 3, ch.WORKSPACE_SCENE, f"{name}.min_m")
        hi3 = _vec(hi, 3, ch.WORKSPACE_SCENE, f"{name}.max_m")
        if not all(math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(lo3, hi3)):
            raise RecordingError(f"{ch.WORKSPACE_SCENE}: box {name!r}: expected finite min_m < max_m, got {lo3}, {hi3}")
        e = msg.entities.add(frame_id=ch.WORLD_FRAME, id=str(name), frame_locked=False)
        cube = e.cubes.add()
        cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = (0.5 * (a + b) for a, b in zip(lo3, hi3))
        cube.pose.orientation.w = 1.0
        cube.size.x, cube.size.y, cube.size.z = (b - a for a, b in zip(lo3, hi3))
        cube.color.r, cube.color.g, cube.color.b, cube.color.a = 0.55, 0.55, 0.6, 0.5
        text = e.texts.add(billboard=True, font_size=14.0, scale_invariant=True, text=str(name))
        text.pose.position.x, text.pose.position.y = cube.pose.position.x, cube.pose.position.y
        text.pose.position.z = hi3[2] + 0.05
        text.pose.orientation.w = 1.0
        text.color.r, text.color.g, text.color.b, text.color.a = 1.0, 1.0, 1.0, 1.0
    return msg


def _timestamp(msg, t_ns: int) -> None:
    msg.timestamp.seconds = t_ns // 1_000_000_000
    msg.timestamp.nanos = t_ns % 1_000_000_000


class _Buffer:
    """Samples of one batch channel waiting to be written."""

    __slots__ = ("key", "window", "first_t", "last_t", "n", "pieces")

    def __init__(self, key: tuple, window: int, first_t: int) -> None:
        self.key = key  # (episode, batch scalars...)
        self.window = window
        self.first_t = first_t
        self.last_t = first_t
        self.n = 0
        self.pieces: list[dict[str, np.ndarray]] = []


# ---------------------------------------------------------------------------------------
# recorder


class Recorder:
    """Writes one dpp MCAP recording. Create with ``Recorder.open``; close with ``close()``
    or use it as a context manager. Not thread-safe."""

    def __init__(self, *_args: Any, **_kwargs: Any) -> None:
        raise TypeError("use Recorder.open(path, metadata, ...)")

    # -- lifecycle ----------------------------------------------------------------------

    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        metadata: RunMetadata,
        calibration: dict[str, dict] | None = None,
        *,
        camera_poses: dict[str, tuple] | None = None,
        obstacles: list[tuple] | None = None,
        compression: str = "zstd",
        frame_encoding: str = "raw",
        batch_s: float = 1.0,
        flush_s: float = 1.0,
        chunk_size: int = 1 << 20,
        jpeg_quality: int = 95,
        extra_metadata: dict[str, dict[str, str]] | None = None,
    ) -> Recorder:
        """Create the MCAP file at ``path`` (refused if it exists) and start a session.

        ``metadata``: written at once as the "dpp.run" record. ``calibration``: camera
        name ("left"/"right") -> foxglove.CameraCalibration fields (see
        ``write_calibration``), written at the log time of the first data added.
        ``camera_poses``: camera name -> (translation_m (3,), quaternion_xyzw (4,)), the
        static world -> camera_<name> transform (see ``write_camera_transform``), written
        with the calibrations. ``obstacles``: the workspace's boxes as (name, min_m (3,),
        max_m (3,)), written with the calibrations as one foxglove.SceneUpdate on
        /workspace/scene (nothing without obstacles).
        ``compression``: "zstd", "lz4" or "none". ``frame_encoding``: how frames are
        stored: "raw" (foxglove.RawImage mono8), "png" or "jpeg" (foxglove.CompressedImage,
        JPEG at ``jpeg_quality``). ``extra_metadata``: further MCAP metadata records
        (name -> str -> str), e.g. "dpp.calibration" with the cameras' intrinsics AND
        extrinsics, which foxglove.CameraCalibration cannot carry. ``batch_s`` (s of log
        time): length of a batch window;
        ``flush_s`` (s): chunk flush period; ``chunk_size`` (bytes): a chunk is also
        closed when it grows past this.
        """
        if not isinstance(metadata, RunMetadata):
            raise RecordingError(f"{path}: expected metadata as a RunMetadata, got {type(metadata).__name__}")
        if compression not in COMPRESSIONS:
            raise RecordingError(f"{path}: expected compression in {sorted(COMPRESSIONS)}, got {compression!r}")
        if frame_encoding not in FRAME_ENCODINGS:
            raise RecordingError(f"{path}: expected frame_encoding in {FRAME_ENCODINGS}, got {frame_encoding!r}")
        if metadata.frame_encoding and metadata.frame_encoding != frame_encoding:
            raise RecordingError(
                f"{path}: RunMetadata.frame_encoding is {metadata.frame_encoding!r} but the recorder "
                f"was opened with frame_encoding={frame_encoding!r}"
            )
        for name, value in (("batch_s", batch_s), ("flush_s", flush_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise RecordingError(f"{path}: expected {name} > 0 seconds, got {value!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise RecordingError(f"{path}: expected jpeg_quality in [1, 100], got {jpeg_quality!r}")
        pending = []
        for camera, fields in (calibration or {}).items():
            ch.calibration_topic(camera)  # validates the camera name
            pending.append((ch.calibration_topic(camera), ch.CAMERA_CALIBRATION,
                            cls._calibration_message(camera, 0, fields)))
        for camera, pose in (camera_poses or {}).items():
            ch.transform_topic(camera)
            if not (isinstance(pose, (tuple, list)) and len(pose) == 2):
                raise RecordingError(f"camera pose of {camera!r}: expected (translation_m, quaternion_xyzw), "
                                     f"got {pose!r}")
            pending.append((ch.transform_topic(camera), ch.FRAME_TRANSFORM, cls._camera_transform(camera, 0, *pose)))
        if obstacles:
            pending.append((ch.WORKSPACE_SCENE, ch.SCENE_UPDATE, scene_update(obstacles)))
        metadata = dataclasses.replace(metadata, frame_encoding=frame_encoding)

        try:
            stream = open(os.fspath(path), "xb")
        except FileExistsError:
            raise RecordingError(f"{path}: refusing to overwrite an existing file") from None
        except OSError as exc:
            raise RecordingError(f"{path}: cannot create the recording ({exc.strerror})") from None

        self = object.__new__(cls)
        self.path = os.fspath(path)
        self.metadata = metadata
        self.frame_encoding = frame_encoding
        self._stream = stream
        self._batch_ns = int(round(batch_s * 1e9))
        self._flush_ns = int(round(flush_s * 1e9))
        self._jpeg_quality = int(jpeg_quality)
        self._writer = McapWriter(
            stream,
            chunk_size=int(chunk_size),
            compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._samples: dict[str, int] = {}
        self._last_t: dict[str, int] = {}
        self._buffers: dict[str, _Buffer] = {}
        self._last_mode: dict[int, int] = {}
        self._episodes_open: set[int] = set()
        self._episodes_done: set[int] = set()
        self._obstacle_ends: dict[str, str] = {}
        self._pending_calibration = pending
        self._clock_ns: int | None = None
        self._next_flush_ns: int | None = None
        self._closed = False
        self._writer.start(profile="", library=RECORDER_LIBRARY)
        self._writer.add_metadata(ch.METADATA_RUN, metadata.to_dict())
        for name, record in (extra_metadata or {}).items():
            if not (isinstance(name, str) and isinstance(record, dict)
                    and all(isinstance(k, str) and isinstance(v, str) for k, v in record.items())):
                raise RecordingError(f"{path}: extra metadata {name!r}: expected a str -> str mapping")
            self._writer.add_metadata(name, record)
        # every channel a dpp recording requires exists from the start, so that a complete
        # recording with no message on one of them (no impact heard, say) is still valid
        for topic in ch.REQUIRED_TOPICS:
            self._channel(topic, ch.CHANNELS[topic].schema_name)
            self._samples.setdefault(topic, 0)
        self._writer.flush()
        return self

    def close(self) -> None:
        """Write all buffered batches, the "dpp.counts" record and the MCAP summary, and
        close the file. Calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._emit_all()
            if self._pending_calibration:
                self._write_pending_calibration(self._clock_ns or 0)
            counts = {topic: str(n) for topic, n in self._samples.items()}
            self._writer.add_metadata(ch.METADATA_COUNTS, counts)
            if self._obstacle_ends:  # only episodes that ended on an obstacle
                self._writer.add_metadata(ch.METADATA_OBSTACLES, dict(self._obstacle_ends))
            self._writer.finish()
        finally:
            self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def sample_counts(self) -> dict[str, int]:
        """Samples (rows) written so far per topic, buffered ones not included."""
        return dict(self._samples)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self._closed:
            try:
                self._writer.add_metadata(METADATA_ABORTED, {"exception": f"{exc_type.__name__}: {exc}"})
            except Exception:  # the file stays salvageable; the original error matters more
                pass
        self.close()

    # -- camera data --------------------------------------------------------------------

    @staticmethod
    def _calibration_message(camera: str, t_ns: int, fields: dict) -> CameraCalibration:
        what = f"calibration of camera {camera!r}"
        if not isinstance(fields, dict):
            raise RecordingError(f"{what}: expected a dict of foxglove.CameraCalibration fields, got {type(fields).__name__}")
        unknown = sorted(set(fields) - _CALIBRATION_KEYS)
        if unknown:
            raise RecordingError(f"{what}: unknown field(s) {unknown}; expected some of {sorted(_CALIBRATION_KEYS)}")
        missing = [k for k in _CALIBRATION_REQUIRED if k not in fields]
        if missing:
            raise RecordingError(f"{what}: missing field(s) {missing}")
        msg = CameraCalibration(
            frame_id=str(fields.get("frame_id", ch.camera_frame_id(camera))),
            distortion_model=str(fields.get("distortion_model", "")),
        )
        for key in ("width", "height"):
            v = fields[key]
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 0 < int(v) < 2**32:
                raise RecordingError(f"{what}: expected {key} as a positive integer (px), got {v!r}")
            setattr(msg, key, int(v))
        for key in ("D", "K", "R", "P"):
            if key not in fields:
                continue
            values = np.asarray(fields[key], dtype=float).ravel()
            want = _CALIBRATION_LENGTHS.get(key)
            if want is not None and values.size != want:
                raise RecordingError(f"{what}: expected {key} with {want} entries, got {values.size}")
            if not np.all(np.isfinite(values)):
                raise RecordingError(f"{what}: expected finite {key}, got {values.tolist()}")
            getattr(msg, key).extend(values.tolist())
        _timestamp(msg, t_ns)
        return msg

    def write_calibration(self, camera: str, t_ns: int, fields: dict) -> None:
        """Write a foxglove.CameraCalibration for ``camera`` at ``t_ns`` (ns).

        ``fields``: width, height (px), K (3x3 row-major, px), P (3x4 row-major, px),
        optional D, R (3x3), distortion_model, frame_id (default camera_<camera>).
        """
        topic = ch.calibration_topic(camera)
        t = _t_scalar(t_ns, topic)
        msg = self._calibration_message(camera, t, fields)
        self._event(topic, t, ch.CAMERA_CALIBRATION, msg.SerializeToString())

    @staticmethod
    def _camera_transform(camera: str, t_ns: int, translation_m, quaternion_xyzw) -> FrameTransform:
        what = f"{ch.transform_topic(camera)}"
        tx, ty, tz = _vec(translation_m, 3, what, "translation_m")
        x, y, z, w = _vec(quaternion_xyzw, 4, what, "quaternion_xyzw")
        if not all(math.isfinite(v) for v in (tx, ty, tz)):
            raise RecordingError(f"{what}: expected a finite translation_m, got {(tx, ty, tz)}")
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        if not abs(norm - 1.0) < 1e-5:
            raise RecordingError(f"{what}: expected a unit quaternion (x, y, z, w), got norm {norm!r}")
        msg = FrameTransform(parent_frame_id=ch.WORLD_FRAME, child_frame_id=ch.camera_frame_id(camera))
        msg.translation.x, msg.translation.y, msg.translation.z = tx, ty, tz
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = x, y, z, w
        _timestamp(msg, t_ns)
        return msg

    def write_camera_transform(self, camera: str, t_ns: int, translation_m, quaternion_xyzw) -> None:
        """Write the static pose of ``camera`` at ``t_ns`` (ns) as foxglove.FrameTransform
        world -> camera_<camera> on /camera/<camera>/transform: ``translation_m`` (3,) the
        camera centre in the world (m), ``quaternion_xyzw`` the unit quaternion of the
        camera's axes in the world (x right, y down, z along the view)."""
        topic = ch.transform_topic(camera)
        t = _t_scalar(t_ns, topic)
        msg = self._camera_transform(camera, t, translation_m, quaternion_xyzw)
        self._event(topic, t, ch.FRAME_TRANSFORM, msg.SerializeToString())

    def write_frame(self, camera: str, t_ns: int, image: np.ndarray | bytes, encoding: str | None = None) -> None:
        """Write one camera frame at ``t_ns`` (ns).

        ``image``: a (height, width) uint8 array (grey levels), stored in the recorder's
        frame encoding (RawImage mono8, or PNG/JPEG-encoded CompressedImage), or bytes
        already encoded as PNG/JPEG. ``encoding``: what ``image`` is ("raw" for an array,
        "png"/"jpeg" for bytes); it must agree with the recorder's frame encoding
        (default: that encoding).
        """
        topic = ch.image_topic(camera)
        t = _t_scalar(t_ns, topic)
        enc = self.frame_encoding if encoding is None else encoding
        if enc not in FRAME_ENCODINGS:
            raise RecordingError(f"{topic}: expected encoding in {FRAME_ENCODINGS}, got {enc!r}")
        frame_id = ch.camera_frame_id(camera)
        if isinstance(image, (bytes, bytearray, memoryview)):
            if self.frame_encoding == "raw" or enc != self.frame_encoding:
                raise RecordingError(
                    f"{topic}: got {len(image)} encoded bytes ({enc!r}) but the recording stores frames as "
                    f"{self.frame_encoding!r}; pass a (height, width) uint8 array instead"
                )
            data = bytes(image)
            magic = b"\x89PNG" if enc == "png" else b"\xff\xd8"
            if not data.startswith(magic):
                raise RecordingError(f"{topic}: bytes given as {enc!r} do not start with the {enc} signature {magic!r}")
            msg = CompressedImage(frame_id=frame_id, data=data, format=enc)
            _timestamp(msg, t)
            self._event(topic, t, ch.COMPRESSED_IMAGE, msg.SerializeToString())
            return
        a = np.asarray(image)
        if a.ndim != 2 or a.dtype != np.uint8:
            raise RecordingError(
                f"{topic}: expected a (height, width) uint8 image, got shape {a.shape} dtype {a.dtype}"
            )
        if encoding is not None and encoding != "raw" and encoding != self.frame_encoding:
            raise RecordingError(f"{topic}: encoding {encoding!r} differs from the recording's {self.frame_encoding!r}")
        if self.frame_encoding == "raw":
            h, w = a.shape
            msg = RawImage(frame_id=frame_id, width=w, height=h, encoding="mono8", step=w,
                           data=np.ascontiguousarray(a).tobytes())
            _timestamp(msg, t)
            self._event(topic, t, ch.RAW_IMAGE, msg.SerializeToString())
            return
        from ingest.recording.frames import encode_frame

        data = encode_frame(a, self.frame_encoding, self._jpeg_quality)
        msg = CompressedImage(frame_id=frame_id, data=data, format=self.frame_encoding)
        _timestamp(msg, t)
        self._event(topic, t, ch.COMPRESSED_IMAGE, msg.SerializeToString())

    # -- batch channels (bulk) ------------------------------------------------------------

    def add_ball_states(
        self,
        topic: str,
        episode: int,
        t_ns: np.ndarray,
        pos_m: np.ndarray,
        vel_mps: np.ndarray,
        var_diag: np.ndarray,
        valid: np.ndarray,
        contact: np.ndarray,
    ) -> None:
        """Add n ball-state samples to ``topic`` (/observer/state or /truth/state).

        ``t_ns`` (n,) int ns, non-decreasing; ``pos_m`` (n,3) m; ``vel_mps`` (n,3) m/s;
        ``var_diag`` (n,6) variances of x,y,z (m^2) and vx,vy,vz ((m/s)^2); ``valid``,
        ``contact`` (n,) bool.
        """
        if topic not in ch.BALL_STATE_TOPICS:
            raise RecordingError(f"add_ball_states: expected topic in {ch.BALL_STATE_TOPICS}, got {topic!r}")
        e = _episode(episode, topic)
        t = _t_array(t_ns, topic)
        n = t.size
        pos = _col(pos_m, n, 3, np.float64, topic, "pos_m")
        vel = _col(vel_mps, n, 3, np.float64, topic, "vel_mps")
        cols = {
            "t_ns": t,
            "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2],
            "vx_mps": vel[:, 0], "vy_mps": vel[:, 1], "vz_mps": vel[:, 2],
            "var_diag": _col(var_diag, n, 6, np.float32, topic, "var_diag"),
            "valid": _col(valid, n, None, bool, topic, "valid"),
            "contact": _col(contact, n, None, bool, topic, "contact"),
        }
        self._add(topic, (e,), t, cols)

    def add_modes(
        self,
        episode: int,
        t_ns: np.ndarray,
        mode: np.ndarray,
        eta_jpkg: np.ndarray,
        phi_m: np.ndarray,
        kappa_mps: np.ndarray,
        switched: np.ndarray | None = None,
        *,
        thresholds_version: str,
        k1_jpkg: float,
        k2_m: float,
        k3_mps: float,
        k4_jpkg: float,
    ) -> None:
        """Add n controller-mode samples to /controller/mode.

        ``mode`` (n,) ints indexing ``channels.MODE_NAMES`` (0 juggle, 1 catch, 2 palm,
        3 hold); features ``eta_jpkg`` (J/kg),
        ``phi_m`` (m), ``kappa_mps`` (m/s), each (n,); ``switched`` (n,) bool, true where
        the mode changed at this sample (None: computed against the previous sample of
        the same episode; the first sample of an episode is not a switch). The
        thresholds K1 (J/kg), K2 (m), K3 (m/s), K4 (J/kg) and their version apply to all
        n samples; a change of them starts a new batch.
        """
        topic = ch.CONTROLLER_MODE
        e = _episode(episode, topic)
        t = _t_array(t_ns, topic)
        n = t.size
        m = _int_array(mode, n, topic, "mode")
        if n and (m.min() < 0 or m.max() >= len(ch.MODE_NAMES)):
            raise RecordingError(f"{topic}: expected mode in 0..{len(ch.MODE_NAMES) - 1} {ch.MODE_NAMES}, got range [{m.min()}, {m.max()}]")
        m = m.astype(np.uint32)
        if switched is None:
            prev = np.empty(n, dtype=np.int64)
            if n:
                prev[0] = self._last_mode.get(e, int(m[0]))
                prev[1:] = m[:-1]
            sw = m != prev
        else:
            sw = _col(switched, n, None, bool, topic, "switched")
        if not isinstance(thresholds_version, str):
            raise RecordingError(f"{topic}: expected thresholds_version as a str, got {thresholds_version!r}")
        try:
            ks = tuple(float(k) for k in (k1_jpkg, k2_m, k3_mps, k4_jpkg))
        except (TypeError, ValueError):
            raise RecordingError(
                f"{topic}: expected numbers for k1_jpkg, k2_m, k3_mps, k4_jpkg, got "
                f"{(k1_jpkg, k2_m, k3_mps, k4_jpkg)!r}"
            ) from None
        cols = {
            "t_ns": t,
            "mode": m,
            "eta_jpkg": _col(eta_jpkg, n, None, np.float64, topic, "eta_jpkg"),
            "phi_m": _col(phi_m, n, None, np.float64, topic, "phi_m"),
            "kappa_mps": _col(kappa_mps, n, None, np.float64, topic, "kappa_mps"),
            "switched": sw,
        }
        self._add(topic, (e, thresholds_version) + ks, t, cols)
        if n:
            self._last_mode[e] = int(m[-1])

    def add_blobs(
        self,
        camera: str,
        episode: int,
        t_ns: np.ndarray,
        uv_px: np.ndarray,
        mass: np.ndarray,
        found: np.ndarray,
        window_uv_px: np.ndarray,
        window_half_px: np.ndarray,
    ) -> None:
        """Add n window-manager blob detections of ``camera`` to /camera/<camera>/blobs.

        ``uv_px`` (n,2) centroid (column u, row v) in px; ``mass`` (n,) blob zeroth
        moment (grey levels); ``found`` (n,) bool; ``window_uv_px`` (n,2) search-window
        centre, px; ``window_half_px`` (n,) window half size, px.
        """
        topic = ch.blobs_topic(camera)
        e = _episode(episode, topic)
        t = _t_array(t_ns, topic)
        n = t.size
        uv = _col(uv_px, n, 2, np.float32, topic, "uv_px")
        wuv = _col(window_uv_px, n, 2, np.float32, topic, "window_uv_px")
        cols = {
            "t_ns": t,
            "u_px": uv[:, 0], "v_px": uv[:, 1],
            "mass": _col(mass, n, None, np.float32, topic, "mass"),
            "found": _col(found, n, None, bool, topic, "found"),
            "window_u_px": wuv[:, 0], "window_v_px": wuv[:, 1],
            "window_half_px": _col(window_half_px, n, None, np.float32, topic, "window_half_px"),
        }
        self._add(topic, (e, camera), t, cols)

    def add_joints(
        self,
        episode: int,
        t_ns: np.ndarray,
        q_ref_rad: np.ndarray,
        q_rad: np.ndarray,
        qd_ref_radps: np.ndarray,
        qd_radps: np.ndarray,
    ) -> None:
        """Add n joint-state samples to /robot/joints.

        Each array is (n,3) in joint order (phi, theta, psi): reference and measured
        angles (rad) and rates (rad/s).
        """
        topic = ch.ROBOT_JOINTS
        e = _episode(episode, topic)
        t = _t_array(t_ns, topic)
        n = t.size
        cols: dict[str, np.ndarray] = {"t_ns": t}
        for arr, name, suffix in ((q_ref_rad, "q_ref_rad", "_ref_rad"), (q_rad, "q_rad", "_rad"),
                                  (qd_ref_radps, "qd_ref_radps", "_ref_radps"), (qd_radps, "qd_radps", "_radps")):
            a = _col(arr, n, 3, np.float64, topic, name)
            for j, joint in enumerate(("phi", "theta", "psi")):
                cols[joint + suffix] = a[:, j]
        self._add(topic, (e,), t, cols)

    def add_control_inputs(
        self,
        episode: int,
        t_ns: np.ndarray,
        estimate_t_ns: np.ndarray,
        state: np.ndarray,
        valid: np.ndarray,
    ) -> None:
        """Add n control-step inputs to /controller/input (one per servo tick).

        ``t_ns`` (n,) int ns: time of each control step, non-decreasing; ``estimate_t_ns``
        (n,) int ns: time of the newest measurement in the estimate; ``state`` (n,6): the
        ball estimate for the step time, x, y, z (m) and vx, vy, vz (m/s); ``valid`` (n,)
        bool: the observer's validity flag.
        """
        topic = ch.CONTROL_INPUT
        e = _episode(episode, topic)
        t = _t_array(t_ns, topic)
        n = t.size
        est_t = _int_array(estimate_t_ns, n, topic, "estimate_t_ns", "integer ns").astype(np.int64)
        if n and est_t.min() < 0:
            raise RecordingError(f"{topic}: expected estimate_t_ns >= 0, got {est_t.min()}")
        b = _col(state, n, 6, np.float64, topic, "state")
        cols = {"t_ns": t, "estimate_t_ns": est_t,
                "x_m": b[:, 0], "y_m": b[:, 1], "z_m": b[:, 2], "vx_mps": b[:, 3], "vy_mps": b[:, 4], "vz_mps": b[:, 5],
                "valid": _col(valid, n, None, bool, topic, "valid")}
        self._add(topic, (e,), t, cols)

    # -- batch channels (one sample) -------------------------------------------------------

    def ball_state(self, topic: str, episode: int, t_ns: int, pos_m, vel_mps, var_diag, valid: bool, contact: bool) -> None:
        """One ball-state sample (units as ``add_ball_states``); buffered and batched."""
        self.add_ball_states(topic, episode, np.array([_t_scalar(t_ns, topic)]),
                             np.reshape(pos_m, (1, 3)), np.reshape(vel_mps, (1, 3)),
                             np.reshape(var_diag, (1, 6)), np.array([valid]), np.array([contact]))

    def mode(self, episode: int, t_ns: int, mode: int, eta_jpkg: float, phi_m: float, kappa_mps: float,
             switched: bool | None = None, **thresholds: Any) -> None:
        """One controller-mode sample (units and keyword thresholds as ``add_modes``)."""
        self.add_modes(episode, np.array([_t_scalar(t_ns, ch.CONTROLLER_MODE)]), np.array([mode]),
                       np.array([eta_jpkg]), np.array([phi_m]), np.array([kappa_mps]),
                       None if switched is None else np.array([switched]), **thresholds)

    def blob(self, camera: str, episode: int, t_ns: int, uv_px, mass: float, found: bool, window_uv_px,
             window_half_px: float) -> None:
        """One blob detection (units as ``add_blobs``)."""
        self.add_blobs(camera, episode, np.array([_t_scalar(t_ns, ch.blobs_topic(camera))]),
                       np.reshape(uv_px, (1, 2)), np.array([mass]), np.array([found]),
                       np.reshape(window_uv_px, (1, 2)), np.array([window_half_px]))

    def joint_state(self, episode: int, t_ns: int, q_ref_rad, q_rad, qd_ref_radps, qd_radps) -> None:
        """One joint-state sample (units as ``add_joints``)."""
        self.add_joints(episode, np.array([_t_scalar(t_ns, ch.ROBOT_JOINTS)]),
                        np.reshape(q_ref_rad, (1, 3)), np.reshape(q_rad, (1, 3)),
                        np.reshape(qd_ref_radps, (1, 3)), np.reshape(qd_radps, (1, 3)))

    # -- events -----------------------------------------------------------------------------

    def impact(self, topic: str, episode: int, t_ns: int, amplitude: float, *, pos_m=None,
               vn_rel_mps: float | None = None, kind: int = 0) -> None:
        """One impact on ``topic``: /mic/impacts (time and ``amplitude``, full scale 1) or
        /truth/impacts (also ``pos_m`` (3,) m, ``vn_rel_mps`` normal speed relative to the
        paddle in m/s, ``kind`` 0 impact / 1 contact begins / 2 contact ends)."""
        if topic not in ch.IMPACT_TOPICS:
            raise RecordingError(f"impact: expected topic in {ch.IMPACT_TOPICS}, got {topic!r}")
        e = _episode(episode, topic)
        t = _t_scalar(t_ns, topic)
        scalars: dict[str, Any] = {"episode": e, "t_ns": t, "amplitude": float(amplitude)}
        if topic == ch.TRUTH_IMPACTS:
            if pos_m is None or vn_rel_mps is None:
                raise RecordingError(f"{topic}: expected pos_m and vn_rel_mps for a truth impact, got pos_m={pos_m!r} vn_rel_mps={vn_rel_mps!r}")
            x, y, z = _vec(pos_m, 3, topic, "pos_m")
            if kind not in (0, 1, 2):
                raise RecordingError(f"{topic}: expected kind 0/1/2 {ch.IMPACT_KIND_NAMES}, got {kind!r}")
            scalars.update(x_m=x, y_m=y, z_m=z, vn_rel_mps=float(vn_rel_mps), kind=int(kind))
        elif pos_m is not None or vn_rel_mps is not None or kind != 0:
            raise RecordingError(f"{topic}: microphone impacts carry only time and amplitude; got pos_m/vn_rel_mps/kind")
        self._event(topic, t, ch.IMPACT, wire.encode_batch(ch.IMPACT, scalars, {}))

    def add_impacts(self, topic: str, episode: int, t_ns, amplitude, *, pos_m=None, vn_rel_mps=None, kind=None) -> None:
        """n impacts at once (arrays of the arguments of ``impact``; pos_m (n,3))."""
        t = _t_array(t_ns, topic)
        amp = _col(amplitude, t.size, None, np.float64, topic, "amplitude")
        for i in range(t.size):
            self.impact(topic, episode, int(t[i]), float(amp[i]),
                        pos_m=None if pos_m is None else np.asarray(pos_m)[i],
                        vn_rel_mps=None if vn_rel_mps is None else float(np.asarray(vn_rel_mps)[i]),
                        kind=0 if kind is None else int(np.asarray(kind)[i]))

    def poke(self, episode: int, t_ns: int, dv_mps) -> None:
        """One disturbance on /truth/pokes: velocity change ``dv_mps`` (3,) in m/s."""
        topic = ch.TRUTH_POKES
        e = _episode(episode, topic)
        t = _t_scalar(t_ns, topic)
        dvx, dvy, dvz = _vec(dv_mps, 3, topic, "dv_mps")
        data = wire.encode_batch(ch.POKE, {"episode": e, "t_ns": t, "dvx_mps": dvx, "dvy_mps": dvy, "dvz_mps": dvz}, {})
        self._event(topic, t, ch.POKE, data)

    def episode_start(self, episode: int, t_ns: int, *, seed: int, pos_m, vel_mps) -> None:
        """Mark the start of ``episode`` on /episode: the throw's ``seed`` (uint64) and
        the initial ball position ``pos_m`` (3,) m and velocity ``vel_mps`` (3,) m/s."""
        topic = ch.EPISODE
        e = _episode(episode, topic)
        t = _t_scalar(t_ns, topic)
        if e in self._episodes_open or e in self._episodes_done:
            raise RecordingError(f"{self.path} {topic}: episode {e} was already started")
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
            raise RecordingError(f"{topic}: expected seed as an integer in [0, 2**64), got {seed!r}")
        x, y, z = _vec(pos_m, 3, topic, "pos_m")
        vx, vy, vz = _vec(vel_mps, 3, topic, "vel_mps")
        scalars = {"episode": e, "t_ns": t, "kind": ch.EPISODE_MARKER_START, "outcome": 0,
                   "time_to_rest_s": math.nan, "seed": int(seed),
                   "x_m": x, "y_m": y, "z_m": z, "vx_mps": vx, "vy_mps": vy, "vz_mps": vz}
        self._event(topic, t, ch.EPISODE_MARKER, wire.encode_batch(ch.EPISODE_MARKER, scalars, {}))
        self._episodes_open.add(e)

    def episode_end(self, episode: int, t_ns: int, outcome: int | str, time_to_rest_s: float = math.nan,
                    obstacle: str = "") -> None:
        """Mark the end of ``episode``: ``outcome`` (name or number: 1 success, 2 dropped,
        3 out_of_reach, 4 timeout, 5 hit_obstacle, 6 paddle_collision, 0 none;
        pipeline.outcomes) and ``time_to_rest_s`` (s, NaN if it never came
        to rest). ``obstacle``: the workspace box of a hit_obstacle / paddle_collision end,
        kept for the "dpp.obstacles" metadata record written at close (episode -> box).
        Writes the buffered batches first."""
        topic = ch.EPISODE
        e = _episode(episode, topic)
        t = _t_scalar(t_ns, topic)
        if e not in self._episodes_open:
            state = "already ended" if e in self._episodes_done else "never started"
            raise RecordingError(f"{self.path} {topic}: cannot end episode {e}: it {state}")
        if isinstance(outcome, str):
            if outcome not in ch.OUTCOME_NAMES:
                raise RecordingError(f"{topic}: expected outcome in {ch.OUTCOME_NAMES}, got {outcome!r}")
            code = ch.OUTCOME_NAMES.index(outcome)
        elif isinstance(outcome, (int, np.integer)) and not isinstance(outcome, bool) and 0 <= outcome < len(ch.OUTCOME_NAMES):
            code = int(outcome)
        else:
            raise RecordingError(f"{topic}: expected outcome in {ch.OUTCOME_NAMES} or 0..{len(ch.OUTCOME_NAMES) - 1}, got {outcome!r}")
        self._advance(t)
        self._emit_all()
        scalars = {"episode": e, "t_ns": t, "kind": ch.EPISODE_MARKER_END, "outcome": code,
                   "time_to_rest_s": float(time_to_rest_s)}
        self._event(topic, t, ch.EPISODE_MARKER, wire.encode_batch(ch.EPISODE_MARKER, scalars, {}))
        self._episodes_open.discard(e)
        self._episodes_done.add(e)
        if obstacle:
            self._obstacle_ends[str(e)] = str(obstacle)
        self._last_mode.pop(e, None)

    def paddle_pose(self, t_ns: int, quaternion_xyzw) -> None:
        """Write the blade-frame orientation as foxglove.FrameTransform world -> paddle
        (translation zero, rotation the unit quaternion (x, y, z, w), |q| = 1 within 1e-5)."""
        topic = ch.ROBOT_PADDLE
        t = _t_scalar(t_ns, topic)
        x, y, z, w = _vec(quaternion_xyzw, 4, topic, "quaternion_xyzw")
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        if not abs(norm - 1.0) < 1e-5:
            raise RecordingError(f"{topic}: expected a unit quaternion (x, y, z, w), got norm {norm!r}")
        self._event(topic, t, ch.FRAME_TRANSFORM, frame_transform_bytes(t, x, y, z, w))

    def add_paddle_poses(self, t_ns, quaternions_xyzw) -> None:
        """n paddle poses at once: ``t_ns`` (n,) ns, ``quaternions_xyzw`` (n,4) unit quaternions."""
        topic = ch.ROBOT_PADDLE
        t = _t_array(t_ns, topic)
        q = _col(quaternions_xyzw, t.size, 4, np.float64, topic, "quaternions_xyzw")
        norms = np.sqrt((q * q).sum(axis=1))
        bad = ~(np.abs(norms - 1.0) < 1e-5)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RecordingError(f"{topic}: expected unit quaternions (x, y, z, w), got norm {norms[i]!r} at index {i}")
        self._check_open(topic)
        for ti, (x, y, z, w) in zip(t.tolist(), q.tolist()):
            self._advance(ti)
            self._write(topic, ch.FRAME_TRANSFORM, ti, frame_transform_bytes(ti, x, y, z, w), 1)

    # -- internals ----------------------------------------------------------------------

    def _check_open(self, topic: str) -> None:
        if self._closed:
            raise RecordingError(f"{self.path} {topic}: the recorder is closed")

    def _channel(self, topic: str, schema_name: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is not None:
            return cid
        spec = ch.CHANNELS.get(topic)
        if spec is not None and schema_name not in ch.allowed_schemas(topic):
            raise RecordingError(f"{topic}: expected schema {ch.allowed_schemas(topic)}, got {schema_name}")
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding="protobuf", data=file_descriptor_set(_schema_descriptor(schema_name))
            )
            self._schema_ids[schema_name] = sid
        meta = {"dpp_schema_version": ch.SCHEMA_VERSION, "dpp_kind": spec.kind if spec else ""}
        cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid, metadata=meta)
        self._channel_ids[topic] = cid
        return cid

    def _write(self, topic: str, schema_name: str, t_ns: int, data: bytes, samples: int) -> None:
        cid = self._channel(topic, schema_name)
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._writer.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq & 0xFFFFFFFF)
        self._samples[topic] = self._samples.get(topic, 0) + samples

    def _event(self, topic: str, t_ns: int, schema_name: str, data: bytes) -> None:
        self._check_open(topic)
        self._advance(t_ns)
        self._write(topic, schema_name, t_ns, data, 1)

    def _write_pending_calibration(self, t_ns: int) -> None:
        """The calibrations and camera transforms given to ``open``, at the first data's time."""
        pending, self._pending_calibration = self._pending_calibration, []
        for topic, schema_name, msg in pending:
            for target in (msg.entities if schema_name == ch.SCENE_UPDATE else (msg,)):
                _timestamp(target, t_ns)
            self._write(topic, schema_name, t_ns, msg.SerializeToString(), 1)

    def _advance(self, t_ns: int) -> None:
        """Move the recorder's log-time clock to ``t_ns``; on crossing a flush boundary
        write the batches holding earlier samples and close the chunk."""
        if self._clock_ns is None:
            self._clock_ns = t_ns
            self._next_flush_ns = (t_ns // self._flush_ns + 1) * self._flush_ns
            if self._pending_calibration:
                self._write_pending_calibration(t_ns)
            return
        if t_ns > self._clock_ns:
            self._clock_ns = t_ns
        if t_ns >= self._next_flush_ns:
            boundary = (t_ns // self._flush_ns) * self._flush_ns
            for topic in [tp for tp, b in self._buffers.items() if b.first_t < boundary]:
                self._emit(topic)
            self._writer.flush()
            self._next_flush_ns = boundary + self._flush_ns

    def _add(self, topic: str, key: tuple, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
        """Buffer n samples of a batch channel, split at batch windows and flush periods."""
        self._check_open(topic)
        n = t.size
        if n == 0:
            return
        last = self._last_t.get(topic)
        if last is not None and t[0] < last:
            raise RecordingError(
                f"{self.path} {topic}: expected samples in time order, got t_ns={int(t[0])} after t_ns={last}"
            )
        self._last_t[topic] = int(t[-1])
        t0, t1 = int(t[0]), int(t[-1])
        bn, fn = self._batch_ns, self._flush_ns
        if t0 // bn == t1 // bn and t0 // fn == t1 // fn:
            self._add_segment(topic, key, t0 // bn, t0, t1, n, cols)
            return
        w = t // bn
        p = t // fn
        cuts = np.flatnonzero((w[1:] != w[:-1]) | (p[1:] != p[:-1])) + 1
        bounds = [0, *cuts.tolist(), n]
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            seg = {k: v[i0:i1] for k, v in cols.items()}
            self._add_segment(topic, key, int(w[i0]), int(t[i0]), int(t[i1 - 1]), i1 - i0, seg)

    def _add_segment(self, topic: str, key: tuple, window: int, t0: int, t1: int, n: int,
                     cols: dict[str, np.ndarray]) -> None:
        self._advance(t0)
        buf = self._buffers.get(topic)
        if buf is not None and (buf.window != window or buf.key != key):
            self._emit(topic)
            buf = None
        if buf is None:
            buf = self._buffers[topic] = _Buffer(key, window, t0)
        buf.pieces.append(cols)
        buf.last_t = t1
        buf.n += n
        if t1 > self._clock_ns:
            self._clock_ns = t1

    def _emit(self, topic: str) -> None:
        buf = self._buffers.pop(topic)
        schema_name = ch.CHANNELS[topic].schema_name
        if len(buf.pieces) == 1:
            cols = buf.pieces[0]
        else:
            cols = {k: np.concatenate([p[k] for p in buf.pieces]) for k in buf.pieces[0]}
        key = buf.key
        scalars: dict[str, Any] = {"episode": key[0]}
        if schema_name == ch.MODE_BATCH:
            scalars.update(thresholds_version=key[1], k1_jpkg=key[2], k2_m=key[3], k3_mps=key[4], k4_jpkg=key[5])
        elif schema_name == ch.BLOB_BATCH:
            scalars["camera"] = key[1]
        data = wire.encode_batch(schema_name, scalars, cols)
        self._write(topic, schema_name, buf.last_t, data, buf.n)

    def _emit_all(self) -> None:
        order = {topic: i for i, topic in enumerate(ch.CHANNELS)}
        for topic in sorted(self._buffers, key=lambda tp: order.get(tp, len(order))):
            self._emit(topic)


__all__ = ["Recorder", "RunMetadata", "file_descriptor_set", "FRAME_ENCODINGS", "COMPRESSIONS"]
