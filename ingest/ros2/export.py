"""``dpp export ros2``: a dpp recording -> a rosbag2 bag.

The message types (the typestore with dpp_msgs) are in ingest.ros2.msgtypes, the
conversion of each dpp message in ingest.ros2.convert; this module writes the bag.

``export_ros2(recording, out_dir)`` writes a rosbag2 bag (version 9, ``metadata.yaml``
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
import os
import shutil
import uuid
from typing import Any

from ingest.recording import channels as ch
from ingest.ros2.convert import Context, camera_transforms, convert, image_topic
from ingest.ros2.geometry import quaternion_to_rotation, rotation_to_quaternion
from ingest.ros2.images import decode_image_cdr
from ingest.ros2.msgtypes import (DPP_MSGS, JOINT_NAMES, PADDLE_FRAME, T_COMPRESSED, T_IMAGE, T_INFO, T_JOINTS, T_TF,
                                  WORLD_FRAME, Builders, msg_definition, typestore)
from pipeline.errors import RecordingError

CUSTOM_RUN = "dpp.run"
CUSTOM_CALIBRATION = "dpp.calibration"
REORDER_HORIZON_NS = 2_000_000_000  # samples of a batch lie at most this far before the batch's log time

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




def _check_args(images: str, compression: str, base_time_ns: int) -> None:
    if images not in ("raw", "compressed"):
        raise RecordingError(f"--images: expected 'raw' or 'compressed', got {images!r}")
    if compression not in ("none", "zstd"):
        raise RecordingError(f"--compression: expected 'none' or 'zstd', got {compression!r}")
    if isinstance(base_time_ns, bool) or not isinstance(base_time_ns, int) or base_time_ns < 0:
        raise RecordingError(f"--base-time-ns: expected an integer >= 0, got {base_time_ns!r}")


class _Queue:
    """The bag's messages in time order: ``put`` queues one (its time shifted by
    ``base_time_ns``), ``drain(upto)`` writes those up to that bag time (None: all);
    ``counts``: messages written per topic."""

    def __init__(self, writer, ts, base_time_ns: int, stereo: bool) -> None:
        self._writer, self._ts, self._base = writer, ts, base_time_ns
        self._heap: list = []
        self._seq = 0
        self.counts: dict[str, int] = {}
        self._conns: dict[str, Any] = {}
        for topic, msgtype in EXPORT_TOPICS.items():  # every topic, also those without messages (no pokes)
            if topic == "/tf_static" and not stereo:
                continue
            self._conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)

    def put(self, topic: str, msgtype: str, t_ns: int, msg) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self._ts)
        self._seq += 1
        heapq.heappush(self._heap, (int(t_ns) + self._base, self._seq, topic, msgtype, msg))

    def drain(self, upto: int | None) -> None:
        heap = self._heap
        while heap and (upto is None or heap[0][0] <= upto):
            t, _s, topic, msgtype, msg = heapq.heappop(heap)
            self._writer.write(self._conns[topic], t, self._ts.serialize_cdr(msg, msgtype))
            self.counts[topic] = self.counts.get(topic, 0) + 1


def _write_bag(bag: str, recording: str, run_meta: dict, stereo_json: str, images: str, base_time_ns: int,
               compression: str) -> dict[str, int]:
    """Write the bag folder ``bag`` from ``recording``; returns the messages per topic."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    from ingest.recording.reader import iter_decoded

    stereo = json.loads(stereo_json) if stereo_json else None
    ts = typestore()
    b = Builders(ts)
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.set_custom_data(CUSTOM_RUN, json.dumps(run_meta, sort_keys=True))
    if stereo_json:
        writer.set_custom_data(CUSTOM_CALIBRATION, stereo_json)
    writer.open()
    queue = _Queue(writer, ts, base_time_ns, stereo is not None)
    cx = Context(b, queue.put, images)
    first = True
    for m in iter_decoded(recording, log_time_order=True):
        if first and stereo is not None:
            queue.put("/tf_static", T_TF, m.log_time_ns,
                      b.TFMessage(transforms=camera_transforms(stereo, b, m.log_time_ns + base_time_ns)))
        first = False
        convert(m, cx)
        queue.drain(m.log_time_ns + base_time_ns - REORDER_HORIZON_NS)
    queue.drain(None)
    writer.close()
    return queue.counts


def export_ros2(recording: str | os.PathLike, out_dir: str | os.PathLike, *, images: str = "raw",
                base_time_ns: int = 0, compression: str = "none") -> dict[str, Any]:
    """Write the dpp recording ``recording`` as the rosbag2 bag ``out_dir`` (see the module
    docstring). ``images``: "raw" (sensor_msgs/Image mono8, compressed frames decoded) or
    "compressed" (sensor_msgs/CompressedImage holding the recording's PNG/JPEG bytes, raw
    frames PNG-encoded). ``base_time_ns``: added to every time (e.g. a Unix epoch time;
    a stamp holds int32 seconds). ``compression``: "none" or "zstd" (MCAP chunks).
    Returns {path, mcap, messages: {topic: count}, duration_s, images}."""
    from ingest.recording.reader import read_info

    recording = os.fspath(recording)
    out_dir = os.path.abspath(os.fspath(out_dir))
    _check_args(images, compression, base_time_ns)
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

    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp_root = os.path.join(parent, f".{os.path.basename(out_dir)}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial")
    os.makedirs(tmp_root)
    tmp_bag = os.path.join(tmp_root, os.path.basename(out_dir))
    try:
        counts = _write_bag(tmp_bag, recording, run_meta, stereo_json, images, base_time_ns, compression)
        os.replace(tmp_bag, out_dir)
    except BaseException:
        shutil.rmtree(tmp_root, ignore_errors=True)
        raise
    shutil.rmtree(tmp_root, ignore_errors=True)
    mcap = os.path.join(out_dir, f"{os.path.basename(tmp_bag)}.mcap")
    return {"path": out_dir, "mcap": mcap, "messages": dict(sorted(counts.items())),
            "duration_s": info.duration_s, "images": images, "source": recording}


__all__ = ["CUSTOM_CALIBRATION", "CUSTOM_RUN", "DPP_MSGS", "EXPORT_TOPICS", "JOINT_NAMES", "PADDLE_FRAME",
           "T_COMPRESSED", "T_IMAGE", "T_INFO", "T_JOINTS", "T_TF", "WORLD_FRAME", "decode_image_cdr", "export_ros2",
           "image_topic", "msg_definition", "quaternion_to_rotation", "rotation_to_quaternion", "typestore"]
