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

``load_thresholds`` parses the text (pipeline/ does no file I/O; ingest.thresholds reads
files). Everything here is pure.

One control path: ``control_step`` (compiled, allocation-free) maps (time, estimate time,
estimated ball state, validity, the ControlLaw built from the thresholds) to mode, joint
reference and rate, and hold flag. The simulator's 1 kHz loop calls it directly with a state
record it owns; ``Controller.step`` is a thin wrapper that owns its state. The mode choice is
memoryless (SCIENCE.md: the automaton re-decides from every estimate); the reference is not:
the follow-through generator smooths the mirror output (its offset and the previous mirror
output live in the step's explicit state, CONTROL_STATE_DTYPE), and a hold keeps the last
commanded reference. Times are integer nanoseconds inside the step, as in the recordings, so
a recorded run replays bit for bit.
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

from .composition import CompositionError, SwitchingRule, switching_rule, validate_thresholds
from .errors import StateError, ThresholdsError
from .features import HOLD, MODE_NAMES, PALM, choose_mode, features
from .mirror import mirror_reference_into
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


def load_thresholds(text: str) -> tuple[Thresholds, str, str]:
    """Parse and validate a thresholds document -> (Thresholds, format version "1", sha256 hex).

    ``text`` is the JSON text itself (pipeline/ does no file I/O: read a file with
    ``ingest.thresholds.read_thresholds``, which names the file in its errors). The sha256
    is of the UTF-8 bytes of the text (for a file read as UTF-8: its exact bytes)."""
    if isinstance(text, os.PathLike):
        raise ThresholdsError(f"load_thresholds: got a path ({os.fspath(text)}); pipeline/ does no file I/O: "
                              "read the file with ingest.thresholds.read_thresholds")
    if not isinstance(text, str):
        raise ThresholdsError(f"load_thresholds: expected JSON text (str), got {type(text).__name__}")
    return _parse(text), str(VERSION), hashlib.sha256(text.encode("utf-8")).hexdigest()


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


# ---------------------------------------------------------------------------- the control step

#: The explicit state of the control step (one record; the live Controller owns one, the
#: simulator's loop owns one per episode). Times in integer ns, angles [rad], rates [rad/s].
CONTROL_STATE_DTYPE = np.dtype([
    ("n_steps", "i8"),        # steps taken since the state was made
    ("t_ns", "i8"),           # time of the previous step [ns]
    ("mode", "i8"),           # mode of the previous step (HOLD before the first)
    ("hold", "i8"),           # 1 when the previous step held
    ("feat", "f8", (3,)),     # eta [J/kg], phi [m], kappa [m/s] of the previous step (NaN: not evaluated)
    ("qr", "f8", (3,)),       # commanded joint reference [rad] (the output; what a hold keeps)
    ("qdr", "f8", (3,)),      # commanded joint rate [rad/s]
    ("off", "f8", (3,)),      # follow-through offset [rad] added to the mirror output
    ("m_prev", "f8", (3,)),   # previous mirror output q [rad] ...
    ("md_prev", "f8", (3,)),  # ... and its rate [rad/s]
    ("have_m", "i8"),         # 1 when the previous step ran a mirror law (follow-through live)
    ("m", "f8", (3,)),        # scratch: this step's mirror output q [rad] ...
    ("md", "f8", (3,)),       # ... and rate [rad/s]
])

STEP_OK = 0
STEP_FUTURE = 1  # the estimate's time is after the step's time (negative age)
# a non-finite component i of the estimate is reported as -1 - i


@njit(cache=True)
def first_nonfinite(b) -> int:
    """Index of the first NaN/inf component of b, or -1."""
    for i in range(b.shape[0]):
        if not math.isfinite(b[i]):
            return i
    return -1


@njit(cache=True)
def clip_reference(q, qd, limits) -> None:
    """THE clipping rule of the commanded reference (live controller and simulator alike).

    Clip q (3,) [rad] to |q_i| <= limits[i] and qd (3,) [rad/s] to |qd_i| <= limits[3], in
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
def hold_decision(age_ns: int, valid: bool, max_age_ns: int) -> bool:
    """THE hold rule: the paddle holds still when the estimate is not valid (the observer
    says so) or older than max_age_ns (age = step time - estimate time, ns)."""
    return (not valid) or age_ns > max_age_ns


@njit(cache=True)
def follow_through(cs, mode: int, dt: float, dep, robot) -> None:
    """The follow-through generator: qr = mirror output + an offset that absorbs what the
    mirror output did beyond its own smooth motion (a trapezoidal prediction, so curvature
    is not taken for a jump), and that fades at rate offset / tau, at most
    robot.follow_through_rate_max_radps (no jerk after a hold or a switch). After a step
    without a mirror law (have_m == 0) the offset restarts from the last commanded
    reference, so the reference is continuous. tau: dep.palm_follow_through_tau_s in palm,
    else robot.follow_through_tau_s. Reads cs.m, cs.md (this step's mirror output); writes
    cs.qr, cs.qdr (unclipped), cs.off, cs.m_prev, cs.md_prev, cs.have_m."""
    tau = dep.palm_follow_through_tau_s if mode == PALM else robot.follow_through_tau_s
    rate = robot.follow_through_rate_max_radps
    for j in range(3):
        m, md = cs.m[j], cs.md[j]
        if cs.have_m == 1:
            cs.off[j] += cs.m_prev[j] + 0.5 * (cs.md_prev[j] + md) * dt - m
        else:
            cs.off[j] = cs.qr[j] - m
        corr = min(max(cs.off[j] / tau, -rate), rate)
        if dt > 0.0 and abs(corr * dt) > abs(cs.off[j]):
            corr = cs.off[j] / dt  # a long step: fade to zero, never past it
        cs.off[j] -= corr * dt
        cs.m_prev[j] = m
        cs.md_prev[j] = md
        cs.qr[j] = m + cs.off[j]
        cs.qdr[j] = md - corr
    cs.have_m = 1


@njit(cache=True)
def control_step(cst, t_ns: int, estimate_t_ns: int, b, valid: bool, dep, phys, robot, bounds, modes,
                 limits, max_age_ns: int) -> int:
    """THE control step, shared by the live Controller and the simulator's 1 kHz loop.

    cst: (1,) CONTROL_STATE_DTYPE array (the step's explicit state, updated in place);
    t_ns: time of this step [ns]; estimate_t_ns: time of the newest measurement in the
    estimate [ns]; b (6,): the ball estimate for time t_ns (x, y, z [m], xdot, ydot, zdot
    [m/s]); valid: the observer's validity flag; dep, phys, robot: pipeline.params
    NamedTuples; bounds (n, 3), modes (n,): the switching rule's priority table
    (composition.switching_rule); limits (4,): joint limits phi, theta, psi [rad] and the
    rate limit [rad/s]; max_age_ns: oldest usable estimate [ns].

    1. hold_decision (invalid or stale estimate) -> mode HOLD; else the features of b pick
       the mode by choose_mode (HOLD too when no domain contains them);
    2. HOLD keeps the last commanded reference with zero rate; another mode runs its mirror
       law, smoothed by the follow-through generator;
    3. clip_reference, the one clipping rule.
    Writes cst[0].mode, .hold, .feat (NaN when b is not valid), .qr, .qdr. Returns STEP_OK,
    STEP_FUTURE (estimate time after t_ns; nothing changed) or -1 - i when component i of
    a valid b is not finite (nothing changed). Allocation-free."""
    cs = cst[0]
    age = t_ns - estimate_t_ns
    if age < 0:
        return STEP_FUTURE
    mode = HOLD
    if valid:
        bad = first_nonfinite(b)
        if bad >= 0:
            return -1 - bad
        eta, phi, kap = features(b, dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, phys.gravity_mps2)
        cs.feat[0] = eta
        cs.feat[1] = phi
        cs.feat[2] = kap
        if not hold_decision(age, valid, max_age_ns):
            mode = choose_mode(eta, phi, kap, bounds, modes)
    else:
        for j in range(3):
            cs.feat[j] = math.nan
    dt = (t_ns - cs.t_ns) / 1e9 if cs.n_steps > 0 else 0.0
    if mode == HOLD:
        cs.have_m = 0
        for j in range(3):
            cs.qdr[j] = 0.0
    else:
        mirror_reference_into(mode, b, dep, phys, cs.m, cs.md)
        follow_through(cs, mode, dt, dep, robot)
    clip_reference(cs.qr, cs.qdr, limits)
    cs.mode = mode
    cs.hold = 1 if mode == HOLD else 0
    cs.t_ns = t_ns
    cs.n_steps += 1
    return STEP_OK


# ---------------------------------------------------------------------------- the control law

@dataclass(frozen=True, eq=False)
class ControlLaw:
    """Everything the control step reads besides its input and its state.

    rule: the switching rule (composition.switching_rule); deployment, physics, robot:
    pipeline.params NamedTuples (floats); limits float64 (4,) read-only: |phi|, |theta|,
    |psi| limits [rad] and the joint rate limit [rad/s]; max_age_ns: the oldest usable
    estimate [ns] (deployment.max_estimate_age_s); home_q_rad (3,) read-only: the reference
    before the first step (blade level, pointing at the goal)."""

    rule: SwitchingRule
    deployment: Deployment
    physics: Physics
    robot: Robot
    limits: np.ndarray
    max_age_ns: int
    home_q_rad: np.ndarray

    @property
    def max_age_s(self) -> float:
        return self.max_age_ns / 1e9

    def new_state(self) -> np.ndarray:
        """A fresh control-step state (1,) CONTROL_STATE_DTYPE: reference at home_q_rad,
        zero rate, mode HOLD, no previous step."""
        st = np.zeros(1, dtype=CONTROL_STATE_DTYPE)
        st["qr"][0] = self.home_q_rad
        st["mode"][0] = HOLD
        st["hold"][0] = 1
        st["feat"][0] = math.nan
        return st


def _floats(group, cls, what: str):
    if not isinstance(group, cls):
        raise TypeError(f"{what}: expected a pipeline.params.{cls.__name__}, got {type(group).__name__}")
    return cls(*(float(v) for v in group))


def control_law(thresholds: Thresholds, deployment: Deployment = Deployment(), physics: Physics = Physics(),
                robot: Robot = Robot(), *, probe: str = "") -> ControlLaw:
    """The control law of thresholds K1..K4 (the Thresholds that load_thresholds returns)
    with the deployment's set points, gains and estimate age limit; ``probe`` (palm, catch,
    juggle) runs that behaviour everywhere (composition.switching_rule)."""
    dep = _floats(deployment, Deployment, "deployment")
    phys = _floats(physics, Physics, "physics")
    rob = _floats(robot, Robot, "robot")
    rule = switching_rule(validate_thresholds(thresholds), dep, phys, probe)
    limits = np.array([rob.phi_max_rad, rob.theta_max_rad, rob.psi_max_rad, rob.joint_speed_max_radps])
    if not (np.all(np.isfinite(limits)) and np.all(limits >= 0)):
        raise ValueError(f"robot joint limits must be finite and >= 0, got {limits.tolist()}")
    age = dep.max_estimate_age_s
    if not (math.isfinite(age) and age >= 0):
        raise ValueError(f"max_estimate_age_s: expected a finite number >= 0 [s], got {age!r}")
    home = np.array([math.atan2(dep.goal_y_m, dep.goal_x_m), 0.0, 0.0])
    limits.flags.writeable = False
    home.flags.writeable = False
    return ControlLaw(rule, dep, phys, rob, limits, int(round(age * 1e9)), home)


@dataclass(frozen=True, slots=True, eq=False)
class ControlOutput:
    """One controller output. q_ref_rad (3,) [rad] and qd_ref_radps (3,) [rad/s] are
    read-only arrays (phi, theta, psi); features eta_jpkg [J/kg], phi_m [m], kappa_mps [m/s]
    of the estimate used (NaN when it was not valid); hold=True for the safe hold (mode
    HOLD: the estimate is invalid or stale, or no domain contains it)."""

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


def _ns(t: float, what: str) -> int:
    try:
        return round(float(t) * 1e9)
    except (TypeError, ValueError, OverflowError):
        raise StateError(f"times must be finite numbers: {what}={t!r}") from None


class Controller:
    """The thin live controller: a wrapper over ``control_step`` that owns its state.

    thresholds: K1..K4 (pipeline.params.Thresholds, e.g. from load_thresholds);
    max_age_s [s]: oldest usable estimate (default deployment.max_estimate_age_s). The
    switching rule is composition.switching_rule; when the chain is broken the controller
    still runs that order and lists the broken links in ``chain_problems``
    (require_chain=True refuses with a CompositionError instead). ``Controller.of(law)``
    wraps an existing ControlLaw (the simulator's, for instance).
    """

    def __init__(self, thresholds: Thresholds, deployment: Deployment = Deployment(),
                 physics: Physics = Physics(), robot: Robot = Robot(), max_age_s: float | None = None,
                 *, require_chain: bool = False) -> None:
        if not isinstance(deployment, Deployment) or not isinstance(physics, Physics) \
                or not isinstance(robot, Robot):
            raise TypeError("deployment, physics and robot must be pipeline.params NamedTuples")
        if max_age_s is not None:
            if isinstance(max_age_s, bool) or not isinstance(max_age_s, (int, float)) \
                    or not (math.isfinite(max_age_s) and max_age_s >= 0):
                raise ValueError(f"max_age_s: expected a finite number >= 0 [s], got {max_age_s!r}")
            deployment = deployment._replace(max_estimate_age_s=float(max_age_s))
        law = control_law(thresholds, deployment, physics, robot)
        if require_chain and law.rule.problems:
            raise CompositionError("composition broken: " + "; ".join(law.rule.problems))
        self._use(law)

    @classmethod
    def of(cls, law: ControlLaw) -> "Controller":
        """A controller running an existing ControlLaw."""
        if not isinstance(law, ControlLaw):
            raise TypeError(f"expected a ControlLaw, got {type(law).__name__}")
        c = cls.__new__(cls)
        c._use(law)
        return c

    def _use(self, law: ControlLaw) -> None:
        self.law = law
        self.thresholds = law.rule.thresholds
        self.deployment, self.physics, self.robot = law.deployment, law.physics, law.robot
        self.max_age_s = law.max_age_s
        self.order = list(law.rule.order)
        self.chain_problems = list(law.rule.problems)
        self.bounds, self.modes, self.limits = law.rule.bounds, law.rule.modes, law.limits
        self._args = (law.deployment, law.physics, law.robot, law.rule.bounds, law.rule.modes, law.limits,
                      law.max_age_ns)
        self.reset()

    def reset(self) -> None:
        """Back to the fresh state: reference at home_q_rad, no follow-through history."""
        self.state = self.law.new_state()
        st = self.state
        self._mode, self._feat, self._qr, self._qdr = st["mode"], st["feat"][0], st["qr"][0], st["qdr"][0]

    def step(self, t_s: float, estimate_t_s: float, b: np.ndarray, valid: bool = True) -> ControlOutput:
        """Output at controller time t_s [s] for the ball estimate b (6,) (x, y, z [m], xdot,
        ydot, zdot [m/s]) of the ball at t_s (the observer's prediction to now), whose
        newest measurement is from estimate_t_s [s]; valid: the observer's validity flag.
        Times are taken to integer ns (round(t * 1e9)), the control step's clock.

        Raises StateError for a non-finite component of a valid b (named), for non-finite
        times and for an estimate from the future (t_s < estimate_t_s); the state is then
        unchanged. An invalid estimate, or one older than max_age_s, gives the safe hold:
        mode HOLD, hold=True, q_ref = the last commanded reference, qd_ref = zeros."""
        return self.step_ns(_ns(t_s, "t_s"), _ns(estimate_t_s, "estimate_t_s"), b, valid)

    def step_ns(self, t_ns: int, estimate_t_ns: int, b: np.ndarray, valid: bool = True) -> ControlOutput:
        """``step`` with times in integer ns (as recordings store them)."""
        if type(b) is not np.ndarray or b.dtype != np.float64 or b.shape != (6,) or not b.flags.c_contiguous:
            b = self._as_state(b)
        rc = control_step(self.state, int(t_ns), int(estimate_t_ns), b, bool(valid), *self._args)
        if rc == STEP_FUTURE:
            raise StateError(f"estimate from the future: estimate time {estimate_t_ns / 1e9!r} s is after "
                             f"the step time {t_ns / 1e9!r} s")
        if rc < 0:
            i = -1 - rc
            raise StateError(f"ball estimate component {STATE_COMPONENTS[i]} is not finite: {float(b[i])!r}")
        mode = int(self._mode[0])
        f = self._feat.tolist()
        return ControlOutput(mode, MODE_NAMES[mode], _frozen(self._qr.copy()), _frozen(self._qdr.copy()),
                             f[0], f[1], f[2], mode == HOLD)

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
