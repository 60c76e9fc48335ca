"""The channel names of the dpp recording contract: the single place they are spelled.

Every topic of a dpp MCAP recording, its schema and how it is written:

- ``batch``: columnar project messages (``dpp.*Batch``), one message per channel holding
  all samples of about one second of log time;
- ``event``: project messages, one per event;
- ``foxglove``: Foxglove well-known schemas, one message per frame/calibration/pose.

``CHANNELS`` maps topic -> ``ChannelSpec(schema_name, kind, required)``; ``required``
says whether every dpp recording has the channel: the episode markers, controller
modes, observer states, joints, microphone impacts, both blob channels and both
calibrations. Not required: the camera images (recordings made with ``--no-frames``
have none), the paddle pose, the control step's input at every servo tick
(``/controller/input``: simulator recordings since it was added hold it; rig code should
record it, as it is what lets a run replay through the live controller), the cameras'
static poses (``/camera/<c>/transform``, below: recordings made before they were added
have none) and the ``/truth/*`` channels (simulator runs only).

Camera transforms: one ``foxglove.FrameTransform`` per camera at the start of the
recording (the log time of its first data, next to the calibrations), parent frame
``world`` (``WORLD_FRAME``), child frame ``camera_<c>`` (the optical frame of the
camera's calibration and images: x right, y down, z along the view), translation the
camera centre in the world (m) and rotation the camera's axes in the world, so that
Foxglove's 3D panel (which reads FrameTransform messages on any topic) places both
cameras and their images. The transform is static: the rig's cameras do not move.
Image channels carry ``foxglove.RawImage`` or ``foxglove.CompressedImage`` depending on
the run's frame encoding; their spec names the raw schema and ``IMAGE_SCHEMAS`` lists
both.
"""

from __future__ import annotations

from typing import NamedTuple

from pipeline.errors import RecordingError
from pipeline.modes import MODE_NAMES as MODES
from pipeline.outcomes import OUTCOMES

SCHEMA_VERSION = "1"
"""Version of the recording contract (channels, schemas, metadata records)."""

CAMERAS = ("left", "right")
"""Camera names; the optical frame of camera ``c`` is ``camera_<c>``."""

KIND_BATCH = "batch"
KIND_EVENT = "event"
KIND_FOXGLOVE = "foxglove"

RAW_IMAGE = "foxglove.RawImage"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
CAMERA_CALIBRATION = "foxglove.CameraCalibration"
FRAME_TRANSFORM = "foxglove.FrameTransform"
IMAGE_SCHEMAS = (RAW_IMAGE, COMPRESSED_IMAGE)

BALL_STATE_BATCH = "dpp.BallStateBatch"
MODE_BATCH = "dpp.ModeBatch"
CONTROL_INPUT_BATCH = "dpp.ControlInputBatch"
BLOB_BATCH = "dpp.BlobBatch"
JOINT_BATCH = "dpp.JointBatch"
IMPACT = "dpp.Impact"
POKE = "dpp.Poke"
EPISODE_MARKER = "dpp.EpisodeMarker"

# Topics.
LEFT_IMAGE = "/camera/left/image"
RIGHT_IMAGE = "/camera/right/image"
LEFT_CALIBRATION = "/camera/left/calibration"
RIGHT_CALIBRATION = "/camera/right/calibration"
LEFT_TRANSFORM = "/camera/left/transform"
RIGHT_TRANSFORM = "/camera/right/transform"
LEFT_BLOBS = "/camera/left/blobs"
RIGHT_BLOBS = "/camera/right/blobs"
OBSERVER_STATE = "/observer/state"
CONTROLLER_MODE = "/controller/mode"
CONTROL_INPUT = "/controller/input"
# Runs of a deployment file (dpp simulate --deployment): which behaviour ran, so that two
# juggles with their own goals are told apart. A dpp.ModeBatch whose ``mode`` indexes the
# run's behaviour_names (dpp.run: the behaviours in priority order, then "hold") and whose
# features are about that behaviour's own goal point (NaN for hold); its samples are at the
# times of /controller/mode's. Absent from runs of a thresholds file.
CONTROLLER_BEHAVIOUR = "/controller/behaviour"
MIC_IMPACTS = "/mic/impacts"
ROBOT_JOINTS = "/robot/joints"
ROBOT_PADDLE = "/robot/paddle"
EPISODE = "/episode"
TRUTH_STATE = "/truth/state"
TRUTH_IMPACTS = "/truth/impacts"
TRUTH_POKES = "/truth/pokes"

WORLD_FRAME = "world"

# The workspace's static obstacles for Foxglove's 3D panel: one foxglove.SceneUpdate at the
# recording start, an entity per box (id = the box's name, a CubePrimitive in the world
# frame, its name as a TextPrimitive). Written only with a [workspace]; a visualisation
# channel outside the data contract (CHANNELS): the boxes themselves are in dpp.run's
# config_json, which ingest carries into the dataset.
SCENE_UPDATE = "foxglove.SceneUpdate"
WORKSPACE_SCENE = "/workspace/scene"
VISUAL_TOPICS = (WORKSPACE_SCENE,)  # written by dpp for viewers; ingest skips them without a warning
"""The world frame (origin at the robot shoulder, z up, metres), parent of the paddle and
camera transforms."""
PADDLE_PARENT_FRAME = WORLD_FRAME
PADDLE_CHILD_FRAME = "paddle"


class ChannelSpec(NamedTuple):
    schema_name: str
    kind: str
    required: bool


CHANNELS: dict[str, ChannelSpec] = {
    LEFT_IMAGE: ChannelSpec(RAW_IMAGE, KIND_FOXGLOVE, False),  # absent from --no-frames recordings
    RIGHT_IMAGE: ChannelSpec(RAW_IMAGE, KIND_FOXGLOVE, False),
    LEFT_CALIBRATION: ChannelSpec(CAMERA_CALIBRATION, KIND_FOXGLOVE, True),
    RIGHT_CALIBRATION: ChannelSpec(CAMERA_CALIBRATION, KIND_FOXGLOVE, True),
    LEFT_TRANSFORM: ChannelSpec(FRAME_TRANSFORM, KIND_FOXGLOVE, False),  # absent from older recordings
    RIGHT_TRANSFORM: ChannelSpec(FRAME_TRANSFORM, KIND_FOXGLOVE, False),
    LEFT_BLOBS: ChannelSpec(BLOB_BATCH, KIND_BATCH, True),
    RIGHT_BLOBS: ChannelSpec(BLOB_BATCH, KIND_BATCH, True),
    OBSERVER_STATE: ChannelSpec(BALL_STATE_BATCH, KIND_BATCH, True),
    CONTROLLER_MODE: ChannelSpec(MODE_BATCH, KIND_BATCH, True),
    CONTROL_INPUT: ChannelSpec(CONTROL_INPUT_BATCH, KIND_BATCH, False),
    MIC_IMPACTS: ChannelSpec(IMPACT, KIND_EVENT, True),
    ROBOT_JOINTS: ChannelSpec(JOINT_BATCH, KIND_BATCH, True),
    ROBOT_PADDLE: ChannelSpec(FRAME_TRANSFORM, KIND_FOXGLOVE, False),
    EPISODE: ChannelSpec(EPISODE_MARKER, KIND_EVENT, True),
    TRUTH_STATE: ChannelSpec(BALL_STATE_BATCH, KIND_BATCH, False),
    TRUTH_IMPACTS: ChannelSpec(IMPACT, KIND_EVENT, False),
    TRUTH_POKES: ChannelSpec(POKE, KIND_EVENT, False),
    CONTROLLER_BEHAVIOUR: ChannelSpec(MODE_BATCH, KIND_BATCH, False),  # deployment runs only; last (batch order)
}

REQUIRED_TOPICS = tuple(t for t, s in CHANNELS.items() if s.required)
TRUTH_TOPICS = (TRUTH_STATE, TRUTH_IMPACTS, TRUTH_POKES)
BATCH_TOPICS = tuple(t for t, s in CHANNELS.items() if s.kind == KIND_BATCH)
BALL_STATE_TOPICS = (OBSERVER_STATE, TRUTH_STATE)
IMPACT_TOPICS = (MIC_IMPACTS, TRUTH_IMPACTS)

# Metadata record names.
METADATA_RUN = "dpp.run"
METADATA_COUNTS = "dpp.counts"
METADATA_OBSTACLES = "dpp.obstacles"  # episode -> the box of its hit_obstacle / paddle_collision end
METADATA_CALIBRATION = "dpp.calibration"  # {"stereo_json": StereoCalibration.to_dict() as JSON}

# Enumerations carried as uint32 fields.
MODE_NAMES = MODES  # pipeline.modes: juggle, catch, palm, hold (no valid estimate); defined once
OUTCOME_NAMES = OUTCOMES  # pipeline.outcomes: defined once, codes never change
IMPACT_KIND_NAMES = ("impact", "contact_begins", "contact_ends")
EPISODE_MARKER_START = 0
EPISODE_MARKER_END = 1


def image_topic(camera: str) -> str:
    """Topic of the frames of ``camera`` ("left" or "right")."""
    return f"/camera/{_camera(camera)}/image"


def calibration_topic(camera: str) -> str:
    """Topic of the calibration of ``camera``."""
    return f"/camera/{_camera(camera)}/calibration"


def transform_topic(camera: str) -> str:
    """Topic of the static world -> camera_<camera> transform."""
    return f"/camera/{_camera(camera)}/transform"


def blobs_topic(camera: str) -> str:
    """Topic of the blob detections of ``camera``."""
    return f"/camera/{_camera(camera)}/blobs"


def camera_frame_id(camera: str) -> str:
    """Foxglove frame id of the optical frame of ``camera``: ``camera_left`` / ``camera_right``."""
    return f"camera_{_camera(camera)}"


def allowed_schemas(topic: str) -> tuple[str, ...]:
    """Schema names a dpp recording may carry on ``topic`` (both image schemas for images)."""
    spec = CHANNELS[topic]
    if spec.schema_name == RAW_IMAGE:
        return IMAGE_SCHEMAS
    return (spec.schema_name,)


def _camera(camera: str) -> str:
    if camera not in CAMERAS:
        raise RecordingError(f"unknown camera {camera!r}: expected one of {CAMERAS}")
    return camera
