"""The thin live controller: thresholds file, mode choice and mirror reference per estimate.

Thresholds file (JSON, versioned)::

    {"format": "dpp.thresholds", "version": 1,
     "thresholds": {"k1_jpkg": 1.5, "k2_m": 0.06, "k3_mps": 0.25, "k4_jpkg": 9.0},
     ... optional: "intervals" (object), "evidence" (object), "dataset_sha256" (64 hex
     digits), "dpp_version" (string), "note" (string)}

K1 [J/kg], K2 [m], K3 [m/s], K4 [J/kg] must be finite positive JSON numbers. Unknown or
missing keys, wrong types, duplicate keys, non-standard constants (NaN, Infinity) or
overflowing numbers (1e999) anywhere in the document, and invalid JSON are rejected with a
ThresholdsError naming the key, what was expected and what came (and the file).

``read_thresholds_file`` is the controller's configuration load and the only file access
in pipeline/; everything else here is pure.

``Controller.step`` is memoryless in its mode choice: the mode and the reference depend on
the current estimate only (SCIENCE.md: the automaton re-decides from every estimate). The
one piece of state is the last commanded q_ref, used only as the output of a safe hold when
the estimate is stale.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from .composition import (CompositionError, check_chain, composite_order, default_behaviours,
                          priority_table, validate_thresholds)
from .errors import StateError, ThresholdsError
from .features import HOLD, MODE_NAMES, choose_mode, features
from .mirror import mirror_reference
from .params import Deployment, Physics, Robot, Thresholds

FORMAT = "dpp.thresholds"
VERSION = 1
THRESHOLD_KEYS = Thresholds._fields  # ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")
OPTIONAL_KEYS = ("intervals", "evidence", "dataset_sha256", "dpp_version", "note")
STATE_COMPONENTS = ("x", "y", "z", "xdot", "ydot", "zdot")


# ---------------------------------------------------------------------------- thresholds file

class _Constant:
    """Marker for a non-standard JSON constant (NaN, Infinity, -Infinity)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ThresholdsError(f"key {k!r} appears twice in one JSON object; expected unique keys")
        out[k] = v
    return out


def _scan(value: Any, where: str) -> None:
    """Reject non-finite numbers and non-standard constants anywhere in the document."""
    if isinstance(value, _Constant):
        raise ThresholdsError(f"key {where!r}: expected a finite number, got {value.text} "
                              "(a non-standard JSON constant)")
    if isinstance(value, float) and not math.isfinite(value):
        raise ThresholdsError(f"key {where!r}: expected a finite number, got {value!r} (number overflows float64)")
    if isinstance(value, dict):
        for k, v in value.items():
            _scan(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _scan(v, f"{where}[{i}]")


def _type_name(v: Any) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null",
            int: "number", float: "number"}.get(type(v), type(v).__name__)


def _parse(text: str) -> Thresholds:
    try:
        doc = json.loads(text, object_pairs_hook=_pairs, parse_constant=_Constant)
    except json.JSONDecodeError as exc:
        raise ThresholdsError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno} "
                              f"(char {exc.pos})") from None
    if not isinstance(doc, dict):
        raise ThresholdsError(f"top level: expected a JSON object, got {_type_name(doc)}")
    allowed = ("format", "version", "thresholds", *OPTIONAL_KEYS)
    for key in doc:
        if key not in allowed:
            raise ThresholdsError(f"key {key!r} is unknown; expected only {', '.join(allowed)}")
    for key in ("format", "version", "thresholds"):
        if key not in doc:
            raise ThresholdsError(f"key {key!r} is missing; expected keys format, version, thresholds")
    if doc["format"] != FORMAT or not isinstance(doc["format"], str):
        raise ThresholdsError(f"key 'format': expected {FORMAT!r}, got {doc['format']!r}")
    ver = doc["version"]
    if isinstance(ver, bool) or not isinstance(ver, int) or ver != VERSION:
        raise ThresholdsError(f"key 'version': expected {VERSION} (integer), got {ver!r}; this dpp reads "
                              f"thresholds format version {VERSION} only")
    th = doc["thresholds"]
    if not isinstance(th, dict):
        raise ThresholdsError(f"key 'thresholds': expected an object with keys {', '.join(THRESHOLD_KEYS)}, "
                              f"got {_type_name(th)}")
    for key in th:
        if key not in THRESHOLD_KEYS:
            raise ThresholdsError(f"key 'thresholds.{key}' is unknown; expected only {', '.join(THRESHOLD_KEYS)}")
    values = {}
    for key in THRESHOLD_KEYS:
        where = f"thresholds.{key}"
        if key not in th:
            raise ThresholdsError(f"key {where!r} is missing; expected a finite positive number")
        v = th[key]
        if isinstance(v, _Constant):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v.text} "
                                  "(a non-standard JSON constant)")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r} ({_type_name(v)})")
        if not math.isfinite(v):
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r} "
                                  "(number overflows float64)")
        if not v > 0:
            raise ThresholdsError(f"key {where!r}: expected a finite positive number, got {v!r}")
        values[key] = float(v)
    for key, typ in (("intervals", dict), ("evidence", dict), ("dpp_version", str), ("note", str),
                     ("dataset_sha256", str)):
        if key in doc and not isinstance(doc[key], typ):
            raise ThresholdsError(f"key {key!r}: expected {'an object' if typ is dict else 'a string'}, "
                                  f"got {doc[key]!r} ({_type_name(doc[key])})")
    if "dataset_sha256" in doc:
        s = doc["dataset_sha256"]
        if len(s) != 64 or any(c not in "0123456789abcdef" for c in s):
            raise ThresholdsError(f"key 'dataset_sha256': expected 64 lower-case hex digits, got {s!r}")
    for key in OPTIONAL_KEYS:
        if key in doc:
            _scan(doc[key], key)
    return Thresholds(**values)


def read_thresholds_file(path: str | os.PathLike) -> str:
    """Text of a thresholds file (UTF-8): the controller's configuration load, the only file
    access in pipeline/. Raises ThresholdsError naming the file when it cannot be read."""
    try:
        data = open(os.fspath(path), "rb").read()
    except OSError as exc:
        raise ThresholdsError(f"{os.fspath(path)}: cannot read thresholds file: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ThresholdsError(f"{os.fspath(path)}: not UTF-8 text at byte {exc.start}") from None


def load_thresholds(source: str | os.PathLike) -> tuple[Thresholds, str, str]:
    """Parse and validate a thresholds document -> (Thresholds, format version "1", sha256 hex).

    ``source``: a ``str`` is the JSON text itself; an ``os.PathLike`` (pathlib.Path) is a
    file read with read_thresholds_file (errors then start with the file name). The sha256
    is of the UTF-8 bytes of the text (for a file: its exact bytes)."""
    if isinstance(source, os.PathLike):
        name, text = os.fspath(source), read_thresholds_file(source)
    elif isinstance(source, str):
        name, text = None, source
    else:
        raise ThresholdsError(f"load_thresholds: expected JSON text (str) or a path (os.PathLike), "
                              f"got {type(source).__name__}")
    try:
        th = _parse(text)
    except ThresholdsError as exc:
        if name is None:
            raise
        raise ThresholdsError(f"{name}: {exc}") from None
    return th, str(VERSION), hashlib.sha256(text.encode("utf-8")).hexdigest()


def dump_thresholds(th: Thresholds, extra: dict[str, Any] | None = None) -> str:
    """Thresholds document text (sorted keys, 2-space indent, trailing newline: stable output).

    ``extra`` holds optional keys (intervals, evidence, dataset_sha256, dpp_version, note);
    the result is validated by parsing it back, so only loadable documents are written."""
    validate_thresholds(th)
    extra = dict(extra or {})
    for key in extra:
        if key not in OPTIONAL_KEYS:
            raise ThresholdsError(f"dump_thresholds: key {key!r} is unknown; allowed extra keys: "
                                  f"{', '.join(OPTIONAL_KEYS)}")
    doc = {"format": FORMAT, "version": VERSION,
           "thresholds": {k: float(v) for k, v in th._asdict().items()}, **extra}
    try:
        text = json.dumps(doc, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ThresholdsError(f"dump_thresholds: extra values are not plain finite JSON: {exc}") from None
    _parse(text)
    return text


# ---------------------------------------------------------------------------- controller

@njit(cache=True)
def first_nonfinite(b) -> int:
    """Index of the first NaN/inf component of b, or -1."""
    for i in range(b.shape[0]):
        if not math.isfinite(b[i]):
            return i
    return -1


@njit(cache=True)
def clip_reference(q, qd, limits) -> None:
    """Clip q (3,) [rad] to |q_i| <= limits[i] and qd (3,) [rad/s] to |qd_i| <= limits[3], in
    place. At a clipped joint the rate component pushing further out is set to 0, so that
    qd stays the derivative of the clipped reference."""
    for i in range(3):
        lim = limits[i]
        if q[i] > lim:
            q[i] = lim
            if qd[i] > 0.0:
                qd[i] = 0.0
        elif q[i] < -lim:
            q[i] = -lim
            if qd[i] < 0.0:
                qd[i] = 0.0
        vmax = limits[3]
        if qd[i] > vmax:
            qd[i] = vmax
        elif qd[i] < -vmax:
            qd[i] = -vmax


@njit(cache=True)
def control_kernel(b, dep, phys, bounds, modes, limits, feat, hold):
    """One controller decision for ball estimate b (6,) [m, m/s].

    Writes (eta [J/kg], phi [m], kappa [m/s]) into feat (3,) and returns (mode, q_ref (3,)
    [rad], qd_ref (3,) [rad/s]) clipped by clip_reference. A returned mode < 0 means that
    component -1 - mode of b is not finite (nothing else computed). With hold=True only the
    features are computed and mode HOLD is returned with zero arrays."""
    bad = first_nonfinite(b)
    if bad >= 0:
        return -1 - bad, np.zeros(3), np.zeros(3)
    eta, phi, kap = features(b, dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, phys.gravity_mps2)
    feat[0] = eta
    feat[1] = phi
    feat[2] = kap
    if hold:
        return HOLD, np.zeros(3), np.zeros(3)
    mode = choose_mode(eta, phi, kap, bounds, modes)
    q, qd = mirror_reference(mode, b, dep, phys)
    clip_reference(q, qd, limits)
    return mode, q, qd


@dataclass(frozen=True, slots=True, eq=False)
class ControlOutput:
    """One controller output. q_ref_rad (3,) [rad] and qd_ref_radps (3,) [rad/s] are
    read-only arrays (phi, theta, psi); features eta_jpkg [J/kg], phi_m [m], kappa_mps [m/s]
    of the estimate used; hold=True for the safe hold on a stale estimate (mode HOLD)."""

    mode: int
    mode_name: str
    q_ref_rad: np.ndarray
    qd_ref_radps: np.ndarray
    eta_jpkg: float
    phi_m: float
    kappa_mps: float
    hold: bool


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


_ZEROS = _frozen(np.zeros(3))


class Controller:
    """Composite controller: choose_mode over the backchained priority table, then the mirror
    law of that mode, clipped to the joint limits of ``robot``.

    thresholds: K1..K4 (pipeline.params.Thresholds); max_age_s [s]: largest accepted age
    t_s - estimate_t_s of an estimate before the safe hold. The priority table is built once
    here (composition.composite_order of composition.default_behaviours); when the chain is
    broken the controller still runs that order and lists the broken links in
    ``chain_problems`` (require_chain=True refuses with a CompositionError instead).
    """

    def __init__(self, thresholds: Thresholds, deployment: Deployment = Deployment(),
                 physics: Physics = Physics(), robot: Robot = Robot(), max_age_s: float = 0.05,
                 *, require_chain: bool = False) -> None:
        self.thresholds = validate_thresholds(thresholds)
        if not isinstance(deployment, Deployment) or not isinstance(physics, Physics) \
                or not isinstance(robot, Robot):
            raise TypeError("deployment, physics and robot must be pipeline.params NamedTuples")
        if isinstance(max_age_s, bool) or not isinstance(max_age_s, (int, float)) \
                or not (math.isfinite(max_age_s) and max_age_s >= 0):
            raise ValueError(f"max_age_s: expected a finite number >= 0 [s], got {max_age_s!r}")
        self.deployment = Deployment(*(float(v) for v in deployment))
        self.physics = Physics(*(float(v) for v in physics))
        self.robot = robot
        self.max_age_s = float(max_age_s)
        self.order = composite_order(default_behaviours(self.thresholds, self.deployment, self.physics))
        self.chain_problems = check_chain(self.order)
        if require_chain and self.chain_problems:
            raise CompositionError("composition broken: " + "; ".join(self.chain_problems))
        self.bounds, self.modes = priority_table(self.order)
        self.limits = np.array([robot.phi_max_rad, robot.theta_max_rad, robot.psi_max_rad,
                                robot.joint_speed_max_radps], dtype=np.float64)
        if not (np.all(np.isfinite(self.limits)) and np.all(self.limits >= 0)):
            raise ValueError(f"robot joint limits must be finite and >= 0, got {self.limits.tolist()}")
        self._feat = np.zeros(3)
        self._last_q: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the last commanded q_ref (a later hold then commands zeros)."""
        self._last_q = None

    def step(self, t_s: float, estimate_t_s: float, b: np.ndarray) -> ControlOutput:
        """Output for the ball estimate b (6,) (x, y, z [m], xdot, ydot, zdot [m/s]) taken at
        estimate_t_s [s], at controller time t_s [s].

        Raises StateError for a non-finite component of b (named), for non-finite times and
        for an estimate from the future (t_s < estimate_t_s). An estimate older than
        max_age_s gives the safe hold: mode HOLD, hold=True, q_ref = the last commanded
        q_ref (zeros if none), qd_ref = zeros; the features are those of the stale estimate."""
        if type(b) is not np.ndarray or b.dtype != np.float64 or b.shape != (6,) or not b.flags.c_contiguous:
            b = self._as_state(b)
        age = t_s - estimate_t_s
        if not math.isfinite(age):
            raise StateError(f"times must be finite: t_s={t_s!r}, estimate_t_s={estimate_t_s!r}")
        if age < 0.0:
            raise StateError(f"estimate from the future: estimate_t_s={estimate_t_s!r} s is after "
                             f"t_s={t_s!r} s (age {age!r} s)")
        hold = age > self.max_age_s
        feat = self._feat
        mode, q, qd = control_kernel(b, self.deployment, self.physics, self.bounds, self.modes,
                                     self.limits, feat, hold)
        if mode < 0:
            i = -1 - mode
            raise StateError(f"ball estimate component {STATE_COMPONENTS[i]} is not finite: {float(b[i])!r}")
        if hold:
            q_out = self._last_q if self._last_q is not None else _ZEROS
            return ControlOutput(HOLD, "hold", q_out, _ZEROS, float(feat[0]), float(feat[1]), float(feat[2]), True)
        q.flags.writeable = False
        qd.flags.writeable = False
        self._last_q = q
        return ControlOutput(int(mode), MODE_NAMES[mode], q, qd, float(feat[0]), float(feat[1]), float(feat[2]),
                             False)

    @staticmethod
    def _as_state(b: Any) -> np.ndarray:
        try:
            arr = np.ascontiguousarray(b, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise StateError(f"ball estimate: expected 6 numbers (x, y, z, xdot, ydot, zdot), got {b!r}: {exc}") \
                from None
        if arr.shape != (6,):
            raise StateError(f"ball estimate: expected shape (6,) (x, y, z, xdot, ydot, zdot), got {arr.shape}")
        return arr
