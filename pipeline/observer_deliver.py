"""Delivering the sensing to the observer: what a loop (the simulator's, a rig's, a replay)
does with a camera measurement or a microphone event once it is due, so that every caller
runs the same rules (SCIENCE.md "Sensing").

The paddle's motion is kept as a ring of the last servo ticks (``JOINT_HISTORY`` rows of
``JOINT_COLS``: tick start time [s], measured joints q (3,) [rad] and rates qd (3,) [rad/s] at
the tick start, the reference qr (3,), qdr (3,) the tick followed), written once per tick by
``remember_tick``; ``joints_at`` gives the joints at any time inside the ring exactly (the
servo model over that tick). A measurement is delivered with ``deliver_measurement``
(track start, the contact release with the blade as it was at the capture time, poke
detection unless it is quiet, the Kalman update, or a missed frame); a microphone event with
``hear_impact`` (the impact reset with the paddle at the event's time); and before each
control step ``constrain`` keeps the estimate out of the blade as it is now. A tick of the
simulator's loop (pipeline.simloop) runs them in that order, then ``remember_tick``;
benchmarks/observer_release.py replays a logged episode through the same calls.

Poke detection is quiet (the measurement is applied as with it off, and a frame remembered
for pairing is forgotten) while the predicted ball is near an impact with the blade and for
``POKE_QUIET_AFTER_RELEASE_S`` after a contact release: there a velocity jump is expected
anyway (the impact reset and the blade constraint handle it), and a false fire on ordinary
noise put the estimate 20 mm low and 0.8 m/s off just before a bounce, which the blade
constraint then took for an early impact (a phantom bounce and six mode switches in 0.15 s:
a review of the detector). "Near" is: the predicted ball (the flight model from the
estimate at the capture time) is below the blade plane now, or will be within
``POKE_QUIET_BEFORE_IMPACT_S`` with the blade moving on at its present velocity along its
normal (h(T) = h + v_n T - g n_z T^2 / 2, concave, so its minimum over [0, T] is at an end).
This is conservative: the plane is unbounded (a ball beside the blade, or below its plane
out of reach, counts as near) and the blade's acceleration is ignored.
"""

from __future__ import annotations

import math

from numba import njit

from .observer import blade_constraint, impact_reset, start_track, update_position
from .observer_release import contact_release
from .observer_state import predict
from .physics import servo_state
from .robot import angular_velocity, blade_axes, cross, dot3

JOINT_HISTORY = 32  # servo ticks of joint motion kept (>> the microphone's 2 ms and the cameras' frame latency)
JOINT_COLS = 13     # t, q (3,), qd (3,), qr (3,), qdr (3,)
MIC_GATE_M = 0.03   # a microphone event is an impact when the predicted ball is this near the blade
CONTACT_SPEED_MPS = 0.3  # the blade constraint: slower along the normal is resting contact
POKE_QUIET_BEFORE_IMPACT_S = 0.1  # six frames at 60 Hz
POKE_QUIET_AFTER_RELEASE_S = 0.1
TRACK_VEL_SIGMA_MPS = 2.0   # velocity std of a new track
VALID_VEL_SIGMA_MPS = 0.15  # the track drives the controller once the velocity std is below this


@njit(cache=True, inline="always")
def remember_tick(hist, tick: int, t: float, q0, qd0, qr, qdr) -> None:
    """Keep the servo motion of a tick (start time t [s], joints and reference) in the ring."""
    row = hist[tick % hist.shape[0]]
    row[0] = t
    row[1:4] = q0
    row[4:7] = qd0
    row[7:10] = qr
    row[10:13] = qdr


@njit(cache=True)
def joints_at(hist, tick_now: int, t_m: float, dt: float, wn: float, q, qd) -> None:
    """Joints (q, qd) at time t_m [s] from the servo motion of the tick holding it (the
    newest finished tick for a time not yet reached, the oldest kept one for an older time;
    q, qd left as they are before the first tick). tick_now: the tick about to run, dt the
    servo period [s], wn the servo bandwidth [rad/s]."""
    k = int(math.floor(t_m / dt + 1e-9))
    newest = tick_now - 1
    oldest = max(tick_now - hist.shape[0], 0)
    if newest < 0:
        return
    k = min(max(k, oldest), newest)
    row = hist[k % hist.shape[0]]
    tau = max(t_m - row[0], 0.0)
    for j in range(3):
        q[j], qd[j] = servo_state(row[1 + j], row[4 + j], row[7 + j], row[10 + j], wn, tau)


@njit(cache=True)
def poke_quiet(ob, t_k: float, q, qd, g: float, r: float) -> bool:
    """True when poke detection is quiet for a measurement captured at t_k [s], the blade at
    joints (q, qd) then (module docstring): near a predicted impact, or just after a release."""
    if ob.n_released > 0 and t_k - ob.release_t < POKE_QUIET_AFTER_RELEASE_S:
        return True
    b = predict(ob, t_k, g)
    p = b[:3]
    _a, _lat, n = blade_axes(q[0], q[1], q[2])
    h = dot3(n, p) - r
    if h <= 0.0:
        return True
    w = angular_velocity(q[0], q[1], q[2], qd[0], qd[1], qd[2])
    u = cross(w, p - r * n)
    vn = dot3(b[3:] - u, n)
    tq = POKE_QUIET_BEFORE_IMPACT_S
    return h + vn * tq - 0.5 * g * n[2] * tq * tq <= 0.0


@njit(cache=True)
def deliver_measurement(ob, t_k: float, X, ok: bool, hist, tick_now: int, dt: float, wn: float, q_now, qd_now,
                        r: float, g: float, obsp, qk, qdk) -> None:
    """Deliver the stereo measurement X (3,) [m] captured at t_k [s] (ok False: no stereo
    detection in that frame) to the observer ob with the settings obsp
    (pipeline.params.Observer), the joint ring hist (tick_now, dt, wn: joints_at; q_now,
    qd_now (3,): the joints now, used before the first tick), the ball radius r [m] and
    gravity g [m/s^2]; qk, qdk (3,): scratch. In order: a missed frame
    counts towards losing the track; without a track one starts; in contact, with the
    contact release on, the measurement is tested for a release (the blade as measured at
    t_k) and a release uses it up; otherwise the Kalman update, with poke detection unless
    it is quiet (poke_quiet)."""
    if not ok:
        ob.misses += 1
        if ob.misses >= obsp.lost_after_frames:
            ob.tracking = 0
            ob.valid = 0
        return
    if ob.tracking == 0:
        start_track(ob, t_k, X, obsp.meas_sigma_m, TRACK_VEL_SIGMA_MPS)
        return
    if obsp.contact_release_sigmas > 0.0:
        if ob.contact == 1:
            _joints_of(hist, tick_now, t_k, dt, wn, q_now, qd_now, qk, qdk)
        if contact_release(ob, t_k, X, qk, r, g, obsp.meas_sigma_m, obsp.contact_accel_sigma_mps2,
                           obsp.contact_release_sigmas, int(obsp.contact_release_frames)):
            return
    gate = obsp.poke_gate
    if gate > 0.0 and ob.contact == 0:
        _joints_of(hist, tick_now, t_k, dt, wn, q_now, qd_now, qk, qdk)
        if poke_quiet(ob, t_k, qk, qdk, g, r):
            ob.pk_held = 0
            gate = 0.0
    update_position(ob, t_k, X, obsp.meas_sigma_m,
                    obsp.contact_accel_sigma_mps2 if ob.contact == 1 else obsp.accel_sigma_mps2, g,
                    VALID_VEL_SIGMA_MPS, gate)


@njit(cache=True, inline="always")
def _joints_of(hist, tick_now: int, t_k: float, dt: float, wn: float, q_now, qd_now, qk, qdk) -> None:
    """qk, qdk: the joints at t_k [s] (joints_at; the joints now before the first tick)."""
    qk[:] = q_now
    qdk[:] = qd_now
    joints_at(hist, tick_now, t_k, dt, wn, qk, qdk)


@njit(cache=True)
def hear_impact(ob, t_m: float, hist, tick_now: int, dt: float, wn: float, q_now, qd_now, phys, robot, obsp,
                qk, qdk) -> None:
    """Deliver a microphone event heard at t_m [s]: the impact reset with the paddle as it
    was at t_m (joints_at; q_now, qd_now as in deliver_measurement), phys / robot / obsp the
    pipeline.params Physics, Robot and Observer records; qk, qdk (3,): scratch."""
    _joints_of(hist, tick_now, t_m, dt, wn, q_now, qd_now, qk, qdk)
    impact_reset(ob, t_m, qk, qdk, phys.gravity_mps2, phys.ball_radius_m, phys.restitution, phys.rest_speed_mps,
                 MIC_GATE_M, robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m,
                 obsp.impact_vel_sigma_mps, obsp.accel_sigma_mps2)


@njit(cache=True)
def constrain(ob, t: float, q, qd, phys, robot, obsp, W) -> None:
    """The blade constraint at time t [s] with the paddle at the joints (q, qd) measured now
    (pipeline.observer.blade_constraint; W: (>= 7, 3) scratch)."""
    blade_constraint(ob, t, q, qd, phys.gravity_mps2, phys.ball_radius_m, phys.restitution, CONTACT_SPEED_MPS,
                     obsp.contact_exit_gap_m, robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m,
                     phys.rolling_factor, W)
