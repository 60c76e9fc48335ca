"""Palm's still blade near rest (deployment keys ``rest_m``, ``rest_mps``, ``rest_exit_m``,
``rest_exit_mps``; README "Palm's still blade near rest").

Why (measured in the containment rig, README "Palm near rest"): near the goal the passive
palm's PD keeps the ball rolling. Its tilts answer the estimate's noise (about 1 cm/s in the
horizontal velocity, 3 mm in position near rest) and its yaw follows the ball's estimated
azimuth, so the blade moves under a ball that is nearly at rest; the episode's rest test (in
contact, within success_radius_m of the goal, slower than success_speed_mps relative to the
blade, for success_hold_s) breaks again and again on the speed. A level blade that does not
move feeds nothing into the ball: on it the ball rolls on at its speed (no rolling
resistance in the model), so a ball within rest_m of the goal and slower than rest_mps stays
within rest_m + rest_mps t of it.

The law: a palm row with rest_m > 0 latches "still" when the estimate is within ``rest_m``
[m] of the row's goal (horizontally) and slower than ``rest_mps`` [m/s] (horizontal speed);
while latched its mirror output is the level blade (elevation and roll 0) at the yaw the law
had when it latched, all rates 0; the latch lets go when the estimate is ``rest_exit_m`` or
farther from the goal, or ``rest_exit_mps`` or faster (a hysteresis: rest_exit_m >= rest_m,
rest_exit_mps >= rest_mps, so the estimate's noise does not switch it back and forth), and
the palm law's PD runs again. The follow-through generator smooths both switches (its
offset absorbs the jump of the mirror output and fades it at the row's tau and rate), so the
commanded blade goes level and comes back continuously. The latch lives in the control
step's state (pipeline.controller CONTROL_STATE_DTYPE ``rest``: the latched row + 1, 0 when
free; ``rest_yaw``: the yaw held), is kept through a hold and cleared when another row runs.
The live controller and the simulator run it alike: it is called from the one control step.

Palm's yaw band (deployment key ``yaw_band_m``): the palm law's yaw follows the ball's
azimuth, so the blade turns under a ball moving sideways and, lagging it (the estimate's
and the follow-through's lag), drags it: a ball in rolling contact takes (1 - c) of the
blade point's acceleration (pipeline.physics.contact_step). Measured near the goal the
sideways motion is the larger part of a failing ball's speed (README "Palm near rest").
With yaw_band_m > 0 the yaw holds the goal's azimuth while the ball is within yaw_band_m
[m] of it sideways (the arc length rho dphi about the goal's azimuth) and beyond that
follows the ball at that sideways offset, so the ball stays within yaw_band_m of the
blade's axis and the roll alone moves it sideways on a blade that does not turn.

Pure computation, compiled (the control step's, pipeline.controller; the yaw band is the
palm law's, pipeline.behaviours).
"""

from __future__ import annotations

import math

from numba import njit

from .mirror import wrap_angle
from .robot import blade_normal_xyz


@njit(cache=True)
def palm_rest_into(cs, i: int, row, b, m, md) -> None:
    """The still blade near rest of row i (a palm with row.rest_m > 0) for ball estimate b
    (6,): updates the latch in the control state cs (fields rest, rest_yaw) and, while it
    holds, overwrites the row's mirror output m (3,) [rad] with (held yaw, 0, 0) and md (3,)
    [rad/s] with zeros (module docstring). The goal is the row's goal_m; distance and speed
    are horizontal (the features phi and kappa about it)."""
    d = math.hypot(b[0] - row.goal_m[0], b[1] - row.goal_m[1])
    v = math.hypot(b[3], b[4])
    if cs.rest == i + 1:
        if d >= row.rest_exit_m or v >= row.rest_exit_mps:
            cs.rest = 0
    elif d < row.rest_m and v < row.rest_mps:
        cs.rest = i + 1
        cs.rest_yaw = m[0]  # the law's yaw this step (the ball's azimuth): the blade does not turn under it
    if cs.rest == i + 1:
        m[0] = cs.rest_yaw
        m[1] = 0.0
        m[2] = 0.0
        for j in range(3):
            md[j] = 0.0


@njit(cache=True)
def palm_yaw_band_into(b, goal_x: float, goal_y: float, band_m: float, q, qd) -> None:
    """Palm's yaw band (module docstring), in place on the palm law's yaw q[0] [rad] and its
    rate qd[0] [rad/s] for ball estimate b (6,): the goal's azimuth while the ball's
    sideways distance rho |dphi| from it is within band_m [m], else the ball's azimuth less
    band_m / rho towards the goal (continuous at the band's edge; the rate by the chain rule
    along the estimate's motion)."""
    x, y, vx, vy = b[0], b[1], b[3], b[4]
    rho = max(math.hypot(x, y), 1e-6)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / (rho * rho)
    phi_goal = math.atan2(goal_y, goal_x)
    dphi = wrap_angle(math.atan2(y, x) - phi_goal)
    half = band_m / rho
    if abs(dphi) <= half:
        q[0] = phi_goal
        qd[0] = 0.0
    elif dphi > 0.0:
        q[0] = phi_goal + dphi - half
        qd[0] = phid + band_m * rhod / (rho * rho)
    else:
        q[0] = phi_goal + dphi + half
        qd[0] = phid - band_m * rhod / (rho * rho)


@njit(cache=True)
def palm_roll_into(b, phi_goal: float, kp: float, kd: float, q, qd) -> None:
    """Palm's roll with its own gains (deployment keys ``roll_kp_radpm``, ``roll_kd_radspm``),
    in place on the palm law's roll q[2] [rad] and its rate qd[2] [rad/s] for ball estimate b
    (6,): the palm law's lateral PD (pipeline.mirror.mirror_law_polar_into: the arc length
    rho dphi about the goal's azimuth phi_goal [rad] and its rate) with kp [rad/m] and kd
    [rad s/m] in place of the elevation's. Why (README "Palm's recovery after a poke"): with
    the yaw band the ball sits within the band of the blade's axis, so a roll moves the blade
    under it along the normal by only that offset times the roll's rate (the elevation, at
    the ball's arm distance rho, by rho times its rate), and the roll can be stiffer than the
    elevation without lifting the ball."""
    x, y, vx, vy = b[0], b[1], b[3], b[4]
    rho = max(math.hypot(x, y), 1e-6)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / (rho * rho)
    dphi = wrap_angle(math.atan2(y, x) - phi_goal)
    q[2] = kp * rho * dphi + kd * rho * phid
    qd[2] = kp * (rhod * dphi + rho * phid) - kd * rhod * phid


@njit(cache=True)
def palm_brake_into(b, rho_goal: float, phi_goal: float, kb: float, ramp_m: float, max_rad: float, gap_m: float,
                    phys, q, qd) -> None:
    """Palm's braking on the way out (deployment keys ``brake_kd_radspm``, ``brake_ramp_m``,
    ``brake_max_rad``, ``brake_gap_m``), added in place to the palm law's elevation q[1] and
    roll q[2] [rad] and their rates qd[1], qd[2] [rad/s] for ball estimate b (6,).

    Why (README "Palm's braking on the way out"): after an outward poke the palm's PD lets
    the ball run out a median 0.27 m before it brings it back, and the return from there is
    most of its ~3 s recovery. A larger kd throughout brakes the run-out but also slows the
    return (an over-damped approach) and, on a ball the estimate reads fast, launches it.
    Here the extra damping acts only while the ball moves AWAY from the goal, so the return
    keeps the PD's own damping; and it is bounded so that it cannot launch a ball:

    - radially (elevation) while (rho - rho_goal) rhod > 0, sideways (roll) while
      dphi phid > 0: the extra tilt kb w v, v the law's own rate term (rhod; rho phid), w =
      min(|e| / ramp_m, 1) of the error e (rho - rho_goal; rho dphi): it grows from 0 at the
      goal, so a ball near rest whose estimate jitters about it sees none of it;
    - each extra tilt clipped to +-max_rad (its rate 0 while clipped);
    - only for a ball on or near the blade: its energy above the commanded blade along the
      normal, g n_z d + vn^2 / 2 (d the gap of its surface above the plane, vn = n.v), below
      g n_z gap_m (a ball falling onto the blade, or popped off it, from higher than gap_m
      sees the passive palm: an extra tilt at an impact deflects it by (1 + e) vn sin(tilt)).

    The rates are the chain rule along the flight model (no horizontal acceleration), the
    gate's weight taken as constant (it is 0 or 1). The switches are continuous except the
    gate's (the follow-through smooths the reference's jump). kb = 0: nothing (today's law)."""
    x, y, z, vx, vy, vz = b[0], b[1], b[2], b[3], b[4], b[5]
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    if nz <= 0.0:
        return
    d = nx * x + ny * y + nz * z - phys.ball_radius_m
    vn = nx * vx + ny * vy + nz * vz
    gn = phys.gravity_mps2 * nz
    if gn * max(d, 0.0) + 0.5 * vn * vn >= gn * gap_m:
        return
    rho = max(math.hypot(x, y), 1e-6)
    rhod = (x * vx + y * vy) / rho
    phid = (x * vy - y * vx) / (rho * rho)
    e = rho - rho_goal
    if e * rhod > 0.0:  # radially away from the goal
        w, wd = 1.0, 0.0
        if abs(e) < ramp_m:
            w, wd = abs(e) / ramp_m, math.copysign(1.0, e) * rhod / ramp_m
        u = kb * w * rhod
        if abs(u) > max_rad:
            q[1] += math.copysign(max_rad, u)
        else:
            q[1] += u
            qd[1] += kb * (wd * rhod + w * rho * phid * phid)  # rhodd = rho phid^2 in flight
    dphi = wrap_angle(math.atan2(y, x) - phi_goal)
    if dphi * phid > 0.0:  # sideways away from the goal's azimuth
        a, ad = rho * dphi, rhod * dphi + rho * phid  # the arc length and its rate
        w, wd = 1.0, 0.0
        if abs(a) < ramp_m:
            w, wd = abs(a) / ramp_m, math.copysign(1.0, a) * ad / ramp_m
        v = rho * phid
        u = kb * w * v
        if abs(u) > max_rad:
            q[2] += math.copysign(max_rad, u)
        else:
            q[2] += u
            qd[2] += kb * (wd * v - w * rhod * phid)  # d(rho phid)/dt = -rhod phid in flight
