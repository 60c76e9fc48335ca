"""Batting back Φ_B: the containing strike that sends an escaping ball back to a point.

The containing law (issue 14 item 4; deployment ``"law": "bat"``, usually with
``"contain": true``) is computed afresh from the sensed ball state b (6,) [m, m/s] at every
control step, never replayed:

1. **The strike.** pipeline.toss's strike plan onto the arc from the strike point to the
   behaviour's goal point (``goal_m``, the ball centre r above it) whose apex is the
   arc's apex above the strike: the blade's normal is n = (v_out - v_in) / |v_out - v_in|,
   the strike time solves n . p(t) = r, restitution gives the blade's normal speed. One
   strike takes out the ball's horizontal speed away from the goal and puts its next impact
   at the goal (deadbeat), where the backchained behaviours (catch, palm) take it.
2. **A strike the arm can make** (``bat_plan``). The apex is tried at ``apex_m`` times each
   of APEX_FACTORS in turn; the first strike that is *achievable* is taken: its contact
   point c = p_c - r n lies on the blade (s_min + BLADE_MARGIN_M <= |c| <= s_max -
   BLADE_MARGIN_M), its pose is within the joint limits, and the largest joint move from the
   commanded reference to the cocked pose (the start of the ramp) fits in the time to the
   strike at the behaviour's fastest follow-through rate (the control step fades a jump of
   the reference no faster; at most the joint rate limit) (``achievable``). A lower apex strikes the falling ball
   higher and earlier (the normal tilts towards the base with the contact's elevation), so
   it reaches balls leaving over the outer edge; a higher one strikes lower and later.
   When none is achievable the nominal apex is taken (clipped to the joint limits by the
   control step).
3. **A ball on the blade** (within ON_BLADE_M of the commanded blade's plane, its speed
   along the normal under ON_BLADE_SPEED_MPS: resting, sliding or hopping low, as a poke
   leaves a palmed ball), and a ball the toss would pop (pipeline.toss.resting: low over
   the level plane z = r or below it, slow vertically; the pop pushes along the blade's
   present normal, which on a blade tilted outward sends the ball out of reach), is not
   struck but braked (``braking``): the palm law towards the goal with the
   behaviour's ``kp_radpm``, ``kd_radspm`` tilts the blade against its motion (a blade at
   elevation theta decelerates a sliding ball by g sin theta). The brake's commanded blade
   moves at the ball no faster than BRAKE_SPEED_MPS along its normal (``cap_brake_speed``,
   applied by the control step to the follow-through's output): the palm law's angles are
   k_d times the estimate's velocity, and an estimate that jumps (a late re-lock after a
   poke: 1.94 m/s estimated against 0.52 true) swung the blade through the ball at up to
   8.8 rad/s and flung it off at 5.7 m/s (README, "Why the bat fails"). The cap is
   ON_BLADE_SPEED_MPS: a ball the brake lifts stays one the bat's own test calls on the
   blade.
4. **The reference** is the toss's (pipeline.toss.toss_reference_into with its let-go
   disabled): the ramp that reaches the strike pose at the strike with the strike's shoulder
   rate, cocked before (a bat never pops a resting ball: step 3 brakes it). The
   control step holds a bat's reference while a struck ball leaves the blade (as for the
   ferry, pipeline.ferry.leaving), but never while the ball is one step 3 brakes
   (``held``): the ferry's test holds the blade for any ball over it moving away from its
   plane, and a ball sliding on the blade, its estimate held on the blade by the
   observer's constraint, moves away from the plane by a rounding error (n . v = +1e-17):
   the brake's reference was frozen for as long as the ball slid, and the ball slid off the
   still, tilted blade (README, "Why the bat fails").

Recorded as mode ``toss`` (a strike law); the behaviour's name is on /controller/behaviour.
Units: metres, seconds, radians. Pure computation, numba-compiled.
"""

from __future__ import annotations

import math

from numba import njit

from .ferry import leaving
from .mirror import mirror_law_into
from .modes import PALM
from .robot import blade_normal_xyz
from .toss import resting, strike_plan, strike_pose, toss_reference_into

APEX_FACTORS = (1.0, 0.6, 1.6)  # the apexes tried, as multiples of the behaviour's apex_m (a high arc is a long exposure)
BLADE_MARGIN_M = 0.03  # the planned contact stays this far inside the blade's ends [m]
NO_LET_GO_M = 0.0      # the toss's let-go radius, disabled: a bat never lets the ball go
ON_BLADE_M = 0.03      # a ball centre less than this above r from the commanded blade's plane ...
ON_BLADE_SPEED_MPS = 0.6  # ... moving along its normal slower than this is on the blade: braked [m, m/s]
BRAKE_SPEED_MPS = ON_BLADE_SPEED_MPS  # the brake's commanded blade moves at the ball at most this fast along its normal [m/s]


@njit(cache=True)
def achievable(plan, r: float, lead_s: float, robot, limits, rate: float, q_now) -> bool:
    """True when the strike of ``plan`` (pipeline.toss.strike_plan) can be made: its contact
    point on the blade (BLADE_MARGIN_M inside its ends), its pose within the joint limits
    (4,) and the move from the commanded reference q_now (3,) [rad] to the cocked pose (the
    ramp's start, lead_s before the strike) within the time to the strike at ``rate``
    [rad/s] (the behaviour's fastest follow-through, at most the joint rate limit)."""
    t_c = plan[0]
    n = plan[10:13]
    cx, cy, cz = plan[1] - r * n[0], plan[2] - r * n[1], plan[3] - r * n[2]
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    if s < robot.blade_s_min_m + BLADE_MARGIN_M or s > robot.blade_s_max_m - BLADE_MARGIN_M:
        return False
    phi, theta, psi, thd = strike_pose(plan, r)
    if abs(phi) > limits[0] or abs(theta) > limits[1] or abs(psi) > limits[2]:
        return False
    lead = min(t_c, lead_s)
    move = max(abs(phi - q_now[0]), abs(theta - thd * lead - q_now[1]), abs(psi - q_now[2]))
    return move <= min(rate, limits[3]) * t_c


@njit(cache=True)
def bat_plan(b, row, phys, robot, limits, rate: float, q_now, target, plan) -> float:
    """The apex [m] of the bat's strike for ball estimate b (module docstring, step 2):
    the first of apex_m x APEX_FACTORS whose strike towards ``target`` (3,) [m] (the ball
    centre at the goal) is ``achievable`` from the commanded reference q_now (3,) at ``rate``
    [rad/s]; apex_m
    when none is. plan (14,): scratch of the strike plan."""
    g, r, alpha = phys.gravity_mps2, phys.ball_radius_m, phys.restitution
    for f in APEX_FACTORS:
        apex = row.apex_m * f
        strike_plan(b, target, apex, row.pop_mps, g, r, alpha, plan)
        if achievable(plan, r, row.lead_s, robot, limits, rate, q_now):
            return apex
    return row.apex_m


@njit(cache=True)
def bat_reference_into(b, row, phys, robot, limits, rate: float, q_now, qd_now, target, plan, q, qd) -> None:
    """The bat law's joint reference for ball estimate b: q_r into q (3,) [rad], qd_r into
    qd (3,) [rad/s]; rate [rad/s]: the row's fastest follow-through; q_now, qd_now (3,): the
    commanded reference and rate; target (3,), plan (14,): scratch (module docstring)."""
    r = phys.ball_radius_m
    if braking(b, q_now, r):
        mirror_law_into(PALM, b, row.goal_m[0], row.goal_m[1], row.kp_radpm, row.kd_radspm, 0.0, 0.0, 0.0, 0.0,
                        phys, q, qd)
        return
    target[0], target[1], target[2] = row.goal_m[0], row.goal_m[1], row.goal_m[2] + r
    apex = bat_plan(b, row, phys, robot, limits, rate, q_now, target, plan)
    toss_reference_into(b, target, apex, row.lead_s, NO_LET_GO_M, row.pop_mps, phys.gravity_mps2, r,
                        phys.restitution, plan, q_now, qd_now, q, qd)


@njit(cache=True)
def on_blade(b, q, r: float) -> bool:
    """True when ball b (6,) is on the blade at joints q (3,) [rad] (module docstring,
    step 3): its centre less than ON_BLADE_M above r from the blade's plane and its speed
    along the normal under ON_BLADE_SPEED_MPS."""
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    h = nx * b[0] + ny * b[1] + nz * b[2] - r
    return h < ON_BLADE_M and abs(nx * b[3] + ny * b[4] + nz * b[5]) < ON_BLADE_SPEED_MPS


@njit(cache=True)
def braking(b, q, r: float) -> bool:
    """True when the bat brakes ball b (6,) with the blade at joints q (3,) [rad] rather
    than striking it (module docstring, step 3): on the blade or resting for the toss."""
    return on_blade(b, q, r) or resting(b, r)


@njit(cache=True)
def blade_normal_speed(b, q, qd) -> float:
    """Speed [m/s] along the normal n of the blade at joints q (3,) [rad], moving at rates qd
    (3,) [rad/s], of its point under ball b (6,): n . (omega x c), c the ball's centre
    projected on the blade's plane (n . x = 0); positive towards the ball's side."""
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    h = nx * b[0] + ny * b[1] + nz * b[2]
    cx, cy, cz = b[0] - h * nx, b[1] - h * ny, b[2] - h * nz
    cph, sph = math.cos(q[0]), math.sin(q[0])
    cth, sth = math.cos(q[1]), math.sin(q[1])
    wx = qd[1] * sph + qd[2] * cth * cph  # pipeline.robot.angular_velocity, in scalars
    wy = -qd[1] * cph + qd[2] * cth * sph
    wz = qd[0] + qd[2] * sth
    return nx * (wy * cz - wz * cy) + ny * (wz * cx - wx * cz) + nz * (wx * cy - wy * cx)


@njit(cache=True)
def cap_brake_speed(b, q_prev, q, qd, dt: float, w) -> None:
    """Cap the brake's commanded motion (module docstring, step 3), in place: the step from
    the previous commanded reference q_prev (3,) to q (3,) [rad] over dt [s], and the rate
    qd (3,) [rad/s], each scaled down (direction kept) until the blade's normal speed at
    ball b (blade_normal_speed, at q_prev) is at most BRAKE_SPEED_MPS. w (3,): scratch."""
    if dt > 0.0:
        for j in range(3):
            w[j] = (q[j] - q_prev[j]) / dt
        v = abs(blade_normal_speed(b, q_prev, w))
        if v > BRAKE_SPEED_MPS:
            s = BRAKE_SPEED_MPS / v
            for j in range(3):
                q[j] = q_prev[j] + s * (q[j] - q_prev[j])
    v = abs(blade_normal_speed(b, q_prev, qd))
    if v > BRAKE_SPEED_MPS:
        s = BRAKE_SPEED_MPS / v
        for j in range(3):
            qd[j] *= s


@njit(cache=True)
def held(b, q, robot, r: float, W) -> bool:
    """True when the control step holds a bat's reference q (3,) [rad] for ball estimate b
    (module docstring, step 4): a struck ball leaving the blade (pipeline.ferry.leaving; W:
    its scratch), not one the law brakes (on the blade or resting, step 3)."""
    return leaving(b, q, robot, r, W) and not braking(b, q, r)
