"""Deployments of N behaviours: the deployment file, its validation and the default one.

A deployment lists behaviours, each a law (``law``: juggle, catch or palm, the mirror
laws, catch being the juggle law with its own set point; toss and place, the cup task's
laws: pipeline.toss, and palm towards a moving goal) with its own goal point, set-point
apex, gains and domain. The composition backchains over them (pipeline.composition: the prepares graph
and the priority order are computed, never written in the file), and the live controller
runs the result (pipeline.controller.deployment_law). Deployment file (JSON, versioned)::

    {"format": "dpp.deployment", "version": 1,
     "behaviours": [
       {"name": "palm", "law": "palm", "goal_m": [0.6, 0.0, 0.0], "kp_radpm": 0.35,
        "kd_radspm": 0.25, "follow_through_tau_s": 0.15, "task_goal": true,
        "domain": {"eta_jpkg": 1.5}},
       {"name": "juggle_far", "law": "juggle", "goal_m": [0.6, 0.4, 0.0], "apex_m": 0.6,
        "kappa1_kgpj": 0.05, "kp_radpm": 0.08, "kd_radspm": 0.06, "safe": true,
        "domain": {"phi_m": 0.2}}, ...],
     ... optional: "kappa_min" (-0.33), "kappa_max" (1.0), "max_estimate_age_s" (0.1),
     "ready_q_rad" ([phi, theta, psi]: the pose the arm waits at before its first estimate;
     default the blade level pointing at the task goal), "note" (string), "evidence"
     (object), "dpp_version" (string)}

Per behaviour: ``name`` (unique, a-z 0-9 _ -), ``law``, ``goal_m`` (x, y, z [m]: the
point the law regulates the ball to, and the origin of the behaviour's features eta, phi,
kappa); the law's keys (_LAW_KEYS): ``kp_radpm`` [rad/m], ``kd_radspm`` [rad s/m] for
juggle, catch, palm and place; for juggle and catch ``apex_m`` (set-point apex above the
impact plane z = 0 [m]) and ``kappa1_kgpj`` [kg/J]; palm: optional ``absorb_kappa`` (0 to
0.9, default 0: the passive palm, whose blade holds the goal height; above 0 the blade comes
down with a falling ball near the impact, meeting it at that fraction of its speed,
pipeline.mirror.absorb_into), ``absorb_window_m`` (0.001 to 0.5 m, default 0.15: the gap
to the blade as palm commands it within which it does, for balls falling from above it, in
full from twice it), ``profile`` ("pd", default: the law's own tilts; "shaped": its tilts
bounded and moved along a profile a ball in contact can follow, pipeline.palmshape) and, for
the shaped profile only, ``blade_accel_mps2`` (0.1 to 9 m/s^2, default 4: the blade's
normal acceleration at the ball), ``blade_speed_mps`` (0.01 to 2 m/s, default 0.3: its
normal speed there), ``tilt_max_rad`` (0.01 to 0.5 rad, default 0.2: the elevation's and
roll's bound), ``kp_far_radpm``, ``kd_far_radspm`` (its gains far from rest at the goal,
default kp_radpm and kd_radspm, which are then its gains at rest near it), ``near_m`` (0.001
to 0.5 m, default 0.03) and ``near_mps`` (0.001 to 2 m/s, default 0.05: the far gains act in
full from this far from the goal or this fast, blended linearly below), ``lateral_gain`` (0
to 2, default 5/7: the roll's gains over the elevation's; the yaw that follows the ball
carries it, so a level blade's roll accelerates it by g sin(psi), not c g sin(psi)),
``rest_m`` (0 to 0.1 m, default 0: off; above 0 the blade goes level and still, its yaw held,
once the ball is estimated within rest_m of the goal and slower than ``rest_mps``, 0.001 to
0.5 m/s, default 0.01, until it is ``rest_exit_m`` (0.001 to 0.5 m, default 0.025, at least
rest_m) or farther or ``rest_exit_mps`` (0.001 to 2 m/s, default 0.05, at least rest_mps) or
faster, pipeline.palmrest; the pd profile only, no absorbing term; the other rest keys only
with rest_m > 0), ``yaw_band_m`` (0 to 0.08 m, default 0: the yaw follows the ball's azimuth;
above 0 it holds the goal's azimuth while the ball is within yaw_band_m of it sideways and
follows the ball at that offset beyond, pipeline.palmrest.palm_yaw_band_into; not with the
shaped profile, whose lateral_gain assumes a yaw that follows the ball), ``roll_kp_radpm``,
``roll_kd_radspm`` (0 to 100, default the elevation's kp_radpm, kd_radspm: the roll's own
gains, pipeline.palmrest.palm_roll_into; not with the shaped profile), ``brake_kd_radspm``
(0 to 2, default 0: off; above 0 the extra damping of palm's braking on the way out, added to
the law's rate terms while the ball moves away from the goal, radially and sideways,
pipeline.palmrest.palm_brake_into; not with the shaped profile) with, only when it is above 0,
``brake_ramp_m`` (0.001 to 0.5 m, default 0.05: it acts in full from this far from the goal,
growing linearly from 0 at it), ``brake_max_rad`` (0.001 to 0.3 rad, default 0.05: each extra
tilt's bound) and ``brake_gap_m`` (0.001 to 0.2 m, default 0.02: only for a ball whose energy
above the commanded blade along its normal is below that of a fall from this gap), each written
only when not its default; place: optional ``step_m`` (its
moving goal's lead [m]); toss: ``apex_m`` (the arc's apex above the strike [m]),
``target_m`` (its aim [m]), optional ``lead_s``, ``radius_m``, ``pop_mps``; ferry
(pipeline.ferry: bats the ball over the workspace boxes onto ``target_m`` [m] from a raised
blade, then strikes it on the goal side towards ``goal_m`` on an arc of apex ``apex_m``):
``apex_m``, ``target_m``, ``lead_s`` (its strikes' ramp [s]), optional ``lift_rad``
(elevation kept above the boxes' clearance, default 0.05 rad); recorded as mode toss; bat
(pipeline.bat: strikes the ball back onto an arc that lands on ``goal_m``, its apex ``apex_m``
above the strike or the first achievable of the apexes it tries, and braking a ball on the
blade with the palm law's ``kp_radpm``, ``kd_radspm``): ``apex_m`` (> 0), ``kp_radpm``,
``kd_radspm``, optional ``lead_s``, ``pop_mps``; recorded as mode toss; optional
``follow_through_tau_s`` (default: the robot's), ``follow_through_rate_radps`` (the
offset's fastest fade, default: the robot's), ``task_goal`` (false; exactly one
behaviour has it, and its goal point is the task's goal), ``safe`` (false; true: the
safe-domain rule of pipeline.safety applies), ``contain`` (false; true for a juggle,
catch or bat: a containing behaviour, which runs first, before the backchained order, whenever
the ball is escaping the reach, pipeline.reach; ``reach_margin_m``, default 0.05, how far
inside the reach boundary it takes over), ``keep`` (false; true for a toss or a place: once
it has run no behaviour after it takes the ball from it until the controller holds,
pipeline.safety.keeps), ``domain`` (strict upper bounds ``eta_jpkg``,
``phi_m``, ``kappa_mps`` about the behaviour's own goal; a missing bound is unbounded).
Errors are DeploymentErrors naming the key, what was expected and what came.

``default_deployment(thresholds, dep)`` is palm/catch/juggle with K1..K4: exactly the
controller of a thresholds file. Pure computation, no file I/O (ingest.deployment reads
files).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Any

from .composition import GOAL_TOL, Behaviour, Box, GoalOrbit, validate_thresholds
from .errors import DeploymentError
from .jsondoc import check_header, dump_stable, key_problem, parse_strict, type_name
from .modes import LAW_MODES, LAWS
from .params import Deployment, Physics, Thresholds
from .reach import REACH_MARGIN_M

FORMAT = "dpp.deployment"
VERSION = 1
# LAWS (pipeline.modes): juggle, catch, palm, toss, place; a behaviour's law code is its recorded mode code
DOMAIN_KEYS = ("eta_jpkg", "phi_m", "kappa_mps")
_REQUIRED = ("name", "law", "goal_m")
# per law: the keys it requires and the law-specific keys it may have (every other law key is refused)
_LAW_KEYS = {"juggle": (("kp_radpm", "kd_radspm", "apex_m", "kappa1_kgpj"), ()),
             "catch": (("kp_radpm", "kd_radspm", "apex_m", "kappa1_kgpj"), ()),
             "palm": (("kp_radpm", "kd_radspm"), ("absorb_kappa", "absorb_window_m", "profile", "blade_accel_mps2",
                                                  "blade_speed_mps", "tilt_max_rad", "kp_far_radpm", "kd_far_radspm", "near_m",
                                                  "near_mps", "lateral_gain", "rest_m", "rest_mps", "rest_exit_m",
                                                  "rest_exit_mps", "yaw_band_m", "roll_kp_radpm", "roll_kd_radspm",
                                                  "brake_kd_radspm", "brake_ramp_m", "brake_max_rad", "brake_gap_m")),
             "place": (("kp_radpm", "kd_radspm"), ("step_m",)),
             "toss": (("apex_m", "target_m"), ("lead_s", "radius_m", "pop_mps")),
             "ferry": (("apex_m", "target_m", "lead_s"), ("lift_rad",)),
             "bat": (("apex_m", "kp_radpm", "kd_radspm"), ("lead_s", "pop_mps"))}
_LAW_ALL = ("kp_radpm", "kd_radspm", "apex_m", "kappa1_kgpj", "step_m", "target_m", "lead_s", "radius_m", "pop_mps",
            "lift_rad", "absorb_kappa", "absorb_window_m", "profile", "blade_accel_mps2", "blade_speed_mps",
            "tilt_max_rad", "kp_far_radpm", "kd_far_radspm", "near_m", "near_mps", "lateral_gain", "rest_m", "rest_mps",
            "rest_exit_m", "rest_exit_mps", "yaw_band_m", "roll_kp_radpm", "roll_kd_radspm", "brake_kd_radspm",
            "brake_ramp_m", "brake_max_rad", "brake_gap_m")
PALM_PROFILES = ("pd", "shaped")  # palm's tilt profile: the PD's own (today's), or shaped (pipeline.palmshape)
SHAPED_KEYS = ("blade_accel_mps2", "blade_speed_mps", "tilt_max_rad", "kp_far_radpm", "kd_far_radspm", "near_m",
               "near_mps", "lateral_gain")
_OPTIONAL = ("follow_through_tau_s", "follow_through_rate_radps", "task_goal", "safe", "contain", "reach_margin_m", "domain",
             "keep")
PLACE_STEP_M = 0.05  # default lead of the place law's moving goal [m]
TOSS_LEAD_S = 0.06   # default time the toss law's ramp starts before the strike [s]
TOSS_RADIUS_M = 0.06  # default let-go radius of the toss law about its aim point [m]
TOSS_POP_MPS = 2.0    # default blade normal speed with which the toss law pops a resting ball [m/s]
FERRY_LIFT_RAD = 0.05  # default elevation the ferry keeps above the boxes' clearance [rad]
ABSORB_KAPPA = 0.0  # default absorption gain of palm: 0, the passive palm (no vertical term)
ABSORB_WINDOW_M = 0.15  # default gap to palm's commanded blade within which that term acts [m]
# (SEARCH's lower bound too: for windows of a few cm the 25 Hz servo barely follows the term)
BLADE_ACCEL_MPS2 = 4.0  # default bound of the shaped palm's blade normal acceleration at the ball [m/s^2]
BLADE_SPEED_MPS = 0.3  # ... and of its normal speed there [m/s]
TILT_MAX_RAD = 0.2  # ... and of its elevation and roll [rad]
NEAR_M = 0.03  # the shaped palm's far gains act in full from this far from the goal [m] ...
NEAR_MPS = 0.05  # ... or this fast [m/s]
LATERAL_GAIN = 5.0 / 7.0  # the shaped palm's roll gains over its elevation's: the rolling factor (pipeline.palmshape)
REST_M = 0.0  # default of palm's still blade near rest: off (pipeline.palmrest); on, it latches within rest_m ...
REST_MPS = 0.01  # ... of the goal for a ball slower than this [m/s] ...
REST_EXIT_M = 0.025  # ... and lets go this far from it [m] ...
REST_EXIT_MPS = 0.05  # ... or this fast [m/s]
REST_KEYS = ("rest_mps", "rest_exit_m", "rest_exit_mps")  # only with rest_m > 0
YAW_BAND_M = 0.0  # default of palm's yaw band: 0, the yaw follows the ball (pipeline.palmrest.palm_yaw_band_into)
BRAKE_KD_RADSPM = 0.0  # default of palm's braking on the way out: off (pipeline.palmrest.palm_brake_into); on, ...
BRAKE_RAMP_M = 0.05  # ... in full from this far from the goal [m] ...
BRAKE_MAX_RAD = 0.05  # ... each extra tilt at most this [rad] ...
BRAKE_GAP_M = 0.02  # ... for a ball whose energy above the blade is below a fall from this gap [m]
BRAKE_KEYS = ("brake_ramp_m", "brake_max_rad", "brake_gap_m")  # only with brake_kd_radspm > 0
# law keys written only when they differ from their default (a file without them is today's law)
_OMITTED_AT = {"absorb_kappa": ABSORB_KAPPA, "absorb_window_m": ABSORB_WINDOW_M, "profile": "pd",
               "blade_accel_mps2": BLADE_ACCEL_MPS2, "blade_speed_mps": BLADE_SPEED_MPS, "tilt_max_rad": TILT_MAX_RAD,
               "near_m": NEAR_M, "near_mps": NEAR_MPS, "lateral_gain": LATERAL_GAIN,
               "rest_m": REST_M, "rest_mps": REST_MPS, "rest_exit_m": REST_EXIT_M, "rest_exit_mps": REST_EXIT_MPS,
               "yaw_band_m": YAW_BAND_M, "brake_kd_radspm": BRAKE_KD_RADSPM, "brake_ramp_m": BRAKE_RAMP_M,
               "brake_max_rad": BRAKE_MAX_RAD, "brake_gap_m": BRAKE_GAP_M}
_TOP = ("format", "version", "behaviours")
_TOP_OPTIONAL = ("kappa_min", "kappa_max", "max_estimate_age_s", "ready_q_rad", "note", "evidence", "dpp_version")
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_-")
MAX_BEHAVIOURS = 32


@dataclasses.dataclass(frozen=True)
class BehaviourSpec:
    """One behaviour of a deployment (module docstring). ``follow_through_tau_s`` None: the
    robot's; ``domain``: a composition.Box of strict upper bounds about goal_m."""

    name: str
    law: str
    goal_m: tuple[float, float, float]
    kp_radpm: float = 0.0
    kd_radspm: float = 0.0
    apex_m: float = 0.0
    kappa1_kgpj: float = 0.0
    follow_through_tau_s: float | None = None
    follow_through_rate_radps: float | None = None
    domain: Box = Box()
    task_goal: bool = False
    safe: bool = False
    contain: bool = False
    reach_margin_m: float = REACH_MARGIN_M
    step_m: float = PLACE_STEP_M  # place: how far ahead of the ball its moving goal runs [m]
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # toss: the aim point of the arc [m]
    lead_s: float = TOSS_LEAD_S  # toss: the ramp's lead before the strike [s]
    radius_m: float = TOSS_RADIUS_M  # toss: a flight falling this near the aim point is let go [m]
    pop_mps: float = TOSS_POP_MPS  # toss: the blade's normal speed popping a resting ball [m/s]
    lift_rad: float = FERRY_LIFT_RAD  # ferry: elevation kept above the boxes' clearance [rad]
    keep: bool = False  # toss, place: keeps the ball it ran on (pipeline.safety.keeps)
    absorb_kappa: float = ABSORB_KAPPA  # palm: the blade meets a falling ball at this fraction of its speed (pipeline.mirror)
    absorb_window_m: float = ABSORB_WINDOW_M  # palm: ... within this gap to its commanded blade [m]
    profile: str = "pd"  # palm: its tilts' profile, "pd" (the law's own) or "shaped" (pipeline.palmshape)
    blade_accel_mps2: float = BLADE_ACCEL_MPS2  # shaped palm: the blade's normal acceleration at the ball [m/s^2]
    blade_speed_mps: float = BLADE_SPEED_MPS  # ... and speed there [m/s], bounds
    tilt_max_rad: float = TILT_MAX_RAD  # ... the bound of its elevation and roll [rad]
    kp_far_radpm: float | None = None  # ... its gains far from rest at the goal (None: kp_radpm, kd_radspm) ...
    kd_far_radspm: float | None = None
    near_m: float = NEAR_M  # ... in full from this far from the goal [m] ...
    near_mps: float = NEAR_MPS  # ... or this fast [m/s]
    lateral_gain: float = LATERAL_GAIN  # ... the roll's gains over the elevation's
    rest_m: float = REST_M  # palm: a level, still blade within this of the goal [m] (0: never; pipeline.palmrest) ...
    rest_mps: float = REST_MPS  # ... for a ball slower than this [m/s] ...
    rest_exit_m: float = REST_EXIT_M  # ... until it is this far [m] ...
    rest_exit_mps: float = REST_EXIT_MPS  # ... or this fast [m/s]
    yaw_band_m: float = YAW_BAND_M  # palm: its yaw holds the goal's azimuth within this of it sideways [m] (0: follows)
    roll_kp_radpm: float | None = None  # palm: the roll's own gains [rad/m] (None: the elevation's kp_radpm) ...
    roll_kd_radspm: float | None = None  # ... [rad s/m] (None: kd_radspm; pipeline.palmrest.palm_roll_into)
    brake_kd_radspm: float = BRAKE_KD_RADSPM  # palm: extra damping while the ball moves away from the goal [rad s/m] ...
    brake_ramp_m: float = BRAKE_RAMP_M  # ... in full from this far from it [m] ...
    brake_max_rad: float = BRAKE_MAX_RAD  # ... each extra tilt bounded by this [rad] ...
    brake_gap_m: float = BRAKE_GAP_M  # ... for a ball on or near the blade (pipeline.palmrest.palm_brake_into) [m]

    @property
    def law_code(self) -> int:
        return LAW_MODES[self.law]

    def top_z_m(self, phys: Physics) -> float:
        """Height [m] of the ball centre at the top of the goal orbit: the apex plus the ball
        radius for juggle and catch (they regulate the ball's lowest point) and ferry (its
        receive arc's apex towards its goal) and bat (its arc's nominal apex), the radius for palm (the ball at rest on the
        level blade)."""
        return self.apex_m + phys.ball_radius_m if self.law in ("juggle", "catch", "ferry", "bat") else phys.ball_radius_m

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "law": self.law, "goal_m": list(self.goal_m)}
        required, optional = _LAW_KEYS[self.law]
        for key in required + optional:
            v = getattr(self, key)
            if (key in _OMITTED_AT and v == _OMITTED_AT[key]) or v is None:
                continue
            d[key] = list(v) if isinstance(v, tuple) else v
        if self.follow_through_tau_s is not None:
            d["follow_through_tau_s"] = self.follow_through_tau_s
        if self.follow_through_rate_radps is not None:
            d["follow_through_rate_radps"] = self.follow_through_rate_radps
        if self.task_goal:
            d["task_goal"] = True
        if self.safe:
            d["safe"] = True
        if self.contain:
            d["contain"] = True
            d["reach_margin_m"] = self.reach_margin_m
        if self.keep:
            d["keep"] = True
        d["domain"] = {k: v for k, v in zip(DOMAIN_KEYS, self.domain.upper()) if math.isfinite(v)}
        return d


@dataclasses.dataclass(frozen=True)
class DeploymentSpec:
    """A deployment: its behaviours (file order), the gain clip of the flight laws, the
    oldest estimate the controller acts on [s] and the ready pose (phi, theta, psi) [rad]
    the arm waits at before its first estimate (None: level, pointing at the task goal;
    pipeline.safety.ready_pose checks it against the joint limits and the boxes)."""

    behaviours: tuple[BehaviourSpec, ...]
    kappa_min: float = Deployment().kappa_min
    kappa_max: float = Deployment().kappa_max
    max_estimate_age_s: float = Deployment().max_estimate_age_s
    ready_q_rad: tuple[float, float, float] | None = None

    @property
    def task_goal(self) -> BehaviourSpec:
        return next(b for b in self.behaviours if b.task_goal)

    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.behaviours)

    def params(self, base: Deployment = Deployment()) -> Deployment:
        """``base`` with the task goal point, the gain clip and the estimate age of this
        deployment (what the simulator's success test, home pose and hold rule read)."""
        gx, gy, gz = self.task_goal.goal_m
        return base._replace(goal_x_m=gx, goal_y_m=gy, goal_z_m=gz, kappa_min=self.kappa_min,
                             kappa_max=self.kappa_max, max_estimate_age_s=self.max_estimate_age_s)

    def behaviours_for(self, phys: Physics, goal_tol=None) -> list[Behaviour]:
        """The composition's Behaviours: domain, goal box about the own goal, goal orbit."""
        out = []
        for b in self.behaviours:
            orbit = GoalOrbit(*b.goal_m, b.top_z_m(phys), phys.gravity_mps2, tuple(goal_tol or GOAL_TOL))
            out.append(Behaviour(b.name, b.law_code, b.domain, orbit.box_in(orbit), b.task_goal, orbit))
        return out

    def with_domains(self, domains: dict[str, Box]) -> "DeploymentSpec":
        """This deployment with the domains of the named behaviours replaced (a fit's result)."""
        unknown = set(domains) - set(self.names())
        if unknown:
            raise DeploymentError(f"domains for unknown behaviours {sorted(unknown)}; expected some of {list(self.names())}")
        return dataclasses.replace(self, behaviours=tuple(
            dataclasses.replace(b, domain=domains.get(b.name, b.domain)) for b in self.behaviours))


def default_deployment(thresholds: Thresholds, dep: Deployment = Deployment()) -> DeploymentSpec:
    """Palm, catch and juggle of the SCIENCE.md composition: D_P = {eta < K1},
    D_C = {phi < K2, kappa < K3, eta < K4}, D_J = everything, all about dep's goal, with
    dep's set points and gains (palm's follow-through tau dep.palm_follow_through_tau_s)."""
    k = validate_thresholds(thresholds)
    goal = (dep.goal_x_m, dep.goal_y_m, dep.goal_z_m)
    palm = BehaviourSpec("palm", "palm", goal, dep.palm_kp_radpm, dep.palm_kd_radspm,
                         follow_through_tau_s=dep.palm_follow_through_tau_s,
                         domain=Box(k.k1_jpkg, labels=("K1", "", "")), task_goal=True)
    catch = BehaviourSpec("catch", "catch", goal, dep.catch_kp_radpm, dep.catch_kd_radspm, dep.catch_apex_m,
                          dep.catch_kappa1_kgpj, domain=Box(k.k4_jpkg, k.k2_m, k.k3_mps, labels=("K4", "K2", "K3")))
    juggle = BehaviourSpec("juggle", "juggle", goal, dep.juggle_kp_radpm, dep.juggle_kd_radspm, dep.juggle_apex_m,
                           dep.juggle_kappa1_kgpj)
    return DeploymentSpec((palm, catch, juggle), dep.kappa_min, dep.kappa_max, dep.max_estimate_age_s)


# ---------------------------------------------------------------------------- the file

def _number(v: Any, where: str, lo: float = -math.inf, hi: float = math.inf, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DeploymentError(f"key {where!r}: expected a number, got {v!r} ({type_name(v)})")
    if positive and not v > 0:
        raise DeploymentError(f"key {where!r}: expected a positive number, got {v!r}")
    if not lo <= v <= hi:
        raise DeploymentError(f"key {where!r}: expected a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _keys(d: Any, where: str, required: tuple, optional: tuple) -> None:
    if not isinstance(d, dict):
        raise DeploymentError(f"{where}: expected an object, got {type_name(d)}")
    allowed = required + optional
    problem = key_problem(d, required, allowed)
    if problem is not None:
        kind, key = problem
        expected = f"only {', '.join(allowed)}" if kind == "unknown" else f"keys {', '.join(required)}"
        raise DeploymentError(f"key {_at(where, key)!r} is {kind}; expected {expected}")


def _vec3(g: Any, where: str, name: str) -> tuple[float, float, float]:
    if not isinstance(g, list) or len(g) != 3:
        raise DeploymentError(f"key '{where}' ({name}): expected [x, y, z] (3 numbers, m), got {g!r}")
    return tuple(_number(x, f"{where}[{i}]", -10.0, 10.0) for i, x in enumerate(g))


def _at(where: str, key: str) -> str:
    return key if where == "top level" else f"{where}.{key}"


def _behaviour(d: Any, where: str) -> BehaviourSpec:
    _keys(d, where, _REQUIRED, _OPTIONAL + _LAW_ALL)
    name, law = d["name"], d["law"]
    if not isinstance(name, str) or not name or not set(name) <= _NAME_CHARS or len(name) > 64:
        raise DeploymentError(f"key '{where}.name': expected 1-64 characters of a-z, 0-9, _ and -, got {name!r}")
    if law not in LAWS:
        raise DeploymentError(f"key '{where}.law' ({name}): expected one of {', '.join(LAWS)}, got {law!r}")
    required, optional = _LAW_KEYS[law]
    for key in _LAW_ALL:
        if key in required and key not in d:
            raise DeploymentError(f"key '{where}.{key}' ({name}) is missing; a {law} behaviour needs "
                                  f"{', '.join(required)}")
        if key not in required + optional and key in d:
            raise DeploymentError(f"key '{where}.{key}' ({name}) is unknown for a {law} behaviour; its law keys: "
                                  f"{', '.join(required + optional)}")
    goal = _vec3(d["goal_m"], f"{where}.goal_m", name)
    if law == "bat":
        _number(d["apex_m"], f"{where}.apex_m", positive=True)
    kw: dict[str, Any] = {}
    for key, lo, hi in (("kp_radpm", 0.0, 100.0), ("kd_radspm", 0.0, 100.0), ("apex_m", 0.0, 5.0),
                        ("kappa1_kgpj", 0.0, 10.0), ("step_m", 1e-3, 1.0), ("lead_s", 1e-3, 1.0), ("radius_m", 1e-3, 1.0), ("pop_mps", 0.1, 10.0),
                        ("lift_rad", 0.0, 0.5), ("absorb_kappa", 0.0, 0.9), ("absorb_window_m", 1e-3, 0.5),
                        ("blade_accel_mps2", 0.1, 9.0), ("blade_speed_mps", 0.01, 2.0), ("tilt_max_rad", 0.01, 0.5),
                        ("kp_far_radpm", 0.0, 100.0), ("kd_far_radspm", 0.0, 100.0), ("near_m", 1e-3, 0.5),
                        ("near_mps", 1e-3, 2.0), ("lateral_gain", 0.0, 2.0), ("rest_m", 0.0, 0.1),
                        ("rest_mps", 1e-3, 0.5), ("rest_exit_m", 1e-3, 0.5), ("rest_exit_mps", 1e-3, 2.0), ("yaw_band_m", 0.0, 0.08),
                        ("roll_kp_radpm", 0.0, 100.0), ("roll_kd_radspm", 0.0, 100.0), ("brake_kd_radspm", 0.0, 2.0),
                        ("brake_ramp_m", 1e-3, 0.5), ("brake_max_rad", 1e-3, 0.3), ("brake_gap_m", 1e-3, 0.2)):
        if key in d:
            kw[key] = _number(d[key], f"{where}.{key}", lo, hi)
    if "profile" in d:
        if d["profile"] not in PALM_PROFILES:
            raise DeploymentError(f"key '{where}.profile' ({name}): expected one of {', '.join(PALM_PROFILES)}, "
                                  f"got {d['profile']!r}")
        kw["profile"] = d["profile"]
    for key in SHAPED_KEYS:
        if key in d and kw.get("profile") != "shaped":
            raise DeploymentError(f"key '{where}.{key}' ({name}): only a palm with the shaped profile "
                                  f"(profile: \"shaped\") has it, got profile {kw.get('profile', 'pd')!r}")
    if kw.get("profile") == "shaped":
        if kw.get("yaw_band_m", YAW_BAND_M) > 0.0:  # its lateral_gain (5/7) assumes a yaw that follows the ball
            raise DeploymentError(f"key '{where}.yaw_band_m' ({name}): a palm with the shaped profile has its yaw "
                                  f"follow the ball (its lateral_gain assumes it); expected yaw_band_m 0 or none with "
                                  f"profile \"shaped\", got {d['yaw_band_m']!r}")
        for key in ("roll_kp_radpm", "roll_kd_radspm"):
            if key in d:  # the shaped target sets the roll itself (its lateral_gain)
                raise DeploymentError(f"key '{where}.{key}' ({name}): a palm with the shaped profile scales its "
                                      f"roll by lateral_gain; expected no {key} with profile \"shaped\", got {d[key]!r}")
        for key in ("brake_kd_radspm",) + BRAKE_KEYS:
            if key in d:  # the shaped target sets the tilts itself (its own gains far from rest)
                raise DeploymentError(f"key '{where}.{key}' ({name}): a palm with the shaped profile sets its tilts "
                                      f"itself; expected no {key} with profile \"shaped\", got {d[key]!r}")
        for key in ("absorb_kappa", "absorb_window_m"):
            if key in d:  # the shaped target sets the tilts itself: the absorbing term would be dropped
                raise DeploymentError(f"key '{where}.{key}' ({name}): a palm with the shaped profile has no "
                                      f"absorbing term (it sets the tilts itself); expected no {key} with "
                                      f"profile \"shaped\", got {d[key]!r}")
    if kw.get("rest_m", REST_M) > 0.0:
        for key in ("absorb_kappa", "absorb_window_m", "profile"):
            if key in d and d[key] != _OMITTED_AT[key]:  # the still blade replaces the tilts and the vertical term
                raise DeploymentError(f"key '{where}.{key}' ({name}): a palm with a still blade near rest (rest_m > 0) "
                                      f"runs the pd profile without the absorbing term; expected {key} {_OMITTED_AT[key]!r} "
                                      f"or none with rest_m {kw['rest_m']!r}, got {d[key]!r}")
        got = {k: kw.get(k, _OMITTED_AT[k]) for k in ("rest_m", "rest_mps", "rest_exit_m", "rest_exit_mps")}
        for key, low in (("rest_exit_m", "rest_m"), ("rest_exit_mps", "rest_mps")):
            if got[key] < got[low]:
                raise DeploymentError(f"key '{where}.{key}' ({name}): expected at least {low} ({got[low]!r}: the latch "
                                      f"lets go no nearer and no slower than it takes hold), got {got[key]!r}")
    else:
        for key in REST_KEYS:
            if key in d:
                raise DeploymentError(f"key '{where}.{key}' ({name}): only a palm with a still blade near rest "
                                      f"(rest_m > 0) has it, got rest_m {kw.get('rest_m', REST_M)!r}")
    if kw.get("brake_kd_radspm", BRAKE_KD_RADSPM) == 0.0:
        for key in BRAKE_KEYS:
            if key in d:
                raise DeploymentError(f"key '{where}.{key}' ({name}): only a palm braking on the way out "
                                      f"(brake_kd_radspm > 0) has it, got brake_kd_radspm "
                                      f"{kw.get('brake_kd_radspm', BRAKE_KD_RADSPM)!r}")
    if "target_m" in d:
        kw["target_m"] = _vec3(d["target_m"], f"{where}.target_m", name)
    if "follow_through_tau_s" in d:
        kw["follow_through_tau_s"] = _number(d["follow_through_tau_s"], f"{where}.follow_through_tau_s", 1e-4, 5.0)
    if "follow_through_rate_radps" in d:
        kw["follow_through_rate_radps"] = _number(d["follow_through_rate_radps"], f"{where}.follow_through_rate_radps",
                                                  0.01, 1000.0)
    for flag in ("task_goal", "safe", "contain", "keep"):
        if flag in d:
            if not isinstance(d[flag], bool):
                raise DeploymentError(f"key '{where}.{flag}' ({name}): expected true or false, got {d[flag]!r}")
            kw[flag] = d[flag]
    if kw.get("keep") and law not in ("toss", "place"):
        raise DeploymentError(f"key '{where}.keep' ({name}): only a toss or a place keeps the ball it ran on, "
                              f"got a {law}")
    if kw.get("keep") and kw.get("safe"):  # a kept ball skips the switching rule, the safe test with it
        raise DeploymentError(f"key '{where}.keep' ({name}): a keeping behaviour cannot be safe (the ball it keeps "
                              "is not tested against the safe domain); expected keep or safe, got both")
    if "reach_margin_m" in d:
        if not kw.get("contain"):
            raise DeploymentError(f"key '{where}.reach_margin_m' ({name}): only a containing behaviour "
                                  "(contain: true) has a reach margin")
        kw["reach_margin_m"] = _number(d["reach_margin_m"], f"{where}.reach_margin_m", 0.0, 1.0)
    dom = d.get("domain", {})
    _keys(dom, f"{where}.domain", (), DOMAIN_KEYS)
    up = [_number(dom[k], f"{where}.domain.{k}", positive=True) if k in dom else math.inf for k in DOMAIN_KEYS]
    kw["domain"] = Box(*up, labels=tuple(f"{name}.{k}" if k in dom else "" for k in DOMAIN_KEYS))
    return BehaviourSpec(name, law, goal, **kw)


def parse_deployment(doc: Any) -> DeploymentSpec:
    """Validate a parsed deployment document (module docstring) -> DeploymentSpec."""
    _keys(doc, "top level", _TOP, _TOP_OPTIONAL)
    check_header(doc, FORMAT, VERSION, DeploymentError, "deployment")
    bs = doc["behaviours"]
    if not isinstance(bs, list) or not 1 <= len(bs) <= MAX_BEHAVIOURS:
        raise DeploymentError(f"key 'behaviours': expected an array of 1 to {MAX_BEHAVIOURS} behaviours, got "
                              f"{type_name(bs) if not isinstance(bs, list) else f'{len(bs)} entries'}")
    out = [_behaviour(b, f"behaviours[{i}]") for i, b in enumerate(bs)]
    names = [b.name for b in out]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise DeploymentError(f"key 'behaviours[{i}].name': expected a unique name, got {n!r} twice")
    for i, b in enumerate(out):
        if b.contain and (b.law not in ("juggle", "catch", "bat") or b.task_goal):
            raise DeploymentError(f"key 'behaviours[{i}].contain' ({b.name}): expected a juggle, catch or bat behaviour "
                                  f"without the task goal, got a {b.law}{' with the task goal' if b.task_goal else ''}")
    tasks = [b.name for b in out if b.task_goal]
    if len(tasks) != 1:
        raise DeploymentError(f"key 'behaviours[*].task_goal': expected exactly one behaviour with the task goal, "
                              f"got {len(tasks)} ({', '.join(tasks) or 'none'})")
    kmin = _number(doc.get("kappa_min", Deployment().kappa_min), "kappa_min", -1.0, 0.0)
    kmax = _number(doc.get("kappa_max", Deployment().kappa_max), "kappa_max", 0.0, 5.0)
    age = _number(doc.get("max_estimate_age_s", Deployment().max_estimate_age_s), "max_estimate_age_s", 0.0, 10.0)
    ready = doc.get("ready_q_rad")
    if ready is not None:
        if not isinstance(ready, list) or len(ready) != 3:
            raise DeploymentError(f"key 'ready_q_rad': expected [phi, theta, psi] (3 numbers, rad), got {ready!r}")
        ready = tuple(_number(x, f"ready_q_rad[{i}]", -math.pi, math.pi) for i, x in enumerate(ready))
    for key, typ in (("note", str), ("dpp_version", str), ("evidence", dict)):
        if key in doc and not isinstance(doc[key], typ):
            raise DeploymentError(f"key {key!r}: expected {'an object' if typ is dict else 'a string'}, "
                                  f"got {type_name(doc[key])}")
    return DeploymentSpec(tuple(out), kmin, kmax, age, ready)


def load_deployment(text: str) -> tuple[DeploymentSpec, str]:
    """Parse and validate a deployment document -> (DeploymentSpec, sha256 of its UTF-8 text).
    ``text`` is the JSON text (ingest.deployment.read_deployment reads files)."""
    if not isinstance(text, str):
        raise DeploymentError(f"load_deployment: expected JSON text (str), got {type(text).__name__}; "
                              "read files with ingest.deployment.read_deployment")
    return parse_deployment(parse_strict(text, DeploymentError)), hashlib.sha256(text.encode("utf-8")).hexdigest()


def dump_deployment(spec: DeploymentSpec, extra: dict[str, Any] | None = None) -> str:
    """Deployment document text (sorted keys, 2-space indent, trailing newline), validated
    by parsing it back. ``extra``: note, evidence, dpp_version."""
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION,
                           "behaviours": [b.to_dict() for b in spec.behaviours],
                           "kappa_min": spec.kappa_min, "kappa_max": spec.kappa_max,
                           "max_estimate_age_s": spec.max_estimate_age_s}
    if spec.ready_q_rad is not None:
        doc["ready_q_rad"] = list(spec.ready_q_rad)
    for key, v in (extra or {}).items():
        if key not in ("note", "evidence", "dpp_version"):
            raise DeploymentError(f"dump_deployment: key {key!r} is unknown; allowed extra keys: note, evidence, "
                                  "dpp_version")
        doc[key] = v
    text = dump_stable(doc, DeploymentError, "dump_deployment")
    load_deployment(text)
    return text
