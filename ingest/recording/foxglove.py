"""The Foxglove messages of a dpp recording: calibrations, camera and paddle transforms,
frames, the workspace scene, and the schema data of every channel.

Each builder validates its input (``RecordingError`` naming the channel and field) and
returns the message (or its serialized bytes) with its timestamp set; the recorder
writes it. Times are integer ns of log time, lengths in m, pixels in px.
``FOXGLOVE_CLASSES`` maps each Foxglove schema name of the contract to its generated
class, for the recorder and the reader alike.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor_pb2 import FileDescriptorSet

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.checks import unit_quaternion, vec
from ingest.recording.proto import dpp_pb2
from ingest.recording.runmeta import FRAME_ENCODINGS
from pipeline.errors import RecordingError

FOXGLOVE_CLASSES = {
    ch.RAW_IMAGE: RawImage,
    ch.COMPRESSED_IMAGE: CompressedImage,
    ch.CAMERA_CALIBRATION: CameraCalibration,
    ch.FRAME_TRANSFORM: FrameTransform,
    ch.SCENE_UPDATE: SceneUpdate,
}
"""Foxglove schema name -> generated protobuf class."""

_CALIBRATION_KEYS = {"width", "height", "distortion_model", "D", "K", "R", "P", "frame_id"}
_CALIBRATION_REQUIRED = ("width", "height", "K", "P")
_CALIBRATION_LENGTHS = {"K": 9, "R": 9, "P": 12}


# ---------------------------------------------------------------------------------------
# schemas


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


def schema_descriptor(schema_name: str):
    """The protobuf descriptor of a contract schema ("dpp.*" or "foxglove.*")."""
    if schema_name.startswith("dpp."):
        return dpp_pb2.DESCRIPTOR.message_types_by_name[schema_name.removeprefix("dpp.")]
    return FOXGLOVE_CLASSES[schema_name].DESCRIPTOR


def set_timestamp(msg, t_ns: int) -> None:
    """Set a Foxglove message's ``timestamp`` to ``t_ns`` (ns)."""
    msg.timestamp.seconds = t_ns // 1_000_000_000
    msg.timestamp.nanos = t_ns % 1_000_000_000


# ---------------------------------------------------------------------------------------
# paddle and scene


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


def scene_update(obstacles: list[tuple], cup: tuple | None = None) -> SceneUpdate:
    """foxglove.SceneUpdate of static boxes (name, min_m (3,), max_m (3,)) in the world frame:
    one entity per box (id its name, lifetime 0 = until replaced), a translucent grey
    CubePrimitive at the box centre with its size, and the name above it; and the cup
    (floor centre (3,) [m], inner radius, wall, rim height [m]; pipeline.workspace.Cup),
    entity "cup": a translucent CylinderPrimitive of its outer radius from the floor's
    underside to the rim."""
    msg = SceneUpdate()
    if cup is not None:
        _cup_entity(msg, cup)
    for name, lo, hi in obstacles:
        lo3 = vec(lo, 3, ch.WORKSPACE_SCENE, f"{name}.min_m")
        hi3 = vec(hi, 3, ch.WORKSPACE_SCENE, f"{name}.max_m")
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


def _cup_entity(msg: SceneUpdate, cup: tuple) -> None:
    centre, inner, wall, rim = cup[0], cup[1], cup[2], cup[3]
    c3 = vec(centre, 3, ch.WORKSPACE_SCENE, "cup.centre_m")
    dims = (inner, wall, rim)
    if not all(isinstance(d, (int, float)) and math.isfinite(d) and d > 0 for d in dims):
        raise RecordingError(f"{ch.WORKSPACE_SCENE}: cup: expected inner radius, wall and rim height > 0 [m], "
                             f"got {list(dims)}")
    e = msg.entities.add(frame_id=ch.WORLD_FRAME, id="cup", frame_locked=False)
    cyl = e.cylinders.add()
    height = rim + wall  # the floor plate (wall thick) below the floor's upper face, the wall above it
    cyl.pose.position.x, cyl.pose.position.y = c3[0], c3[1]
    cyl.pose.position.z = c3[2] - wall + 0.5 * height
    cyl.pose.orientation.w = 1.0
    cyl.size.x = cyl.size.y = 2.0 * (inner + wall)
    cyl.size.z = height
    cyl.bottom_scale = cyl.top_scale = 1.0
    cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = 0.85, 0.55, 0.2, 0.5


# ---------------------------------------------------------------------------------------
# cameras


def calibration_message(camera: str, t_ns: int, fields: dict) -> CameraCalibration:
    """foxglove.CameraCalibration of ``camera`` at ``t_ns`` from ``fields``: width, height
    (px), K (3x3 row-major, px), P (3x4 row-major, px), optional D, R (3x3),
    distortion_model, frame_id (default camera_<camera>)."""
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
    set_timestamp(msg, t_ns)
    return msg


def camera_transform(camera: str, t_ns: int, translation_m, quaternion_xyzw) -> FrameTransform:
    """foxglove.FrameTransform world -> camera_<camera> at ``t_ns``: ``translation_m`` (3,)
    the camera centre in the world (m), ``quaternion_xyzw`` the unit quaternion of the
    camera's axes in the world."""
    what = f"{ch.transform_topic(camera)}"
    tx, ty, tz = vec(translation_m, 3, what, "translation_m")
    q = vec(quaternion_xyzw, 4, what, "quaternion_xyzw")
    if not all(math.isfinite(v) for v in (tx, ty, tz)):
        raise RecordingError(f"{what}: expected a finite translation_m, got {(tx, ty, tz)}")
    x, y, z, w = unit_quaternion(q, what)
    msg = FrameTransform(parent_frame_id=ch.WORLD_FRAME, child_frame_id=ch.camera_frame_id(camera))
    msg.translation.x, msg.translation.y, msg.translation.z = tx, ty, tz
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = x, y, z, w
    set_timestamp(msg, t_ns)
    return msg


def frame_message(camera: str, t_ns: int, image, encoding: str | None, frame_encoding: str,
                  jpeg_quality: int) -> tuple[str, bytes]:
    """(schema name, serialized message) of one frame of ``camera`` at ``t_ns`` in a
    recording whose frames are stored as ``frame_encoding``; ``image`` and ``encoding``
    as ``Recorder.write_frame``."""
    topic = ch.image_topic(camera)
    enc = frame_encoding if encoding is None else encoding
    if enc not in FRAME_ENCODINGS:
        raise RecordingError(f"{topic}: expected encoding in {FRAME_ENCODINGS}, got {enc!r}")
    frame_id = ch.camera_frame_id(camera)
    if isinstance(image, (bytes, bytearray, memoryview)):
        if frame_encoding == "raw" or enc != frame_encoding:
            raise RecordingError(
                f"{topic}: got {len(image)} encoded bytes ({enc!r}) but the recording stores frames as "
                f"{frame_encoding!r}; pass a (height, width) uint8 array instead"
            )
        data = bytes(image)
        magic = b"\x89PNG" if enc == "png" else b"\xff\xd8"
        if not data.startswith(magic):
            raise RecordingError(f"{topic}: bytes given as {enc!r} do not start with the {enc} signature {magic!r}")
        msg = CompressedImage(frame_id=frame_id, data=data, format=enc)
        set_timestamp(msg, t_ns)
        return ch.COMPRESSED_IMAGE, msg.SerializeToString()
    a = np.asarray(image)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise RecordingError(f"{topic}: expected a (height, width) uint8 image, got shape {a.shape} dtype {a.dtype}")
    if encoding is not None and encoding != "raw" and encoding != frame_encoding:
        raise RecordingError(f"{topic}: encoding {encoding!r} differs from the recording's {frame_encoding!r}")
    if frame_encoding == "raw":
        h, w = a.shape
        msg = RawImage(frame_id=frame_id, width=w, height=h, encoding="mono8", step=w,
                       data=np.ascontiguousarray(a).tobytes())
        set_timestamp(msg, t_ns)
        return ch.RAW_IMAGE, msg.SerializeToString()
    from ingest.recording.frames import encode_frame  # OpenCV: imported only when frames are encoded

    msg = CompressedImage(frame_id=frame_id, data=encode_frame(a, frame_encoding, jpeg_quality),
                          format=frame_encoding)
    set_timestamp(msg, t_ns)
    return ch.COMPRESSED_IMAGE, msg.SerializeToString()
