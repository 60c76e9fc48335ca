"""The compiled form of a deployment: one record per behaviour, in priority order.

``behaviour_table(order)`` turns the backchained behaviours (pipeline.deployment
BehaviourSpec, highest priority first) into a read-only numpy record array of
BEHAVIOUR_DTYPE, which the control step reads with numba: the law code (the recorded mode),
the goal point, set-point apex and gains of the behaviour's mirror law, its follow-through
time constant (NaN: the robot's) and the strict upper bounds of its domain about its own
goal point. The switching rule of a deployment (pipeline.safety.choose_safe_behaviour):
the first row whose domain contains the ball's features about that row's goal wins
(``in_domain``; with the same goal for every row and no safe row this is
pipeline.features.choose_mode on one feature triple); a safe row must also pass the
safe-domain test; a keeping toss or place that ran on the step before keeps the ball from
the rows after it (``keep``).
``behaviour_reference_into`` runs the row's law. Pure computation.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numba import njit

from .features import HOLD, features
from .bat import bat_reference_into
from .ferry import ferry_reference_into
from .mirror import absorb_into, goal_polar, mirror_law_polar_into
from .palmrest import palm_brake_into, palm_roll_into, palm_yaw_band_into
from .palmshape import palm_shaped_target_into
from .modes import PALM, PLACE, TOSS
from .toss import toss_reference_into

BEHAVIOUR_DTYPE = np.dtype([
    ("law", "i8"),             # JUGGLE, CATCH or PALM (pipeline.modes): the mirror law and the recorded mode
    ("goal_m", "f8", (3,)),    # goal point x, y, z [m]: the law's target and the features' origin
    ("goal_rho_m", "f8"),      # its radius |(x, y)| [m] and ...
    ("goal_phi_rad", "f8"),    # ... its angle atan2(y, x) [rad] (pipeline.mirror.goal_polar: the mirror law's)
    ("apex_m", "f8"),          # set-point apex above the impact plane [m] (juggle, catch)
    ("kappa1_kgpj", "f8"),     # energy gain [kg/J] (juggle, catch)
    ("kp_radpm", "f8"),        # radial / lateral gain [rad/m]
    ("kd_radspm", "f8"),       # ... on the rates [rad s/m]
    ("tau_s", "f8"),           # follow-through time constant [s]; NaN: robot.follow_through_tau_s
    ("ft_rate_radps", "f8"),   # fastest fade of the follow-through offset [rad/s]; NaN: the robot's
    ("upper", "f8", (3,)),     # domain: strict upper bounds on eta [J/kg], phi [m], kappa [m/s]
    ("safe", "i8"),            # 1: the safe-domain rule applies (pipeline.safety)
    ("contain", "i8"),         # 1: a containing behaviour, whose domain is also "escaping" (pipeline.reach)
    ("reach_margin_m", "f8"),  # ... this far inside the reach boundary [m]
    ("step_m", "f8"),          # place: the lead of its moving goal [m]
    ("target_m", "f8", (3,)),  # toss: the aim point of its arc [m]
    ("lead_s", "f8"),          # toss: the lead of its ramp before the strike [s]
    ("radius_m", "f8"),        # toss: a flight falling this near the aim is let go [m]
    ("pop_mps", "f8"),         # toss: the blade's normal speed that pops a resting ball [m/s]
    ("ferry", "i8"),           # 1: the ferry law (pipeline.ferry; law is then TOSS, its recorded mode)
    ("lift_rad", "f8"),        # ferry: elevation kept above the boxes' clearance [rad]
    ("bat", "i8"),             # 1: the bat law (pipeline.bat; law is then TOSS, its recorded mode)
    ("keep", "i8"),            # toss, place: 1 keeps the ball it ran on (pipeline.safety.keeps), 0 not
    ("absorb_kappa", "f8"),    # palm: absorption gain (pipeline.mirror.absorb_into); 0: the passive palm
    ("absorb_window_m", "f8"),  # palm: gap to its commanded blade within which that term acts [m]
    ("shaped", "i8"),          # palm: 1 for the shaped profile (pipeline.palmshape), 0 the PD's own tilts
    ("blade_accel_mps2", "f8"),  # shaped palm: the blade's normal acceleration at the ball, bound [m/s^2]
    ("blade_speed_mps", "f8"),   # ... its normal speed there, bound [m/s]
    ("tilt_max_rad", "f8"),      # ... the elevation's and roll's bound [rad]
    ("kp_far_radpm", "f8"),      # ... its gains far from rest at the goal [rad/m] ...
    ("kd_far_radspm", "f8"),     # ... [rad s/m]
    ("near_m", "f8"),            # ... in full from this far from the goal [m] ...
    ("near_mps", "f8"),          # ... or this fast [m/s]
    ("lateral_gain", "f8"),      # ... the roll's gains over the elevation's
    ("rest_m", "f8"),            # palm: its blade goes level and still within this of the goal [m] (0: never) ...
    ("rest_mps", "f8"),          # ... for a ball slower than this [m/s] (pipeline.palmrest) ...
    ("rest_exit_m", "f8"),       # ... until it is this far [m] ...
    ("rest_exit_mps", "f8"),     # ... or this fast [m/s]
    ("yaw_band_m", "f8"),        # palm: its yaw holds the goal's azimuth within this of it sideways [m] (0: follows)
    ("roll", "i8"),              # palm: 1 when the roll has its own gains (pipeline.palmrest.palm_roll_into), 0 the elevation's
    ("roll_kp_radpm", "f8"),     # ... [rad/m]
    ("roll_kd_radspm", "f8"),    # ... [rad s/m]
    ("brake_kd_radspm", "f8"),   # palm: extra damping while the ball moves away from the goal [rad s/m] (0: none) ...
    ("brake_ramp_m", "f8"),      # ... in full from this far from it [m] ...
    ("brake_max_rad", "f8"),     # ... each extra tilt at most this [rad] ...
    ("brake_gap_m", "f8"),       # ... for a ball on or near the blade [m] (pipeline.palmrest.palm_brake_into)
])


def behaviour_table(order: Sequence, probe: bool = False) -> np.ndarray:
    """Read-only (n,) BEHAVIOUR_DTYPE records of BehaviourSpecs in priority order. A probe
    table (``probe``) runs its single behaviour everywhere: no bounds, no safe rule."""
    t = np.zeros(len(order), dtype=BEHAVIOUR_DTYPE)
    for i, b in enumerate(order):
        if b.law == "palm" and b.rest_m > 0.0 and (b.profile != "pd" or b.absorb_kappa > 0.0):
            raise ValueError(f"behaviour {b.name!r}: a palm with a still blade near rest (rest_m {b.rest_m!r}) runs "
                             f"the pd profile without the absorbing term, got profile {b.profile!r}, absorb_kappa "
                             f"{b.absorb_kappa!r} (pipeline.palmrest)")
        t[i]["law"] = b.law_code
        t[i]["goal_m"] = b.goal_m
        t[i]["goal_rho_m"], t[i]["goal_phi_rad"] = goal_polar(float(t[i]["goal_m"][0]), float(t[i]["goal_m"][1]))
        t[i]["apex_m"] = b.apex_m
        t[i]["kappa1_kgpj"] = b.kappa1_kgpj
        t[i]["kp_radpm"] = b.kp_radpm
        t[i]["kd_radspm"] = b.kd_radspm
        t[i]["tau_s"] = math.nan if b.follow_through_tau_s is None else b.follow_through_tau_s
        t[i]["ft_rate_radps"] = math.nan if b.follow_through_rate_radps is None else b.follow_through_rate_radps
        t[i]["upper"] = (math.inf,) * 3 if probe else b.domain.upper()
        t[i]["safe"] = 0 if probe else int(b.safe)
        t[i]["contain"] = 0 if probe else int(b.contain)
        t[i]["reach_margin_m"] = b.reach_margin_m
        t[i]["step_m"] = b.step_m
        t[i]["target_m"] = b.target_m
        t[i]["lead_s"] = b.lead_s
        t[i]["radius_m"] = b.radius_m
        t[i]["pop_mps"] = b.pop_mps
        t[i]["ferry"] = int(b.law == "ferry")
        t[i]["lift_rad"] = b.lift_rad
        t[i]["bat"] = int(b.law == "bat")
        t[i]["keep"] = 0 if probe else int(b.keep)
        t[i]["absorb_kappa"] = b.absorb_kappa
        t[i]["absorb_window_m"] = b.absorb_window_m
        t[i]["shaped"] = int(b.profile == "shaped")
        t[i]["blade_accel_mps2"] = b.blade_accel_mps2
        t[i]["blade_speed_mps"] = b.blade_speed_mps
        t[i]["tilt_max_rad"] = b.tilt_max_rad
        t[i]["kp_far_radpm"] = b.kp_radpm if b.kp_far_radpm is None else b.kp_far_radpm
        t[i]["kd_far_radspm"] = b.kd_radspm if b.kd_far_radspm is None else b.kd_far_radspm
        t[i]["near_m"] = b.near_m
        t[i]["near_mps"] = b.near_mps
        t[i]["lateral_gain"] = b.lateral_gain
        t[i]["rest_m"] = b.rest_m if b.law == "palm" else 0.0
        t[i]["rest_mps"] = b.rest_mps
        t[i]["rest_exit_m"] = b.rest_exit_m
        t[i]["rest_exit_mps"] = b.rest_exit_mps
        t[i]["yaw_band_m"] = b.yaw_band_m if b.law == "palm" else 0.0
        own_roll = b.law == "palm" and (b.roll_kp_radpm is not None or b.roll_kd_radspm is not None)
        t[i]["roll"] = int(own_roll)
        t[i]["roll_kp_radpm"] = b.roll_kp_radpm if b.roll_kp_radpm is not None else b.kp_radpm
        t[i]["roll_kd_radspm"] = b.roll_kd_radspm if b.roll_kd_radspm is not None else b.kd_radspm
        t[i]["brake_kd_radspm"] = b.brake_kd_radspm if b.law == "palm" else 0.0
        t[i]["brake_ramp_m"] = b.brake_ramp_m
        t[i]["brake_max_rad"] = b.brake_max_rad
        t[i]["brake_gap_m"] = b.brake_gap_m
    t.flags.writeable = False
    return t


@njit(cache=True)
def in_domain(b, row, g: float) -> bool:
    """True when the features of ball state b about the row's goal lie in its domain box."""
    eta, phi, kap = features(b, row.goal_m[0], row.goal_m[1], row.goal_m[2], g)
    return eta < row.upper[0] and phi < row.upper[1] and kap < row.upper[2]


@njit(cache=True, inline="always")
def in_domain_of(b, row, g: float, phi: float, kap: float) -> bool:
    """in_domain given the ball's phi [m] about the row's goal and its kappa [m/s]
    (pipeline.features.features' values; eta is taken here, as features takes it)."""
    eta = g * (b[2] - row.goal_m[2]) + 0.5 * b[5] * b[5]
    return eta < row.upper[0] and phi < row.upper[1] and kap < row.upper[2]


@njit(cache=True, inline="always")
def row_mode(table, i: int) -> int:
    """The recorded mode of row i (its law), HOLD for -1."""
    return HOLD if i < 0 else table[i].law


@njit(cache=True, inline="always")
def behaviour_reference_into(row, b, dep, phys, robot, limits, boxes, q_now, qd_now, q, qd) -> bool:
    """The row's law for ball estimate b: q_r into q (3,), qd_r into qd (3,). A mirror law
    (juggle, catch, palm; the gain clip is the deployment's dep.kappa_min, dep.kappa_max);
    place: the palm law towards a moving goal, the point row.step_m from the ball towards
    the row's goal (the goal itself when nearer); a palm with an absorption gain adds its
    vertical term (pipeline.mirror.absorb_into); a shaped palm's gains are scheduled on the ball's
    distance from rest at the goal and its tilts are bounded (pipeline.palmshape.palm_shaped_target_into); a palm's
    still blade near rest is the control step's (it keeps a latch: pipeline.palmrest), its yaw band holds the
    yaw at the goal's azimuth for a ball near it sideways (pipeline.palmrest.palm_yaw_band_into), its braking adds
    damping while the ball on the blade moves away from the goal (pipeline.palmrest.palm_brake_into); toss: pipeline.toss's strike into the cup,
    which reads the current reference q_now, qd_now (3,) [rad, rad/s] and returns True when
    it coasts (the reference carries on at its rate; pipeline.toss); ferry: pipeline.ferry's
    strikes over the boxes (m, 6) within the joint limits (4,); bat: pipeline.bat's strike back
    to the row's goal, achievable from q_now. False for all but the toss."""
    if row.bat == 1:
        bat_reference_into(b, row, phys, robot, limits, follow_through_rate(row, robot), q_now, qd_now, np.empty(3),
                           np.empty(14), q, qd)
        return False
    if row.ferry == 1:
        ferry_reference_into(b, row, phys, robot, limits, boxes, np.empty(14), np.empty((10, 3)), q, qd)
        return False
    if row.law == TOSS:
        return toss_reference_into(b, row.target_m, row.apex_m, row.lead_s, row.radius_m, row.pop_mps,
                                   phys.gravity_mps2, phys.ball_radius_m, phys.restitution, np.empty(14), q_now,
                                   qd_now, q, qd)
    gx, gy, law = row.goal_m[0], row.goal_m[1], row.law
    rho_g, phi_g = row.goal_rho_m, row.goal_phi_rad  # the row's goal in polar form (goal_polar, once per table)
    if law == PLACE:
        law = PALM
        dx, dy = gx - b[0], gy - b[1]
        d = math.hypot(dx, dy)
        if d > row.step_m:
            gx, gy = b[0] + dx * row.step_m / d, b[1] + dy * row.step_m / d
            rho_g, phi_g = goal_polar(gx, gy)
    mirror_law_polar_into(law, b, rho_g, phi_g, row.kp_radpm, row.kd_radspm, row.apex_m, row.kappa1_kgpj,
                          dep.kappa_min, dep.kappa_max, phys, q, qd)
    if row.law == PALM and row.yaw_band_m > 0.0:  # palm's yaw band (pipeline.palmrest); 0: the yaw follows the ball
        palm_yaw_band_into(b, gx, gy, row.yaw_band_m, q, qd)
    if row.law == PALM and row.roll == 1:  # palm's roll with its own gains (pipeline.palmrest); 0: the elevation's
        palm_roll_into(b, phi_g, row.roll_kp_radpm, row.roll_kd_radspm, q, qd)
    if row.law == PALM and row.brake_kd_radspm > 0.0:  # palm's braking on the way out (pipeline.palmrest); 0: none
        palm_brake_into(b, rho_g, phi_g, row.brake_kd_radspm, row.brake_ramp_m, row.brake_max_rad, row.brake_gap_m,
                        phys, q, qd)
    if row.law == PALM and row.absorb_kappa > 0.0:  # 0: the passive palm, today's law untouched
        absorb_into(b, row.absorb_kappa, row.absorb_window_m, phys, q, qd)
    if row.shaped == 1:  # the shaped palm's target (its profile is the control step's: pipeline.palmshape)
        palm_shaped_target_into(b, gx, gy, row.kp_radpm, row.kd_radspm, row.kp_far_radpm, row.kd_far_radspm,
                                row.near_m, row.near_mps, row.lateral_gain, row.tilt_max_rad, q, qd)
    return False


@njit(cache=True, inline="always")
def follow_through_tau(row, robot) -> float:
    """The row's follow-through time constant [s] (the robot's when the row has none)."""
    return row.tau_s if row.tau_s == row.tau_s else robot.follow_through_tau_s


@njit(cache=True, inline="always")
def follow_through_rate(row, robot) -> float:
    """The row's fastest follow-through fade [rad/s] (the robot's when the row has none)."""
    return row.ft_rate_radps if row.ft_rate_radps == row.ft_rate_radps else robot.follow_through_rate_max_radps
