"""Ferrying Φ_F: bat the ball over an obstacle, take the paddle over it while the ball flies.

A ball on the far side of a beam cannot be reached by a level blade (the beam lies under
the arm between the base and the ball), and a blade that follows the ball's bearing at the
impact plane cannot yaw across the beam. The ferry law is computed afresh from the sensed
ball state b (6,) [m, m/s] and the workspace boxes at every control step (never replayed):

1. **Which strike.** The *receive* strike (pipeline.toss.strike_plan towards the aim
   ``goal_m`` + r with the arc apex ``apex_m``: it takes out the ball's horizontal speed
   and hands it to the laws at the goal) when its pose, and its ramp's start, meet no box;
   otherwise (the ball is in the boxes' shadow, e.g. on the far side of the beam) the
   *crossing* strike (``raised_strike``) bats it onto the arc that lands on ``target_m``
   (or a point up to TARGET_STEPS - 1 steps of TARGET_STEP_M inward of it along its
   bearing: the first whose strike's roll is within ROLL_USE of the limit).
2. **The crossing strike from a raised blade.** The blade at elevation theta_s above the
   boxes can only push along its normal n, which is perpendicular to the arm axis a:
   the outgoing velocity v_out keeps v_in . a. The arc from the strike point p to the
   target with flight time t_f has v_out . a = (target - p) . a / t_f + g t_f a_z / 2, so
   t_f is the positive root of (g a_z / 2) t_f^2 - (v_in . a) t_f + (target - p) . a = 0;
   n = (v_out - v_in) / |v_out - v_in| (the roll psi is what turns the normal there), and
   the strike time solves n . p(t) = r (Newton steps, n and the arm's bearing recomputed
   each step), so the contact point lies on the arm axis at elevation theta_s. The blade's
   normal speed follows from restitution as for the toss (pipeline.toss).
   theta_s = e + ``lift_rad`` + the ramp's rise, e the lowest elevation at which the
   cocked blade (the start of the strike's ramp, ``lead_s`` before the strike) meets no
   box (``clear_elevation``, searched upward on a LIFT_STEP_RAD grid from minus the
   ramp's rise, so that without a box in the way the strike is level plus lift_rad).
3. **The reference** is the toss's: the ramp that reaches the strike pose at the strike
   with the strike's shoulder rate, held cocked before (pipeline.toss.strike_pose). Once
   the crossing strike has sent the ball over, the receive strike's pose is clear: the
   reference swings there at once (the follow-through of the row, fast for a ferry).
4. **Over the obstacle** (``lift_clear``, applied by the control step to the commanded
   reference of a ferry row after the follow-through): the commanded elevation is raised to
   the lowest one at which the paddle, at the commanded yaw and at that yaw moved
   LAG_S back and forward at its rate, meets no box, plus ``lift_rad``. So while the
   reference swings the blade from the far side to the receive pose, the blade passes over
   the beam and comes down once it is clear.
   4b. **Lift before the swing** (``keep_clear``, the control step's use of it, for a ferry
   row and for every safe row, the latter without lift_rad): when the lift was needed, the
   commanded reference moves from the previous step's by at most the joint rate limit per
   joint (a safe row's blade is not raised, only kept from sinking into a box: it must not
   be driven up into its ball), and its yaw and roll wait while the paddle at the new yaw and the rising elevation
   would meet a box; so a switch (to a ferry from a low blade near the beam, or from a
   ferry over the beam to a juggle) raises the blade before it swings, and no safe row
   commands its blade into a box.
5. **Letting the ball leave** (``leaving``, in the control step): while a ball is over the
   blade, less than SEPARATION_M above its plane and moving away from it, the commanded
   reference of a ferry row holds still (zero rate), so that neither the strike's ramp nor
   the swing over the beam strikes it a second time.

Boxes are the ControlLaw's (inflated by pipeline.safety.SAFETY_MARGIN_M). The ferry
records as mode ``toss`` (a strike law; the behaviour's name is on /controller/behaviour).
Units: metres, seconds, radians. Pure computation, numba-compiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .obstacles import first_contact, paddle_hits
from .robot import blade_frame_into
from .toss import NEWTON_STEPS, MAX_STRIKE_S, fall_time, landing_point, strike_plan, strike_pose

LIFT_STEP_RAD = 0.01  # grid of the clearance search [rad]
LAG_S = 0.015         # the lifted pose is cleared this far back and ahead along the yaw rate [s]
MIN_FLIGHT_S = 0.05   # shortest crossing arc planned [s]
TARGET_STEPS = 4      # the crossing target is tried at these many points ...
TARGET_STEP_M = 0.05  # ... this far apart inward along its bearing [m]
ROLL_USE = 0.8        # ... until the strike's roll is within this share of the roll limit
SEPARATION_M = 0.08   # a ferry's blade holds still until a struck ball is this far above it [m]
PHASE_CROSS = 0       # ferry_plan: the crossing strike
PHASE_RECEIVE = 1     # ... the receive strike on the goal side


@njit(cache=True)
def paddle_clear(phi: float, theta: float, psi: float, robot, boxes, W) -> bool:
    """True when the paddle (blade and link) at joints (phi, theta, psi) [rad] meets no box.
    W: (>= 8, 3) scratch."""
    F = W[5:8]
    blade_frame_into(phi, theta, psi, F)
    return paddle_hits(F[0], F[1], robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m,
                       boxes, W) < 0


@njit(cache=True)
def clear_elevation(phi: float, theta0: float, psi: float, theta_max: float, robot, boxes, W) -> float:
    """The lowest elevation theta >= theta0 on the grid theta0 + k LIFT_STEP_RAD [rad] at
    which the paddle at (phi, theta, psi) meets no box; theta_max when none up to it."""
    th = theta0
    while th < theta_max:
        if paddle_clear(phi, th, psi, robot, boxes, W):
            return th
        th += LIFT_STEP_RAD
    return theta_max


@njit(cache=True)
def raised_strike(b, target, theta_s: float, g: float, r: float, alpha: float, plan) -> float:
    """The crossing strike of ball b from a blade at elevation theta_s [rad] onto the arc
    landing on target (3,) [m] (module docstring, step 2). Writes plan (14,) in
    pipeline.toss's STRIKE_RESULT layout (t_c, p_c, v_in, v_out, n, u_n); returns t_c [s]."""
    sth, cth = math.sin(theta_s), math.cos(theta_s)
    rho = math.hypot(b[0], b[1])
    t = fall_time(b[2], b[5], rho * sth / max(cth, 1e-6) + r, g)
    p, vi, vo, n = plan[1:4], plan[4:7], plan[7:10], plan[10:13]
    n[0], n[1], n[2] = 0.0, 0.0, 1.0
    A = 0.5 * g * sth
    for i in range(NEWTON_STEPS):
        p[0] = b[0] + b[3] * t
        p[1] = b[1] + b[4] * t
        p[2] = b[2] + b[5] * t - 0.5 * g * t * t
        vi[0], vi[1], vi[2] = b[3], b[4], b[5] - g * t
        phi = math.atan2(p[1] - r * n[1], p[0] - r * n[0])
        ax, ay, az = cth * math.cos(phi), cth * math.sin(phi), sth
        D = (target[0] - p[0]) * ax + (target[1] - p[1]) * ay + (target[2] - p[2]) * az
        B = vi[0] * ax + vi[1] * ay + vi[2] * az
        if A > 1e-9:
            disc = B * B - 4.0 * A * D
            t_f = (B + math.sqrt(disc)) / (2.0 * A) if disc >= 0.0 else math.sqrt(max(D, 0.0) / A)
        else:
            t_f = D / B if B * D > 0.0 else MIN_FLIGHT_S
        t_f = min(max(t_f, MIN_FLIGHT_S), MAX_STRIKE_S)
        vo[0] = (target[0] - p[0]) / t_f
        vo[1] = (target[1] - p[1]) / t_f
        vo[2] = (target[2] - p[2]) / t_f + 0.5 * g * t_f
        dx, dy, dz = vo[0] - vi[0], vo[1] - vi[1], vo[2] - vi[2]
        m = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
        n[0], n[1], n[2] = dx / m, dy / m, dz / m
        f = n[0] * p[0] + n[1] * p[1] + n[2] * p[2] - r
        fd = n[0] * vi[0] + n[1] * vi[1] + n[2] * vi[2]
        if fd >= -1e-6 or abs(f) < 1e-13 or i == NEWTON_STEPS - 1:
            break
        t = min(max(t - f / fd, 0.0), MAX_STRIKE_S)
    vin_n = n[0] * vi[0] + n[1] * vi[1] + n[2] * vi[2]
    vout_n = n[0] * vo[0] + n[1] * vo[1] + n[2] * vo[2]
    plan[0] = t
    plan[13] = (vout_n + alpha * vin_n) / (1.0 + alpha)
    return t


@njit(cache=True)
def ferry_plan(b, row, phys, robot, limits, boxes, plan, W) -> int:
    """The ferry's strike for ball b (module docstring, steps 1-2) into plan (14,)
    (pipeline.toss STRIKE_RESULT); W: (10, 3) scratch. Returns PHASE_CROSS or PHASE_RECEIVE."""
    g, r, alpha = phys.gravity_mps2, phys.ball_radius_m, phys.restitution
    tg = row.target_m
    aim = W[8]  # W[:8]: the clearance tests' scratch
    aim[0], aim[1], aim[2] = row.goal_m[0], row.goal_m[1], row.goal_m[2] + r
    strike_plan(b, aim, row.apex_m, 0.0, g, r, alpha, plan)
    phi, theta, psi, thd = strike_pose(plan, r)
    if paddle_clear(phi, theta, psi, robot, boxes, W) and \
            paddle_clear(phi, theta - thd * min(plan[0], row.lead_s), psi, robot, boxes, W):
        return PHASE_RECEIVE
    # the receive pose is in the boxes' shadow: bat the ball across
    th_max = limits[1]
    phi_b = math.atan2(b[1], b[0])
    rho_t = math.hypot(tg[0], tg[1])
    theta_b = clear_elevation(phi_b, 0.0, 0.0, th_max, robot, boxes, W) + row.lift_rad
    for c in range(TARGET_STEPS):
        # the target, moved inward along its bearing until the strike's roll is within ROLL_USE of the limit
        f = max(rho_t - c * TARGET_STEP_M, robot.blade_s_min_m) / rho_t
        aim[0], aim[1], aim[2] = tg[0] * f, tg[1] * f, tg[2]
        theta_s = theta_b
        for _ in range(2):
            raised_strike(b, aim, min(theta_s, th_max), g, r, alpha, plan)
            phi, theta, psi, thd = strike_pose(plan, r)
            ramp = max(thd, 0.0) * row.lead_s
            theta_s = clear_elevation(phi, -ramp, psi, th_max, robot, boxes, W) + row.lift_rad + ramp
        raised_strike(b, aim, min(theta_s, th_max), g, r, alpha, plan)
        if abs(strike_pose(plan, r)[2]) <= ROLL_USE * limits[2]:
            break
    return PHASE_CROSS


@njit(cache=True)
def ferry_reference_into(b, row, phys, robot, limits, boxes, plan, W, q, qd) -> None:
    """The ferry law's joint reference for ball estimate b: q_r into q (3,) [rad], qd_r into
    qd (3,) [rad/s] (module docstring, step 3: the ramp to the planned strike)."""
    ferry_plan(b, row, phys, robot, limits, boxes, plan, W)
    t_c = plan[0]
    phi, theta, psi, thd = strike_pose(plan, phys.ball_radius_m)
    lead = min(t_c, row.lead_s)
    q[0], q[1], q[2] = phi, theta - thd * lead, psi
    qd[0], qd[1], qd[2] = 0.0, thd if 0.0 < t_c <= row.lead_s else 0.0, 0.0


@njit(cache=True)
def lift_clear(qr, qdr, lift_rad: float, robot, limits, boxes, W) -> bool:
    """Raise the commanded elevation qr[1] to the lowest one clearing every box at the
    commanded yaw and at that yaw LAG_S back and ahead along qdr[0], plus lift_rad (module
    docstring, step 4); at most the elevation limit. The rate qdr[1] pushing it down is
    then 0. Returns True when it lifted."""
    if boxes.shape[0] == 0:
        return False
    th_max = limits[1]
    need = -th_max
    for k in range(3):
        ph = qr[0] + (k - 1) * qdr[0] * LAG_S
        if not paddle_clear(ph, qr[1], qr[2], robot, boxes, W):
            need = max(need, clear_elevation(ph, qr[1], qr[2], th_max, robot, boxes, W) + lift_rad)
    if need <= qr[1]:
        return False
    qr[1] = min(need, th_max)
    if qdr[1] < 0.0:
        qdr[1] = 0.0
    return True


@njit(cache=True)
def keep_clear(qr, qdr, prev, lift_rad: float, dt: float, rise: bool, robot, limits, boxes, W) -> bool:
    """Lift before the swing (module docstring, step 4b): ``lift_clear`` of the commanded
    reference qr, qdr (lift_rad above the clearance); when it had to lift, the elevation is
    that lifted one when ``rise`` (a ferry), else (a mirror law, whose blade must not be
    driven up into its ball) the commanded one but not below the lower of the lifted one and
    prev's (the blade does not sink into a box); then the reference moves from prev (3,),
    the previous step's commanded reference [rad], by at most the joint rate limit times dt
    [s] per joint (a path the servo can follow), and the yaw and roll stay at prev's while
    the paddle at the new yaw, or LAG_S ahead along its rate, and the new elevation would
    meet a box: the blade rises first. Returns True when lift_clear lifted."""
    cmd = qr[1]
    if not lift_clear(qr, qdr, lift_rad, robot, limits, boxes, W):
        return False
    if not rise:
        qr[1] = max(cmd, min(prev[1], qr[1]))
        if qr[1] != cmd:
            qdr[1] = 0.0
    step = limits[3] * dt
    for j in range(3):
        d = qr[j] - prev[j]
        if d > step:
            qr[j] = prev[j] + step
            qdr[j] = limits[3]
        elif d < -step:
            qr[j] = prev[j] - step
            qdr[j] = -limits[3]
    if not (paddle_clear(qr[0], qr[1], qr[2], robot, boxes, W)
            and paddle_clear(qr[0] + qdr[0] * LAG_S, qr[1], qr[2], robot, boxes, W)):
        qr[0], qr[2] = prev[0], prev[2]
        qdr[0], qdr[2] = 0.0, 0.0
    return True


@njit(cache=True)
def leaving(b, q, robot, r: float, W) -> bool:
    """True when ball b is leaving the blade at joints q (3,) [rad]: over the blade (within
    a ball radius of its edges), less than SEPARATION_M above it and moving away from its
    plane. The control step then holds a ferry's reference (module docstring, step 5)."""
    F = W[5:8]
    blade_frame_into(q[0], q[1], q[2], F)
    s = F[0][0] * b[0] + F[0][1] * b[1] + F[0][2] * b[2]
    w = F[1][0] * b[0] + F[1][1] * b[1] + F[1][2] * b[2]
    d = F[2][0] * b[0] + F[2][1] * b[1] + F[2][2] * b[2] - r
    vn = F[2][0] * b[3] + F[2][1] * b[4] + F[2][2] * b[5]
    return (vn > 0.0 and -r < d < SEPARATION_M and robot.blade_s_min_m - r <= s <= robot.blade_s_max_m + r
            and abs(w) <= robot.blade_half_width_m + r)


@njit(cache=True)
def planned_flight_s(plan, z_land: float, g: float, W) -> float:
    """Flight time [s] of the planned outgoing arc (plan's p_c, v_out) down to z_land [m]
    (0 when it never reaches it)."""
    t = landing_point(plan[1:4], plan[7:10], z_land, g, W[9])
    return t if t == t else 0.0


SAFE_SAMPLES = 12  # poses of the safe-domain test over each predicted flight and over the swing


@njit(cache=True)
def _lifted_clear(q, qd, row, robot, limits, boxes, W) -> bool:
    """The reference q, qd clipped to the joint limits and lifted (lift_clear): clear of every box?"""
    for j in range(3):
        q[j] = min(max(q[j], -limits[j]), limits[j])
    lift_clear(q, qd, row.lift_rad, robot, limits, boxes, W)
    return paddle_clear(q[0], q[1], q[2], robot, boxes, W)


@njit(cache=True)
def _flight_clear(b, row, phys, robot, limits, boxes, plan, W, sb, q, qd) -> bool:
    """Over the predicted flight of b to its planned strike: the ball touches no box and the
    ferry's lifted reference at SAFE_SAMPLES + 1 times meets none. Leaves b's strike in plan."""
    g, r = phys.gravity_mps2, phys.ball_radius_m
    phase = ferry_plan(b, row, phys, robot, limits, boxes, plan, W)
    T = plan[0]
    if T > 0.0 and first_contact(b[:3], b[3:], T, g, r, boxes)[0] >= 0.0:
        return False
    for k in range(SAFE_SAMPLES + 1):
        t = T * k / SAFE_SAMPLES
        sb[0], sb[1], sb[2] = b[0] + b[3] * t, b[1] + b[4] * t, b[2] + b[5] * t - 0.5 * g * t * t
        sb[3], sb[4], sb[5] = b[3], b[4], b[5] - g * t
        ferry_reference_into(sb, row, phys, robot, limits, boxes, np.empty(14), W, q, qd)
        if not _lifted_clear(q, qd, row, robot, limits, boxes, W):
            return False
    z_land = row.target_m[2] if phase == PHASE_CROSS else row.goal_m[2] + r
    t_f = planned_flight_s(plan, z_land, g, W)
    return first_contact(plan[1:4], plan[7:10], t_f, g, r, boxes)[0] < 0.0


@njit(cache=True)
def ferry_is_safe(b, row, phys, robot, limits, boxes) -> bool:
    """The safe-domain test of a ferry row for ball estimate b (6,) against the inflated boxes
    (m, 6): (1) the flight to the planned strike touches no box, (2) the lifted reference at
    SAFE_SAMPLES + 1 times of it meets none, (3) the planned arc after the strike touches
    none; for a crossing strike also, over that arc (its state at SAFE_SAMPLES + 1 times),
    (1)-(3) of the receive strike that follows, and (4) the swing from the crossing strike's
    pose to the receive pose (joints interpolated linearly at SAFE_SAMPLES + 1 points, each
    lifted): the lift clears every box within the elevation limit. True without boxes."""
    if boxes.shape[0] == 0:
        return True
    g = phys.gravity_mps2
    plan, plan2, W = np.empty(14), np.empty(14), np.empty((10, 3))
    sb, sb2, q, qd, q0, q1 = np.empty(6), np.empty(6), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    if not _flight_clear(b, row, phys, robot, limits, boxes, plan, W, sb, q, qd):
        return False
    if ferry_plan(b, row, phys, robot, limits, boxes, plan, W) != PHASE_CROSS:
        return True
    ferry_reference_into(b, row, phys, robot, limits, boxes, plan2, W, q0, qd)
    sb2[:3] = plan[1:4]
    sb2[3:] = plan[7:10]  # just after the crossing strike
    if not _flight_clear(sb2, row, phys, robot, limits, boxes, plan2, W, sb, q, qd):
        return False
    ferry_reference_into(sb2, row, phys, robot, limits, boxes, plan2, W, q1, qd)
    for k in range(SAFE_SAMPLES + 1):
        w = k / SAFE_SAMPLES
        for j in range(3):
            q[j] = q0[j] + w * (q1[j] - q0[j])
            qd[j] = 0.0
        if not _lifted_clear(q, qd, row, robot, limits, boxes, W):
            return False
    return True
