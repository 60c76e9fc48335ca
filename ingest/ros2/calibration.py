"""A ROS 2 bag's stereo calibration: the cameras' CameraInfo and their extrinsics -> dpp's model.

The intrinsics (K, plumb_bob distortion, image size) come from each camera's first
CameraInfo; the extrinsics from the map (``extrinsics.source = "map"``) or from the chain
of /tf_static transforms from the world frame to each camera's frame. The result is the
StereoCalibration JSON a dpp recording holds (``runs.calibration_json``), checked by
``pipeline.camera.StereoCalibration``; anything dpp's model cannot hold is a ``MapError``.
"""

from __future__ import annotations

import json

import numpy as np

from ingest.ros2.bag import BagContent, MapError
from ingest.ros2.topicmap import TopicMap
from pipeline.errors import DppError


def _world_pose(bag: BagContent, m: TopicMap, frame: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of ``frame`` in the world frame (x_world = R x_frame + t) from /tf_static."""
    world = m.world_frame
    R, t = np.eye(3), np.zeros(3)
    f = frame
    seen = set()
    while f != world:
        if f in seen or f not in bag.static_tf:
            raise MapError(f"extrinsics: no chain of transforms from {world!r} to {frame!r} on "
                           f"{m.extrinsics_topic} (map keys extrinsics.topic, {key}, time.world_frame); "
                           f"static frames: {', '.join(sorted(bag.static_tf)) or 'none'}")
        seen.add(f)
        parent, tp, Rp = bag.static_tf[f]
        R, t = Rp @ R, Rp @ t + tp
        f = parent
    return R, t


def stereo(bag: BagContent, m: TopicMap, custom: dict[str, str], complete: bool) -> str:
    """The StereoCalibration JSON from the cameras' CameraInfo and extrinsics ("" when a
    partial file has no CameraInfo of a camera)."""
    if m.from_bag and custom.get("dpp.calibration"):
        return custom["dpp.calibration"]
    K, D, R, T = [], [], [], []
    size = None
    for name in ("left", "right"):
        rows = bag.calib[name]
        cam = m.cameras[name]
        if not rows:
            if complete:
                raise MapError(f"topic {cam.info} (map key cameras.{name}.info): no CameraInfo message")
            return ""
        _c, _t, frame_id, w, h, model, d, k, _r, _p = rows[0]
        if len(k) != 9 or not any(k):
            raise MapError(f"topic {cam.info} (map key cameras.{name}.info): K has {len(k)} values / is zero")
        if model not in ("plumb_bob", "", "none") and any(d[5:]):
            raise MapError(f"topic {cam.info} (map key cameras.{name}.info): distortion model {model!r} with "
                           f"{len(d)} coefficients; dpp models plumb_bob (k1, k2, p1, p2, k3)")
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise MapError(f"cameras.left and cameras.right: image sizes differ ({size[0]}x{size[1]} vs "
                           f"{w}x{h}); dpp's stereo model needs one size")
        K.append(np.asarray(k).reshape(3, 3).tolist())
        D.append((list(d) + [0.0] * 5)[:5])
        if m.extrinsics_source == "map":
            Rm = np.asarray(cam.rotation).reshape(3, 3)
            tm = np.asarray(cam.translation)
        else:
            Rwc, twc = _world_pose(bag, m, cam.frame or frame_id, f"cameras.{name}.frame")
            Rm, tm = Rwc.T, -Rwc.T @ twc
        R.append(Rm.tolist())
        T.append(tm.tolist())
    centers = [(-np.asarray(R[i]).T @ np.asarray(T[i])).tolist() for i in range(2)]
    from pipeline.camera import StereoCalibration

    doc = {"names": ["left", "right"], "K": K, "D": D, "R": R, "t": T, "width": size[0], "height": size[1],
           "centers": centers}
    try:
        StereoCalibration.from_dict(doc)
    except DppError as exc:
        raise MapError(f"stereo calibration from the bag: {exc}") from None
    return json.dumps(doc, sort_keys=True)


__all__ = ["stereo"]
