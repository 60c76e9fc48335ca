"""How a simulated episode ends, checked at the end of every servo tick (compiled; called
by ``simloop``): SCIENCE.md "Episodes and outcomes" and the workspace obstacles.

``s`` is the loop state (``simloop.STATE_DTYPE``): the checks set its outcome, end time
and, for an obstacle, which box and where.
"""

from __future__ import annotations

import math

from numba import njit

from .obstacles import CONTACT_TOL_M, ball_gap, paddle_hits
from .outcomes import DROPPED, HIT_OBSTACLE, NONE, OUT_OF_REACH, PADDLE_COLLISION, SUCCESS, TIMEOUT
from .receptacle import first_contact as cup_first_contact
from .robot import angular_velocity_cached, blade_axes, blade_frame_cached, point_velocity_into


CUP_LOOKAHEAD_S = 2.0  # how far ahead a flight leaving the reach is followed to the cup [s]


@njit(cache=True)
def check_obstacles(s, boxes, r: float, robot, W) -> None:
    """At the end of a tick: a ball on the blade touching a box (hit_obstacle; a flying ball
    is caught exactly by first_contact), the blade or the arm link meeting one
    (paddle_collision)."""
    if s.contact == 1:
        gap, k = ball_gap(s.p, r, boxes)
        if gap <= CONTACT_TOL_M:
            s.outcome = HIT_OBSTACLE
            s.obstacle = k
            s.obstacle_t = s.t
            s.obstacle_p[:] = s.p
            return
    a, lat, _n = blade_axes(s.q[0], s.q[1], s.q[2])
    k = paddle_hits(a, lat, robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m, boxes, W)
    if k >= 0:
        s.outcome = PADDLE_COLLISION
        s.obstacle = k
        s.obstacle_t = s.t
        s.obstacle_p[:] = s.p


@njit(cache=True, inline="always")
def check_outcome(s, phys, robot, dep, ep, cup, W, trig):
    """Success, dropped, out of reach or timeout (SCIENCE.md "Episodes and outcomes");
    nothing when the tick already ended the episode (an obstacle, placed). With a cup
    (a (7,) row, ``simtick.cup_bounce``) the task is the cup: the ball at rest on the
    paddle is not a success, and a ball leaving the reach on a flight that meets the cup
    within CUP_LOOKAHEAD_S is not out of reach. trig: the trig cache (pipeline.robot.new_trig)."""
    if s.outcome != NONE:
        return
    t = s.t
    r = phys.ball_radius_m
    x, y, z = s.p[0], s.p[1], s.p[2]
    if s.contact == 1 and cup.shape[0] == 0:
        err = math.hypot(x - dep.goal_x_m, y - dep.goal_y_m)
        F = W[13:16]
        blade_frame_cached(trig, s.q, F)
        w, u = W[11], W[12]
        angular_velocity_cached(trig, s.q, s.qd, w)
        point_velocity_into(w, s.p, r, F[2], u)
        speed = math.sqrt((s.v[0] - u[0]) ** 2 + (s.v[1] - u[1]) ** 2 + (s.v[2] - u[2]) ** 2)  # ON the paddle
        if err < ep.success_radius_m and speed < ep.success_speed_mps:
            if s.hold_start < 0.0:
                s.hold_start = t
            elif t - s.hold_start >= ep.success_hold_s - 1e-9:
                s.outcome = SUCCESS
                s.t_end = t
                s.time_to_rest = s.hold_start
                return
        else:
            s.hold_start = -1.0
    else:
        s.hold_start = -1.0
    if z <= phys.floor_z_m + r:
        s.outcome = DROPPED
    elif s.contact == 0 and s.v[2] < 0.0 and z < r and z > r - 0.05 and (
            _outside(math.hypot(x, y), robot.blade_s_min_m - r, robot.blade_s_max_m + r)
            or abs(math.atan2(y, x)) > robot.phi_max_rad) and not (
            cup.shape[0] > 0 and cup_first_contact(s.p, s.v, CUP_LOOKAHEAD_S, phys.gravity_mps2, r, cup) >= 0.0):
        s.outcome = OUT_OF_REACH
    elif t >= ep.timeout_s - 1e-9:
        s.outcome = TIMEOUT
    if s.outcome != NONE:
        s.t_end = t


@njit(cache=True, inline="always")
def _outside(rho: float, lo: float, hi: float) -> bool:
    """rho < lo or rho > hi (the ball's radius [m] beside the blade's reach)."""
    return rho < lo or rho > hi
