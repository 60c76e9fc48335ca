"""Opening a recording: the options of ``Recorder.open`` checked, the static messages
(calibrations, camera poses, workspace scene) built, and the file created.

The static messages are checked when the recorder is opened and written at the log time
of the first data (ingest.recording.batching calls the recorder back then).
"""

from __future__ import annotations

import math
import os
from typing import Any

from ingest.recording import channels as ch
from ingest.recording.foxglove import calibration_message, camera_transform, scene_update
from ingest.recording.mcapout import COMPRESSIONS, ZSTD_LEVELS
from ingest.recording.runmeta import FRAME_ENCODINGS, RunMetadata
from pipeline.errors import RecordingError


def check_options(path, metadata: RunMetadata, compression: str, frame_encoding: str, batch_s: float,
                   flush_s: float, jpeg_quality: int, zstd_level: int | None = None) -> None:
    """Refuse the options of ``Recorder.open`` that cannot make a recording."""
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
    if zstd_level is not None and (isinstance(zstd_level, bool) or not isinstance(zstd_level, int)
                                   or zstd_level not in ZSTD_LEVELS or compression != "zstd"):
        raise RecordingError(f"{path}: expected zstd_level None or an integer in [{ZSTD_LEVELS.start}, "
                             f"{ZSTD_LEVELS.stop - 1}] with zstd compression, got {zstd_level!r} ({compression})")
    if not 1 <= int(jpeg_quality) <= 100:
        raise RecordingError(f"{path}: expected jpeg_quality in [1, 100], got {jpeg_quality!r}")


def static_messages(calibration: dict[str, dict] | None, camera_poses: dict[str, tuple] | None,
                     obstacles: list[tuple] | None, cup: tuple | None = None) -> list[tuple[str, str, Any]]:
    """(topic, schema name, message) of the calibrations, camera poses and workspace scene
    given to ``Recorder.open``, checked now and written at the first data's time."""
    pending = []
    for camera, fields in (calibration or {}).items():
        topic = ch.calibration_topic(camera)  # validates the camera name
        pending.append((topic, ch.CAMERA_CALIBRATION, calibration_message(camera, 0, fields)))
    for camera, pose in (camera_poses or {}).items():
        topic = ch.transform_topic(camera)
        if not (isinstance(pose, (tuple, list)) and len(pose) == 2):
            raise RecordingError(f"camera pose of {camera!r}: expected (translation_m, quaternion_xyzw), "
                                 f"got {pose!r}")
        pending.append((topic, ch.FRAME_TRANSFORM, camera_transform(camera, 0, *pose)))
    if obstacles or cup is not None:  # the scene of the boxes and the cup (pipeline.workspace)
        pending.append((ch.WORKSPACE_SCENE, ch.SCENE_UPDATE, scene_update(obstacles or [], cup)))
    return pending


def create(path) -> Any:
    """The new file at ``path``, opened for writing (an existing file is refused)."""
    try:
        return open(os.fspath(path), "xb")
    except FileExistsError:
        raise RecordingError(f"{path}: refusing to overwrite an existing file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot create the recording ({exc.strerror})") from None
