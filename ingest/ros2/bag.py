"""What the pass over a ROS 2 bag keeps (``BagContent``), and the error of a bag that does not fit its map."""

from __future__ import annotations

import dataclasses

import numpy as np

from ingest.recording.decoding import ContractError


class MapError(ContractError):
    """The bag does not fit the map (the file fails)."""


@dataclasses.dataclass
class BagContent:
    """What the pass kept of one bag file (times in ns as read, before ``t0``)."""

    rows: dict[str, list]  # role -> row tuples (see ingest.ros2.extract._row)
    frames: list  # (camera, t, chunk_offset, message_offset, size, encoding)
    calib: dict[str, list]  # camera -> CameraInfo rows where the calibration changes
    static_tf: dict[str, tuple[str, np.ndarray, np.ndarray]]  # child frame -> (parent, t, R)
    metadata: dict[str, dict[str, str]]
    profile: str | None
    library: str
    log_min: int | None
    log_max: int | None


__all__ = ["BagContent", "MapError"]
