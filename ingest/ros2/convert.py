"""One decoded dpp message -> the ROS 2 messages ``dpp export ros2`` writes for it.

``convert(m, cx)`` looks up the converter of the message's topic (``CONVERTERS``) and
hands each ROS message to ``cx.put(topic, type, t_ns, msg)``. One ROS message per
sample: a batch of N samples becomes N messages stamped with the samples' times. The
workspace scene and the cameras' transform channels give nothing (the scene's boxes
travel in dpp.run's config_json, the static camera poses once on /tf_static from
dpp.calibration); nor does a topic outside the contract.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ingest.recording import channels as ch
from ingest.recording.reader import DecodedMessage
from ingest.ros2.geometry import rotation_to_quaternion
from ingest.ros2.msgtypes import (JOINT_NAMES, PADDLE_FRAME, T_COMPRESSED, T_IMAGE, T_INFO, T_JOINTS, T_TF, WORLD_FRAME,
                                  Builders)
from pipeline.errors import RecordingError

Put = Callable[[str, str, int, Any], None]  # (ROS topic, message type, t_ns before the base time, message)


def image_topic(camera: str, compressed: bool = False) -> str:
    """The ROS topic of a camera's frames (``compressed``: sensor_msgs/CompressedImage)."""
    return f"/camera/{camera}/image_raw" + ("/compressed" if compressed else "")


@dataclass
class Context:
    """What the converters share: the builders, the output, the image mode ("raw" or
    "compressed") and the frame size of each camera (from its calibration, px)."""

    b: Builders
    put: Put
    images: str
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)


def camera_transforms(stereo: dict, b: Builders, t_ns: int) -> list:
    """TransformStamped world -> camera_<name> (the pose of each camera's optical frame in
    the world) from a StereoCalibration dict (R, t: world -> camera)."""
    out = []
    for i, name in enumerate(stereo["names"]):
        R = np.asarray(stereo["R"][i], dtype=np.float64)
        t = np.asarray(stereo["t"][i], dtype=np.float64)
        Rwc = R.T  # camera -> world
        center = -Rwc @ t
        qx, qy, qz, qw = rotation_to_quaternion(Rwc)
        out.append(b.TransformStamped(
            header=b.header(t_ns, WORLD_FRAME), child_frame_id=ch.camera_frame_id(name),
            transform=b.Transform(translation=b.vector(*center),
                                  rotation=b.Quaternion(x=qx, y=qy, z=qz, w=qw))))
    return out


# ---------------------------------------------------------------------------------------
# Foxglove messages


def _camera_info(m: DecodedMessage, cx: Context) -> None:
    b = cx.b
    cam = ch.CAMERAS[0 if m.topic == ch.LEFT_CALIBRATION else 1]
    c = m.data
    cx.sizes[cam] = (int(c.width), int(c.height))
    msg = b.CameraInfo(
        header=b.header(m.log_time_ns, c.frame_id or ch.camera_frame_id(cam)), height=int(c.height),
        width=int(c.width), distortion_model=c.distortion_model,
        d=np.asarray(list(c.D), np.float64), k=np.asarray(list(c.K), np.float64),
        r=np.asarray(list(c.R) or np.eye(3).ravel().tolist(), np.float64),
        p=np.asarray(list(c.P), np.float64), binning_x=0, binning_y=0,
        roi=b.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    cx.put(f"/camera/{cam}/camera_info", T_INFO, m.log_time_ns, msg)


def _image(m: DecodedMessage, cx: Context) -> None:
    from ingest.recording.frames import decode_frame, encode_frame  # OpenCV: only for bags with frames

    b = cx.b
    cam = ch.CAMERAS[0 if m.topic == ch.LEFT_IMAGE else 1]
    msg = m.data
    frame_id = msg.frame_id or ch.camera_frame_id(cam)
    raw = hasattr(msg, "encoding")  # foxglove.RawImage (mono8) vs CompressedImage
    if cx.images == "raw":
        if raw:
            w, h, data = int(msg.width), int(msg.height), np.frombuffer(msg.data, np.uint8)
        else:
            if cam not in cx.sizes:
                raise RecordingError(f"{m.topic}: a compressed frame before the camera's calibration")
            w, h = cx.sizes[cam]
            data = decode_frame(msg.data, msg.format, w, h).reshape(-1)
        out = b.Image(header=b.header(m.log_time_ns, frame_id), height=h, width=w, encoding="mono8",
                      is_bigendian=0, step=w, data=data)
        cx.put(image_topic(cam), T_IMAGE, m.log_time_ns, out)
        return
    if raw:
        img = np.frombuffer(msg.data, np.uint8).reshape(int(msg.height), int(msg.width))
        fmt, data = "png", encode_frame(img, "png")
    else:
        fmt, data = msg.format, bytes(msg.data)
    out = b.CompressedImage(header=b.header(m.log_time_ns, frame_id), format=fmt, data=np.frombuffer(data, np.uint8))
    cx.put(image_topic(cam, True), T_COMPRESSED, m.log_time_ns, out)


def _paddle(m: DecodedMessage, cx: Context) -> None:
    b = cx.b
    r = m.data.rotation
    tr = m.data.translation
    tf = b.TransformStamped(header=b.header(m.log_time_ns, WORLD_FRAME), child_frame_id=PADDLE_FRAME,
                            transform=b.Transform(translation=b.vector(tr.x, tr.y, tr.z),
                                                  rotation=b.Quaternion(x=r.x, y=r.y, z=r.z, w=r.w)))
    cx.put("/tf", T_TF, m.log_time_ns, b.TFMessage(transforms=[tf]))


# ---------------------------------------------------------------------------------------
# dpp events


def _episode(m: DecodedMessage, cx: Context) -> None:
    b, s = cx.b, m.scalars
    start = s["kind"] == ch.EPISODE_MARKER_START
    msg = b.dpp["EpisodeMarker"](
        header=b.header(s["t_ns"], WORLD_FRAME), episode=int(s["episode"]), kind=int(s["kind"]),
        outcome=int(s["outcome"]), time_to_rest_s=float(s["time_to_rest_s"]),
        seed=int(s.get("seed", 0)) if start else 0,
        position=b.point(*(s[k] if start else 0.0 for k in ("x_m", "y_m", "z_m"))),
        velocity=b.vector(*(s[k] if start else 0.0 for k in ("vx_mps", "vy_mps", "vz_mps"))))
    cx.put("/dpp/episode", "dpp_msgs/msg/EpisodeMarker", s["t_ns"], msg)


def _mic_impact(m: DecodedMessage, cx: Context) -> None:
    b, s = cx.b, m.scalars
    cx.put("/dpp/mic/impacts", "dpp_msgs/msg/Impact", s["t_ns"],
           b.dpp["Impact"](header=b.header(s["t_ns"]), amplitude=float(s["amplitude"])))


def _truth_impact(m: DecodedMessage, cx: Context) -> None:
    b, s = cx.b, m.scalars
    msg = b.dpp["TruthImpact"](header=b.header(s["t_ns"], WORLD_FRAME), impulse_mps=float(s["amplitude"]),
                               position=b.point(s["x_m"], s["y_m"], s["z_m"]), vn_rel_mps=float(s["vn_rel_mps"]),
                               kind=int(s["kind"]))
    cx.put("/dpp/truth/impacts", "dpp_msgs/msg/TruthImpact", s["t_ns"], msg)


def _poke(m: DecodedMessage, cx: Context) -> None:
    b, s = cx.b, m.scalars
    cx.put("/dpp/truth/pokes", "dpp_msgs/msg/Poke", s["t_ns"],
           b.dpp["Poke"](header=b.header(s["t_ns"], WORLD_FRAME), dv_mps=b.vector(s["dvx_mps"], s["dvy_mps"], s["dvz_mps"])))


# ---------------------------------------------------------------------------------------
# dpp batches: one ROS message per sample


def _ball_states(m: DecodedMessage, cx: Context) -> None:
    b, cols = cx.b, m.data
    out_topic = "/dpp/observer/state" if m.topic == ch.OBSERVER_STATE else "/dpp/truth/state"
    t, v = cols["t_ns"], cols["var_diag"]
    for i in range(t.size):
        msg = b.dpp["BallState"](header=b.header(t[i], WORLD_FRAME),
                                 position=b.point(cols["x_m"][i], cols["y_m"][i], cols["z_m"][i]),
                                 velocity=b.vector(cols["vx_mps"][i], cols["vy_mps"][i], cols["vz_mps"][i]),
                                 variance=np.asarray(v[i], np.float32), valid=bool(cols["valid"][i]),
                                 contact=bool(cols["contact"][i]))
        cx.put(out_topic, "dpp_msgs/msg/BallState", t[i], msg)


def _modes(m: DecodedMessage, cx: Context) -> None:
    b, s, cols = cx.b, m.scalars, m.data
    t = cols["t_ns"]
    for i in range(t.size):
        msg = b.dpp["ControllerMode"](header=b.header(t[i]), mode=int(cols["mode"][i]),
                                      eta_jpkg=float(cols["eta_jpkg"][i]), phi_m=float(cols["phi_m"][i]),
                                      kappa_mps=float(cols["kappa_mps"][i]), switched=bool(cols["switched"][i]),
                                      thresholds_version=s["thresholds_version"], k1_jpkg=float(s["k1_jpkg"]),
                                      k2_m=float(s["k2_m"]), k3_mps=float(s["k3_mps"]), k4_jpkg=float(s["k4_jpkg"]))
        cx.put("/dpp/controller/mode", "dpp_msgs/msg/ControllerMode", t[i], msg)


def _control_inputs(m: DecodedMessage, cx: Context) -> None:
    b, cols = cx.b, m.data
    t = cols["t_ns"]
    for i in range(t.size):
        msg = b.dpp["ControlInput"](header=b.header(t[i], WORLD_FRAME), estimate_stamp=b.stamp(cols["estimate_t_ns"][i]),
                                    position=b.point(cols["x_m"][i], cols["y_m"][i], cols["z_m"][i]),
                                    velocity=b.vector(cols["vx_mps"][i], cols["vy_mps"][i], cols["vz_mps"][i]),
                                    valid=bool(cols["valid"][i]))
        cx.put("/dpp/controller/input", "dpp_msgs/msg/ControlInput", t[i], msg)


def _blobs(m: DecodedMessage, cx: Context) -> None:
    b, cols = cx.b, m.data
    cam = ch.CAMERAS[0 if m.topic == ch.LEFT_BLOBS else 1]
    t = cols["t_ns"]
    for i in range(t.size):
        msg = b.dpp["BlobDetection"](header=b.header(t[i], ch.camera_frame_id(cam)), u_px=float(cols["u_px"][i]),
                                     v_px=float(cols["v_px"][i]), mass=float(cols["mass"][i]),
                                     found=bool(cols["found"][i]), window_u_px=float(cols["window_u_px"][i]),
                                     window_v_px=float(cols["window_v_px"][i]),
                                     window_half_px=float(cols["window_half_px"][i]))
        cx.put(f"/dpp/camera/{cam}/blobs", "dpp_msgs/msg/BlobDetection", t[i], msg)


def _joints(m: DecodedMessage, cx: Context) -> None:
    """Measured joints on /joint_states, references on /dpp/joint_reference."""
    b, cols = cx.b, m.data
    names = list(JOINT_NAMES)
    t = cols["t_ns"]
    for i in range(t.size):
        for topic, angle, rate in (("/joint_states", "_rad", "_radps"), ("/dpp/joint_reference", "_ref_rad", "_ref_radps")):
            q = np.array([cols[f"{j}{angle}"][i] for j in JOINT_NAMES])
            qd = np.array([cols[f"{j}{rate}"][i] for j in JOINT_NAMES])
            cx.put(topic, T_JOINTS, t[i], b.JointState(header=b.header(t[i]), name=names, position=q, velocity=qd,
                                                       effort=np.zeros(0)))


def _nothing(m: DecodedMessage, cx: Context) -> None:
    return None


def _batch(fn: Callable[[DecodedMessage, Context], None]) -> Callable[[DecodedMessage, Context], None]:
    """The converter ``fn`` of a batch topic, giving nothing for a batch without columns."""
    def run(m: DecodedMessage, cx: Context) -> None:
        if m.data:
            fn(m, cx)
    return run


CONVERTERS: dict[str, Callable[[DecodedMessage, Context], None]] = {
    **{topic: _nothing for topic in ch.VISUAL_TOPICS},
    ch.LEFT_CALIBRATION: _camera_info, ch.RIGHT_CALIBRATION: _camera_info,
    ch.LEFT_IMAGE: _image, ch.RIGHT_IMAGE: _image,
    ch.LEFT_TRANSFORM: _nothing, ch.RIGHT_TRANSFORM: _nothing,
    ch.ROBOT_PADDLE: _paddle,
    ch.EPISODE: _episode, ch.MIC_IMPACTS: _mic_impact, ch.TRUTH_IMPACTS: _truth_impact, ch.TRUTH_POKES: _poke,
    ch.OBSERVER_STATE: _batch(_ball_states), ch.TRUTH_STATE: _batch(_ball_states), ch.CONTROLLER_MODE: _batch(_modes),
    ch.CONTROL_INPUT: _batch(_control_inputs), ch.LEFT_BLOBS: _batch(_blobs), ch.RIGHT_BLOBS: _batch(_blobs),
    ch.ROBOT_JOINTS: _batch(_joints),
}
"""dpp topic -> the converter of its messages."""


def convert(m: DecodedMessage, cx: Context) -> None:
    """Hand the ROS messages of one decoded dpp message to ``cx.put``."""
    CONVERTERS.get(m.topic, _nothing)(m, cx)
