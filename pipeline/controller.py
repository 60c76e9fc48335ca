"""The thin live controller: mode choice and mirror reference per estimate.

The thresholds file lives in pipeline.thresholdsfile (load_thresholds, dump_thresholds,
re-exported here); the deployment file of N behaviours in pipeline.deployment.

One control path: ``control_step`` (compiled, allocation-free) maps (time, estimate time,
estimated ball state, validity, the ControlLaw built from the thresholds) to mode, joint
reference and rate, and hold flag. The simulator's 1 kHz loop calls it directly with a state
record it owns; ``Controller.step`` is a thin wrapper that owns its state. The mode choice is
memoryless (SCIENCE.md: the automaton re-decides from every estimate) but for two held
states, the keeping rows (safety.keeps) and the passive-hold latch (safety.passive_hold: a
ball about to bounce off the held blade is left to until the impact is past); the reference is not: the follow-through generator smooths the mirror output (its offset and the previous mirror
output live in the step's explicit state, CONTROL_STATE_DTYPE), and a hold keeps the last
commanded reference. Times are integer nanoseconds inside the step, as in the recordings, so
a recorded run replays bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from .composition import CompositionError, SwitchingRule, deployment_rule, validate_thresholds
from .deployment import DeploymentSpec, default_deployment
from .errors import StateError
from .bat import braking, cap_brake_speed, held
from .behaviours import behaviour_reference_into, follow_through_rate, follow_through_tau, row_mode
from .features import HOLD, MODE_NAMES, eta_phi, features, kappa_kept  # noqa: F401 (features: the definition)
from .ferry import keep_clear, leaving
from .palmrest import palm_rest_into
from .palmshape import shape_tilt
from .params import Deployment, Physics, Robot, Thresholds
from .safety import (PASSIVE_FREE, PASSIVE_SPENT, choose_safe_behaviour_of, passive_hold, ready_pose,
                     safety_boxes)
from .thresholdsfile import (FORMAT, OPTIONAL_KEYS, THRESHOLD_KEYS, VERSION, dump_thresholds,  # noqa: F401
                             load_thresholds)

STATE_COMPONENTS = ("x", "y", "z", "xdot", "ydot", "zdot")


# ---------------------------------------------------------------------------- the control step

#: The explicit state of the control step (one record; the live Controller owns one, the
#: simulator's loop owns one per episode). Times in integer ns, angles [rad], rates [rad/s].
CONTROL_STATE_DTYPE = np.dtype([
    ("n_steps", "i8"),        # steps taken since the state was made
    ("t_ns", "i8"),           # time of the previous step [ns]
    ("mode", "i8"),           # mode of the previous step (HOLD before the first)
    ("behaviour", "i8"),      # its row in the behaviour table (-1: HOLD)
    ("hold", "i8"),           # 1 when the previous step held
    ("feat", "f8", (3,)),     # eta [J/kg], phi [m], kappa [m/s] of the previous step (NaN: not evaluated)
    ("qr", "f8", (3,)),       # commanded joint reference [rad] (the output; what a hold keeps)
    ("qdr", "f8", (3,)),      # commanded joint rate [rad/s]
    ("off", "f8", (3,)),      # follow-through offset [rad] added to the mirror output
    ("m_prev", "f8", (3,)),   # previous mirror output q [rad] ...
    ("md_prev", "f8", (3,)),  # ... and its rate [rad/s]
    ("have_m", "i8"),         # 1 when the previous step ran a mirror law (follow-through live)
    ("passive", "i8"),        # the passive-hold latch (safety.passive_hold): 0 free, 1 held, 2 spent
    ("passive_t_ns", "i8"),   # ... the predicted contact with the held blade it holds for [ns]
    ("passive_end_ns", "i8"), # ... and the latest it holds [ns]
    ("m", "f8", (3,)),        # scratch: this step's mirror output q [rad] ...
    ("md", "f8", (3,)),       # ... and rate [rad/s]
    ("sb", "f8", (6,)),       # scratch of the safe-domain test (pipeline.safety): a predicted ball state,
    ("sq", "f8", (3,)),       # ... a predicted reference [rad] ...
    ("sqd", "f8", (3,)),      # ... and its rate [rad/s]
    ("sw", "f8", (16, 3)),    # ... and the obstacle tests' rows
    ("rest", "i8"),           # palm's still blade near rest (pipeline.palmrest): the latched row + 1, 0 free
    ("rest_yaw", "f8"),       # ... the yaw it holds [rad]
    ("kap_memo", "f8", (3,)), # scratch: the last (xdot, ydot) whose kappa was taken, and that kappa (features.kappa_kept)
])

STEP_OK = 0
STEP_FUTURE = 1  # the estimate's time is after the step's time (negative age)
# a non-finite component i of the estimate is reported as -1 - i


@njit(cache=True, inline="always")
def first_nonfinite(b) -> int:
    """Index of the first NaN/inf component of b, or -1."""
    for i in range(b.shape[0]):
        if not math.isfinite(b[i]):
            return i
    return -1


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def hold_decision(age_ns: int, valid: bool, max_age_ns: int) -> bool:
    """THE hold rule: the paddle holds still when the estimate is not valid (the observer
    says so) or older than max_age_ns (age = step time - estimate time, ns)."""
    return (not valid) or age_ns > max_age_ns


@njit(cache=True, inline="always")
def follow_through(cs, tau: float, dt: float, rate: float) -> None:
    """The follow-through generator: qr = mirror output + an offset that absorbs what the
    mirror output did beyond its own smooth motion (a trapezoidal prediction, so curvature
    is not taken for a jump), and that fades at rate offset / tau, at most ``rate`` [rad/s]
    (the behaviour's, behaviours.follow_through_rate; no jerk after a hold or a switch). After a step
    without a mirror law (have_m == 0) the offset restarts from the last commanded
    reference, so the reference is continuous. tau [s]: the behaviour's time constant
    (behaviours.follow_through_tau). Reads cs.m, cs.md (this step's mirror output); writes
    cs.qr, cs.qdr (unclipped), cs.off, cs.m_prev, cs.md_prev, cs.have_m."""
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


@njit(cache=True, inline="always")
def control_step(cst, t_ns: int, estimate_t_ns: int, b, valid: bool, dep, phys, robot, table, limits,
                 max_age_ns: int, boxes) -> int:
    """THE control step, shared by the live Controller and the simulator's 1 kHz loop.

    cst: (1,) CONTROL_STATE_DTYPE array (the step's explicit state, updated in place);
    t_ns: time of this step [ns]; estimate_t_ns: time of the newest measurement in the
    estimate [ns]; b (6,): the ball estimate for time t_ns (x, y, z [m], xdot, ydot, zdot
    [m/s]); valid: the observer's validity flag; dep, phys, robot: pipeline.params
    NamedTuples (dep: the task goal, the gain clip); table (n,) BEHAVIOUR_DTYPE: the
    behaviours in priority order (composition.deployment_rule); limits (4,): joint limits
    phi, theta, psi [rad] and the rate limit [rad/s]; max_age_ns: oldest usable estimate
    [ns]; boxes (m, 6): the workspace obstacles, inflated, that the safe-domain rule clears.

    1. hold_decision (invalid or stale estimate) -> mode HOLD; else the passive-hold latch
       (safety.passive_hold: a ball about to bounce off the held blade is left to, until the
       impact is past) and the first behaviour whose domain contains b and, if it is a safe
       behaviour, that keeps ball and paddle clear of the boxes and is not held back by the
       latch (safety.choose_safe_behaviour) runs (HOLD when none does);
    2. HOLD keeps the last commanded reference with zero rate; a behaviour runs its mirror
       law, smoothed by the follow-through generator (a toss that coasts carries the last
       reference on at its rate; a palm with a still blade near rest has its mirror output
       level and still while its latch holds, palmrest.palm_rest_into); a bat's brake is capped in speed at the ball
       (bat.cap_brake_speed); a shaped palm's elevation and roll move along its profile
       (palmshape.shape_tilt); the reference of a ferry or safe row is then kept clear
       of the boxes, lifted before it swings (ferry.keep_clear);
    3. clip_reference, the one clipping rule.
    Writes cst[0].mode (the behaviour's law), .behaviour (its row, -1 for HOLD), .hold, .rest, .rest_yaw (the latch),
    .passive, .passive_t_ns, .passive_end_ns (the latch), .feat (about the task goal; NaN when b is not valid), .qr, .qdr. Returns STEP_OK,
    STEP_FUTURE (estimate time after t_ns; nothing changed) or -1 - i when component i of
    a valid b is not finite (nothing changed). Allocation-free."""
    cs = cst[0]
    age = t_ns - estimate_t_ns
    if age < 0:
        return STEP_FUTURE
    row = -1
    if valid:
        bad = first_nonfinite(b)
        if bad >= 0:
            return -1 - bad
        eta, phi = eta_phi(b, dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, phys.gravity_mps2)
        kap = kappa_kept(b, cs.kap_memo)  # features' kappa (the same value; kept while xdot, ydot are)
        cs.feat[0] = eta
        cs.feat[1] = phi
        cs.feat[2] = kap
        if not hold_decision(age, valid, max_age_ns):
            if boxes.shape[0] > 0:  # the latch, before the rule (without boxes it never latches: passive_hold)
                passive_hold(b, t_ns, estimate_t_ns, max_age_ns, phys, robot, boxes, cs)
            # the rule, given the features just taken (kappa is every row's; phi every row's with the task goal)
            row = choose_safe_behaviour_of(b, table, dep.goal_x_m, dep.goal_y_m, phi, kap, dep, phys, robot, limits,
                                           boxes, cs)
            if row >= 0 and cs.passive == PASSIVE_SPENT:
                cs.passive = PASSIVE_FREE  # a behaviour ran: a later hold may latch again
    else:
        for j in range(3):
            cs.feat[j] = math.nan
    dt = (t_ns - cs.t_ns) / 1e9 if cs.n_steps > 0 else 0.0
    mode = row_mode(table, row)
    if row >= 0 and cs.rest != 0 and cs.rest != row + 1:
        cs.rest = 0  # another row runs: palm's still-blade latch lets go (a hold keeps it)
    if row < 0 or (table[row].ferry == 1 and leaving(b, cs.qr, robot, phys.ball_radius_m, cs.sw)) or (
            table[row].bat == 1 and held(b, cs.qr, robot, phys.ball_radius_m, cs.sw)):
        cs.have_m = 0
        for j in range(3):
            cs.qdr[j] = 0.0
    else:
        for j in range(3):
            cs.sq[j] = cs.qr[j]  # the previous commanded reference (sq: scratch of the safe test, done)
        if table[row].shaped == 1:
            for j in range(3):
                cs.sqd[j] = cs.qdr[j]  # ... and its rate (sqd: likewise), where the shaped palm's profile starts
        if behaviour_reference_into(table[row], b, dep, phys, robot, limits, boxes, cs.qr, cs.qdr, cs.m, cs.md):
            for j in range(3):  # the law coasts: the reference carries on at its rate
                cs.qr[j] += cs.qdr[j] * dt
            cs.have_m = 0  # the next law step restarts its follow-through from here
        else:
            if table[row].rest_m > 0.0:  # palm near rest: a level, still blade (pipeline.palmrest)
                palm_rest_into(cs, row, table[row], b, cs.m, cs.md)
            follow_through(cs, follow_through_tau(table[row], robot), dt, follow_through_rate(table[row], robot))
            if table[row].shaped == 1:  # the shaped palm: its tilts along a profile the ball can follow
                shape_tilt(b, cs.sq, cs.sqd, cs.qr, cs.qdr, dt, table[row].blade_accel_mps2,
                           table[row].blade_speed_mps, robot.blade_s_min_m)
                for j in range(3):
                    cs.off[j] = cs.qr[j] - cs.m[j]  # the follow-through goes on from the shaped reference
            if table[row].bat == 1 and braking(b, cs.sq, phys.ball_radius_m):  # the brake's blade: speed capped
                cap_brake_speed(b, cs.sq, cs.qr, cs.qdr, dt, cs.sw[0])
                for j in range(3):
                    cs.off[j] = cs.qr[j] - cs.m[j]  # the follow-through goes on from the capped reference
            if table[row].ferry == 1 or table[row].safe == 1:  # no safe row commands its blade into a box
                fy = table[row].ferry == 1
                keep_clear(cs.qr, cs.qdr, cs.sq, table[row].lift_rad if fy else 0.0, dt, fy, robot, limits, boxes,
                           cs.sw)
    clip_reference(cs.qr, cs.qdr, limits)
    cs.mode = mode
    cs.behaviour = row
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
    before the first step, where the arm waits (the deployment's ready pose, by default the
    blade level pointing at the goal: safety.ready_pose); boxes (m, 6) read-only: the
    workspace obstacles inflated by safety.SAFETY_MARGIN_M, that the safe-domain rule
    clears (rows min x, y, z, max x, y, z [m])."""

    rule: SwitchingRule
    deployment: Deployment
    physics: Physics
    robot: Robot
    limits: np.ndarray
    max_age_ns: int
    home_q_rad: np.ndarray
    boxes: np.ndarray = dataclasses.field(default_factory=lambda: _frozen(np.zeros((0, 6))))

    @property
    def behaviour_names(self) -> tuple[str, ...]:
        """Names of the behaviour table's rows (priority order)."""
        return tuple(b.name for b in self.rule.order) if not self.rule.probe else (self.rule.probe,)

    def kernel_args(self) -> tuple:
        """The control step's arguments after the robot: (table, limits, max_age_ns, boxes)."""
        return (self.rule.table, self.limits, self.max_age_ns, self.boxes)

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
        st["behaviour"][0] = -1
        return st


def _floats(group, cls, what: str):
    if not isinstance(group, cls):
        raise TypeError(f"{what}: expected a pipeline.params.{cls.__name__}, got {type(group).__name__}")
    return cls(*(float(v) for v in group))


def control_law(thresholds: Thresholds, deployment: Deployment = Deployment(), physics: Physics = Physics(),
                robot: Robot = Robot(), *, probe: str = "", boxes: np.ndarray | None = None) -> ControlLaw:
    """The control law of thresholds K1..K4 (the Thresholds that load_thresholds returns)
    with the deployment's set points, gains and estimate age limit; ``probe`` (palm, catch,
    juggle) runs that behaviour everywhere (composition.switching_rule): the palm/catch/
    juggle deployment pipeline.deployment.default_deployment run by ``deployment_law``."""
    spec = default_deployment(validate_thresholds(thresholds), _floats(deployment, Deployment, "deployment"))
    return deployment_law(spec, deployment, physics, robot, probe=probe, boxes=boxes, thresholds=thresholds)


def deployment_law(spec: DeploymentSpec, deployment: Deployment = Deployment(), physics: Physics = Physics(),
                   robot: Robot = Robot(), *, probe: str = "", boxes: np.ndarray | None = None,
                   thresholds: Thresholds | None = None) -> ControlLaw:
    """The control law of a deployment of N behaviours (pipeline.deployment.DeploymentSpec,
    e.g. from load_deployment): the behaviours backchained by composition.deployment_rule;
    ``deployment`` supplies what the spec does not set (spec.params: the task goal, the gain
    clip and the estimate age are the spec's); ``boxes`` (m, 6) the workspace obstacles of
    the safe-domain rule (none by default; the law holds them inflated by
    safety.SAFETY_MARGIN_M); ``probe`` runs one behaviour everywhere."""
    dep = spec.params(_floats(deployment, Deployment, "deployment"))
    phys = _floats(physics, Physics, "physics")
    rob = _floats(robot, Robot, "robot")
    rule = deployment_rule(spec, phys, probe, thresholds)
    limits = np.array([rob.phi_max_rad, rob.theta_max_rad, rob.psi_max_rad, rob.joint_speed_max_radps])
    if not (np.all(np.isfinite(limits)) and np.all(limits >= 0)):
        raise ValueError(f"robot joint limits must be finite and >= 0, got {limits.tolist()}")
    age = dep.max_estimate_age_s
    if not (math.isfinite(age) and age >= 0):
        raise ValueError(f"max_estimate_age_s: expected a finite number >= 0 [s], got {age!r}")
    box_arr = safety_boxes(np.zeros((0, 6)) if boxes is None else boxes)
    home = ready_pose(spec.ready_q_rad, (dep.goal_x_m, dep.goal_y_m), rob, limits, box_arr)
    return ControlLaw(rule, dep, phys, rob, _frozen(limits), int(round(age * 1e9)), _frozen(home), _frozen(box_arr))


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
    behaviour: str = ""  # the behaviour that ran ("" for HOLD)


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
        self.behaviour_names = law.behaviour_names
        self._args = (law.deployment, law.physics, law.robot, *law.kernel_args())
        self.reset()

    def reset(self) -> None:
        """Back to the fresh state: reference at home_q_rad, no follow-through history."""
        self.state = self.law.new_state()
        st = self.state
        self._mode, self._feat, self._qr, self._qdr = st["mode"], st["feat"][0], st["qr"][0], st["qdr"][0]
        self._row = st["behaviour"]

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
        row = int(self._row[0])
        return ControlOutput(mode, MODE_NAMES[mode], _frozen(self._qr.copy()), _frozen(self._qdr.copy()),
                             f[0], f[1], f[2], mode == HOLD, self.behaviour_names[row] if row >= 0 else "")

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
