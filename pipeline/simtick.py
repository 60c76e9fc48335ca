"""Inside one servo tick of the simulated rig: the ball against the moving blade, and the
camera frames captured within the tick (compiled; called by ``simloop``).

Event-exact sampling: the physics of a tick writes every piece of the ball's motion into a
small motion log (start of the tick, each impact, contact start or end, the end of the
tick), and the samples taken inside the tick (frames, blobs, truth, the paddle pose) are
computed from it afterwards, so a frame 0.3 ms after an impact shows the ball leaving the
blade, not the pre-impact flight carried through it.

Arguments: ``s`` the loop state (``simloop.STATE_DTYPE``); the per-tick functions take
the parameter groups (``phys``, ``robot``, ``mic``), log buffers and scratch arrays they
use (``counts``, ``impacts``, ``mic_log``; ``W``, ``Q`` with the rows named below,
``rows`` the motion log), not the bundles: a tuple of all parameter groups handed to a
compiled function is a copy. The buffers and scratch arrays are fields of records
(``segments.LOGS_DTYPE``, ``simloop.SCRATCH_DTYPE``): views without a reference count of
their own, where an array of its own costs an atomic increment and decrement at every
hand-over (numba NRT), which at 1 kHz made the loop 2.5x slower. The frame capture
(60 Hz) takes the bundles ``rig`` (``simloop.Rig``), ``logs`` (the buffers' record), the
images ``frames`` and ``sc`` (the scratch record).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import camera as cam
from . import imaging
from .observer_state import predict_into
from .obstacles import boxes_occlude, first_contact
from .outcomes import HIT_OBSTACLE, PLACED
from .receptacle import first_contact as cup_first_contact
from .receptacle import settle
from .physics import (contact_step_cached, find_impact, flight_inplace, free_gap, gap_bound_cached, on_blade,
                      servo_accel_bound, servo_into)
from .robot import (angular_velocity_into, blade_axes_into, blade_frame_into, blade_normal_xyz, dot3,
                    point_velocity_into)
from .segments import (C_BLOB0, C_FRAME, C_MIC, C_PADDLE, C_TIMP, C_TRUTH, CAP_EVENTS, CAP_MIC_DELIVERED,
                       IMPACT_BOUNCE, IMPACT_LANDING, IMPACT_LIFTOFF, push)

MIC_LATENCY_S = 0.002
MIC_QUEUE = 16      # microphone events waiting for delivery (STATE_DTYPE mic_t, mic_deliver)
assert MIC_QUEUE <= CAP_MIC_DELIVERED - CAP_EVENTS  # segments.CAP_MIC_DELIVERED: never the stream that ends a segment
PEND_QUEUE = 8      # stereo measurements waiting for delivery (STATE_DTYPE pend_*)

# rows of the scratch array sc.Q (joint-space vectors (3,))
Q_REF, QD_REF = 2, 3            # the reference of this tick (from the control step)
Q_START, QD_START = 4, 5        # the joints at the tick start
Q_A, QD_A = 6, 7                # ... at the start of the current piece of motion
Q_I, QD_I = 8, 9                # ... the reference at that start, then the joints at an impact
Q_END, QD_END = 10, 11          # ... at the end of a contact piece
Q_MIC, QD_MIC = 12, 13          # ... at a microphone event's time
Q_FRAME, QD_FRAME = 14, 15      # ... at a frame's time
P_FRAME, V_FRAME = 16, 17       # the true ball at a frame's time
Q_ROWS = 18

# the tick's motion log: a structured array, one row per piece of the ball's motion;
# motion 0 = ballistic flight from (pos_m, vel_mps), 1 = resting contact, interpolated to
# the next row and kept on the blade surface. The last row is the state at the end of the
# tick (its motion unused), or, with motion 2, the ball where it touched an obstacle (the
# episode ends there; later samples of the tick hold it).
MOTION_DTYPE = np.dtype([("tau_s", "f8"), ("pos_m", "f8", (3,)), ("vel_mps", "f8", (3,)),
                         ("motion", "i8"), ("contact", "i8")])
MOTION_FLIGHT, MOTION_CONTACT, MOTION_STOPPED = 0, 1, 2
TICK_ROWS = 8


@njit(cache=True, inline="always")
def queue_mic(s, t_m: float, t_deliver: float) -> None:
    """A microphone event at t_m [s] for the observer, delivered at t_deliver [s]."""
    if s.n_mic < MIC_QUEUE:
        s.mic_t[s.n_mic] = t_m
        s.mic_deliver[s.n_mic] = t_deliver
        s.n_mic += 1


@njit(cache=True, inline="always")
def _tick_row(rows, n: int, tau: float, p, v, motion: int, contact: int) -> int:
    """Append a row to the tick's motion log; returns the new row count."""
    if n >= rows.shape[0]:
        n = rows.shape[0] - 1
    row = rows[n]
    row.tau_s = tau
    for j in range(3):
        row.pos_m[j] = p[j]
        row.vel_mps[j] = v[j]
    row.motion = motion
    row.contact = contact
    return n + 1


@njit(cache=True, inline="always")
def ball_over_tick(s, t: float, phys, robot, mic, boxes, cup, counts, impacts, mic_log, rng, W, Q, rows, trig) -> int:
    """Advance the true ball over the tick starting at t [s] against the blade moving from
    the tick-start joints to the reference (impacts on the moving blade, restitution,
    resting contact, the first touch of a workspace box, bounces on the cup (a (6,)
    pipeline.receptacle row, or (0,) without one) and the ball coming to rest in it);
    returns the row count of the motion log rows. trig: the trig cache (pipeline.robot.new_trig)."""
    dt, wn = robot.servo_dt_s, 2.0 * math.pi * robot.servo_bandwidth_hz
    n_rows = 0
    rem = dt
    t0 = 0.0
    qa, qda = Q[Q_A], Q[QD_A]
    for j in range(3):
        qa[j] = s.q[j]
        qda[j] = s.qd[j]
    guard = 0
    pieces = 4 if cup.shape[0] == 0 else 8  # a cup bounce is a piece of the tick as well
    while rem > 1e-12 and guard < pieces:
        guard += 1
        if t0 > 0.0:
            servo_into(Q[Q_START], Q[QD_START], Q[Q_REF], Q[QD_REF], wn, t0, Q[Q_A], Q[QD_A])
        n_rows = _tick_row(rows, n_rows, t0, s.p, s.v, s.contact, s.contact)
        if s.contact == 0:
            t0, rem, stop = _flight_piece(s, t, t0, rem, phys, robot, mic, boxes, cup, counts, impacts, mic_log, rng,
                                          W, Q, trig)
            if stop:
                break
        else:
            _contact_piece(s, t, t0, rem, n_rows, phys, robot, counts, impacts, W, Q, rows, trig)
            rem = 0.0
            break
    stopped = s.outcome == HIT_OBSTACLE or s.outcome == PLACED
    return _tick_row(rows, n_rows, dt - rem, s.p, s.v, MOTION_STOPPED if stopped else 0, s.contact)


@njit(cache=True, inline="always")
def _flight_piece(s, t: float, t0: float, rem: float, phys, robot, mic, boxes, cup, counts, impacts, mic_log, rng,
                  W, Q, trig):
    """Fly the ball from t0 [s] into the tick for at most rem [s]: to the blade (an impact,
    then the caller goes on), to a workspace box (the episode ends), to the cup (a bounce,
    then the caller goes on; at rest inside, the episode ends: placed) or to the tick's end.
    Returns (t0, rem, stop) after the piece."""
    g, r = phys.gravity_mps2, phys.ball_radius_m
    wn = 2.0 * math.pi * robot.servo_bandwidth_hz
    qr, qdr, qa, qda, qi, qdi = Q[Q_REF], Q[QD_REF], Q[Q_A], Q[QD_A], Q[Q_I], Q[QD_I]
    for j in range(3):
        qi[j] = qr[j] + qdr[j] * t0  # the reference at the start of this sub-step
    gap, bound = gap_bound_cached(s.p, s.v, qa, qda, rem, g, r, robot.blade_s_max_m,
                                  servo_accel_bound(qa, qda, qi, qdr, wn), trig)
    tob, kob = -1.0, -1
    if boxes.shape[0] > 0:  # the first touch of a workspace box within this flight piece
        tob, kob = first_contact(s.p, s.v, rem, g, r, boxes)
    if gap > bound or gap < -0.05:
        tau = -1.0
    else:
        tau = find_impact(s.p, s.v, rem, g, qa, qda, qi, qdr, wn, r, robot.blade_s_min_m, robot.blade_s_max_m,
                          robot.blade_half_width_m)
    if cup.shape[0] > 0:  # the cup: a bounce before the blade or a box is taken first
        tc = cup_first_contact(s.p, s.v, min(tau if tau >= 0.0 else rem, tob if tob >= 0.0 else rem), g, r, cup)
        if tc >= 0.0:
            return t0 + tc, rem - tc, cup_bounce(s, t + t0 + tc, tc, g, r, cup)
    if tob >= 0.0 and (tau < 0.0 or tob <= tau):
        flight_inplace(s.p, s.v, tob, g)
        t0 += tob
        rem -= tob
        s.outcome = HIT_OBSTACLE
        s.obstacle = kob
        s.obstacle_t = t + t0
        s.obstacle_p[:] = s.p
        return t0, rem, True
    if tau < 0.0:
        flight_inplace(s.p, s.v, rem, g)
        return t0, 0.0, True
    flight_inplace(s.p, s.v, tau, g)
    servo_into(qa, qda, qi, qdr, wn, tau, qi, qdi)
    _blade_impact(s, t + t0 + tau, phys, mic, counts, impacts, mic_log, rng, W, Q)
    return t0 + tau, rem - tau, False


@njit(cache=True)
def cup_bounce(s, t_hit: float, tau: float, g: float, r: float, cup) -> bool:
    """Fly the ball tau [s] to its touch of the cup at t_hit [s] and bounce it there
    (pipeline.receptacle.settle; cup: the 6 fields of receptacle.CUP_FIELDS, then the
    restitution); True when it came to rest inside: outcome placed, the episode ends at
    t_hit."""
    flight_inplace(s.p, s.v, tau, g)
    if settle(s.p, s.v, r, cup[6], cup)[0]:
        s.outcome = PLACED
        s.t_end = t_hit
        s.time_to_rest = t_hit
        return True
    return False


@njit(cache=True)
def _blade_impact(s, t_hit: float, phys, mic, counts, impacts, mic_log, rng, W, Q) -> None:
    """The ball meets the blade (joints Q[Q_I], rates Q[QD_I]) at t_hit [s]:
    restitution, or resting contact below the rest speed; logged with its microphone
    event (unless missed)."""
    r, alpha = phys.ball_radius_m, phys.restitution
    qi, qdi = Q[Q_I], Q[QD_I]
    F = W[8:11]
    wv, u = W[11], W[12]
    blade_frame_into(qi[0], qi[1], qi[2], F)
    n = F[2]
    angular_velocity_into(qi, qdi, wv)
    point_velocity_into(wv, s.p, r, n, u)
    vn = dot3(s.v, n) - dot3(u, n)
    ev = push(impacts, counts, C_TIMP)
    ev.t_s = t_hit
    ev.pos_m[:] = s.p
    ev.vn_rel_mps = vn
    if -vn < phys.rest_speed_mps:
        for j in range(3):
            s.v[j] -= vn * n[j]
        s.contact = 1
        ev.kind = IMPACT_LANDING
        ev.amplitude = 0.0
        return
    for j in range(3):
        s.v[j] -= (1.0 + alpha) * vn * n[j]
    ev.kind = IMPACT_BOUNCE
    amp = min(1.0, -vn / 5.0)
    ev.amplitude = amp
    if rng.random() >= mic.miss_prob:
        tm = t_hit + mic.jitter_s * rng.standard_normal()
        me = push(mic_log, counts, C_MIC)
        me.t_s = tm
        me.amplitude = amp * (1.0 + 0.1 * rng.standard_normal())
        queue_mic(s, tm, t_hit + MIC_LATENCY_S)


@njit(cache=True, inline="always")
def _contact_piece(s, t: float, t0: float, rem: float, n_rows: int, phys, robot, counts, impacts, W, Q,
                   rows, trig) -> None:
    """Roll the resting ball from t0 [s] to the tick's end (rem [s] later) with the blade;
    it lifts off when the blade decelerates away from it (the normal force negative at t0)
    and the free ball is above the blade at the tick's end, or rolls off the blade's edge."""
    g, r = phys.gravity_mps2, phys.ball_radius_m
    wn = 2.0 * math.pi * robot.servo_bandwidth_hz
    qr, qdr, qa, qda, qi, q1, qd1 = Q[Q_REF], Q[QD_REF], Q[Q_A], Q[QD_A], Q[Q_I], Q[Q_END], Q[QD_END]
    F = W[8:11]
    for j in range(3):
        qi[j] = qr[j] + qdr[j] * t0
    servo_into(qa, qda, qi, qdr, wn, rem, q1, qd1)
    sep = contact_step_cached(s.p, s.v, qa, qda, q1, qd1, rem, g, r, phys.rolling_factor, W, trig)
    if sep and free_gap(s.p, s.v, rem, g, qa, qda, qi, qdr, wn, r) <= 0.0:
        # the normal force is negative at the piece start, but the free ball would be at or
        # below the blade at the piece end (the blade's motion within the piece catches it up):
        # it stays on the blade for this piece. Flown free, it sank into the blade (to 1e-7 m
        # within the tick), the impact search (a ball starting on the +n side) never found it
        # again, and it fell through the blade (tests/test_liftoff.py)
        sep = contact_step_cached(s.p, s.v, qa, qda, q1, qd1, rem, g, r, phys.rolling_factor, W, trig, False)
    # (not sep: F = W[8:11] holds the blade frame at q1, contact_step_cached's)
    if sep or not on_blade(s.p, F[0], F[1], robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m):
        s.contact = 0
        ev = push(impacts, counts, C_TIMP)
        # separation: flight from the sub-step start; off the blade edge: the ball
        # rolled to the end of the sub-step and flies from there
        ev.t_s = t + t0 if sep else t + t0 + rem
        if sep:
            rows[n_rows - 1].motion = MOTION_FLIGHT
            rows[n_rows - 1].contact = 0
        ev.pos_m[:] = s.p
        ev.vn_rel_mps = 0.0
        ev.kind = IMPACT_LIFTOFF
        ev.amplitude = 0.0
        if sep:
            flight_inplace(s.p, s.v, rem, g)


@njit(cache=True)
def ball_in_tick(rows, n: int, tau: float, q, g: float, r: float, p, v) -> int:
    """True ball state at tau [s] after the tick start from the tick's motion log rows[:n]
    (every event up to tau applied: impacts, contact starts and ends, pokes). q (3,): the
    joints at tau (a contact state is put on the blade surface there). Writes p, v (3,);
    returns the contact flag. A last row of motion 2 (the ball stopped on an obstacle)
    holds from its time on."""
    last = rows[n - 1]
    if n >= 2 and last.motion == MOTION_STOPPED and tau >= last.tau_s:
        p[:] = last.pos_m
        v[:] = last.vel_mps
        return last.contact
    i = 0
    while i + 2 < n and rows[i + 1].tau_s <= tau:
        i += 1
    a = rows[i]
    dt = tau - a.tau_s
    if a.motion == MOTION_FLIGHT or i + 1 >= n:
        for j in range(3):
            p[j] = a.pos_m[j] + a.vel_mps[j] * dt
            v[j] = a.vel_mps[j]
        if a.motion == MOTION_FLIGHT:
            p[2] -= 0.5 * g * dt * dt
            v[2] -= g * dt
        return a.contact
    b = rows[i + 1]
    span = b.tau_s - a.tau_s
    w = dt / span if span > 0.0 else 1.0
    for j in range(3):
        p[j] = (1.0 - w) * a.pos_m[j] + w * b.pos_m[j]
        v[j] = (1.0 - w) * a.vel_mps[j] + w * b.vel_mps[j]
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    gap = nx * p[0] + ny * p[1] + nz * p[2] - r
    p[0] -= gap * nx
    p[1] -= gap * ny
    p[2] -= gap * nz
    return a.contact


@njit(cache=True)
def frames_in_tick(s, ob, t: float, n_rows: int, par, rig, logs, frames, rng, sc) -> None:
    """Capture the frames whose time falls in the tick starting at t [s], on their exact
    grid, from the true state at their time (the motion log, the servo motion)."""
    phys, robot = par.phys, par.robot
    dt, wn = robot.servo_dt_s, 2.0 * math.pi * robot.servo_bandwidth_hz
    frame_dt = 1.0 / par.cams.rate_hz
    Q = sc.Q
    qs, qds, ps, vs = Q[Q_FRAME], Q[QD_FRAME], Q[P_FRAME], Q[V_FRAME]
    while s.frame_k * frame_dt < t + dt - 1e-12:
        tk = s.frame_k * frame_dt
        tau = max(tk - t, 0.0)
        servo_into(Q[Q_START], Q[QD_START], Q[Q_REF], Q[QD_REF], wn, tau, qs, qds)
        c_k = ball_in_tick(sc.rows, n_rows, tau, qs, phys.gravity_mps2, phys.ball_radius_m, ps, vs)
        _capture(s, ob, tk, ps, vs, c_k, qs, par, rig, logs, frames, rng, sc)
        s.frame_k += 1


@njit(cache=True)
def _capture(s, ob, tk: float, p, v, contact: int, q, par, rig, logs, frames, rng, sc) -> None:
    """Capture the stereo frame pair at time tk [s], the true ball (p, v, contact) and the
    joints q at that time given: truth log, render or simulate blobs, window search around
    the predicted position, queue the measurement. sc: the scratch record (the prediction
    sc.bp, the blade's axes sc.ax: no allocation)."""
    tr = push(logs.truth, logs.counts, C_TRUTH)
    tr.t_s = tk
    tr.pos_m[:] = p
    tr.vel_mps[:] = v
    tr.contact = contact > 0
    tr.q_rad[:] = q
    if rig.frames_on:  # the paddle pose goes with the frames; 10 Hz without them
        pp = push(logs.paddle, logs.counts, C_PADDLE)
        pp.t_s = tk
        pp.q_rad[:] = q
    fi = 0
    if rig.frames_on:
        fi = min(logs.counts[C_FRAME], logs.frame_meta.shape[0] - 1)  # the row push hands out
        fm = push(logs.frame_meta, logs.counts, C_FRAME)
        fm.t_s = tk
        fm.dropped = 0
    pred_ok = ob.tracking == 1
    bp = sc.bp
    if pred_ok:
        predict_into(ob, tk, par.phys.gravity_mps2, bp)
    else:
        bp[:] = 0.0
    blade_axes_into(q[0], q[1], q[2], sc.ax)  # the same for both cameras
    ok0, u0, v0, dropped = _camera_blob(0, tk, p, pred_ok, bp, fi, par, rig, logs, frames, rng, sc.ax)
    dropped_flags = 1 if dropped else 0
    ok1, u1, v1, dropped = _camera_blob(1, tk, p, pred_ok, bp, fi, par, rig, logs, frames, rng, sc.ax)
    if dropped:
        dropped_flags |= 2
    if rig.frames_on:
        logs.frame_meta[fi].dropped = dropped_flags
    # queue the measurement for delivery after the latency
    m = s.n_pend
    if m < PEND_QUEUE:
        s.pend_t[m] = tk
        s.pend_ok[m] = 0
        if rig.perfect:
            s.pend_X[m] = p
            s.pend_ok[m] = 1
        elif ok0 and ok1:
            K, D, R, T = rig.K, rig.D, rig.R, rig.T
            x0, y0 = cam.undistort_normalized(K[0], D[0], u0, v0)
            x1, y1 = cam.undistort_normalized(K[1], D[1], u1, v1)
            cam.triangulate_into(R[0], T[0], R[1], T[1], x0, y0, x1, y1, sc.A4, sc.M4, sc.V4, s.pend_X[m])
            s.pend_ok[m] = 1
        s.n_pend = m + 1


@njit(cache=True)
def _camera_blob(c: int, tk: float, p, pred_ok: bool, bp, fi: int, par, rig, logs, frames, rng, ax):
    """Camera c's blob of the frame at tk [s]: render the image (frames on) or simulate the
    centroid from the projection, search it in the window around the predicted position
    bp[:3] (pred_ok) or the whole image; logged. The ball is hidden when the line of sight
    to its centre crosses the blade (axes ax (3, 3): rows a, lat, n, robot.blade_axes_into)
    or a workspace box. Returns (found, u, v, dropped)."""
    cams, obsp, robot = par.cams, par.obsp, par.robot
    K, D, R, T = rig.K[c], rig.D[c], rig.R[c], rig.T[c]
    a, lat, n = ax[0], ax[1], ax[2]
    u, vv, depth = cam.project_point(K, D, R, T, p)
    occluded = cam.blade_occludes(rig.C[c], p, a, lat, n, robot.blade_s_min_m, robot.blade_s_max_m,
                                  robot.blade_half_width_m) or boxes_occlude(rig.C[c], p, rig.boxes)
    dropped = rng.random() < cams.drop_prob
    ju = u + cams.centroid_jitter_px * rng.standard_normal()
    jv = vv + cams.centroid_jitter_px * rng.standard_normal()
    wu, wv, half = -1.0, -1.0, obsp.window_half_px
    fu, fv, mass, ok = math.nan, math.nan, 0.0, False
    if pred_ok:
        pu, pv, _pd = cam.project_point(K, D, R, T, bp[:3])
        wu, wv = pu, pv
    if rig.frames_on:
        img = frames[fi, c]
        rad_px = cam.ball_radius_px(K, depth, par.phys.ball_radius_m)
        vis = (not occluded) and depth > 0.0
        imaging.render_frame(img, ju, jv, rad_px, vis, cams, rig.hot_idx[c], rig.hot_val[c], rng)
        if not dropped:
            if pred_ok:
                ok, fu, fv, mass = imaging.window_centroid(img, wu, wv, int(half), obsp.threshold_dn)
            else:
                ok, fu, fv = imaging.full_search(img, obsp.threshold_dn, 3)
                mass = 0.0
    else:
        inside = 0.0 <= ju < cams.width_px and 0.0 <= jv < cams.height_px
        near = (not pred_ok) or (abs(ju - wu) <= half and abs(jv - wv) <= half)
        if (not dropped) and (not occluded) and depth > 0.0 and inside and near:
            ok, fu, fv, mass = True, ju, jv, 1.0
    blob = push(logs.blob0 if c == 0 else logs.blob1, logs.counts, C_BLOB0 + c)
    blob.t_s = tk
    blob.uv_px[0] = fu
    blob.uv_px[1] = fv
    blob.mass = mass
    blob.found = ok
    blob.window_uv_px[0] = wu
    blob.window_uv_px[1] = wv
    blob.window_half_px = half
    return ok, fu, fv, dropped
