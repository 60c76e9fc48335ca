"""One ROS 2 bag file -> rows of the dataset tables (the per-file task of ``dpp ingest --map``).

``extract_ros2(path, out_dir, token, topic_map)`` reads one MCAP file of a rosbag2 bag
(profile ``ros2``, CDR messages) in one pass with the scanner dpp ingest uses for its own
recordings (``ingest.recording.scan.McapScan``: every CRC and record checked, the file hashed on the
way), decodes the messages of the topics the map names with rosbags' CDR deserializer
(the bag's own ``ros2msg`` schemas register types the typestore does not know), and
writes the same tables, with the same columns and units, as ``ingest.extract`` writes for
a dpp recording. The caller (``ingest.ingest``) commits them as it commits any run.

Time. Each topic's time is its messages' header stamps or log times (``[time]`` of the
map) plus its clock offset; ``t_ns`` counts from the earliest such time of the file
(``runs.start_log_time_ns``). Stamps that go backwards on a topic in arrival order are
warned and counted (like a dpp recording's), and every table's rows are sorted by time
(frame_index counts a camera's frames in time order). Frames are indexed with their own
stamps (no fixed rate is assumed: dropped frames and a variable rate need nothing).

Episodes come from a dpp_msgs/EpisodeMarker topic, from the gaps of one topic, or from a
table of times in the map; a row belongs to the episode whose [start, end] holds its time
(-1 outside every episode).

Errors. A topic that a required key names (joints, camera info, the tf_static topic, the
episodes topic) but the file lacks fails the file with a line naming the topic and the
map key; a message of the wrong type, a time source the type cannot give (no header), a
joint name not in a JointState, likewise. Optional topics that are absent are warnings
(their tables stay empty). Damage: chunks are accepted whole, so a damaged or cut file
keeps an exact prefix of its messages (status "partial", as for a dpp recording).

run_id: the first 16 hex digits of SHA-256(file SHA-256 ":" map SHA-256), so the same
bag under another map is another run. Rows are held in memory until the file is read
(about 100 bytes per sample; frames are indexed, not copied).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.recording import channels as ch
from ingest import manifest as mf
from ingest import tables as tb
from ingest.extract import RUN_ID_HEX, Extraction, _dictionary_columns, _split_columns
from ingest.ros2.export import T_COMPRESSED, T_IMAGE, T_INFO, T_JOINTS, T_TF, quaternion_to_rotation, typestore
from ingest.recording.scan import (ChannelRec, ChunkUnit, DataEnd, FooterRec, Header, McapScan, MessageUnit, MetadataRec,
                         ScanError, SchemaRec, StatisticsRec)
from ingest.ros2.topicmap import TopicMap
from pipeline.errors import DppError

ENCODING_PREFIX = "ros2:"
"""frames.encoding of a ROS 2 frame: ``ros2:Image:<encoding>`` or ``ros2:CompressedImage:<format>``."""
WORLD = ch.PADDLE_PARENT_FRAME  # "world": the parent frame of the camera_transforms rows
IMAGE_ENCODINGS = ("mono8", "8UC1", "bgr8", "rgb8", "bgra8", "rgba8", "mono16", "16UC1")

# roles whose topic must be in the file when the map names it
_REQUIRED_ROLES = {"joints", "info:left", "info:right", "tf_static", "episodes", "gaps_on"}
_ROLE_TYPES = {  # role -> accepted message types (None: any type with the needed fields)
    "image": (T_IMAGE, T_COMPRESSED), "info": (T_INFO,), "tf_static": (T_TF,), "paddle": (T_TF,),
    "joints": (T_JOINTS,), "joints_ref": (T_JOINTS,),
}
_ROLE_TABLE = {"image": "frames", "info": "calibrations", "joints": "joints", "joints_ref": "joints",
               "paddle": "paddle", "mic": "impacts", "estimate": "observer", "mode": "modes",
               "control_input": "control_inputs", "blobs": "blobs", "truth_state": "truth",
               "truth_impacts": "truth_impacts", "truth_pokes": "pokes", "episodes": "episodes",
               "tf_static": "camera_transforms, runs.calibration_json", "gaps_on": "episodes"}


class _MapError(Exception):
    """The bag does not fit the map (the file fails)."""


class _Undecodable(Exception):
    """A message does not decode (its chunk is rejected; the pass stops)."""


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _field(msg, dotted: str):
    v = msg
    for part in dotted.split("."):
        v = getattr(v, part)
    return v


def run_id_for(file_sha256: str, map_sha256: str) -> str:
    """The run_id of a ROS 2 bag file ingested with a map."""
    return hashlib.sha256(f"{file_sha256}:{map_sha256}".encode()).hexdigest()[:RUN_ID_HEX]


class _Ros2Extractor:
    def __init__(self, path: str, out_dir: str, token: str, size: int, mtime_ns: int, tmap: TopicMap) -> None:
        self.path, self.out_dir, self.token, self.map = path, out_dir, token, tmap
        self.res = Extraction(path=path, size_bytes=size, mtime_ns=mtime_ns)
        self.ts = None
        self.known_types: set[str] = set()
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, tuple | None] = {}  # id -> (topic, msgtype, role, key, camera, source, offset)
        self.topics_seen: dict[str, str] = {}  # topic -> msgtype
        self.profile: str | None = None
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.msg_count: dict[str, int] = {}
        self.other: dict[str, int] = {}
        self.rows: dict[str, list] = {}  # role -> list of row tuples (raw times, before t0)
        self.frames: list = []  # (camera, t, chunk_offset, message_offset, size, encoding)
        self.calib: dict[str, list] = {"left": [], "right": []}
        self.static_tf: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
        self.last_t: dict[str, int] = {}
        self.backwards: dict[str, list] = {}
        self.log_min: int | None = None
        self.log_max: int | None = None
        self.complete = False
        self.stats: StatisticsRec | None = None
        self.joint_index: dict[tuple, tuple] = {}
        self.unmapped: dict[int, str] = {}

    # -- channels --------------------------------------------------------------------------

    def _types(self, own: bool = False):
        """The typestore: the shared one (its compiled deserializers are reused from file to
        file), or with ``own`` a fresh one of this file, for registering the bag's own types."""
        if self.ts is None or (own and self.ts is typestore()):
            self.ts = typestore(fresh=own)
            self.known_types = set(self.ts.types)
        return self.ts

    def _register(self, rec: ChannelRec) -> None:
        if rec.id in self.channels:
            return
        schema = self.schemas.get(rec.schema_id)
        msgtype = schema.name if schema is not None else ""
        self.topics_seen[rec.topic] = msgtype
        roles = self.map.roles.get(rec.topic)
        if not roles:
            self.channels[rec.id] = None
            self.unmapped[rec.id] = rec.topic
            return
        role, key = roles[0]
        where = f"topic {rec.topic} (map key {key})"
        if rec.message_encoding != "cdr":
            raise _MapError(f"{where}: message encoding {rec.message_encoding!r}, expected 'cdr' (a ROS 2 bag)")
        ts = self._types()
        if msgtype not in self.known_types:
            if schema is None or schema.encoding not in ("ros2msg", "ros2idl"):
                raise _MapError(f"{where}: type {msgtype!r} is unknown and the bag has no ros2msg/ros2idl "
                                "definition of it")
            from rosbags.typesys import get_types_from_idl, get_types_from_msg

            ts = self._types(own=True)
            text = bytes(schema.data).decode("utf-8", "replace")
            try:
                types = get_types_from_msg(text, msgtype) if schema.encoding == "ros2msg" else \
                    get_types_from_idl(text)
                ts.register(types)
            except Exception as exc:  # rosbags' TypesysError and parse errors
                raise _MapError(f"{where}: cannot register type {msgtype} from the bag's definition ({exc})") from None
            self.known_types = set(ts.types)
        base = role.split(":")[0]
        allowed = _ROLE_TYPES.get(base)
        if allowed is not None and msgtype not in allowed:
            raise _MapError(f"{where}: type {msgtype}, expected {' or '.join(allowed)}")
        source, offset = self.map.time_of(rec.topic)
        if source == "header" and base not in ("tf_static", "paddle"):
            fields = getattr(ts.types[msgtype], "__dataclass_fields__", {})
            if "header" not in fields:
                raise _MapError(f"{where}: type {msgtype} has no header to take the time from; set "
                                f'[time.topics."{rec.topic}"] source = "log"')
        camera = role.split(":")[1] if ":" in role else ""
        self.channels[rec.id] = (rec.topic, msgtype, base, key, camera, source, offset)

    # -- decoding (phase 1: may raise _Undecodable or _MapError) -------------------------------

    def _time(self, info, log_time: int, msg) -> int:
        source, offset = info[5], info[6]
        return (_ns(msg.header.stamp) if source == "header" else log_time) + offset

    def _decode(self, cid: int, log_time: int, data, chunk_offset: int, off: int, where: str):
        info = self.channels.get(cid, False)
        if info is False:
            raise _Undecodable(f"message on channel id {cid} before its channel record ({where})")
        if info is None:
            return None
        topic, msgtype, role, key = info[:4]
        try:
            msg = self.ts.deserialize_cdr(data, msgtype)
        except Exception as exc:  # rosbags raises assorted errors on bad CDR
            raise _Undecodable(f"undecodable {msgtype} message on {topic} at log time {log_time} ns "
                               f"({type(exc).__name__}: {exc}; {where})") from None
        try:
            return self._row(info, log_time, msg, chunk_offset, off, len(data))
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise _MapError(f"topic {topic} (map key {key}): a {msgtype} message does not carry what the map "
                            f"asks for ({type(exc).__name__}: {exc})") from None

    def _row(self, info, log_time: int, msg, chunk_offset: int, off: int, size: int):
        topic, msgtype, role, key, camera = info[:5]
        if role == "tf_static":
            return (role, topic, [(tf.header.frame_id, tf.child_frame_id, tf.transform) for tf in msg.transforms])
        if role == "paddle":
            _t, parent, child = self.map.paddle
            out = []
            for tf in msg.transforms:
                if tf.header.frame_id == parent and tf.child_frame_id == child:
                    t = (_ns(tf.header.stamp) if info[5] == "header" else log_time) + info[6]
                    tr, r = tf.transform.translation, tf.transform.rotation
                    out.append((t, (tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w)))
            return (role, topic, out)
        t = self._time(info, log_time, msg)
        if role == "image":
            if msgtype == T_IMAGE:
                enc = f"{ENCODING_PREFIX}Image:{msg.encoding}"
                if msg.encoding not in IMAGE_ENCODINGS:
                    raise _MapError(f"topic {topic} (map key {key}): image encoding {msg.encoding!r} is not "
                                    f"supported; supported: {', '.join(IMAGE_ENCODINGS)}")
            else:
                enc = f"{ENCODING_PREFIX}CompressedImage:{msg.format}"
            return (role, topic, (camera, t, chunk_offset, off, size, enc))
        if role == "info":
            return (role, topic, (camera, t, msg.header.frame_id, int(msg.width), int(msg.height),
                                  msg.distortion_model, [float(x) for x in msg.d], [float(x) for x in msg.k],
                                  [float(x) for x in msg.r], [float(x) for x in msg.p]))
        if role in ("joints", "joints_ref"):
            names = tuple(msg.name)
            idx = self.joint_index.get(names)
            if idx is None:
                missing = [n for n in self.map.joint_names if n not in names]
                if missing:
                    raise _MapError(f"topic {topic} (map key joints.names): joint name(s) {missing} not in the "
                                    f"message's names {list(names)}")
                idx = self.joint_index[names] = tuple(names.index(n) for n in self.map.joint_names)
            pos = msg.position
            vel = msg.velocity
            q = [float(pos[i]) for i in idx]
            qd = [float(vel[i]) for i in idx] if len(vel) == len(names) else [math.nan] * 3
            return (role, topic, (t, *q, *qd))
        if role == "mic":
            v = _field(msg, self.map.mic_field)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise _MapError(f"topic {topic} (map key microphone.field): field {self.map.mic_field!r} of "
                                f"{msgtype} is {type(v).__name__}, expected a number")
            return (role, topic, (t, float(v)))
        if role in ("estimate", "truth_state"):
            p, v = msg.position, msg.velocity
            var = np.asarray(msg.variance, np.float32)
            if var.shape != (6,):
                raise ValueError(f"variance has {var.size} values, expected 6")
            return (role, topic, (t, p.x, p.y, p.z, v.x, v.y, v.z, *var.tolist(), bool(msg.valid), bool(msg.contact)))
        if role == "mode":
            return (role, topic, (t, int(msg.mode), float(msg.eta_jpkg), float(msg.phi_m), float(msg.kappa_mps),
                                  bool(msg.switched), str(msg.thresholds_version), float(msg.k1_jpkg),
                                  float(msg.k2_m), float(msg.k3_mps), float(msg.k4_jpkg)))
        if role == "control_input":
            est = _ns(msg.estimate_stamp) + info[6]
            p, v = msg.position, msg.velocity
            return (role, topic, (t, est, p.x, p.y, p.z, v.x, v.y, v.z, bool(msg.valid)))
        if role == "blobs":
            return (role, topic, (camera, t, msg.u_px, msg.v_px, msg.mass, bool(msg.found), msg.window_u_px,
                                  msg.window_v_px, msg.window_half_px))
        if role == "truth_impacts":
            p = msg.position
            return (role, topic, (t, float(msg.impulse_mps), p.x, p.y, p.z, float(msg.vn_rel_mps), int(msg.kind)))
        if role == "truth_pokes":
            d = msg.dv_mps
            return (role, topic, (t, d.x, d.y, d.z))
        if role == "episodes":
            p, v = msg.position, msg.velocity
            return (role, topic, (t, int(msg.episode), int(msg.kind), int(msg.outcome), float(msg.time_to_rest_s),
                                  int(msg.seed), p.x, p.y, p.z, v.x, v.y, v.z))
        raise AssertionError(role)

    # -- accepting (phase 2) ------------------------------------------------------------------

    def _order(self, topic: str, t: int) -> None:
        prev = self.last_t.get(topic)
        if prev is not None and t < prev:
            e = self.backwards.setdefault(topic, [0, (prev, t)])
            e[0] += 1
        self.last_t[topic] = t if prev is None else max(prev, t)

    def _accept(self, item, log_time: int) -> None:
        self.log_min = log_time if self.log_min is None else min(self.log_min, log_time)
        self.log_max = log_time if self.log_max is None else max(self.log_max, log_time)
        role, topic, row = item
        self.msg_count[topic] = self.msg_count.get(topic, 0) + 1
        if role == "tf_static":
            for parent, child, tr in row:
                self.static_tf[child] = (parent, np.array([tr.translation.x, tr.translation.y, tr.translation.z]),
                                         quaternion_to_rotation(tr.rotation.x, tr.rotation.y, tr.rotation.z,
                                                                tr.rotation.w))
            return
        if role == "paddle":
            for t, pose in row:
                self._order(topic, t)
                self.rows.setdefault(role, []).append((t, *pose))
            return
        t = row[1] if role in ("image", "info", "blobs") else row[0]
        self._order(topic, t)
        if role == "image":
            self.frames.append(row)
        elif role == "info":
            cams = self.calib[row[0]]
            if not cams or cams[-1][2:] != row[2:]:  # a camera_info per frame: keep the changes only
                cams.append(row)
        else:
            self.rows.setdefault(role, []).append(row)

    # -- the pass -------------------------------------------------------------------------------

    def run(self, f) -> Extraction:
        res = self.res
        scan = McapScan(f, res.size_bytes)
        stop: ScanError | None = None
        undecodable: str | None = None
        try:
            try:
                for unit in scan:
                    t = type(unit)
                    if t is ChunkUnit:
                        items = []
                        new = []
                        try:
                            for rec in unit.records:
                                if type(rec) is tuple:
                                    cid, log_time, off, size = rec
                                    item = self._decode(cid, log_time, unit.data[off:off + size], unit.offset, off,
                                                        f"chunk at byte {unit.offset}")
                                    items.append((item, log_time, cid))
                                elif type(rec) is SchemaRec:
                                    self.schemas[rec.id] = rec
                                else:
                                    if rec.id not in self.channels:
                                        new.append(rec.id)
                                    self._register(rec)
                        except _Undecodable as exc:
                            for cid in new:
                                self.channels.pop(cid, None)
                            undecodable = f"{exc} (chunk at byte {unit.offset})"
                            break
                        for item, log_time, cid in items:
                            if item is None:
                                topic = self._topic_of(cid)
                                self.other[topic] = self.other.get(topic, 0) + 1
                                self.log_min = log_time if self.log_min is None else min(self.log_min, log_time)
                                self.log_max = log_time if self.log_max is None else max(self.log_max, log_time)
                            else:
                                self._accept(item, log_time)
                    elif t is MessageUnit:
                        try:
                            item = self._decode(unit.channel_id, unit.log_time_ns, unit.data, -1, unit.offset,
                                                f"file byte {unit.offset}")
                        except _Undecodable as exc:
                            undecodable = str(exc)
                            break
                        if item is None:
                            topic = self._topic_of(unit.channel_id)
                            self.other[topic] = self.other.get(topic, 0) + 1
                        else:
                            self._accept(item, unit.log_time_ns)
                    elif t is SchemaRec:
                        self.schemas[unit.id] = unit
                    elif t is ChannelRec:
                        self._register(unit)
                    elif t is MetadataRec:
                        self.metadata[unit.name] = dict(unit.metadata)
                    elif t is Header:
                        self.profile, self.library = unit.profile, unit.library
                        if unit.profile != "ros2":
                            raise _MapError(f"not a ROS 2 bag (MCAP profile {unit.profile!r}, expected 'ros2'); "
                                            "dpp recordings are ingested without --map")
                    elif t is DataEnd:
                        self.complete = True
                    elif t is StatisticsRec:
                        self.stats = unit
                    elif t is FooterRec:
                        pass
            except ScanError as exc:
                stop = exc
            scan.drain()
            res.sha256 = scan.sha256_hex()
            res.run_id = run_id_for(res.sha256, self.map.sha256)
            self._conclude(stop, undecodable)
        except (_MapError, DppError) as exc:
            self._fail(str(exc), scan)
        except BaseException:
            self._discard()
            scan.close()
            raise
        return res

    def _topic_of(self, cid: int) -> str:
        return self.unmapped.get(cid, f"channel id {cid}")

    def _fail(self, error: str, scan: McapScan) -> None:
        self._discard()
        res = self.res
        res.status = "failed"
        res.errors.append(error)
        res.rows = {}
        res.messages_kept = 0
        if res.sha256 is None:
            try:
                scan.drain()
                res.sha256 = scan.sha256_hex()
                res.run_id = run_id_for(res.sha256, self.map.sha256)
            except Exception:
                pass

    def _discard(self) -> None:
        for rel in self.res.files.values():
            p = os.path.join(self.out_dir, rel)
            if os.path.exists(p):
                os.remove(p)
        self.res.files = {}

    # -- concluding -----------------------------------------------------------------------------

    def _conclude(self, stop: ScanError | None, undecodable: str | None) -> None:
        res = self.res
        res.complete = self.complete and undecodable is None
        damaged = undecodable
        if damaged is None and stop is not None:
            where = f" at byte {stop.offset}" if stop.offset else ""
            if stop.kind == "truncated":
                if self.complete:
                    res.warnings.append(f"the summary section is cut off ({stop.reason}{where}); the data "
                                        "section is complete")
                else:
                    res.stopped = f"truncated: {stop.reason}{where}"
            elif self.complete:
                res.errors.append(f"damaged summary section: {stop.reason}{where} (the data section is complete)")
            else:
                damaged = f"{stop.reason}{where}"
        if damaged is not None:
            res.stopped = f"damaged: {damaged}"
        kept = sum(self.msg_count.values()) + sum(self.other.values())
        if self.profile is None and kept == 0:
            raise _MapError(f"not an MCAP file ({stop.reason if stop else 'no header'})")
        if kept == 0 and (damaged is not None or res.stopped is not None):
            raise _MapError(damaged if damaged is not None else f"{res.stopped}: no complete chunk to keep")
        # topics the map names but the file lacks
        for topic, roles in self.map.roles.items():
            if topic in self.topics_seen:
                continue
            role, key = roles[0]
            base = role
            if base in _REQUIRED_ROLES:
                if res.complete:
                    raise _MapError(f"topic {topic} (map key {key}) is not in the bag; its topics are "
                                    f"{', '.join(sorted(self.topics_seen)) or 'none'}")
                res.warnings.append(f"topic {topic} (map key {key}) is not in the part of the bag that was read")
            else:
                res.warnings.append(f"topic {topic} (map key {key}) is not in the bag: table "
                                    f"{_ROLE_TABLE.get(role.split(':')[0], '?')} has no rows from it")
        if self.map.episodes_source == "gaps" and self.map.gaps_on not in self.topics_seen and res.complete:
            raise _MapError(f"topic {self.map.gaps_on} (map key episodes.gaps_on) is not in the bag")
        if damaged is not None:
            res.errors.append(f"{damaged}; kept the {kept} messages before it")
        res.messages_kept = kept
        res.status = "ingested" if res.complete else "partial"
        self._write_tables()
        for topic, (n, (prev, t)) in sorted(self.backwards.items()):
            res.warnings.append(f"{topic}: time goes backwards {n} time(s) in arrival order (first: {t} ns after "
                                f"{prev} ns); its rows are sorted by time")
        for topic, n in sorted(self.other.items()):
            res.warnings.append(f"{topic}: {n} messages on a topic the map does not name (counted, not ingested)")
        for topic in sorted(self.topics_seen):
            role = self.map.roles.get(topic)
            table = _ROLE_TABLE.get(role[0][0].split(":")[0]) if role else None
            res.channels[topic] = {"schema": self.topics_seen[topic], "messages": self.msg_count.get(topic, 0)
                                   + self.other.get(topic, 0), "samples": self.msg_count.get(topic, 0),
                                   "declared_messages": None, "declared_samples": None, "table": table,
                                   "map_key": role[0][1] if role else None}

    # -- tables ---------------------------------------------------------------------------------

    def _custom_data(self) -> dict[str, str]:
        meta = self.metadata.get("rosbag2", {}).get("serialized_metadata")
        if not meta:
            return {}
        try:
            from ruamel.yaml import YAML

            doc = YAML(typ="safe").load(meta) or {}
            doc = doc.get("rosbag2_bagfile_information", doc)  # metadata.yaml nests it; the MCAP record not
            cd = doc.get("custom_data") or {}
            return {str(k): str(v) for k, v in cd.items()}
        except Exception:
            return {}

    def _stereo(self, custom: dict[str, str]) -> str:
        """The StereoCalibration JSON from the cameras' CameraInfo and extrinsics."""
        m = self.map
        if m.from_bag and custom.get("dpp.calibration"):
            return custom["dpp.calibration"]
        K, D, R, T = [], [], [], []
        size = None
        for name in ("left", "right"):
            rows = self.calib[name]
            cam = m.cameras[name]
            if not rows:
                if self.res.complete:
                    raise _MapError(f"topic {cam.info} (map key cameras.{name}.info): no CameraInfo message")
                return ""
            _c, _t, frame_id, w, h, model, d, k, _r, _p = rows[0]
            if len(k) != 9 or not any(k):
                raise _MapError(f"topic {cam.info} (map key cameras.{name}.info): K has {len(k)} values / is zero")
            if model not in ("plumb_bob", "", "none") and any(d[5:]):
                raise _MapError(f"topic {cam.info} (map key cameras.{name}.info): distortion model {model!r} with "
                                f"{len(d)} coefficients; dpp models plumb_bob (k1, k2, p1, p2, k3)")
            if size is None:
                size = (w, h)
            elif size != (w, h):
                raise _MapError(f"cameras.left and cameras.right: image sizes differ ({size[0]}x{size[1]} vs "
                                f"{w}x{h}); dpp's stereo model needs one size")
            K.append(np.asarray(k).reshape(3, 3).tolist())
            D.append((list(d) + [0.0] * 5)[:5])
            if m.extrinsics_source == "map":
                Rm = np.asarray(cam.rotation).reshape(3, 3)
                tm = np.asarray(cam.translation)
            else:
                frame = cam.frame or frame_id
                Rwc, twc = self._world_pose(frame, f"cameras.{name}.frame")
                Rm, tm = Rwc.T, -Rwc.T @ twc
            R.append(Rm.tolist())
            T.append(tm.tolist())
        centers = [(-np.asarray(R[i]).T @ np.asarray(T[i])).tolist() for i in range(2)]
        from pipeline.camera import StereoCalibration

        stereo = {"names": ["left", "right"], "K": K, "D": D, "R": R, "t": T, "width": size[0], "height": size[1],
                  "centers": centers}
        try:
            StereoCalibration.from_dict(stereo)
        except DppError as exc:
            raise _MapError(f"stereo calibration from the bag: {exc}") from None
        return json.dumps(stereo, sort_keys=True)

    def _world_pose(self, frame: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) of ``frame`` in the world frame (x_world = R x_frame + t) from /tf_static."""
        world = self.map.world_frame
        R, t = np.eye(3), np.zeros(3)
        f = frame
        seen = set()
        while f != world:
            if f in seen or f not in self.static_tf:
                raise _MapError(f"extrinsics: no chain of transforms from {world!r} to {frame!r} on "
                                f"{self.map.extrinsics_topic} (map keys extrinsics.topic, {key}, time.world_frame); "
                                f"static frames: {', '.join(sorted(self.static_tf)) or 'none'}")
            seen.add(f)
            parent, tp, Rp = self.static_tf[f]
            R, t = Rp @ R, Rp @ t + tp
            f = parent
        return R, t

    def _write_tables(self) -> None:
        m = self.map
        res = self.res
        custom = self._custom_data()
        run_meta = {}
        if m.from_bag:
            try:
                run_meta = json.loads(custom.get("dpp.run", "{}"))
            except ValueError:
                run_meta = {}
            if not run_meta:
                res.warnings.append("run.from_bag: the bag has no dpp.run custom data (not written by dpp export "
                                    "ros2); source, configuration and thresholds come from the map")
        stereo = self._stereo(custom)
        # a bag's messages are in arrival (log time) order; the rows go in time order
        for role, rows in self.rows.items():
            rows.sort(key=(lambda r: r[1]) if role == "blobs" else (lambda r: r[0]))
        self.frames.sort(key=lambda r: r[1])
        times = [self.log_min] if self.log_min is not None else []
        for role, rows in self.rows.items():
            if rows:
                times.append(min(r[1] if role == "blobs" else r[0] for r in rows))
        if self.frames:
            times.append(min(r[1] for r in self.frames))
        for rows in self.calib.values():
            if rows:
                times.append(min(r[1] for r in rows))
        if not times:
            raise _MapError("the bag holds no messages")
        # t0: the earliest time of the file (its first log time, or an earlier corrected stamp)
        t0 = min(times)
        episodes = self._episodes(t0)
        starts = np.array([e["start"] for e in episodes], np.int64)
        ends = np.array([e["end"] if e["end"] is not None else np.iinfo(np.int64).max for e in episodes], np.int64)
        numbers = np.array([e["episode"] for e in episodes], np.int64)

        def ep_of(t: np.ndarray) -> np.ndarray:
            if not len(starts):
                return np.full(t.size, -1, np.int64)
            i = np.searchsorted(starts, t, side="right") - 1
            ok = (i >= 0) & (t <= ends[np.clip(i, 0, None)])
            return np.where(ok, numbers[np.clip(i, 0, None)], -1)

        run_id = res.run_id
        counts: dict[str, np.ndarray] = {}

        def write(name: str, cols: dict[str, Any]) -> None:
            schema = tb.schema(name)
            n = len(next(iter(cols.values()))) if cols else 0
            if n == 0:
                res.rows[name] = 0
                return
            arrays = []
            for field in schema:
                if field.name == "run_id":
                    arrays.append(pa.array([run_id] * n, pa.string()))
                else:
                    arrays.append(pa.array(cols[field.name], field.type))
            table = pa.Table.from_arrays(arrays, schema=schema)
            rel = f"{name}/.{name}.{self.token}.parquet.tmp"
            os.makedirs(os.path.join(self.out_dir, name), exist_ok=True)
            pq.write_table(table, os.path.join(self.out_dir, rel), compression="zstd",
                           use_dictionary=_dictionary_columns(schema), use_byte_stream_split=_split_columns(schema))
            res.files[name] = rel
            res.rows[name] = n

        def count(key: str, ep: np.ndarray) -> None:
            counts[key] = ep

        def arr(role: str) -> np.ndarray | None:
            rows = self.rows.get(role)
            return None if not rows else rows

        # ball states
        for role, name in (("estimate", "observer"), ("truth_state", "truth")):
            rows = arr(role)
            if rows is None:
                continue
            a = np.array([r[:13] for r in rows], np.float64)
            t = np.array([r[0] for r in rows], np.int64) - t0
            var = a[:, 7:13].astype(np.float32)
            valid = np.array([r[13] for r in rows], bool)
            contact = np.array([r[14] for r in rows], bool)
            finite = np.isfinite(a[:, 1:7]).all(axis=1) & np.isfinite(var).all(axis=1)
            ep = ep_of(t + t0)
            count("n_observer" if role == "estimate" else "n_truth", ep)
            cols = {"episode": ep, "t_ns": t, "x_m": a[:, 1], "y_m": a[:, 2], "z_m": a[:, 3], "vx_mps": a[:, 4],
                    "vy_mps": a[:, 5], "vz_mps": a[:, 6], "valid": valid, "contact": contact, "finite": finite}
            for j, c in enumerate(("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")):
                cols[c] = var[:, j]
            write(name, cols)
        rows = arr("mode")
        if rows is not None:
            t = np.array([r[0] for r in rows], np.int64)
            ep = ep_of(t)
            mode = np.array([r[1] for r in rows], np.int64)
            sw = np.array([r[5] for r in rows], bool)
            count("n_modes", ep)
            counts["n_switches"] = ep[sw]
            write("modes", {"episode": ep, "t_ns": t - t0, "mode": mode.astype(np.int8),
                            "eta_jpkg": [r[2] for r in rows], "phi_m": [r[3] for r in rows],
                            "kappa_mps": [r[4] for r in rows], "switched": sw,
                            "thresholds_version": [r[6] for r in rows], "k1_jpkg": [r[7] for r in rows],
                            "k2_m": [r[8] for r in rows], "k3_mps": [r[9] for r in rows],
                            "k4_jpkg": [r[10] for r in rows]})
        rows = arr("control_input")
        if rows is not None:
            t = np.array([r[0] for r in rows], np.int64)
            a = np.array([r[2:8] for r in rows], np.float64)
            write("control_inputs", {"episode": ep_of(t), "t_ns": t - t0,
                                     "estimate_t_ns": np.array([r[1] for r in rows], np.int64) - t0,
                                     "x_m": a[:, 0], "y_m": a[:, 1], "z_m": a[:, 2], "vx_mps": a[:, 3],
                                     "vy_mps": a[:, 4], "vz_mps": a[:, 5], "valid": [r[8] for r in rows]})
        rows = arr("blobs")
        if rows is not None:
            t = np.array([r[1] for r in rows], np.int64)
            write("blobs", {"episode": ep_of(t), "camera": [r[0] for r in rows], "t_ns": t - t0,
                            **{c: [r[2 + j] for r in rows] for j, c in enumerate(
                                ("u_px", "v_px", "mass", "found", "window_u_px", "window_v_px", "window_half_px"))}})
        rows = arr("joints")
        if rows is not None:
            a = np.array([r[1:] for r in rows], np.float64)
            t = np.array([r[0] for r in rows], np.int64)
            ref = np.full((len(t), 6), np.nan)
            ref_rows = arr("joints_ref")
            if ref_rows is not None:
                rt = np.array([r[0] for r in ref_rows], np.int64)
                ra = np.array([r[1:] for r in ref_rows], np.float64)
                order = np.argsort(rt, kind="stable")
                rt, ra = rt[order], ra[order]
                k = np.searchsorted(rt, t)
                exact = (k < len(rt)) & (rt[np.minimum(k, len(rt) - 1)] == t)
                ref[exact] = ra[k[exact]]
                inside = ~exact & (t >= rt[0]) & (t <= rt[-1])
                if inside.any():  # linear interpolation between the neighbouring references
                    tf = (t[inside] - rt[0]).astype(np.float64)
                    rtf = (rt - rt[0]).astype(np.float64)
                    for j in range(6):
                        ref[inside, j] = np.interp(tf, rtf, ra[:, j])
            ep = ep_of(t)
            count("n_joints", ep)
            cols = {"episode": ep, "t_ns": t - t0}
            for j, joint in enumerate(("phi", "theta", "psi")):
                cols[f"{joint}_rad"] = a[:, j]
                cols[f"{joint}_radps"] = a[:, 3 + j]
                cols[f"{joint}_ref_rad"] = ref[:, j]
                cols[f"{joint}_ref_radps"] = ref[:, 3 + j]
            write("joints", cols)
        rows = arr("mic")
        if rows is not None:
            t = np.array([r[0] for r in rows], np.int64)
            ep = ep_of(t)
            count("n_mic_impacts", ep)
            write("impacts", {"episode": ep, "t_ns": t - t0, "amplitude": [r[1] for r in rows]})
        rows = arr("truth_impacts")
        if rows is not None:
            t = np.array([r[0] for r in rows], np.int64)
            ep = ep_of(t)
            count("n_truth_impacts", ep)
            write("truth_impacts", {"episode": ep, "t_ns": t - t0, "impulse_mps": [r[1] for r in rows],
                                    "x_m": [r[2] for r in rows], "y_m": [r[3] for r in rows],
                                    "z_m": [r[4] for r in rows], "vn_rel_mps": [r[5] for r in rows],
                                    "kind": np.array([r[6] for r in rows], np.int8)})
        rows = arr("truth_pokes")
        if rows is not None:
            t = np.array([r[0] for r in rows], np.int64)
            ep = ep_of(t)
            count("n_pokes", ep)
            write("pokes", {"episode": ep, "t_ns": t - t0, "dvx_mps": [r[1] for r in rows],
                            "dvy_mps": [r[2] for r in rows], "dvz_mps": [r[3] for r in rows]})
        rows = arr("paddle")
        if rows is not None:
            a = np.array([r[1:] for r in rows], np.float64)
            t = np.array([r[0] for r in rows], np.int64)
            write("paddle", {"episode": ep_of(t), "t_ns": t - t0, "tx_m": a[:, 0], "ty_m": a[:, 1], "tz_m": a[:, 2],
                             "qx": a[:, 3], "qy": a[:, 4], "qz": a[:, 5], "qw": a[:, 6]})
        if self.frames:
            cams = [r[0] for r in self.frames]
            t = np.array([r[1] for r in self.frames], np.int64)
            index = np.zeros(len(cams), np.int64)
            seen = {"left": 0, "right": 0}
            for i, c in enumerate(cams):
                index[i] = seen[c]
                seen[c] += 1
            ep = ep_of(t)
            camarr = np.array(cams)
            count("n_frames_left", ep[camarr == "left"])
            count("n_frames_right", ep[camarr == "right"])
            write("frames", {"episode": ep, "camera": cams, "t_ns": t - t0, "frame_index": index,
                             "encoding": [r[5] for r in self.frames], "chunk_offset": [r[2] for r in self.frames],
                             "message_offset": [r[3] for r in self.frames], "size_bytes": [r[4] for r in self.frames]})
        cal = [r for name in ("left", "right") for r in self.calib[name]]
        if cal:
            write("calibrations", {"camera": [r[0] for r in cal], "t_ns": [r[1] - t0 for r in cal],
                                   "frame_id": [r[2] for r in cal], "width_px": [r[3] for r in cal],
                                   "height_px": [r[4] for r in cal], "distortion_model": [r[5] for r in cal],
                                   "D": [r[6] for r in cal], "K_px": [r[7] for r in cal], "R": [r[8] for r in cal],
                                   "P_px": [r[9] for r in cal]})
        if stereo:  # the static camera poses (world -> camera_<c>), as a dpp recording holds them at its start
            from pipeline.camera import StereoCalibration

            sc = StereoCalibration.from_dict(json.loads(stereo))
            poses = [sc.camera_pose(i) for i in range(2)]
            write("camera_transforms", {
                "camera": list(sc.names), "t_ns": [0, 0], "parent_frame_id": [WORLD, WORLD],
                "child_frame_id": [ch.camera_frame_id(n) for n in sc.names],
                **{c: [float(p[0][j]) for p in poses] for j, c in enumerate(("tx_m", "ty_m", "tz_m"))},
                **{c: [float(p[1][j]) for p in poses] for j, c in enumerate(("qx", "qy", "qz", "qw"))}})
        # episodes
        if episodes:
            cols: dict[str, list] = {k: [] for k in tb.columns("episodes") if k != "run_id"}
            for e in episodes:
                n = e["episode"]
                start, end = e["start"], e["end"]
                cols["episode"].append(n)
                cols["seed"].append(e["seed"])
                cols["start_t_ns"].append(start - t0)
                cols["end_t_ns"].append(None if end is None else end - t0)
                cols["duration_s"].append((end - start) / 1e9 if end is not None else math.nan)
                code = e["outcome"]
                cols["outcome"].append(None if code is None else (ch.OUTCOME_NAMES[code] if code < len(ch.OUTCOME_NAMES)
                                                                  else f"unknown({code})"))
                cols["outcome_code"].append(None if code is None else min(code, 127))
                cols["time_to_rest_s"].append(e["ttr"])
                cols["complete"].append(end is not None)
                for k, v in zip(("x0_m", "y0_m", "z0_m", "vx0_mps", "vy0_mps", "vz0_mps"), e["init"]):
                    cols[k].append(v)
                for k in ("n_observer", "n_modes", "n_switches", "n_joints", "n_mic_impacts", "n_truth_impacts",
                          "n_pokes", "n_frames_left", "n_frames_right"):
                    c = counts.get(k)
                    cols[k].append(0 if c is None else int(np.count_nonzero(c == n)))
            write("episodes", cols)
        else:
            res.rows["episodes"] = 0
            res.warnings.append(f"no episodes found (episodes.source = '{m.episodes_source}')")
        # runs
        source = run_meta.get("source", m.source) if m.from_bag else m.source
        config_json = run_meta.get("config_json", "") if m.from_bag and run_meta else m.config_json
        thresholds_json = run_meta.get("thresholds_json", "") if m.from_bag and run_meta else m.thresholds_json
        if m.from_bag and run_meta:
            config_json = config_json or m.config_json
            thresholds_json = thresholds_json or m.thresholds_json
        th_sha = hashlib.sha256(thresholds_json.encode("utf-8")).hexdigest() if thresholds_json else ""
        meta = {"ros2": {"profile": self.profile or "", "library": self.library, "map": m.path,
                         "map_sha256": m.sha256, "custom_data": custom}}
        enc = sorted({r[5] for r in self.frames})
        write("runs", {"path": [self.path], "rel_path": [mf.relative_path(self.path, self.out_dir)], "size_bytes": [res.size_bytes], "sha256": [res.sha256],
                       "status": [res.status], "complete": [res.complete], "source": [source],
                       "seed": [run_meta.get("seed", m.seed) if m.from_bag else m.seed],
                       "software_version": [run_meta.get("software_version", "")],
                       "schema_version": [ch.SCHEMA_VERSION], "frame_encoding": [",".join(enc)],
                       "thresholds_sha256": [th_sha], "config_json": [config_json],
                       "thresholds_json": [thresholds_json],
                       "created_by": [f"ROS 2 bag ({self.library}) via dpp ingest --map {os.path.basename(m.path)}"],
                       "calibration_json": [stereo], "metadata_json": [json.dumps(meta, sort_keys=True)],
                       "start_log_time_ns": [t0], "duration_s": [((self.log_max or 0) - (self.log_min or 0)) / 1e9],
                       "n_episodes": [len(episodes)], "n_messages": [res.messages_kept]})
        res.simulated_s = ((self.log_max or 0) - (self.log_min or 0)) / 1e9
        res.recording_schema_version = ch.SCHEMA_VERSION

    def _episodes(self, t0: int) -> list[dict]:
        m = self.map
        out: list[dict] = []
        if m.episodes_source == "topic":
            table: dict[int, dict] = {}
            for r in self.rows.get("episodes", []):
                t, n, kind, outcome, ttr, seed = r[:6]
                e = table.setdefault(n, {"episode": n, "start": None, "end": None, "outcome": None, "ttr": math.nan,
                                         "seed": 0, "init": (math.nan,) * 6})
                if kind == ch.EPISODE_MARKER_START:
                    e["start"], e["seed"], e["init"] = t, seed, tuple(r[6:12])
                elif kind == ch.EPISODE_MARKER_END:
                    e["end"], e["outcome"], e["ttr"] = t, outcome, ttr
            for n, e in sorted(table.items()):
                if e["start"] is None:
                    self.res.warnings.append(f"{m.episodes_topic}: episode {n} has an end marker and no start "
                                             "marker (dropped)")
                    continue
                out.append(e)
        elif m.episodes_source == "times":
            for i, (a, b) in enumerate(m.episode_times):
                out.append({"episode": i, "start": t0 + int(round(a * 1e9)), "end": t0 + int(round(b * 1e9)),
                            "outcome": None, "ttr": math.nan, "seed": 0, "init": (math.nan,) * 6})
        else:
            role = self.map.roles.get(m.gaps_on, (("", ""),))[0][0].split(":")[0]
            if role == "image":
                t = np.array(sorted(r[1] for r in self.frames if r[0] == self.map.roles[m.gaps_on][0][0].split(":")[1]),
                             np.int64)
            else:
                t = np.array(sorted(r[0] if role not in ("info", "blobs") else r[1]
                                    for r in self.rows.get(role, [])), np.int64)
            if t.size:
                cut = np.flatnonzero(np.diff(t) > int(round(m.gap_s * 1e9))) + 1
                bounds = [0, *cut.tolist(), t.size]
                i = 0
                for a, b in zip(bounds[:-1], bounds[1:]):
                    start, end = int(t[a]), int(t[b - 1])
                    if (end - start) / 1e9 < m.min_duration_s:
                        continue
                    out.append({"episode": i, "start": start, "end": end, "outcome": None, "ttr": math.nan,
                                "seed": 0, "init": (math.nan,) * 6})
                    i += 1
        out.sort(key=lambda e: e["start"])
        for a, b in zip(out[:-1], out[1:]):
            if a["end"] is None or a["end"] >= b["start"]:
                raise _MapError(f"episodes overlap: episode {a['episode']} ends at "
                                f"{'-' if a['end'] is None else a['end'] - t0} ns after episode {b['episode']} starts "
                                f"at {b['start'] - t0} ns (map key episodes.{m.episodes_source})")
        return out


def extract_ros2(path: str, out_dir: str, token: str, topic_map: TopicMap) -> Extraction:
    """Read one ROS 2 bag file (MCAP) with ``topic_map`` and write its tables' rows to
    temporary files under ``out_dir``. Never raises for a bad file (see the module docstring)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return Extraction(path=path, size_bytes=0, mtime_ns=0, errors=[f"cannot read the file ({exc.strerror})"])
    if path.lower().endswith(".db3"):
        return Extraction(path=path, size_bytes=st.st_size, mtime_ns=st.st_mtime_ns, errors=[
            "a rosbag2 sqlite3 file (.db3): dpp reads MCAP bags; convert it first (ros2 bag convert, or "
            "rosbags-convert) to MCAP storage"])
    ex = _Ros2Extractor(path, out_dir, token, st.st_size, st.st_mtime_ns, topic_map)
    try:
        f = open(path, "rb", buffering=1 << 16)
    except OSError as exc:
        ex.res.errors.append(f"cannot open the file ({exc.strerror})")
        return ex.res
    with f:
        return ex.run(f)


__all__ = ["ENCODING_PREFIX", "IMAGE_ENCODINGS", "extract_ros2", "run_id_for"]
