"""One message of a dpp recording -> a decoded item (phase 1 of the extractor's pass).

``register(topic, schema_name, message_encoding, metadata)`` checks a channel against the
recording contract (``ingest.recording.channels``) and gives its ``Channel`` (topic,
schema, kind, camera); ``decode(channel, data, log_time)`` decodes one payload of it
into a ``Decoded`` item or raises ``Undecodable``. Batches go through the fast decoder
of the recorder's canonical layout (``ingest.recording.fastdecode``) with
``ingest.recording.wire.decode_batch`` as the general fallback, and every column of a
batch is checked to hold one value per sample. Frames are not decoded here (the
extractor indexes them), nor are messages on channels outside the contract (K_OTHER).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from ingest import tables as tb
from ingest.recording import channels as ch
from ingest.recording import fastdecode, wire
from pipeline.errors import RecordingError

# message kinds: batches first (K_STATE..K_JOINT hold sample columns), then one-sample scalar
# messages (..K_EPISODE), then the kinds decoded with protobuf or not at all
K_STATE, K_MODE, K_BLOB, K_CONTROL, K_JOINT, K_IMPACT, K_TRUTH_IMPACT, K_POKE, K_EPISODE, K_FRAME, K_PADDLE, K_CALIB, \
    K_OTHER, K_CAMERA_TF = range(14)

TOPIC_KIND = {
    ch.OBSERVER_STATE: K_STATE, ch.TRUTH_STATE: K_STATE, ch.CONTROLLER_MODE: K_MODE, ch.CONTROL_INPUT: K_CONTROL,
    ch.CONTROLLER_BEHAVIOUR: K_MODE,
    ch.LEFT_BLOBS: K_BLOB, ch.RIGHT_BLOBS: K_BLOB, ch.ROBOT_JOINTS: K_JOINT,
    ch.MIC_IMPACTS: K_IMPACT, ch.TRUTH_IMPACTS: K_TRUTH_IMPACT, ch.TRUTH_POKES: K_POKE, ch.EPISODE: K_EPISODE,
    ch.LEFT_IMAGE: K_FRAME, ch.RIGHT_IMAGE: K_FRAME, ch.ROBOT_PADDLE: K_PADDLE,
    ch.LEFT_CALIBRATION: K_CALIB, ch.RIGHT_CALIBRATION: K_CALIB,
    ch.LEFT_TRANSFORM: K_CAMERA_TF, ch.RIGHT_TRANSFORM: K_CAMERA_TF,
}
CAMERA_OF = {ch.LEFT_BLOBS: 0, ch.RIGHT_BLOBS: 1, ch.LEFT_IMAGE: 0, ch.RIGHT_IMAGE: 1,
             ch.LEFT_CALIBRATION: 0, ch.RIGHT_CALIBRATION: 1, ch.LEFT_TRANSFORM: 0, ch.RIGHT_TRANSFORM: 1}
"""Camera code (index into ingest.recording.channels.CAMERAS) of a per-camera topic."""

_STATE = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")
BATCH_COLUMNS = {
    ch.BALL_STATE_BATCH: ("t_ns",) + _STATE + ("var_diag", "valid", "contact"),
    ch.MODE_BATCH: ("t_ns", "mode", "eta_jpkg", "phi_m", "kappa_mps", "switched"),
    ch.BLOB_BATCH: ("t_ns", "u_px", "v_px", "mass", "found", "window_u_px", "window_v_px", "window_half_px"),
    ch.JOINT_BATCH: ("t_ns",) + tb.columns("joints")[3:],
    ch.CONTROL_INPUT_BATCH: tb.columns("control_inputs")[2:],
}
"""The sample columns of each batch schema (var_diag: six values a sample)."""


class ContractError(Exception):
    """The file breaks the recording contract (or the topic map): the file fails, nothing kept."""


class Undecodable(Exception):
    """A message does not decode (its chunk is rejected; the pass stops)."""


class Channel(NamedTuple):
    topic: str
    schema_name: str
    kind: int
    camera: int  # CAMERA_OF code, -1 for other topics


class Decoded(NamedTuple):
    """A decoded message: ``value`` holds the batch scalars (dict), the paddle pose
    (7 floats), the protobuf message (calibration, camera transform), the schema name
    (frames) or None; ``cols`` the sample columns of a batch."""

    kind: int
    topic: str
    value: Any
    cols: dict | None
    log_time: int


def register(topic: str, schema_name: str, message_encoding: str, metadata: dict) -> Channel:
    """The ``Channel`` of a channel record; raises ContractError when a contract topic has
    the wrong schema, encoding or schema version."""
    if ch.CHANNELS.get(topic) is None:
        return Channel(topic, schema_name, K_OTHER, CAMERA_OF.get(topic, -1))
    if schema_name not in ch.allowed_schemas(topic):
        raise ContractError(f"channel {topic} has schema {schema_name!r}, the dpp contract expects "
                             f"{' or '.join(ch.allowed_schemas(topic))}")
    if message_encoding != "protobuf":
        raise ContractError(f"channel {topic} has message encoding {message_encoding!r}, expected 'protobuf'")
    version = metadata.get("dpp_schema_version")
    if version is not None and version != ch.SCHEMA_VERSION:
        raise ContractError(f"unknown schema version {version!r} on channel {topic} "
                             f"(this dpp reads recording schema version {ch.SCHEMA_VERSION})")
    return Channel(topic, schema_name, TOPIC_KIND[topic], CAMERA_OF.get(topic, -1))


def _protobuf(cls, channel: Channel, data, log_time: int):
    try:
        return cls.FromString(data)
    except Exception as exc:
        raise Undecodable(f"undecodable {channel.schema_name} message on {channel.topic} at log time {log_time} ns "
                          f"({exc})") from None


def decode(channel: Channel, data, log_time: int) -> Decoded:
    """Decode one payload of ``channel`` (see the module docstring)."""
    topic, schema_name, kind, _cam = channel
    if kind <= K_EPISODE:
        try:
            fast = fastdecode.fast_decode_batch(schema_name, data)
            scalars, cols = fast if fast is not None else wire.decode_batch(schema_name, data)
        except RecordingError as exc:
            raise Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns: {exc}") from None
        if kind > K_JOINT:
            return Decoded(kind, topic, scalars, None, log_time)
        n = cols["t_ns"].size
        for name in BATCH_COLUMNS[schema_name]:
            size = cols[name].size
            want = 6 * n if name == "var_diag" else n
            if size != want:
                raise Undecodable(f"undecodable {schema_name} message on {topic} at log time {log_time} ns: column "
                                  f"{name} has {size} values, expected {want} ({n} samples in t_ns)")
        return Decoded(kind, topic, scalars, cols, log_time)
    if kind == K_FRAME:
        return Decoded(kind, topic, schema_name, None, log_time)
    if kind == K_PADDLE:
        values = fastdecode.paddle_pose(data)
        if values is None:
            msg = _protobuf(FrameTransform, channel, data, log_time)
            t, r = msg.translation, msg.rotation
            values = (t.x, t.y, t.z, r.x, r.y, r.z, r.w)
        return Decoded(kind, topic, values, None, log_time)
    if kind == K_CAMERA_TF:
        return Decoded(kind, topic, _protobuf(FrameTransform, channel, data, log_time), None, log_time)
    if kind == K_CALIB:
        return Decoded(kind, topic, _protobuf(CameraCalibration, channel, data, log_time), None, log_time)
    return Decoded(K_OTHER, topic, None, None, log_time)


__all__ = ["BATCH_COLUMNS", "CAMERA_OF", "Channel", "ContractError", "Decoded", "TOPIC_KIND", "Undecodable",
           "decode", "register"]
