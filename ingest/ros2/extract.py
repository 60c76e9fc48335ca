"""One ROS 2 bag file -> rows of the dataset tables (the per-file task of ``dpp ingest --map``).

``extract_ros2(path, out_dir, token, topic_map)`` reads one MCAP file of a rosbag2 bag
(profile ``ros2``, CDR messages) in one pass with the scanner dpp ingest uses for its own
recordings (``ingest.recording.scan.McapScan``: every CRC and record checked, the file hashed on the
way), decodes the messages of the topics the map names with rosbags' CDR deserializer
(the bag's own ``ros2msg`` schemas register types the typestore does not know), and
writes the same tables, with the same columns and units, as ``ingest.extract`` writes for
a dpp recording (``ingest.ros2.tables``, through the row writer of ``ingest.rows``). The
caller (``ingest.ingest``) commits them as it commits any run.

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

import math

import numpy as np

from ingest.extraction import Extraction, ScanPass, classify_stop, run_file
from ingest.recording.decoding import Undecodable
from ingest.recording.scan import ChannelRec, ChunkUnit, Header, MessageUnit, MetadataRec, ScanError
from ingest.ros2.export import T_COMPRESSED, T_IMAGE, T_INFO, T_JOINTS, T_TF, quaternion_to_rotation, typestore
from ingest.ros2.bag import BagContent, MapError
from ingest.ros2.tables import write_tables
from ingest.ros2.topicmap import TopicMap
from ingest.rows import TableFiles
from ingest.tally import Tally
from pipeline.errors import DppError

ENCODING_PREFIX = "ros2:"
"""frames.encoding of a ROS 2 frame: ``ros2:Image:<encoding>`` or ``ros2:CompressedImage:<format>``."""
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


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _field(msg, dotted: str):
    v = msg
    for part in dotted.split("."):
        v = getattr(v, part)
    return v


class _Ros2Extractor(ScanPass):
    failures = (MapError, DppError)

    def __init__(self, path: str, out_dir: str, token: str, size: int, mtime_ns: int, tmap: TopicMap) -> None:
        super().__init__(path, out_dir, token, size, mtime_ns)
        self.map = tmap
        self.map_sha256 = tmap.sha256  # joins the run_id
        self.ts = None
        self.known_types: set[str] = set()
        self.channels: dict[int, tuple | None] = {}  # id -> (topic, msgtype, role, key, camera, source, offset)
        self.topics_seen: dict[str, str] = {}  # topic -> msgtype
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.tally = Tally()  # messages per topic, log-time range, time order
        self.rows: dict[str, list] = {}  # role -> list of row tuples (raw times, before t0)
        self.frames: list = []  # (camera, t, chunk_offset, message_offset, size, encoding)
        self.calib: dict[str, list] = {"left": [], "right": []}
        self.static_tf: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
        self.joint_index: dict[tuple, tuple] = {}
        self.unmapped: dict[int, str] = {}
        self.files = TableFiles(out_dir, token, self.res)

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
            raise MapError(f"{where}: message encoding {rec.message_encoding!r}, expected 'cdr' (a ROS 2 bag)")
        ts = self._types()
        if msgtype not in self.known_types:
            if schema is None or schema.encoding not in ("ros2msg", "ros2idl"):
                raise MapError(f"{where}: type {msgtype!r} is unknown and the bag has no ros2msg/ros2idl "
                                "definition of it")
            from rosbags.typesys import get_types_from_idl, get_types_from_msg

            ts = self._types(own=True)
            text = bytes(schema.data).decode("utf-8", "replace")
            try:
                types = get_types_from_msg(text, msgtype) if schema.encoding == "ros2msg" else \
                    get_types_from_idl(text)
                ts.register(types)
            except Exception as exc:  # rosbags' TypesysError and parse errors
                raise MapError(f"{where}: cannot register type {msgtype} from the bag's definition ({exc})") from None
            self.known_types = set(ts.types)
        base = role.split(":")[0]
        allowed = _ROLE_TYPES.get(base)
        if allowed is not None and msgtype not in allowed:
            raise MapError(f"{where}: type {msgtype}, expected {' or '.join(allowed)}")
        source, offset = self.map.time_of(rec.topic)
        if source == "header" and base not in ("tf_static", "paddle"):
            fields = getattr(ts.types[msgtype], "__dataclass_fields__", {})
            if "header" not in fields:
                raise MapError(f"{where}: type {msgtype} has no header to take the time from; set "
                                f'[time.topics."{rec.topic}"] source = "log"')
        camera = role.split(":")[1] if ":" in role else ""
        self.channels[rec.id] = (rec.topic, msgtype, base, key, camera, source, offset)

    # -- decoding (phase 1: may raise Undecodable or MapError) -------------------------------

    def _time(self, info, log_time: int, msg) -> int:
        source, offset = info[5], info[6]
        return (_ns(msg.header.stamp) if source == "header" else log_time) + offset

    def _decode(self, cid: int, log_time: int, data, chunk_offset: int, off: int, where: str):
        info = self.channels.get(cid, False)
        if info is False:
            raise Undecodable(f"message on channel id {cid} before its channel record ({where})")
        if info is None:
            return None
        topic, msgtype, role, key = info[:4]
        try:
            msg = self.ts.deserialize_cdr(data, msgtype)
        except Exception as exc:  # rosbags raises assorted errors on bad CDR
            raise Undecodable(f"undecodable {msgtype} message on {topic} at log time {log_time} ns "
                               f"({type(exc).__name__}: {exc}; {where})") from None
        try:
            return self._row(info, log_time, msg, chunk_offset, off, len(data))
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise MapError(f"topic {topic} (map key {key}): a {msgtype} message does not carry what the map "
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
                    raise MapError(f"topic {topic} (map key {key}): image encoding {msg.encoding!r} is not "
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
                    raise MapError(f"topic {topic} (map key joints.names): joint name(s) {missing} not in the "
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
                raise MapError(f"topic {topic} (map key microphone.field): field {self.map.mic_field!r} of "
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

    def _accept(self, item, log_time: int) -> None:
        tally = self.tally
        tally.time(log_time)
        role, topic, row = item
        tally.msg_count[topic] = tally.msg_count.get(topic, 0) + 1
        if role == "tf_static":
            for parent, child, tr in row:
                self.static_tf[child] = (parent, np.array([tr.translation.x, tr.translation.y, tr.translation.z]),
                                         quaternion_to_rotation(tr.rotation.x, tr.rotation.y, tr.rotation.z,
                                                                tr.rotation.w))
            return
        if role == "paddle":
            for t, pose in row:
                tally.check_order(topic, t)
                self.rows.setdefault(role, []).append((t, *pose))
            return
        t = row[1] if role in ("image", "info", "blobs") else row[0]
        tally.check_order(topic, t)
        if role == "image":
            self.frames.append(row)
        elif role == "info":
            cams = self.calib[row[0]]
            if not cams or cams[-1][2:] != row[2:]:  # a camera_info per frame: keep the changes only
                cams.append(row)
        else:
            self.rows.setdefault(role, []).append(row)

    def _unmapped_message(self, cid: int) -> None:
        topic = self.unmapped.get(cid, f"channel id {cid}")
        self.tally.other[topic] = self.tally.other.get(topic, 0) + 1

    # -- records --------------------------------------------------------------------------------

    def on_chunk(self, unit: ChunkUnit) -> str | None:
        items = []
        where = f"chunk at byte {unit.offset}"

        def message(rec: tuple) -> None:
            cid, log_time, off, size = rec
            items.append((self._decode(cid, log_time, unit.data[off:off + size], unit.offset, off, where), log_time,
                          cid))

        error = self.decode_chunk(unit, message)
        if error is not None:
            return error
        for item, log_time, cid in items:
            if item is None:
                self._unmapped_message(cid)
                self.tally.time(log_time)
            else:
                self._accept(item, log_time)
        return None

    def on_message(self, unit: MessageUnit) -> str | None:
        try:
            item = self._decode(unit.channel_id, unit.log_time_ns, unit.data, -1, unit.offset, f"file byte {unit.offset}")
        except Undecodable as exc:
            return str(exc)
        if item is None:
            self._unmapped_message(unit.channel_id)
        else:
            self._accept(item, unit.log_time_ns)
        return None

    def on_channel(self, rec: ChannelRec) -> None:
        self._register(rec)

    def on_metadata(self, rec: MetadataRec) -> None:
        self.metadata[rec.name] = dict(rec.metadata)

    def on_header(self, rec: Header) -> None:
        self.profile, self.library = rec.profile, rec.library
        if rec.profile != "ros2":
            raise MapError(f"not a ROS 2 bag (MCAP profile {rec.profile!r}, expected 'ros2'); "
                           "dpp recordings are ingested without --map")

    def discard(self) -> None:
        self.files.discard()

    # -- concluding -----------------------------------------------------------------------------

    def _missing_topics(self) -> None:
        """Topics the map names but the file lacks: a required one fails a complete file."""
        res = self.res
        for topic, roles in self.map.roles.items():
            if topic in self.topics_seen:
                continue
            role, key = roles[0]
            if role in _REQUIRED_ROLES:
                if res.complete:
                    raise MapError(f"topic {topic} (map key {key}) is not in the bag; its topics are "
                                   f"{', '.join(sorted(self.topics_seen)) or 'none'}")
                res.warnings.append(f"topic {topic} (map key {key}) is not in the part of the bag that was read")
            else:
                res.warnings.append(f"topic {topic} (map key {key}) is not in the bag: table "
                                    f"{_ROLE_TABLE.get(role.split(':')[0], '?')} has no rows from it")
        if self.map.episodes_source == "gaps" and self.map.gaps_on not in self.topics_seen and res.complete:
            raise MapError(f"topic {self.map.gaps_on} (map key episodes.gaps_on) is not in the bag")

    def conclude(self, stop: ScanError | None, undecodable: str | None) -> None:
        res, tally = self.res, self.tally
        res.complete = self.data_ended and undecodable is None
        damaged = classify_stop(res, stop, undecodable, self.data_ended, verified="")
        kept = sum(tally.msg_count.values()) + sum(tally.other.values())
        if self.profile is None and kept == 0:
            raise MapError(f"not an MCAP file ({stop.reason if stop else 'no header'})")
        if kept == 0 and (damaged is not None or res.stopped is not None):
            raise MapError(damaged if damaged is not None else f"{res.stopped}: no complete chunk to keep")
        self._missing_topics()
        if damaged is not None:
            res.errors.append(f"{damaged}; kept the {kept} messages before it")
        res.errors.extend(self.section_crc_errors())
        res.warnings.extend(self.section_crc_warnings())
        res.messages_kept = kept
        res.status = "ingested" if res.complete else "partial"
        bag = BagContent(rows=self.rows, frames=self.frames, calib=self.calib, static_tf=self.static_tf,
                         metadata=self.metadata, profile=self.profile, library=self.library,
                         log_min=tally.t_min, log_max=tally.t_max)
        try:
            write_tables(bag, self.map, res, self.files, self.path, self.out_dir)
        except BaseException:
            self.files.wait()  # every write ends before the files are removed
            raise
        self.files.finish()
        for topic, (n, (prev, t)) in sorted(tally.backwards.items()):
            res.warnings.append(f"{topic}: time goes backwards {n} time(s) in arrival order (first: {t} ns after "
                                f"{prev} ns); its rows are sorted by time")
        for topic, n in sorted(tally.other.items()):
            res.warnings.append(f"{topic}: {n} messages on a topic the map does not name (counted, not ingested)")
        for topic in sorted(self.topics_seen):
            role = self.map.roles.get(topic)
            table = _ROLE_TABLE.get(role[0][0].split(":")[0]) if role else None
            res.channels[topic] = {"schema": self.topics_seen[topic], "messages": tally.msg_count.get(topic, 0)
                                   + tally.other.get(topic, 0), "samples": tally.msg_count.get(topic, 0),
                                   "declared_messages": None, "declared_samples": None, "table": table,
                                   "map_key": role[0][1] if role else None}


def extract_ros2(path: str, out_dir: str, token: str, topic_map: TopicMap) -> Extraction:
    """Read one ROS 2 bag file (MCAP) with ``topic_map`` and write its tables' rows to
    temporary files under ``out_dir``. Never raises for a bad file (see the module docstring)."""
    refuse = ("a rosbag2 sqlite3 file (.db3): dpp reads MCAP bags; convert it first (ros2 bag convert, or "
              "rosbags-convert) to MCAP storage") if path.lower().endswith(".db3") else None
    return run_file(path, lambda size, mtime_ns: _Ros2Extractor(path, out_dir, token, size, mtime_ns, topic_map),
                    refuse)


__all__ = ["ENCODING_PREFIX", "IMAGE_ENCODINGS", "extract_ros2"]
