"""Palm's shaped profile (deployment key ``profile``: ``"shaped"``): the passive palm's PD
tilts, bounded and moved along a profile the ball in contact can follow.

Why (SCIENCE.md "Palm"; README "Palm's shaped profile"): the blade is a plane through the
shoulder axis, so a tilt theta that rolls the ball radially (acceleration c g sin(theta))
also lifts it to rho tan(theta) at its arm distance rho: every radial tilt change moves the
blade under the ball along its normal at about rho theta'. A blade that pushes the ball up
and then slows faster than g (or drops away faster than g) lets it fly, and a ball in
flight is out of the palm's control until it has bounced down again. The passive palm
meets this only through small gains (its settling takes seconds); larger gains tilt fast
and launch the ball. The shaped profile keeps the PD's target, with its gains scheduled from
those at rest near the goal (``kp_radpm``, ``kd_radspm``: quiet against the estimate's
noise, so that the ball comes to rest) to larger ones far from it (``kp_far_radpm``,
``kd_far_radspm``, in full from ``near_m`` or ``near_mps`` away), the roll's scaled by
``lateral_gain`` (the yaw that follows the ball carries it: see palm_shaped_target_into), bounded to
``tilt_max_rad``, and moves the commanded elevation and roll towards it with
the blade's normal acceleration at the ball bounded by ``blade_accel_mps2`` (below g, so
the commanded reference never has to pull the ball: theta'' bounded by that over rho; the
ball's own motion along the blade, its Coriolis term, the servo's lag and a switch out of
the shaped palm are not bounded, so a ball can still leave the blade, review14e) and its normal
speed by ``blade_speed_mps`` (theta' by that over rho): a time-optimal approach, linear
near the target (SHAPE_GAIN_PS), decelerating at the bound farther out. The roll is
bounded the same way (the ball sits near the arm axis, so this is conservative there).
The yaw is the palm law's (it follows the ball's azimuth).

Pure computation, compiled (the control step's, pipeline.controller).
"""

from __future__ import annotations

import math

from numba import njit

from .mirror import wrap_angle

#: the profile's linear gain near its target [1/s]: the commanded tilt's last part
#: closes as exp(-SHAPE_GAIN_PS t); farther out it decelerates at the bound
SHAPE_GAIN_PS = 20.0


@njit(cache=True)
def palm_shaped_target_into(b, goal_x: float, goal_y: float, kp: float, kd: float, kp_far: float, kd_far: float,
                            near_m: float, near_mps: float, lateral: float, tilt_max: float, q, qd) -> None:
    """The shaped palm's target, in place on the palm law's output q (3,), qd (3,) (its yaw
    is kept): the palm law's radial and lateral PD (elevation on rho - rho_goal and its rate,
    roll on the arc length rho dphi about the goal and its rate) with gains scheduled on the
    ball's distance from rest at the goal, w = min(1, max(phi / near_m, kappa / near_mps))
    (phi [m], kappa [m/s]: the features about the goal): kp + w (kp_far - kp) [rad/m] and kd
    + w (kd_far - kd) [rad s/m], the gains at rest near the goal and those far from it (the
    rate takes w as constant), the roll's times ``lateral`` (a blade whose yaw follows the
    ball carries it along: on a level blade the roll's lateral acceleration is then g sin(psi),
    not c g sin(psi), so lateral = c, the rolling factor, gives the roll the elevation's
    loop); elevation and roll bounded to |.| <= tilt_max [rad] (rate 0
    where bounded)."""
    x, y, vx, vy = b[0], b[1], b[3], b[4]
    rho = max(math.hypot(x, y), 1e-6)
    phib = math.atan2(y, x)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / (rho * rho)
    dphi = wrap_angle(phib - math.atan2(goal_y, goal_x))
    w = min(1.0, max(math.hypot(x - goal_x, y - goal_y) / near_m, math.hypot(vx, vy) / near_mps))
    kp_w = kp + w * (kp_far - kp)
    kd_w = kd + w * (kd_far - kd)
    rhodd = rho * phid * phid  # flight: no horizontal acceleration (as the palm law)
    q[1] = kp_w * (rho - math.hypot(goal_x, goal_y)) + kd_w * rhod
    qd[1] = kp_w * rhod + kd_w * rhodd
    kp_l, kd_l = lateral * kp_w, lateral * kd_w
    q[2] = kp_l * rho * dphi + kd_l * rho * phid
    qd[2] = kp_l * (rhod * dphi + rho * phid) - kd_l * rhod * phid
    for j in (1, 2):
        if q[j] > tilt_max:
            q[j], qd[j] = tilt_max, 0.0
        elif q[j] < -tilt_max:
            q[j], qd[j] = -tilt_max, 0.0


@njit(cache=True)
def shape_tilt(b, q0, qd0, q, qd, dt: float, accel: float, speed: float, s_min: float) -> None:
    """Move the commanded elevation and roll from the previous step's (q0, qd0 (3,) [rad,
    rad/s]) towards the target (q, qd (3,), overwritten in place with the step's reference)
    over dt [s]: the rate approaches the target's rate plus the time-optimal closing rate of
    the gap (linear SHAPE_GAIN_PS near it, sqrt(2 a |gap|) farther), bounded by w = speed /
    rho, and changes by at most a dt, a = accel / rho, rho the ball's horizontal distance
    (at least s_min [m]); accel [m/s^2], speed [m/s]: the blade's normal acceleration and
    speed at the ball. The yaw (q[0]) is left as it came."""
    rho = max(math.hypot(b[0], b[1]), s_min)
    a, w = accel / rho, speed / rho
    k = SHAPE_GAIN_PS
    for j in (1, 2):
        gap = q[j] - q0[j]
        close = a / k * (math.sqrt(1.0 + 2.0 * k * k * abs(gap) / a) - 1.0)
        want = qd[j] + (close if gap >= 0.0 else -close)
        want = min(max(want, -w), w)
        v1 = qd0[j] + min(max(want - qd0[j], -a * dt), a * dt)
        q[j] = q0[j] + 0.5 * (qd0[j] + v1) * dt
        qd[j] = v1
