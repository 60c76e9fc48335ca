"""The compiled 1 kHz servo loop of the simulated rig (SCIENCE.md "Ball flight and impacts",
"Sensing", "Episodes and outcomes").

``advance`` runs ticks until a stop time, the end of the episode or a full log buffer.
Per tick (dt = robot.servo_dt_s), in this order:

1. ``_sense``: deliver due camera measurements and microphone events to the observer;
   microphone false alarms;
2. ``_poke``: random and scheduled pokes;
3. ``_control``: the live controller's own control step (pipeline.controller.control_step:
   hold rule, switching rule, mirror law, follow-through, clipping) on the observer's
   predicted estimate (never the truth; pipeline.observer_deliver.estimate_now), logging what
   it was given (the control-input stream, so that a recording replays through
   Controller.step); the tick's start joints and that reference go into the joint ring
   (remember_tick: the observer's order of a tick, pipeline.observer_deliver);
4. ``simtick.ball_over_tick``: servo and ball exactly over the tick (impact roots on the
   moving blade, restitution, resting contact, workspace boxes);
5. ``simtick.frames_in_tick``: camera frames captured at rate_hz exactly on their own
   time grid from the tick's motion log;
6. ``_servo_end``: the joints at the tick's end (rate and range limits), joint log;
7. ``simend.check_obstacles``, ``simend.check_outcome``: the episode's end.

The loop's arguments are bundles: ``Params`` (the configuration's compiled parts),
``Law`` (the control law's tables), ``Rig`` (calibration, hot pixels, boxes, the poke
schedule, the sensing switches), the log buffers (a ``segments.LOGS_DTYPE`` record) and
the images; the scratch record
(``SCRATCH_DTYPE``) holds the arrays the allocation-free kernels write into.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .borrowed import borrowed
from .controller import control_step
from .observer_state import variances_into
from .observer_state import predict_into
from .observer_deliver import (JOINT_COLS, JOINT_HISTORY, deliver_measurement, estimate_now, hear_impact,
                               remember_tick)
from .outcomes import NONE
from .physics import servo_into
from .robot import TRIG_ROWS, blade_normal_xyz, new_trig
from .segments import C_CTRL, C_JOINT, C_MIC, C_MICD, C_MODE, C_OBS, C_PADDLE, C_POKE, push, room
from .simend import check_obstacles, check_outcome
from .simtick import (MIC_LATENCY_S, MIC_QUEUE, MOTION_DTYPE, PEND_QUEUE, Q_MIC, Q_REF, Q_ROWS, Q_START, QD_MIC,
                      QD_REF, QD_START, TICK_ROWS, ball_over_tick, frames_in_tick, queue_mic)

JOINT_EVERY = 5     # joints logged every 5 servo ticks (200 Hz at 1 kHz)
PADDLE_RATE_NO_FRAMES_HZ = 10.0

STATE_DTYPE = np.dtype([
    ("t", "f8"),               # time since episode start [s]
    ("tick", "i8"),
    ("p", "f8", (3,)), ("v", "f8", (3,)),   # true ball [m], [m/s]
    ("contact", "i8"),         # true ball in resting contact
    ("q", "f8", (3,)), ("qd", "f8", (3,)),  # measured joints [rad], [rad/s]
    ("qr", "f8", (3,)), ("qdr", "f8", (3,)),  # commanded reference
    ("mode", "i8"),
    ("behaviour", "i8"),       # row of the behaviour table that ran (-1: hold)
    ("frame_k", "i8"),         # index of the next frame to capture
    ("pend_t", "f8", (PEND_QUEUE,)), ("pend_X", "f8", (PEND_QUEUE, 3)), ("pend_ok", "i8", (PEND_QUEUE,)),
    ("n_pend", "i8"),          # stereo measurements waiting for their latency
    ("mic_t", "f8", (MIC_QUEUE,)), ("mic_deliver", "f8", (MIC_QUEUE,)), ("n_mic", "i8"),
    ("next_poke", "f8"), ("next_false", "f8"), ("poke_i", "i8"),
    ("hold_start", "f8"),
    ("outcome", "i8"), ("t_end", "f8"), ("time_to_rest", "f8"),
    ("win", "f8", (2, 2)),     # last window centre per camera [px]
    # ring of the last ticks' servo motion (pipeline.observer_deliver.remember_tick)
    ("joint_hist", "f8", (JOINT_HISTORY, JOINT_COLS)),
    ("obstacle", "i8"),        # row of the workspace box of a hit_obstacle / paddle_collision end, else -1
    ("obstacle_t", "f8"), ("obstacle_p", "f8", (3,)),  # time [s] and ball centre [m] of that touch
])


class Params(NamedTuple):
    """The configuration's parts the loop reads (pipeline.params records)."""

    phys: tuple
    robot: tuple
    dep: tuple
    cams: tuple
    mic: tuple
    obsp: tuple
    ep: tuple
    pokes: tuple


class Law(NamedTuple):
    """The control law's arguments of control_step (pipeline.controller.ControlLaw.kernel_args)."""

    table: np.ndarray
    limits: tuple
    max_age_ns: int
    boxes: np.ndarray


class Rig(NamedTuple):
    """What stays fixed over an episode: the stereo calibration (K, D, R, T, camera
    centres C), the hot pixels, the workspace boxes, the cup (pipeline.workspace.Workspace.cup_array:
    (7,) or (0,) without one), the scheduled pokes, and the switches
    (render frames; perfect sensing: the controller and the measurements get the truth) and
    the joint log's period in ticks."""

    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    T: np.ndarray
    C: np.ndarray
    hot_idx: np.ndarray
    hot_val: np.ndarray
    boxes: np.ndarray
    cup: np.ndarray
    poke_schedule: np.ndarray
    frames_on: bool
    perfect: bool
    joint_every: int   # joints logged every joint_every ticks (JOINT_EVERY; 1: every tick, for a replay)


# The arrays the allocation-free kernels write into, as one record (simtick names the
# rows of Q). A record's fields are views without a reference count of their own, so the
# per-tick steps hand them around at no cost; arrays of their own would cost an atomic
# increment and decrement of their reference count at every hand-over (numba NRT), which
# was half the loop's time.
SCRATCH_DTYPE = np.dtype([
    ("W", "f8", (16, 3)),
    ("Q", "f8", (Q_ROWS, 3)),             # joint-space and ball vectors
    ("est", "f8", (6,)),                  # the estimate handed to the control step
    ("rows", MOTION_DTYPE, (TICK_ROWS,)),  # the tick's motion log
    ("trig", "f8", (TRIG_ROWS + 1, 9)),   # the trig cache of recent joints (pipeline.robot.new_trig)
    ("bp", "f8", (6,)),                   # a predicted ball state (a frame's window, a posterior's log)
    ("ax", "f8", (3, 3)),                 # the blade's axes at a frame's time
    ("X", "f8", (3,)),                    # the measurement being delivered
    ("A4", "f8", (4, 4)), ("M4", "f8", (4, 4)), ("V4", "f8", (4, 4)),  # the triangulation's (camera.triangulate_into)
])


def new_scratch() -> np.ndarray:
    """A 1-row SCRATCH_DTYPE array for ``advance`` (zeroed; an empty trig cache)."""
    sc = np.zeros(1, dtype=SCRATCH_DTYPE)
    sc["trig"][0] = new_trig()
    return sc


@njit(cache=True, nogil=True)
def advance(st, obr, ctl, scr, t_stop: float, par, law, rig, lg, frames, rng) -> None:
    """Run servo ticks until t_stop [s], the end of the episode, or a full log buffer
    (st: the loop state, obr: the observer, ctl: the controller state, scr: the scratch
    (SCRATCH_DTYPE, zeroed here), lg: the log buffers (segments.LOGS_DTYPE), each a 1-row
    record array owned by the caller, which keeps the records' views alive; frames: the
    images, segments.Logs.frames). Releases the GIL: the recording of the previous
    segment may go on meanwhile (ingest.stages.writethread)."""
    s = st[0]
    ob = obr[0]
    logs = lg[0]
    ctl = borrowed(ctl)
    law = Law(borrowed(law.table), borrowed(law.limits), law.max_age_ns, borrowed(law.boxes))
    rig = Rig(borrowed(rig.K), borrowed(rig.D), borrowed(rig.R), borrowed(rig.T), borrowed(rig.C),
              borrowed(rig.hot_idx), borrowed(rig.hot_val), borrowed(rig.boxes), borrowed(rig.cup),
              borrowed(rig.poke_schedule), rig.frames_on, rig.perfect, rig.joint_every)
    # the bundles are unpacked once per call: the per-tick steps take the arrays they use
    # (a tuple of arrays handed to a function costs a reference count per array and call)
    counts, boxes, perfect = logs.counts, rig.boxes, rig.perfect
    sc = scr[0]
    W, Q, est, rows, trig = sc.W, sc.Q, sc.est, sc.rows, sc.trig
    trig[:TRIG_ROWS] = math.nan  # the trig cache: nothing kept (kept rows would be right all the same)
    trig[TRIG_ROWS, 0] = 0.0
    W[:] = 0.0
    Q[:] = 0.0
    est[:] = 0.0
    for i in range(rows.shape[0]):
        r = rows[i]
        r.tau_s = 0.0
        r.pos_m[:] = 0.0
        r.vel_mps[:] = 0.0
        r.motion = 0
        r.contact = 0
    phys, robot, obsp = par.phys, par.robot, par.obsp
    dt, frame_dt = robot.servo_dt_s, 1.0 / par.cams.rate_hz
    paddle_every = int(round((1.0 / PADDLE_RATE_NO_FRAMES_HZ) / robot.servo_dt_s))  # ticks per no-frames pose
    # s.tick % paddle_every and s.tick % joint_every kept as counters (an integer division per tick each, else)
    joint_every = rig.joint_every
    pad_k, joint_k = s.tick % paddle_every, s.tick % joint_every
    q_start, qd_start = Q[Q_START], Q[QD_START]
    while s.t < t_stop - 1e-9 and s.outcome == 0:
        if not room(counts, logs.caps):
            break
        t = s.t
        _sense(s, ob, t, phys, robot, obsp, par.cams.latency_s, par.mic, perfect, counts, logs.observer, logs.mic,
               logs.mic_delivered, Q, sc.X, sc.bp, rng)
        _poke(s, t, par.pokes, par.dep, rig.poke_schedule, counts, logs.pokes, rng)
        _control(s, ob, ctl, t, phys, robot, obsp, par.dep, law, perfect, rig.frames_on, pad_k == 0, counts,
                 logs.control, logs.modes, logs.paddle, W, Q, est, trig)
        pad_k += 1
        if pad_k == paddle_every:
            pad_k = 0
        for j in range(3):
            q_start[j] = s.q[j]
            qd_start[j] = s.qd[j]
        remember_tick(s.joint_hist, s.tick, t, q_start, qd_start, Q[Q_REF], Q[QD_REF])
        n_rows = ball_over_tick(s, t, phys, robot, par.mic, boxes, rig.cup, counts, logs.impacts, logs.mic, rng, W, Q,
                                rows, trig)
        if s.frame_k * frame_dt < t + dt - 1e-12:  # a frame falls in this tick
            frames_in_tick(s, ob, t, n_rows, par, rig, logs, frames, rng, sc)
        joint_k += 1
        if joint_k == joint_every:
            joint_k = 0
        _servo_end(s, par.robot, joint_k == 0, counts, logs.joints, Q)
        if boxes.shape[0] > 0:
            if s.outcome == NONE:
                check_obstacles(s, boxes, par.phys.ball_radius_m, par.robot, W)
            if s.outcome != NONE:  # the episode ends with this tick, as for every outcome
                s.t_end = s.t
        check_outcome(s, par.phys, par.robot, par.dep, par.ep, rig.cup, W, trig)


@njit(cache=True, inline="always")
def _sense(s, ob, t: float, phys, robot, obsp, latency: float, mic, perfect: bool, counts, obs_log, mic_log,
           micd_log, Q, X, bp, rng) -> None:
    """1. The sensing events due at the start of the tick at t [s]: camera measurements
    whose latency has elapsed, microphone events (an impact reset with the paddle as it
    was at the event's time; each logged in micd_log as delivered, segments.MIC_DELIVERED_DTYPE),
    microphone false alarms. X (3,), bp (6,): scratch."""
    dt, wn = robot.servo_dt_s, 2.0 * math.pi * robot.servo_bandwidth_hz
    qm, qdm = Q[Q_MIC], Q[QD_MIC]
    _deliver(s, ob, t, latency, phys, obsp, counts, obs_log, dt, wn, qm, qdm, X, bp)
    k = 0
    while k < s.n_mic:
        if s.mic_deliver[k] <= t + 1e-12:
            if not perfect:  # the paddle as it was at the microphone's impact time (the joint history)
                hear_impact(ob, s.mic_t[k], s.joint_hist, s.tick, dt, wn, s.q, s.qd, phys, robot, obsp, qm, qdm)
                md = push(micd_log, counts, C_MICD)
                md.t_s = t
                md.event_t_s = s.mic_t[k]
            for j in range(k + 1, s.n_mic):
                s.mic_t[j - 1] = s.mic_t[j]
                s.mic_deliver[j - 1] = s.mic_deliver[j]
            s.n_mic -= 1
        else:
            k += 1
    if t >= s.next_false:
        me = push(mic_log, counts, C_MIC)
        me.t_s = t
        me.amplitude = 0.1 + 0.4 * rng.random()
        queue_mic(s, t, t + MIC_LATENCY_S)
        s.next_false = t + (rng.exponential(1.0 / mic.false_alarm_rate_hz)
                            if mic.false_alarm_rate_hz > 0 else math.inf)


@njit(cache=True, inline="always")
def _deliver(s, ob, t: float, latency: float, phys, obsp, counts, obs_log, dt: float, wn: float, qk, qdk, X,
             bp) -> None:
    """Deliver the measurements whose latency [s] has elapsed by time t [s]
    (pipeline.observer_deliver.deliver_measurement, the joint history for the blade at their
    capture times; qk, qdk, X (3,), bp (6,): scratch, dt the servo period [s], wn its
    bandwidth [rad/s]); log the posterior."""
    g = phys.gravity_mps2
    i = 0
    while i < s.n_pend:
        tk = s.pend_t[i]
        if tk + latency > t + 1e-12:
            break
        for j in range(3):
            X[j] = s.pend_X[i, j]
        deliver_measurement(ob, tk, X, s.pend_ok[i] == 1, s.joint_hist, s.tick, dt, wn, s.q, s.qd,
                            phys.ball_radius_m, g, obsp, qk, qdk)
        if ob.tracking == 1:
            o = push(obs_log, counts, C_OBS)
            predict_into(ob, tk, g, bp)
            o.t_s = tk
            for j in range(3):
                o.pos_m[j] = bp[j]
                o.vel_mps[j] = bp[3 + j]
            variances_into(ob, tk, obsp.accel_sigma_mps2, o.var_diag)
            o.valid = ob.valid > 0
        i += 1
    # drop delivered entries
    if i > 0:
        for j in range(i, s.n_pend):
            s.pend_t[j - i] = s.pend_t[j]
            s.pend_X[j - i] = s.pend_X[j]
            s.pend_ok[j - i] = s.pend_ok[j]
        s.n_pend -= i


@njit(cache=True, inline="always")
def _poke(s, t: float, pokes, dep, schedule, counts, poke_log, rng) -> None:
    """2. A random poke when its exponential clock is due, a scheduled one at its time: the
    ball's velocity jumps (a resting ball pushed off the blade leaves it); logged. With
    pokes.outward the random poke is aimed horizontally away from the goal (dep)."""
    poke = False
    dvx, dvy, dvz = 0.0, 0.0, 0.0
    if t >= s.next_poke:
        ang = rng.uniform(0.0, 2.0 * math.pi)
        if pokes.outward > 0.0 and (s.p[0] != dep.goal_x_m or s.p[1] != dep.goal_y_m):
            ang = math.atan2(s.p[1] - dep.goal_y_m, s.p[0] - dep.goal_x_m)  # away from the goal
        el = math.radians(rng.uniform(pokes.elevation_min_deg, pokes.elevation_max_deg))
        dvx = pokes.speed_mps * math.cos(el) * math.cos(ang)
        dvy = pokes.speed_mps * math.cos(el) * math.sin(ang)
        dvz = pokes.speed_mps * math.sin(el)
        poke = True
        s.next_poke = t + rng.exponential(1.0 / pokes.rate_hz)
    if s.poke_i < schedule.shape[0] and schedule[s.poke_i, 0] <= t + 1e-9:
        pi = s.poke_i
        dvx, dvy, dvz = schedule[pi, 1], schedule[pi, 2], schedule[pi, 3]
        poke = True
        s.poke_i += 1
    if not poke:
        return
    s.v[0] += dvx
    s.v[1] += dvy
    s.v[2] += dvz
    if s.contact == 1:
        nx, ny, nz = blade_normal_xyz(s.q[0], s.q[1], s.q[2])
        if dvx * nx + dvy * ny + dvz * nz > 0.0:
            s.contact = 0
    pk = push(poke_log, counts, C_POKE)
    pk.t_s = t
    pk.dv_mps[0] = dvx
    pk.dv_mps[1] = dvy
    pk.dv_mps[2] = dvz


@njit(cache=True, inline="always")
def _control(s, ob, ctl, t: float, phys, robot, obsp, dep, law, perfect: bool, frames_on: bool, paddle_tick: bool,
             counts, control_log, mode_log, paddle_log, W, Q, est, trig) -> None:
    """3. The control step on the observer's prediction for t [s] (the truth only with
    perfect sensing), est its input; the input, the mode and features are logged, the
    reference it returns goes to Q[Q_REF], Q[QD_REF] and the loop state. trig: the trig cache
    (the blade constraint's cosines and sines of the joints, pipeline.robot.trig_row);
    paddle_tick: the tick's number is a multiple of the no-frames paddle period."""
    if perfect:
        for j in range(3):
            est[j] = s.p[j]
            est[3 + j] = s.v[j]
        valid = True
        est_t = t
    else:  # the blade constraint, the prediction to t and the estimate's age (its newest measurement)
        valid, est_t = estimate_now(ob, t, s.q, s.qd, phys, robot, obsp, W, trig, est)
    t_ns = round(t * 1e9)
    e_ns = round(est_t * 1e9)
    control_step(ctl, t_ns, e_ns, est, valid, dep, phys, robot, law.table, law.limits, law.max_age_ns,
                 law.boxes)
    ci = push(control_log, counts, C_CTRL)
    ci.t_ns = t_ns
    ci.estimate_t_ns = e_ns
    for j in range(6):
        ci.state[j] = est[j]
    ci.valid = valid
    cs = ctl[0]
    qr, qdr = Q[Q_REF], Q[QD_REF]
    mode = cs.mode
    for j in range(3):
        qr[j] = cs.qr[j]
        qdr[j] = cs.qdr[j]
        s.qr[j] = qr[j]
        s.qdr[j] = qdr[j]
    switched = mode != s.mode
    behaviour_switched = cs.behaviour != s.behaviour  # another row of the same law: a mode sample too
    s.mode = mode
    s.behaviour = cs.behaviour
    if switched or behaviour_switched or s.tick % 17 == 0:
        mi = push(mode_log, counts, C_MODE)
        mi.t_s = t
        mi.mode = mode
        mi.behaviour = cs.behaviour
        mi.eta_jpkg = cs.feat[0]
        mi.phi_m = cs.feat[1]
        mi.kappa_mps = cs.feat[2]
        mi.switched = switched
    if not frames_on and paddle_tick:
        pp = push(paddle_log, counts, C_PADDLE)
        pp.t_s = t
        for j in range(3):
            pp.q_rad[j] = s.q[j]


@njit(cache=True, inline="always")
def _servo_end(s, robot, joint_tick: bool, counts, joint_log, Q) -> None:
    """6. The joints at the tick's end (the servo from the tick start towards the
    reference, rate and range limits), the clock, the joint log (joint_tick: the new tick
    number is a multiple of the joint log's period, Rig.joint_every)."""
    qr, qdr = Q[Q_REF], Q[QD_REF]
    dt, wn = robot.servo_dt_s, 2.0 * math.pi * robot.servo_bandwidth_hz
    lim = (robot.phi_max_rad, robot.theta_max_rad, robot.psi_max_rad)
    vmax = robot.joint_speed_max_radps
    servo_into(Q[Q_START], Q[QD_START], qr, qdr, wn, dt, s.q, s.qd)
    for j in range(3):
        s.qd[j] = min(max(s.qd[j], -vmax), vmax)
        if s.q[j] > lim[j]:
            s.q[j] = lim[j]
            s.qd[j] = min(s.qd[j], 0.0)
        elif s.q[j] < -lim[j]:
            s.q[j] = -lim[j]
            s.qd[j] = max(s.qd[j], 0.0)
    s.tick += 1
    s.t = s.tick * dt
    if joint_tick:
        jr = push(joint_log, counts, C_JOINT)
        jr.t_s = s.t
        for j in range(3):
            jr.q_ref_rad[j] = qr[j]
            jr.q_rad[j] = s.q[j]
            jr.qd_ref_radps[j] = qdr[j]
            jr.qd_radps[j] = s.qd[j]
