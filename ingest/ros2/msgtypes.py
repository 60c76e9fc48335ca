"""The ROS 2 message types of dpp: the typestore and the message constructors.

``typestore()`` is the rosbags typestore of ROS 2 Humble (sensor_msgs, geometry_msgs,
tf2_msgs, std_msgs, builtin_interfaces) with the dpp-specific messages registered:
``dpp_msgs/msg/<Name>`` from the ``.msg`` definitions shipped in ``ingest/ros2/msg/``
(each documented field by field, units in the names or comments): BallState,
ControllerMode, Impact, EpisodeMarker, ControlInput, BlobDetection, TruthImpact, Poke.
``Builders`` holds the message classes of one typestore and builds stamps, headers,
points and vectors (times in ns, a stamp holds int32 seconds).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

from pipeline.errors import RecordingError

JOINT_NAMES = ("phi", "theta", "psi")
WORLD_FRAME = "world"
PADDLE_FRAME = "paddle"
DPP_MSGS = ("BallState", "ControllerMode", "Impact", "EpisodeMarker", "ControlInput", "BlobDetection",
            "TruthImpact", "Poke")

T_IMAGE = "sensor_msgs/msg/Image"
T_COMPRESSED = "sensor_msgs/msg/CompressedImage"
T_INFO = "sensor_msgs/msg/CameraInfo"
T_JOINTS = "sensor_msgs/msg/JointState"
T_TF = "tf2_msgs/msg/TFMessage"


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


class Builders:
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
