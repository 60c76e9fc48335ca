"""The topic map: which topics of a ROS 2 bag hold what dpp needs (``dpp ingest --map``).

A TOML file, validated declaratively (``SPEC``, ingest.ros2.mapspec) like the simulator configuration: an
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
import os
import tomllib
from typing import Any

from ingest.ros2.mapspec import SPEC, TIME_SOURCES, Key, check, fail, section
from pipeline.errors import ConfigError

MAP_VERSION = 1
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


def _config_json(text: str, source: str) -> str:
    """The JSON text of the simulator-format configuration ``text`` (ConfigError naming ``source``).
    It describes the real rig the bag was recorded on, which is not simulated: read without
    the simulator's own limits (pipeline.params.config_from_dict runnable=False: a camera
    latency beyond the simulated loop's joint ring, 126 ms at 1 kHz, is a rig's to have; a
    rig's LiveObserver.of(cfg) sizes its ring for it, and a simulation of it is refused)."""
    from pipeline.params import config_from_toml

    from ingest.stages.simulate import config_json

    try:
        return config_json(config_from_toml(text, source=source, runnable=False))
    except ConfigError as exc:
        raise ConfigError(str(exc)) from None


def _thresholds_json(text: str, source: str) -> str:
    """``text`` checked to be a thresholds file (a ThresholdsError becomes a ConfigError)."""
    from pipeline.errors import ThresholdsError

    from ingest.thresholds import ThresholdsFile

    try:
        ThresholdsFile.from_text(text, source)
    except ThresholdsError as exc:
        raise ConfigError(str(exc)) from None
    return text


def _run(path: str, data: dict, base: str, digest) -> dict[str, Any]:
    """The [run] section with the configuration and thresholds files read, checked and
    added to ``digest``, as "config_json" and "thresholds_json" ("" without them)."""
    run = section(path, "run", data.get("run", {}), SPEC["run"], base)
    for key in ("config", "thresholds"):
        if run[key] is not None:
            digest.update(b"\0" + key.encode() + b"\0" + run[key].encode("utf-8"))
    run["config_json"] = "" if run["config"] is None else _config_json(run["config"], f"{path} run.config")
    run["thresholds_json"] = "" if run["thresholds"] is None else _thresholds_json(run["thresholds"],
                                                                                 f"{path} run.thresholds")
    return run


def _times(path: str, data: dict, base: str) -> tuple[dict[str, Any], dict[str, tuple]]:
    """The [time] section and its per-topic (source, offset_ns) from [time.topics]."""
    time_t = data.get("time", {})
    if not isinstance(time_t, dict):
        raise fail(path, "time", "a table of keys", time_t)
    topics_t = time_t.get("topics", {})
    time_s = section(path, "time", {k: v for k, v in time_t.items() if k != "topics"}, SPEC["time"], base)
    if not isinstance(topics_t, dict):
        raise fail(path, "time.topics", "a table of topics", topics_t)
    topic_times = {}
    for topic, t in topics_t.items():
        where = f'time.topics."{topic}"'
        check(path, where, Key("topic"), topic, base)
        s = section(path, where, t, SPEC["time.topics.*"], base)
        topic_times[topic] = (s["source"], int(round(s["offset_s"] * 1e9)))
    return time_s, topic_times


def _cameras(path: str, data: dict, base: str) -> dict[str, CameraMap]:
    cams_t = data["cameras"]
    if not isinstance(cams_t, dict):
        raise fail(path, "cameras", "a table with [cameras.left] and [cameras.right]", cams_t)
    for name in cams_t:
        if name not in ("left", "right"):
            raise ConfigError(f"{path}: key 'cameras.{name}' is unknown; the cameras are 'left' and 'right'")
    cameras = {}
    for name in ("left", "right"):
        if name not in cams_t:
            raise ConfigError(f"{path}: section [cameras.{name}] is missing")
        c = section(path, f"cameras.{name}", cams_t[name], SPEC["cameras.*"], base)
        cameras[name] = CameraMap(name, c["image"], c["info"], c["frame"], c["rotation"], c["translation"])
    return cameras


def _roles(path: str, s: dict[str, Any]) -> dict[str, tuple]:
    """topic -> ((role, map key), ...) of every topic the checked sections ``s`` name;
    a topic named by two keys is refused (but /tf may carry both the extrinsics and the
    paddle)."""
    roles: dict[str, list[tuple[str, str]]] = {}

    def role(topic: str | None, name: str, key: str) -> None:
        if topic is not None:
            roles.setdefault(topic, []).append((name, key))

    for name, c in s["cameras"].items():
        role(c.image, f"image:{name}", f"cameras.{name}.image")
        role(c.info, f"info:{name}", f"cameras.{name}.info")
    if s["extrinsics"]["source"] == "tf_static":
        role(s["extrinsics"]["topic"], "tf_static", "extrinsics.topic")
    role(s["joints"]["topic"], "joints", "joints.topic")
    role(s["joints"]["reference_topic"], "joints_ref", "joints.reference_topic")
    if s["paddle"] is not None:
        role(s["paddle"][0], "paddle", "paddle.topic")
    role(s["mic"]["topic"], "mic", "microphone.topic")
    for key in ("estimate", "mode", "control_input"):
        role(s["online"][key], key, f"online.{key}")
    for cam in ("left", "right"):
        role(s["blobs"][cam], f"blobs:{cam}", f"blobs.{cam}")
    for key in ("state", "impacts", "pokes"):
        role(s["truth"][key], f"truth_{key}", f"truth.{key}")
    if s["episodes"]["source"] == "topic":
        role(s["episodes"]["topic"], "episodes", "episodes.topic")
    for topic, rs in roles.items():
        if len(rs) > 1 and not all(r[0] in ("tf_static", "paddle") for r in rs):
            raise ConfigError(f"{path}: topic {topic} is named by more than one key "
                              f"({', '.join(k for _r, k in rs)}); a topic holds one kind of data")
    return {t: tuple(rs) for t, rs in roles.items()}


def _sections(path: str, data: dict, base: str) -> dict[str, Any]:
    """The sections after [run] and [time], checked, with their cross-key rules."""
    s: dict[str, Any] = {"cameras": _cameras(path, data, base)}
    s["extrinsics"] = ext = section(path, "extrinsics", data.get("extrinsics", {}), SPEC["extrinsics"], base)
    if ext["source"] == "map":
        for name, c in s["cameras"].items():
            for key in ("rotation", "translation"):
                if getattr(c, key) is None:
                    raise ConfigError(f"{path}: key 'cameras.{name}.{key}' is missing (extrinsics.source = 'map')")
    s["joints"] = section(path, "joints", data["joints"], SPEC["joints"], base)
    s["paddle"] = None
    if "paddle" in data:
        p = section(path, "paddle", data["paddle"], SPEC["paddle"], base)
        s["paddle"] = (p["topic"], p["parent"], p["child"])
    s["mic"] = mic = section(path, "microphone", data["microphone"], SPEC["microphone"], base) \
        if "microphone" in data else {"topic": None, "field": "amplitude"}
    if not all(part.isidentifier() for part in mic["field"].split(".")):
        raise fail(path, "microphone.field", "a field name or dotted path (e.g. 'amplitude' or 'data')", mic["field"])
    for name in ("online", "blobs", "truth"):
        s[name] = section(path, name, data.get(name, {}), SPEC[name], base)
    s["episodes"] = eps = section(path, "episodes", data["episodes"], SPEC["episodes"], base)
    need = {"topic": "topic", "gaps": "gaps_on", "times": "times"}[eps["source"]]
    if eps[need] is None:
        raise ConfigError(f"{path}: key 'episodes.{need}' is missing (episodes.source = '{eps['source']}')")
    cams = s["cameras"].values()
    named = {c.image for c in cams} | {c.info for c in cams} | {
        s["joints"]["topic"], s["joints"]["reference_topic"], mic["topic"], *s["online"].values(),
        *s["blobs"].values(), *s["truth"].values()}
    if eps["source"] == "gaps" and eps["gaps_on"] not in named:
        raise fail(path, "episodes.gaps_on", "a topic the map names elsewhere (images, joints, microphone, "
                   "online, blobs or truth)", eps["gaps_on"])
    return s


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
        raise fail(path, "version", f"{MAP_VERSION} (the topic map format version)", data.get("version"))
    for name in REQUIRED_SECTIONS:
        if name not in data:
            raise ConfigError(f"{path}: section [{name}] is missing")
    run = _run(path, data, base, digest)
    time_s, topic_times = _times(path, data, base)
    s = _sections(path, data, base)
    roles = _roles(path, s)
    joints, eps, ext = s["joints"], s["episodes"], s["extrinsics"]
    return TopicMap(
        path=os.path.abspath(path) if path != "<map>" else path, sha256=digest.hexdigest(), source=run["source"],
        seed=run["seed"], from_bag=run["from_bag"], config_json=run["config_json"],
        thresholds_json=run["thresholds_json"], world_frame=time_s["world_frame"], default_time=time_s["default"],
        topic_times=topic_times, cameras=s["cameras"], extrinsics_source=ext["source"], extrinsics_topic=ext["topic"],
        joints_topic=joints["topic"], joint_names=joints["names"], joints_reference_topic=joints["reference_topic"],
        paddle=s["paddle"], mic_topic=s["mic"]["topic"], mic_field=s["mic"]["field"],
        online={k: v for k, v in s["online"].items() if v is not None},
        blobs={k: v for k, v in s["blobs"].items() if v is not None},
        truth={k: v for k, v in s["truth"].items() if v is not None},
        episodes_source=eps["source"], episodes_topic=eps["topic"], gaps_on=eps["gaps_on"], gap_s=eps["gap_s"],
        min_duration_s=eps["min_duration_s"], episode_times=eps["times"] or (), roles=roles,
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
            changes["config_json"] = _config_json(text, path)
        else:
            changes["thresholds_json"] = _thresholds_json(text, path)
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


__all__ = ["CameraMap", "MAP_VERSION", "SPEC", "TIME_SOURCES", "TopicMap", "load_map", "parse_map", "with_run_files"]
