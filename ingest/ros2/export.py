"""ROS 2 side of dpp: the message types and ``dpp export ros2`` (a dpp recording -> a rosbag2 bag).

Message types. ``typestore()`` is the rosbags typestore of ROS 2 Humble (sensor_msgs,
geometry_msgs, tf2_msgs, std_msgs, builtin_interfaces) with the dpp-specific messages
registered: ``dpp_msgs/msg/<Name>`` from the ``.msg`` definitions shipped in
``ingest/ros2/msg/`` (each documented field by field, units in the names or comments):
BallState, ControllerMode, Impact, EpisodeMarker, ControlInput, BlobDetection,
TruthImpact, Poke.

Export. ``export_ros2(recording, out_dir)`` writes a rosbag2 bag (version 9, ``metadata.yaml``
plus one MCAP file, profile ``ros2``, CDR messages with ``ros2msg`` schemas) with rosbags'
writer. Topics (``EXPORT_TOPICS``):

==================================  ===============================  ==========================
topic                               type                             from the dpp channel
==================================  ===============================  ==========================
/camera/<c>/image_raw               sensor_msgs/Image (mono8)        /camera/<c>/image
/camera/<c>/image_raw/compressed    sensor_msgs/CompressedImage      (``images="compressed"``)
/camera/<c>/camera_info             sensor_msgs/CameraInfo           /camera/<c>/calibration
/tf_static                          tf2_msgs/TFMessage               world -> camera_<c> (dpp.calibration)
/tf                                 tf2_msgs/TFMessage               world -> paddle (/robot/paddle)
/joint_states                       sensor_msgs/JointState           measured joints (/robot/joints)
/dpp/joint_reference                sensor_msgs/JointState           reference joints (/robot/joints)
/dpp/mic/impacts                    dpp_msgs/Impact                  /mic/impacts
/dpp/observer/state                 dpp_msgs/BallState               /observer/state
/dpp/controller/mode                dpp_msgs/ControllerMode          /controller/mode
/dpp/controller/input               dpp_msgs/ControlInput            /controller/input
/dpp/camera/<c>/blobs               dpp_msgs/BlobDetection           /camera/<c>/blobs
/dpp/episode                        dpp_msgs/EpisodeMarker           /episode
/dpp/truth/state                    dpp_msgs/BallState               /truth/state (simulator)
/dpp/truth/impacts                  dpp_msgs/TruthImpact             /truth/impacts (simulator)
/dpp/truth/pokes                    dpp_msgs/Poke                    /truth/pokes (simulator)
==================================  ===============================  ==========================

One ROS message per sample: a batch of N samples becomes N messages. Every message's
header stamp is its sample time plus ``base_time_ns`` and so is its log time (the bag is
in time order: samples of a batch are written when the stream has moved 2 s past them).
The joint names are ``JOINT_NAMES`` (phi, theta, psi). The run metadata (``dpp.run``) and
the stereo calibration (``dpp.calibration``) go into the bag's ``custom_data`` as JSON
text. The bag is written under a temporary name beside ``out_dir`` and renamed when
complete; an existing ``out_dir`` is refused.
"""

from __future__ import annotations

import heapq
import json
import math
import os
import shutil
import uuid
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

from ingest.recording import channels as ch
from pipeline.errors import RecordingError

JOINT_NAMES = ("phi", "theta", "psi")
WORLD_FRAME = "world"
PADDLE_FRAME = "paddle"
DPP_MSGS = ("BallState", "ControllerMode", "Impact", "EpisodeMarker", "ControlInput", "BlobDetection",
            "TruthImpact", "Poke")
CUSTOM_RUN = "dpp.run"
CUSTOM_CALIBRATION = "dpp.calibration"
REORDER_HORIZON_NS = 2_000_000_000  # samples of a batch lie at most this far before the batch's log time

T_IMAGE = "sensor_msgs/msg/Image"
T_COMPRESSED = "sensor_msgs/msg/CompressedImage"
T_INFO = "sensor_msgs/msg/CameraInfo"
T_JOINTS = "sensor_msgs/msg/JointState"
T_TF = "tf2_msgs/msg/TFMessage"


def image_topic(camera: str, compressed: bool = False) -> str:
    return f"/camera/{camera}/image_raw" + ("/compressed" if compressed else "")


EXPORT_TOPICS: dict[str, str] = {
    **{f"/camera/{c}/camera_info": T_INFO for c in ch.CAMERAS},
    "/tf_static": T_TF,
    "/tf": T_TF,
    "/joint_states": T_JOINTS,
    "/dpp/joint_reference": T_JOINTS,
    "/dpp/mic/impacts": "dpp_msgs/msg/Impact",
    "/dpp/observer/state": "dpp_msgs/msg/BallState",
    "/dpp/controller/mode": "dpp_msgs/msg/ControllerMode",
    "/dpp/controller/input": "dpp_msgs/msg/ControlInput",
    **{f"/dpp/camera/{c}/blobs": "dpp_msgs/msg/BlobDetection" for c in ch.CAMERAS},
    "/dpp/episode": "dpp_msgs/msg/EpisodeMarker",
    "/dpp/truth/state": "dpp_msgs/msg/BallState",
    "/dpp/truth/impacts": "dpp_msgs/msg/TruthImpact",
    "/dpp/truth/pokes": "dpp_msgs/msg/Poke",
}
"""Topic -> message type of the bags ``export_ros2`` writes (image topics: ``image_topic``)."""


def msg_definition(name: str) -> str:
    """The text of the shipped definition ``dpp_msgs/msg/<name>`` (with its comments)."""
    return resources.files("ingest.ros2.msg").joinpath(f"{name}.msg").read_text(encoding="utf-8")


def typestore(fresh: bool = False):
    """The rosbags typestore: ROS 2 Humble's standard messages plus dpp_msgs (one shared
    instance; ``fresh=True``: a new one, for registering a bag's own types)."""
    return _build_typestore() if fresh else _shared_typestore()


@lru_cache(maxsize=1)
def _shared_typestore():
    return _build_typestore()


def _build_typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name in DPP_MSGS:
        types.update(get_types_from_msg(msg_definition(name), f"dpp_msgs/msg/{name}"))
    ts.register(types)
    return ts


# ---------------------------------------------------------------------------------------
# message builders


class _Builders:
    """Constructors of the message classes of one typestore."""

    def __init__(self, ts) -> None:
        t = ts.types
        self.ts = ts
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.TFMessage = t[T_TF]
        self.Image = t[T_IMAGE]
        self.CompressedImage = t[T_COMPRESSED]
        self.CameraInfo = t[T_INFO]
        self.RegionOfInterest = t["sensor_msgs/msg/RegionOfInterest"]
        self.JointState = t[T_JOINTS]
        self.dpp = {name: t[f"dpp_msgs/msg/{name}"] for name in DPP_MSGS}

    def stamp(self, t_ns: int):
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        if not -2**31 <= sec < 2**31:
            raise RecordingError(f"time {t_ns} ns does not fit a ROS 2 stamp (int32 seconds)")
        return self.Time(sec=sec, nanosec=nsec)

    def header(self, t_ns: int, frame_id: str = ""):
        return self.Header(stamp=self.stamp(t_ns), frame_id=frame_id)

    def point(self, x, y, z):
        return self.Point(x=float(x), y=float(y), z=float(z))

    def vector(self, x, y, z):
        return self.Vector3(x=float(x), y=float(y), z=float(z))


def rotation_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = float(np.trace(R))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def quaternion_to_rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    """3x3 rotation matrix of the quaternion (x, y, z, w) (normalised first)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise RecordingError(f"quaternion ({x}, {y}, {z}, {w}) has zero norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def camera_transforms(stereo: dict, b: _Builders, t_ns: int) -> list:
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
# export


def export_ros2(recording: str | os.PathLike, out_dir: str | os.PathLike, *, images: str = "raw",
                base_time_ns: int = 0, compression: str = "none") -> dict[str, Any]:
    """Write the dpp recording ``recording`` as the rosbag2 bag ``out_dir`` (see the module
    docstring). ``images``: "raw" (sensor_msgs/Image mono8, compressed frames decoded) or
    "compressed" (sensor_msgs/CompressedImage holding the recording's PNG/JPEG bytes, raw
    frames PNG-encoded). ``base_time_ns``: added to every time (e.g. a Unix epoch time;
    a stamp holds int32 seconds). ``compression``: "none" or "zstd" (MCAP chunks).
    Returns {path, mcap, messages: {topic: count}, duration_s, images}."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    from ingest.recording.frames import decode_frame, encode_frame
    from ingest.recording.reader import iter_decoded, read_info

    recording = os.fspath(recording)
    out_dir = os.path.abspath(os.fspath(out_dir))
    if images not in ("raw", "compressed"):
        raise RecordingError(f"--images: expected 'raw' or 'compressed', got {images!r}")
    if compression not in ("none", "zstd"):
        raise RecordingError(f"--compression: expected 'none' or 'zstd', got {compression!r}")
    if isinstance(base_time_ns, bool) or not isinstance(base_time_ns, int) or base_time_ns < 0:
        raise RecordingError(f"--base-time-ns: expected an integer >= 0, got {base_time_ns!r}")
    if os.path.lexists(out_dir):
        raise RecordingError(f"{out_dir}: exists already; the bag is written to a new folder")
    info = read_info(recording)
    if not info.complete:
        raise RecordingError(f"{recording}: {info.warning() or 'not a complete recording'}; export needs a "
                             "complete recording (ingest salvages damaged ones)")
    run_meta = info.metadata.get(ch.METADATA_RUN)
    if run_meta is None:
        raise RecordingError(f"{recording}: not a dpp recording (no {ch.METADATA_RUN} metadata record)")
    stereo_json = info.metadata.get(ch.METADATA_CALIBRATION, {}).get("stereo_json", "")
    stereo = json.loads(stereo_json) if stereo_json else None

    ts = typestore()
    b = _Builders(ts)
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp_root = os.path.join(parent, f".{os.path.basename(out_dir)}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial")
    os.makedirs(tmp_root)
    tmp_bag = os.path.join(tmp_root, os.path.basename(out_dir))
    counts: dict[str, int] = {}
    sizes: dict[str, tuple[int, int]] = {}
    try:
        writer = Writer(tmp_bag, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.set_custom_data(CUSTOM_RUN, json.dumps(run_meta, sort_keys=True))
        if stereo_json:
            writer.set_custom_data(CUSTOM_CALIBRATION, stereo_json)
        writer.open()
        conns: dict[str, Any] = {}
        for topic, msgtype in EXPORT_TOPICS.items():  # every topic, also those without messages (no pokes)
            if topic == "/tf_static" and stereo is None:
                continue
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        heap: list = []
        seq = [0]

        def put(topic: str, msgtype: str, t_ns: int, msg) -> None:
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            seq[0] += 1
            heapq.heappush(heap, (int(t_ns) + base_time_ns, seq[0], topic, msgtype, msg))

        def drain(upto: int | None) -> None:
            while heap and (upto is None or heap[0][0] <= upto):
                t, _s, topic, msgtype, msg = heapq.heappop(heap)
                writer.write(conns[topic], t, ts.serialize_cdr(msg, msgtype))
                counts[topic] = counts.get(topic, 0) + 1

        first = True
        for m in iter_decoded(recording, log_time_order=True):
            if first and stereo is not None:
                put("/tf_static", T_TF, m.log_time_ns, b.TFMessage(transforms=camera_transforms(stereo, b, m.log_time_ns + base_time_ns)))
            first = False
            _export_message(m, b, put, images, sizes, decode_frame, encode_frame)
            drain(m.log_time_ns + base_time_ns - REORDER_HORIZON_NS)
        drain(None)
        writer.close()
        os.replace(tmp_bag, out_dir)
    except BaseException:
        shutil.rmtree(tmp_root, ignore_errors=True)
        raise
    shutil.rmtree(tmp_root, ignore_errors=True)
    mcap = os.path.join(out_dir, f"{os.path.basename(tmp_bag)}.mcap")
    return {"path": out_dir, "mcap": mcap, "messages": dict(sorted(counts.items())),
            "duration_s": info.duration_s, "images": images, "source": recording}


def _t(x) -> int:
    return int(x)


def _export_message(m, b: _Builders, put, images: str, sizes: dict, decode_frame, encode_frame) -> None:
    """Turn one decoded dpp message into ROS messages (``put(topic, type, t_ns, msg)``)."""
    topic = m.topic
    D = b.dpp
    if topic in ch.VISUAL_TOPICS:
        return  # the workspace scene: its boxes travel in dpp.run's config_json (the bag's metadata)
    if topic in (ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION):
        cam = ch.CAMERAS[0 if topic == ch.LEFT_CALIBRATION else 1]
        c = m.data
        sizes[cam] = (int(c.width), int(c.height))
        msg = b.CameraInfo(
            header=b.header(m.log_time_ns, c.frame_id or ch.camera_frame_id(cam)), height=int(c.height),
            width=int(c.width), distortion_model=c.distortion_model,
            d=np.asarray(list(c.D), np.float64), k=np.asarray(list(c.K), np.float64),
            r=np.asarray(list(c.R) or np.eye(3).ravel().tolist(), np.float64),
            p=np.asarray(list(c.P), np.float64), binning_x=0, binning_y=0,
            roi=b.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        put(f"/camera/{cam}/camera_info", T_INFO, m.log_time_ns, msg)
        return
    if topic in (ch.LEFT_IMAGE, ch.RIGHT_IMAGE):
        cam = ch.CAMERAS[0 if topic == ch.LEFT_IMAGE else 1]
        msg = m.data
        frame_id = msg.frame_id or ch.camera_frame_id(cam)
        raw = hasattr(msg, "encoding")  # foxglove.RawImage (mono8) vs CompressedImage
        if images == "raw":
            if raw:
                w, h, data = int(msg.width), int(msg.height), np.frombuffer(msg.data, np.uint8)
            else:
                if cam not in sizes:
                    raise RecordingError(f"{topic}: a compressed frame before the camera's calibration")
                w, h = sizes[cam]
                data = decode_frame(msg.data, msg.format, w, h).reshape(-1)
            out = b.Image(header=b.header(m.log_time_ns, frame_id), height=h, width=w, encoding="mono8",
                          is_bigendian=0, step=w, data=data)
            put(image_topic(cam), T_IMAGE, m.log_time_ns, out)
        else:
            if raw:
                img = np.frombuffer(msg.data, np.uint8).reshape(int(msg.height), int(msg.width))
                fmt, data = "png", encode_frame(img, "png")
            else:
                fmt, data = msg.format, bytes(msg.data)
            out = b.CompressedImage(header=b.header(m.log_time_ns, frame_id), format=fmt,
                                    data=np.frombuffer(data, np.uint8))
            put(image_topic(cam, True), T_COMPRESSED, m.log_time_ns, out)
        return
    if topic in (ch.LEFT_TRANSFORM, ch.RIGHT_TRANSFORM):
        return  # the same static poses are written once on /tf_static (from dpp.calibration)
    if topic == ch.ROBOT_PADDLE:
        r = m.data.rotation
        tr = m.data.translation
        tf = b.TransformStamped(header=b.header(m.log_time_ns, WORLD_FRAME), child_frame_id=PADDLE_FRAME,
                                transform=b.Transform(translation=b.vector(tr.x, tr.y, tr.z),
                                                      rotation=b.Quaternion(x=r.x, y=r.y, z=r.z, w=r.w)))
        put("/tf", T_TF, m.log_time_ns, b.TFMessage(transforms=[tf]))
        return
    s, cols = m.scalars, m.data
    if topic == ch.EPISODE:
        start = s["kind"] == ch.EPISODE_MARKER_START
        msg = D["EpisodeMarker"](
            header=b.header(s["t_ns"], WORLD_FRAME), episode=int(s["episode"]), kind=int(s["kind"]),
            outcome=int(s["outcome"]), time_to_rest_s=float(s["time_to_rest_s"]),
            seed=int(s.get("seed", 0)) if start else 0,
            position=b.point(*(s[k] if start else 0.0 for k in ("x_m", "y_m", "z_m"))),
            velocity=b.vector(*(s[k] if start else 0.0 for k in ("vx_mps", "vy_mps", "vz_mps"))))
        put("/dpp/episode", "dpp_msgs/msg/EpisodeMarker", s["t_ns"], msg)
        return
    if topic == ch.MIC_IMPACTS:
        put("/dpp/mic/impacts", "dpp_msgs/msg/Impact", s["t_ns"],
            D["Impact"](header=b.header(s["t_ns"]), amplitude=float(s["amplitude"])))
        return
    if topic == ch.TRUTH_IMPACTS:
        msg = D["TruthImpact"](header=b.header(s["t_ns"], WORLD_FRAME), impulse_mps=float(s["amplitude"]),
                               position=b.point(s["x_m"], s["y_m"], s["z_m"]), vn_rel_mps=float(s["vn_rel_mps"]),
                               kind=int(s["kind"]))
        put("/dpp/truth/impacts", "dpp_msgs/msg/TruthImpact", s["t_ns"], msg)
        return
    if topic == ch.TRUTH_POKES:
        put("/dpp/truth/pokes", "dpp_msgs/msg/Poke", s["t_ns"],
            D["Poke"](header=b.header(s["t_ns"], WORLD_FRAME), dv_mps=b.vector(s["dvx_mps"], s["dvy_mps"], s["dvz_mps"])))
        return
    if not cols:
        return  # a topic outside the contract
    t = cols["t_ns"]
    n = t.size
    if topic in (ch.OBSERVER_STATE, ch.TRUTH_STATE):
        out_topic = "/dpp/observer/state" if topic == ch.OBSERVER_STATE else "/dpp/truth/state"
        v = cols["var_diag"]
        for i in range(n):
            msg = D["BallState"](header=b.header(t[i], WORLD_FRAME),
                                 position=b.point(cols["x_m"][i], cols["y_m"][i], cols["z_m"][i]),
                                 velocity=b.vector(cols["vx_mps"][i], cols["vy_mps"][i], cols["vz_mps"][i]),
                                 variance=np.asarray(v[i], np.float32), valid=bool(cols["valid"][i]),
                                 contact=bool(cols["contact"][i]))
            put(out_topic, "dpp_msgs/msg/BallState", t[i], msg)
    elif topic == ch.CONTROLLER_MODE:
        for i in range(n):
            msg = D["ControllerMode"](header=b.header(t[i]), mode=int(cols["mode"][i]),
                                      eta_jpkg=float(cols["eta_jpkg"][i]), phi_m=float(cols["phi_m"][i]),
                                      kappa_mps=float(cols["kappa_mps"][i]), switched=bool(cols["switched"][i]),
                                      thresholds_version=s["thresholds_version"], k1_jpkg=float(s["k1_jpkg"]),
                                      k2_m=float(s["k2_m"]), k3_mps=float(s["k3_mps"]), k4_jpkg=float(s["k4_jpkg"]))
            put("/dpp/controller/mode", "dpp_msgs/msg/ControllerMode", t[i], msg)
    elif topic == ch.CONTROL_INPUT:
        for i in range(n):
            msg = D["ControlInput"](header=b.header(t[i], WORLD_FRAME), estimate_stamp=b.stamp(cols["estimate_t_ns"][i]),
                                    position=b.point(cols["x_m"][i], cols["y_m"][i], cols["z_m"][i]),
                                    velocity=b.vector(cols["vx_mps"][i], cols["vy_mps"][i], cols["vz_mps"][i]),
                                    valid=bool(cols["valid"][i]))
            put("/dpp/controller/input", "dpp_msgs/msg/ControlInput", t[i], msg)
    elif topic in (ch.LEFT_BLOBS, ch.RIGHT_BLOBS):
        cam = ch.CAMERAS[0 if topic == ch.LEFT_BLOBS else 1]
        for i in range(n):
            msg = D["BlobDetection"](header=b.header(t[i], ch.camera_frame_id(cam)), u_px=float(cols["u_px"][i]),
                                     v_px=float(cols["v_px"][i]), mass=float(cols["mass"][i]),
                                     found=bool(cols["found"][i]), window_u_px=float(cols["window_u_px"][i]),
                                     window_v_px=float(cols["window_v_px"][i]),
                                     window_half_px=float(cols["window_half_px"][i]))
            put(f"/dpp/camera/{cam}/blobs", "dpp_msgs/msg/BlobDetection", t[i], msg)
    elif topic == ch.ROBOT_JOINTS:
        names = list(JOINT_NAMES)
        for i in range(n):
            q = np.array([cols[f"{j}_rad"][i] for j in JOINT_NAMES])
            qd = np.array([cols[f"{j}_radps"][i] for j in JOINT_NAMES])
            put("/joint_states", T_JOINTS, t[i], b.JointState(header=b.header(t[i]), name=names, position=q,
                                                                 velocity=qd, effort=np.zeros(0)))
            qr = np.array([cols[f"{j}_ref_rad"][i] for j in JOINT_NAMES])
            qdr = np.array([cols[f"{j}_ref_radps"][i] for j in JOINT_NAMES])
            put("/dpp/joint_reference", T_JOINTS, t[i], b.JointState(header=b.header(t[i]), name=names, position=qr,
                                                                        velocity=qdr, effort=np.zeros(0)))


__all__ = ["EXPORT_TOPICS", "JOINT_NAMES", "export_ros2", "image_topic", "msg_definition", "quaternion_to_rotation",
           "rotation_to_quaternion", "typestore"]


def decode_image_cdr(payload: bytes | memoryview, encoding: str) -> np.ndarray:
    """A (height, width) uint8 grey image from the CDR bytes of a sensor_msgs/Image or
    CompressedImage (``encoding``: the frames table's ``ros2:Image:<enc>`` or
    ``ros2:CompressedImage:<format>``). mono8/8UC1 are taken as they are (row padding
    dropped), bgr8/rgb8/bgra8/rgba8 converted to grey (OpenCV's weights), mono16/16UC1
    scaled by 1/256; compressed images are decoded as grey. RecordingError otherwise."""
    import cv2

    ts = typestore()
    kind = encoding.split(":")[1] if encoding.count(":") >= 2 else ""
    if kind == "Image":
        msg = ts.deserialize_cdr(payload, T_IMAGE)
        w, h, step, enc = int(msg.width), int(msg.height), int(msg.step), msg.encoding
        data = np.asarray(msg.data, np.uint8)
        channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono16": 2, "16UC1": 2}
        c = channels.get(enc)
        if c is None:
            raise RecordingError(f"image encoding {enc!r} is not supported; supported: {', '.join(channels)}")
        if w < 1 or h < 1 or step < w * c or data.size < step * h:
            raise RecordingError(f"sensor_msgs/Image {w}x{h} {enc} with step {step}: {data.size} bytes of data, "
                                 f"expected {step * h}")
        rows = data[:step * h].reshape(h, step)[:, :w * c]
        if c == 1:
            return np.ascontiguousarray(rows)
        if c == 2:
            dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
            return (np.ascontiguousarray(rows).view(dt).reshape(h, w) >> 8).astype(np.uint8)
        img = np.ascontiguousarray(rows).reshape(h, w, c)
        code = {"bgr8": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY,
                "rgba8": cv2.COLOR_RGBA2GRAY}[enc]
        return cv2.cvtColor(img, code)
    if kind == "CompressedImage":
        msg = ts.deserialize_cdr(payload, T_COMPRESSED)
        buf = np.asarray(msg.data, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if img is None:
            raise RecordingError(f"sensor_msgs/CompressedImage format {msg.format!r}: {buf.size} bytes do not decode")
        return img
    raise RecordingError(f"frame encoding {encoding!r} is not a ROS 2 image encoding")
