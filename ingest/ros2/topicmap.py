"""The topic map: which topics of a ROS 2 bag hold what dpp needs (``dpp ingest --map``).

A TOML file, validated declaratively (``SPEC``) like the simulator configuration: an
unknown key, a wrong type or a value out of range is refused with a ConfigError naming
the file, the key, what is expected and what was given. Paths in it are relative to the
map file. ``load_map(path)`` returns a ``TopicMap``; its ``sha256`` covers the map text
and the files it names (configuration, thresholds), and is part of each ROS 2 run's id,
so ingesting a bag again with a changed map replaces the run. See the README section
"ROS 2 bags" and the example ``fixtures/ros2_map.toml`` (packaged as
``dpp/defaults/ros2_map.toml``) for the format::

    version = 1
    [run]          source, config (simulator-format TOML: physics, robot, deployment ...),
                   thresholds (JSON), seed, from_bag (take them from a dpp-exported bag)
    [time]         default ("header" or "log"), world_frame;
                   [time.topics."/topic"] source, offset_s (t_dpp = t_source + offset_s)
    [cameras.left] / [cameras.right]   image, info, frame, rotation (9), translation (3)
    [extrinsics]   source ("tf_static" or "map"), topic
    [joints]       topic, names (phi, theta, psi joint names), reference_topic
    [paddle]       topic, parent, child
    [microphone]   topic, field
    [online]       estimate, mode, control_input
    [blobs]        left, right
    [truth]        state, impacts, pokes
    [episodes]     source ("topic", "gaps" or "times"), topic, gaps_on, gap_s, min_duration_s, times
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import tomllib
from typing import Any, NamedTuple

from pipeline.errors import ConfigError

MAP_VERSION = 1
TIME_SOURCES = ("header", "log")


class Key(NamedTuple):
    kind: str  # str | topic | bool | number | path | names3 | floats9 | floats3 | intervals | choice
    required: bool = False
    default: Any = None
    choices: tuple = ()
    lo: float = -math.inf
    hi: float = math.inf
    help: str = ""


SPEC: dict[str, dict[str, Key]] = {
    "run": {
        "source": Key("choice", False, "rig", ("rig", "sim"), help="rig or sim"),
        "config": Key("path", help="simulator-format TOML with the rig's physics, robot and deployment"),
        "thresholds": Key("path", help="the thresholds file (JSON) the controller ran with"),
        "seed": Key("str", False, "", help="free text kept in runs.seed"),
        "from_bag": Key("bool", False, False, help="take source, seed, configuration, thresholds and the stereo "
                        "calibration from the bag's dpp custom data (bags written by dpp export ros2)"),
    },
    "time": {
        "default": Key("choice", False, "header", TIME_SOURCES, help="time of a message: its header stamp or "
                       "its log time"),
        "world_frame": Key("str", False, "world", help="TF frame of the world (the ball states' frame)"),
    },
    "time.topics.*": {
        "source": Key("choice", False, None, TIME_SOURCES),
        "offset_s": Key("number", False, 0.0, lo=-1e6, hi=1e6, help="added to the topic's times (s)"),
    },
    "cameras.*": {
        "image": Key("topic", True, help="sensor_msgs/Image or sensor_msgs/CompressedImage"),
        "info": Key("topic", True, help="sensor_msgs/CameraInfo"),
        "frame": Key("str", help="TF frame of the camera's optical frame (default: CameraInfo header.frame_id)"),
        "rotation": Key("floats9", help="world -> camera rotation, row-major (extrinsics.source = 'map')"),
        "translation": Key("floats3", help="world -> camera translation, m (extrinsics.source = 'map')"),
    },
    "extrinsics": {
        "source": Key("choice", False, "tf_static", ("tf_static", "map")),
        "topic": Key("topic", False, "/tf_static"),
    },
    "joints": {
        "topic": Key("topic", True, help="sensor_msgs/JointState, measured"),
        "names": Key("names3", True, help="the JointState names of the joints phi, theta, psi, in that order"),
        "reference_topic": Key("topic", help="sensor_msgs/JointState of the joint references (optional)"),
    },
    "paddle": {
        "topic": Key("topic", False, "/tf"),
        "parent": Key("str", False, "world"),
        "child": Key("str", True),
    },
    "microphone": {
        "topic": Key("topic", True),
        "field": Key("str", False, "amplitude", help="numeric field of the message (dotted path)"),
    },
    "online": {
        "estimate": Key("topic", help="dpp_msgs/BallState: the online observer's estimate"),
        "mode": Key("topic", help="dpp_msgs/ControllerMode: the live controller's mode"),
        "control_input": Key("topic", help="dpp_msgs/ControlInput"),
    },
    "blobs": {"left": Key("topic"), "right": Key("topic")},
    "truth": {"state": Key("topic"), "impacts": Key("topic"), "pokes": Key("topic")},
    "episodes": {
        "source": Key("choice", True, None, ("topic", "gaps", "times")),
        "topic": Key("topic", help="dpp_msgs/EpisodeMarker (source = 'topic')"),
        "gaps_on": Key("topic", help="episodes are the stretches of this topic without a gap longer than gap_s"),
        "gap_s": Key("number", False, 0.5, lo=1e-3, hi=1e6),
        "min_duration_s": Key("number", False, 0.0, lo=0.0, hi=1e6),
        "times": Key("intervals", help="[[start_s, end_s], ...] in s since the bag's first message"),
    },
}
_TOP = {"version", "run", "time", "cameras", "extrinsics", "joints", "paddle", "microphone", "online", "blobs",
        "truth", "episodes"}
REQUIRED_SECTIONS = ("cameras", "joints", "episodes")


@dataclasses.dataclass(frozen=True)
class CameraMap:
    name: str
    image: str
    info: str
    frame: str | None
    rotation: tuple | None
    translation: tuple | None


@dataclasses.dataclass(frozen=True)
class TopicMap:
    """A validated topic map (see the module docstring). ``roles``: topic -> (role, map key)
    of every topic the map names; ``time``: topic -> (source, offset_ns)."""

    path: str
    sha256: str
    source: str
    seed: str
    from_bag: bool
    config_json: str
    thresholds_json: str
    world_frame: str
    default_time: str
    topic_times: dict
    cameras: dict
    extrinsics_source: str
    extrinsics_topic: str
    joints_topic: str
    joint_names: tuple
    joints_reference_topic: str | None
    paddle: tuple | None  # (topic, parent, child)
    mic_topic: str | None
    mic_field: str
    online: dict  # estimate / mode / control_input -> topic
    blobs: dict  # camera -> topic
    truth: dict  # state / impacts / pokes -> topic
    episodes_source: str
    episodes_topic: str | None
    gaps_on: str | None
    gap_s: float
    min_duration_s: float
    episode_times: tuple
    roles: dict

    def time_of(self, topic: str) -> tuple[str, int]:
        """(time source, clock offset in ns) of ``topic``."""
        src, off = self.topic_times.get(topic, (None, 0))
        return (src or self.default_time), off


def _fail(path: str, key: str, expected: str, got: Any) -> ConfigError:
    return ConfigError(f"{path}: key '{key}': expected {expected}, got {got!r}")


def _check(path: str, where: str, spec: Key, value: Any, base: str) -> Any:
    k = spec.kind
    if k in ("str", "topic", "path", "choice"):
        if not isinstance(value, str):
            raise _fail(path, where, "a string" if k != "topic" else "a topic name starting with '/'", value)
        if k == "topic" and not (value.startswith("/") and len(value) > 1 and " " not in value):
            raise _fail(path, where, "a topic name starting with '/'", value)
        if k == "choice" and value not in spec.choices:
            raise _fail(path, where, f"one of {', '.join(map(repr, spec.choices))}", value)
        if k == "path":
            full = value if os.path.isabs(value) else os.path.join(base, value)
            try:
                with open(full, encoding="utf-8") as f:
                    return f.read()
            except OSError as exc:
                raise ConfigError(f"{path}: key '{where}': cannot read {full} ({exc.strerror})") from None
        return value
    if k == "bool":
        if not isinstance(value, bool):
            raise _fail(path, where, "true or false", value)
        return value
    if k == "number":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _fail(path, where, "a finite number", value)
        if not spec.lo <= value <= spec.hi:
            raise _fail(path, where, f"a number in [{spec.lo:g}, {spec.hi:g}]", value)
        return float(value)
    if k == "names3":
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, str) and v for v in value)
                and len(set(value)) == 3):
            raise _fail(path, where, "a list of 3 distinct joint names (phi, theta, psi)", value)
        return tuple(value)
    if k in ("floats9", "floats3"):
        n = 9 if k == "floats9" else 3
        if not (isinstance(value, list) and len(value) == n and all(
                not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in value)):
            raise _fail(path, where, f"a list of {n} finite numbers", value)
        return tuple(float(v) for v in value)
    if k == "intervals":
        ok = isinstance(value, list) and len(value) > 0
        for item in value if ok else ():
            if not (isinstance(item, list) and len(item) == 2 and all(
                    not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in item)
                    and item[0] < item[1]):
                ok = False
        if ok:
            starts = [float(a) for a, _b in value]
            ok = all(value[i][1] <= value[i + 1][0] for i in range(len(value) - 1)) and starts == sorted(starts)
        if not ok:
            raise _fail(path, where, "a non-empty list of [start_s, end_s] pairs, start < end, in order and "
                        "not overlapping", value)
        return tuple((float(a), float(b)) for a, b in value)
    raise AssertionError(k)


def _section(path: str, name: str, table: Any, spec: dict[str, Key], base: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise _fail(path, name, "a table of keys", table)
    for key in table:
        if key not in spec:
            raise ConfigError(f"{path}: key '{name}.{key}' is unknown; allowed keys in [{name}]: {', '.join(spec)}")
    out = {}
    for key, s in spec.items():
        if key in table:
            out[key] = _check(path, f"{name}.{key}", s, table[key], base)
        elif s.required:
            raise ConfigError(f"{path}: key '{name}.{key}' is missing ({s.help or s.kind})")
        else:
            out[key] = s.default
    return out


def parse_map(text: str, path: str = "<map>", base: str | None = None) -> TopicMap:
    """Validate the TOML ``text`` of a topic map; ``path`` names it in errors, ``base`` is the
    folder its relative paths start from (default: the folder of ``path``)."""
    base = base if base is not None else os.path.dirname(os.path.abspath(path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    digest = hashlib.sha256(text.encode("utf-8"))
    for key in data:
        if key not in _TOP:
            raise ConfigError(f"{path}: key '{key}' is unknown; allowed top-level keys: {', '.join(sorted(_TOP))}")
    if data.get("version") != MAP_VERSION:
        raise _fail(path, "version", f"{MAP_VERSION} (the topic map format version)", data.get("version"))
    for name in REQUIRED_SECTIONS:
        if name not in data:
            raise ConfigError(f"{path}: section [{name}] is missing")
    run = _section(path, "run", data.get("run", {}), SPEC["run"], base)
    for key in ("config", "thresholds"):
        if run[key] is not None:
            digest.update(b"\0" + key.encode() + b"\0" + run[key].encode("utf-8"))
    config_json = ""
    if run["config"] is not None:
        from pipeline.params import config_from_toml

        from ingest.stages.simulate import config_json as to_json

        try:
            config_json = to_json(config_from_toml(run["config"], source=f"{path} run.config"))
        except ConfigError as exc:
            raise ConfigError(str(exc)) from None
    thresholds_json = ""
    if run["thresholds"] is not None:
        from pipeline.errors import ThresholdsError

        from ingest.thresholds import ThresholdsFile

        try:
            ThresholdsFile.from_text(run["thresholds"], f"{path} run.thresholds")
        except ThresholdsError as exc:
            raise ConfigError(str(exc)) from None
        thresholds_json = run["thresholds"]
    time_t = data.get("time", {})
    if not isinstance(time_t, dict):
        raise _fail(path, "time", "a table of keys", time_t)
    topics_t = time_t.get("topics", {})
    time_s = _section(path, "time", {k: v for k, v in time_t.items() if k != "topics"}, SPEC["time"], base)
    if not isinstance(topics_t, dict):
        raise _fail(path, "time.topics", "a table of topics", topics_t)
    topic_times = {}
    for topic, t in topics_t.items():
        where = f'time.topics."{topic}"'
        _check(path, where, Key("topic"), topic, base)
        s = _section(path, where, t, SPEC["time.topics.*"], base)
        topic_times[topic] = (s["source"], int(round(s["offset_s"] * 1e9)))
    cams_t = data["cameras"]
    if not isinstance(cams_t, dict):
        raise _fail(path, "cameras", "a table with [cameras.left] and [cameras.right]", cams_t)
    cameras = {}
    for name in cams_t:
        if name not in ("left", "right"):
            raise ConfigError(f"{path}: key 'cameras.{name}' is unknown; the cameras are 'left' and 'right'")
    for name in ("left", "right"):
        if name not in cams_t:
            raise ConfigError(f"{path}: section [cameras.{name}] is missing")
        c = _section(path, f"cameras.{name}", cams_t[name], SPEC["cameras.*"], base)
        cameras[name] = CameraMap(name, c["image"], c["info"], c["frame"], c["rotation"], c["translation"])
    ext = _section(path, "extrinsics", data.get("extrinsics", {}), SPEC["extrinsics"], base)
    if ext["source"] == "map":
        for name, c in cameras.items():
            for key in ("rotation", "translation"):
                if getattr(c, key) is None:
                    raise ConfigError(f"{path}: key 'cameras.{name}.{key}' is missing (extrinsics.source = 'map')")
    joints = _section(path, "joints", data["joints"], SPEC["joints"], base)
    paddle = None
    if "paddle" in data:
        p = _section(path, "paddle", data["paddle"], SPEC["paddle"], base)
        paddle = (p["topic"], p["parent"], p["child"])
    mic = _section(path, "microphone", data["microphone"], SPEC["microphone"], base) if "microphone" in data \
        else {"topic": None, "field": "amplitude"}
    if not all(part.isidentifier() for part in mic["field"].split(".")):
        raise _fail(path, "microphone.field", "a field name or dotted path (e.g. 'amplitude' or 'data')", mic["field"])
    online = _section(path, "online", data.get("online", {}), SPEC["online"], base)
    blobs = _section(path, "blobs", data.get("blobs", {}), SPEC["blobs"], base)
    truth = _section(path, "truth", data.get("truth", {}), SPEC["truth"], base)
    eps = _section(path, "episodes", data["episodes"], SPEC["episodes"], base)
    need = {"topic": "topic", "gaps": "gaps_on", "times": "times"}[eps["source"]]
    if eps[need] is None:
        raise ConfigError(f"{path}: key 'episodes.{need}' is missing (episodes.source = '{eps['source']}')")

    roles: dict[str, list[tuple[str, str]]] = {}
    named = {c.image for c in cameras.values()} | {c.info for c in cameras.values()} | {
        joints["topic"], joints["reference_topic"], mic["topic"], *online.values(), *blobs.values(), *truth.values()}
    if eps["source"] == "gaps" and eps["gaps_on"] not in named:
        raise _fail(path, "episodes.gaps_on", "a topic the map names elsewhere (images, joints, microphone, "
                    "online, blobs or truth)", eps["gaps_on"])

    def role(topic: str | None, name: str, key: str) -> None:
        if topic is not None:
            roles.setdefault(topic, []).append((name, key))

    for name, c in cameras.items():
        role(c.image, f"image:{name}", f"cameras.{name}.image")
        role(c.info, f"info:{name}", f"cameras.{name}.info")
    if ext["source"] == "tf_static":
        role(ext["topic"], "tf_static", "extrinsics.topic")
    role(joints["topic"], "joints", "joints.topic")
    role(joints["reference_topic"], "joints_ref", "joints.reference_topic")
    if paddle is not None:
        role(paddle[0], "paddle", "paddle.topic")
    role(mic["topic"], "mic", "microphone.topic")
    for key in ("estimate", "mode", "control_input"):
        role(online[key], key, f"online.{key}")
    for cam in ("left", "right"):
        role(blobs[cam], f"blobs:{cam}", f"blobs.{cam}")
    for key in ("state", "impacts", "pokes"):
        role(truth[key], f"truth_{key}", f"truth.{key}")
    if eps["source"] == "topic":
        role(eps["topic"], "episodes", "episodes.topic")
    for topic, rs in roles.items():
        if len(rs) > 1 and not all(r[0] in ("tf_static", "paddle") for r in rs):
            raise ConfigError(f"{path}: topic {topic} is named by more than one key "
                              f"({', '.join(k for _r, k in rs)}); a topic holds one kind of data")
    return TopicMap(
        path=os.path.abspath(path) if path != "<map>" else path, sha256=digest.hexdigest(), source=run["source"],
        seed=run["seed"], from_bag=run["from_bag"], config_json=config_json, thresholds_json=thresholds_json,
        world_frame=time_s["world_frame"], default_time=time_s["default"], topic_times=topic_times,
        cameras=cameras, extrinsics_source=ext["source"], extrinsics_topic=ext["topic"],
        joints_topic=joints["topic"], joint_names=joints["names"], joints_reference_topic=joints["reference_topic"],
        paddle=paddle, mic_topic=mic["topic"], mic_field=mic["field"],
        online={k: v for k, v in online.items() if v is not None},
        blobs={k: v for k, v in blobs.items() if v is not None},
        truth={k: v for k, v in truth.items() if v is not None},
        episodes_source=eps["source"], episodes_topic=eps["topic"], gaps_on=eps["gaps_on"], gap_s=eps["gap_s"],
        min_duration_s=eps["min_duration_s"], episode_times=eps["times"] or (),
        roles={t: tuple(rs) for t, rs in roles.items()},
    )


def with_run_files(tmap: TopicMap, config: str | None = None, thresholds: str | None = None) -> TopicMap:
    """``tmap`` with the run configuration and/or thresholds file given on the command line
    (``dpp ingest --map M --config C --thresholds T``) instead of the map's ``[run]`` keys."""
    changes: dict[str, Any] = {}
    digest = hashlib.sha256(tmap.sha256.encode())
    for flag, path in (("--config", config), ("--thresholds", thresholds)):
        if path is None:
            continue
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as exc:
            raise ConfigError(f"{flag} {path}: cannot read the file ({exc.strerror})") from None
        digest.update(b"\0" + flag.encode() + b"\0" + text.encode("utf-8"))
        if flag == "--config":
            from pipeline.params import config_from_toml

            from ingest.stages.simulate import config_json as to_json

            changes["config_json"] = to_json(config_from_toml(text, source=path))
        else:
            from pipeline.errors import ThresholdsError

            from ingest.thresholds import ThresholdsFile

            try:
                ThresholdsFile.from_text(text, path)
            except ThresholdsError as exc:
                raise ConfigError(str(exc)) from None
            changes["thresholds_json"] = text
    if not changes:
        return tmap
    return dataclasses.replace(tmap, sha256=digest.hexdigest(), **changes)


def load_map(path: str | os.PathLike) -> TopicMap:
    """Read and validate the topic map at ``path`` (ConfigError naming the file and key)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise ConfigError(f"--map {path}: cannot read the topic map ({exc.strerror})") from None
    return parse_map(text, path)


__all__ = ["CameraMap", "MAP_VERSION", "SPEC", "TopicMap", "load_map", "parse_map", "with_run_files"]
