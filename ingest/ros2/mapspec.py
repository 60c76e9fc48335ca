"""The keys of a topic map, declared once (``SPEC``), and their checker.

Each key is a ``Key``: its kind (what values it takes), whether it is required, its
default, its choices or range and a help text. ``section(path, name, table, spec, base)``
checks one TOML table against its keys: an unknown key, a wrong type or a value out of
range is a ConfigError naming the file, the key, what is expected and what was given;
a ``path`` key is read (relative to ``base``) and stands for the file's text.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, NamedTuple

from pipeline.errors import ConfigError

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


def fail(path: str, key: str, expected: str, got: Any) -> ConfigError:
    """The error of a key whose value is not what was expected."""
    return ConfigError(f"{path}: key '{key}': expected {expected}, got {got!r}")


def _finite(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _text(path: str, where: str, spec: Key, value: Any, base: str) -> Any:
    """str, topic, path and choice keys."""
    k = spec.kind
    if not isinstance(value, str):
        raise fail(path, where, "a string" if k != "topic" else "a topic name starting with '/'", value)
    if k == "topic" and not (value.startswith("/") and len(value) > 1 and " " not in value):
        raise fail(path, where, "a topic name starting with '/'", value)
    if k == "choice" and value not in spec.choices:
        raise fail(path, where, f"one of {', '.join(map(repr, spec.choices))}", value)
    if k == "path":
        full = value if os.path.isabs(value) else os.path.join(base, value)
        try:
            with open(full, encoding="utf-8") as f:
                return f.read()
        except OSError as exc:
            raise ConfigError(f"{path}: key '{where}': cannot read {full} ({exc.strerror})") from None
    return value


def _bool(path: str, where: str, spec: Key, value: Any, base: str) -> bool:
    if not isinstance(value, bool):
        raise fail(path, where, "true or false", value)
    return value


def _number(path: str, where: str, spec: Key, value: Any, base: str) -> float:
    if not _finite(value):
        raise fail(path, where, "a finite number", value)
    if not spec.lo <= value <= spec.hi:
        raise fail(path, where, f"a number in [{spec.lo:g}, {spec.hi:g}]", value)
    return float(value)


def _names3(path: str, where: str, spec: Key, value: Any, base: str) -> tuple:
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, str) and v for v in value)
            and len(set(value)) == 3):
        raise fail(path, where, "a list of 3 distinct joint names (phi, theta, psi)", value)
    return tuple(value)


def _floats(path: str, where: str, spec: Key, value: Any, base: str) -> tuple:
    """floats9 and floats3 keys."""
    n = 9 if spec.kind == "floats9" else 3
    if not (isinstance(value, list) and len(value) == n and all(_finite(v) for v in value)):
        raise fail(path, where, f"a list of {n} finite numbers", value)
    return tuple(float(v) for v in value)


def _intervals(path: str, where: str, spec: Key, value: Any, base: str) -> tuple:
    ok = isinstance(value, list) and len(value) > 0
    for item in value if ok else ():
        if not (isinstance(item, list) and len(item) == 2 and all(_finite(v) for v in item) and item[0] < item[1]):
            ok = False
    if ok:
        starts = [float(a) for a, _b in value]
        ok = all(value[i][1] <= value[i + 1][0] for i in range(len(value) - 1)) and starts == sorted(starts)
    if not ok:
        raise fail(path, where, "a non-empty list of [start_s, end_s] pairs, start < end, in order and "
                   "not overlapping", value)
    return tuple((float(a), float(b)) for a, b in value)


CHECKERS: dict[str, Callable[[str, str, Key, Any, str], Any]] = {
    "str": _text, "topic": _text, "path": _text, "choice": _text, "bool": _bool, "number": _number,
    "names3": _names3, "floats9": _floats, "floats3": _floats, "intervals": _intervals,
}
"""Key kind -> its checker (path, key, Key, value, base folder) -> the value to keep."""


def check(path: str, where: str, spec: Key, value: Any, base: str) -> Any:
    """The value of the key ``where`` checked against ``spec``."""
    return CHECKERS[spec.kind](path, where, spec, value, base)


def section(path: str, name: str, table: Any, spec: dict[str, Key], base: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise fail(path, name, "a table of keys", table)
    for key in table:
        if key not in spec:
            raise ConfigError(f"{path}: key '{name}.{key}' is unknown; allowed keys in [{name}]: {', '.join(spec)}")
    out = {}
    for key, s in spec.items():
        if key in table:
            out[key] = check(path, f"{name}.{key}", s, table[key], base)
        elif s.required:
            raise ConfigError(f"{path}: key '{name}.{key}' is missing ({s.help or s.kind})")
        else:
            out[key] = s.default
    return out
