"""The simulated rig: one episode = one throw, run by a compiled 1 kHz servo loop.

Physics (``physics``), the task (throw distribution, outcomes) and the loop are kept
apart in the dm_control manner: ``Episode`` holds the state and the log buffers, the
compiled ``_advance`` runs ticks until a stop time, the episode ends or a log buffer is
full, and ``EpisodeRunner.segments()`` yields ``Segment`` objects (plain arrays, times in
seconds since the episode start) for the recorder to stream to disk, so memory stays
bounded whatever the episode length.

Per tick (dt = robot.servo_dt_s): deliver due camera measurements and microphone events
to the observer, apply pokes, run the live controller's own control step
(pipeline.controller.control_step: hold rule, switching rule, mirror law, follow-through,
clipping) on the observer's predicted estimate (never the truth), log what it was given
(the control-input channel, so that a recording replays through Controller.step), then
advance servo and ball exactly over the tick (impact roots on the moving blade,
restitution, resting contact). Camera frames are captured at
rate_hz exactly on their own time grid: rendered (or, without frames, the blob simulated
from the projected centroid), searched by the window manager around the predicted
image position, triangulated and delivered after the camera latency.

Event-exact sampling: the physics of a tick writes every piece of the ball's motion into a
small log (start of the tick, each impact, contact start or end, the end of the tick), and
the samples taken inside the tick (frames, blobs, truth, the paddle pose) are computed
from it afterwards, so a frame 0.3 ms after an impact shows the ball leaving the blade,
not the pre-impact flight carried through it. Microphone events carry the impact time,
joints and the rest of the logs are taken at tick boundaries.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterator

import numpy as np
from numba import njit

from . import camera as cam
from .controller import ControlLaw, control_law, control_step
from .features import HOLD
from .observer import (OBSERVER_DTYPE, blade_constraint, impact_reset, predict, predict_into, start_track,
                       update_position, variances)
from .outcomes import (DROPPED, HIT_OBSTACLE, NONE, OUT_OF_REACH, OUTCOMES, PADDLE_COLLISION,  # noqa: F401
                       SUCCESS, TIMEOUT)
from .obstacles import CONTACT_TOL_M, ball_gap, boxes_occlude, first_contact, paddle_hits
from .params import SimConfig, Thresholds
from .physics import (contact_step, find_impact, flight_inplace, gap_bound, on_blade, servo_accel_bound,
                      servo_into, servo_state)
from .robot import (angular_velocity_into, blade_axes, blade_frame_into, blade_normal_xyz, dot3,
                    point_velocity_into)

HOT_PIXEL_STREAM = 2**32 - 1  # generator stream of a batch's fixed hot-pixel pattern

JOINT_HISTORY = 32  # servo ticks of joint motion kept for the microphone (>> its 2 ms latency)
STATE_DTYPE = np.dtype([
    ("t", "f8"),               # time since episode start [s]
    ("tick", "i8"),
    ("p", "f8", (3,)), ("v", "f8", (3,)),   # true ball [m], [m/s]
    ("contact", "i8"),         # true ball in resting contact
    ("q", "f8", (3,)), ("qd", "f8", (3,)),  # measured joints [rad], [rad/s]
    ("qr", "f8", (3,)), ("qdr", "f8", (3,)),  # commanded reference
    ("mode", "i8"),
    ("frame_k", "i8"),         # index of the next frame to capture
    ("pend_t", "f8", (8,)), ("pend_X", "f8", (8, 3)), ("pend_ok", "i8", (8,)), ("n_pend", "i8"),
    ("mic_t", "f8", (16,)), ("mic_deliver", "f8", (16,)), ("n_mic", "i8"),
    ("next_poke", "f8"), ("next_false", "f8"), ("poke_i", "i8"),
    ("hold_start", "f8"),
    ("outcome", "i8"), ("t_end", "f8"), ("time_to_rest", "f8"),
    ("win", "f8", (2, 2)),     # last window centre per camera [px]
    ("joint_hist", "f8", (JOINT_HISTORY, 13)),  # ring of the last ticks' servo motion (_remember_tick)
    ("obstacle", "i8"),        # row of the workspace box of a hit_obstacle / paddle_collision end, else -1
    ("obstacle_t", "f8"), ("obstacle_p", "f8", (3,)),  # time [s] and ball centre [m] of that touch
])

# log buffer column layouts (rows = samples)
TRUTH_COLS = 11     # t, x, y, z, vx, vy, vz, contact, q (3,): the joints at the same time (not recorded)
OBS_COLS = 14       # t, x..vz, var6, valid
MODE_COLS = 6       # t, mode, eta, phi, kappa, switched
BLOB_COLS = 8       # t, u, v, mass, found, win_u, win_v, win_half
JOINT_COLS = 13     # t, qr3, q3, qdr3, qd3
TIMP_COLS = 7       # t, x, y, z, vn_rel, kind, amplitude
MIC_COLS = 2        # t, amplitude
POKE_COLS = 4       # t, dvx, dvy, dvz
PADDLE_COLS = 4     # t, phi, theta, psi
FRAME_COLS = 2      # t, dropped flags packed (bit0 left dropped, bit1 right dropped)
CTRL_COLS = 9       # t_ns, estimate_t_ns, x..vz of the estimate, valid: the control step's input

CAP_SAMPLES = 128   # rows per 60 Hz channel per segment
CAP_MODES = 4096
CAP_JOINTS = 512
CAP_EVENTS = 256
CAP_CONTROL = 1100  # one row per servo tick: a 1 s segment at 1 kHz
SEGMENT_S = 1.0
JOINT_EVERY = 5     # joints logged every 5 servo ticks (200 Hz at 1 kHz)
MIC_LATENCY_S = 0.002
PADDLE_RATE_NO_FRAMES_HZ = 10.0

C_TRUTH, C_OBS, C_MODE, C_BLOB0, C_BLOB1, C_JOINT, C_TIMP, C_MIC, C_POKE, C_PADDLE, C_FRAME, C_CTRL = range(12)


@dataclasses.dataclass
class Segment:
    """Samples produced by one call of the loop; times in seconds since the episode start."""

    truth: np.ndarray
    observer: np.ndarray
    modes: np.ndarray
    blobs: tuple[np.ndarray, np.ndarray]
    joints: np.ndarray
    truth_impacts: np.ndarray
    mic: np.ndarray
    pokes: np.ndarray
    paddle: np.ndarray
    frame_times: np.ndarray
    frame_dropped: np.ndarray      # (n, 2) bool
    frames: np.ndarray | None      # (n, 2, H, W) uint8 view into the runner's buffer
    control: np.ndarray            # (n, CTRL_COLS): the control step's input at every servo tick


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    episode: int
    outcome: str
    duration_s: float
    time_to_rest_s: float
    initial_state: np.ndarray
    n_impacts: int
    n_switches: int
    obstacle: str = ""  # the workspace box hit (hit_obstacle) or touched (paddle_collision)
    obstacle_t_s: float = math.nan  # when: the exact touch in flight, else the end of the tick
    obstacle_pos_m: tuple = ()  # the ball centre then (x, y, z) [m]


def sim_control_law(th: Thresholds, cfg: SimConfig) -> ControlLaw:
    """The control law the simulated rig deploys: thresholds th (as load_thresholds returns
    them) with the configuration's deployment, physics and robot; for probe runs the rule
    runs the probed behaviour everywhere."""
    return control_law(th, cfg.deployment, cfg.physics, cfg.robot, probe=cfg.probe_behaviour)


def hot_pixels(cfg: SimConfig, seed: int):
    """The fixed hot-pixel pattern (idx, values) of both cameras for a batch seed."""
    rng = np.random.default_rng([seed, HOT_PIXEL_STREAM])
    c = cfg.cameras
    return [cam.make_hot_pixels(rng, int(c.width_px), int(c.height_px), c.hot_pixel_fraction) for _ in range(2)]


def draw_probe(cfg: SimConfig, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """Start state (6,) [m, m/s] and contact flag of a probe episode: features (eta, phi,
    kappa) uniform over [0, max] of cfg.probe, relative to the goal. A state with too little
    energy to be off the blade starts resting on it (the level blade at the goal)."""
    pr, dep, g = cfg.probe, cfg.deployment, cfg.physics.gravity_mps2
    r = cfg.physics.ball_radius_m
    eta = rng.uniform(0.0, pr.eta_max_jpkg)
    phi = pr.phi_max_m * math.sqrt(rng.uniform())
    kappa = rng.uniform(0.0, pr.kappa_max_mps)
    a, b = rng.uniform(0.0, 2 * math.pi), rng.uniform(0.0, 2 * math.pi)
    x, y = dep.goal_x_m + phi * math.cos(a), dep.goal_y_m + phi * math.sin(a)
    vx, vy = kappa * math.cos(b), kappa * math.sin(b)
    z_rest = dep.goal_z_m + r
    e_rest = g * r
    if eta <= e_rest:
        return np.array([x, y, z_rest, vx, vy, 0.0]), True
    # split the energy between height and vertical speed (either sign)
    h = rng.uniform(r, (eta - 0.0) / g) if eta / g > r else r
    vz2 = max(2.0 * (eta - g * h), 0.0)
    vz = math.sqrt(vz2) * (1.0 if rng.uniform() < 0.3 else -1.0)
    return np.array([x, y, dep.goal_z_m + h, vx, vy, vz]), False


def draw_throw(cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """Initial ball state (6,) [m, m/s] from the throw distribution around the goal."""
    th, dep = cfg.throw, cfg.deployment
    ang = rng.uniform(0.0, 2 * math.pi)
    rad = th.radius_m * math.sqrt(rng.uniform())
    h = rng.uniform(th.height_min_m, th.height_max_m)
    vang = rng.uniform(0.0, 2 * math.pi)
    vh = rng.uniform(0.0, th.hspeed_max_mps)
    vz = rng.uniform(th.vz_min_mps, th.vz_max_mps)
    return np.array([dep.goal_x_m + rad * math.cos(ang), dep.goal_y_m + rad * math.sin(ang), h,
                     vh * math.cos(vang), vh * math.sin(vang), vz])


class EpisodeRunner:
    """Runs one episode and yields its segments.

    ``control``: the thresholds (pipeline.params.Thresholds, as load_thresholds returns
    them; the law is then ``sim_control_law``) or a ready ControlLaw (e.g. one behaviour
    everywhere: ``control_law(..., probe="juggle")``). ``initial`` overrides the thrown state (scenario tests);
    ``perfect_sensing`` feeds the controller the true state (physics tests);
    ``poke_schedule`` adds scheduled pokes (times [s], velocity changes [m/s]) to the
    random ones."""

    def __init__(self, cfg: SimConfig, calib: "cam.StereoCalibration", control: "Thresholds | ControlLaw",
                 rng: np.random.Generator, episode: int = 0,
                 initial: np.ndarray | None = None, perfect_sensing: bool = False,
                 poke_schedule: np.ndarray | None = None, hot_pixels=None):
        self.cfg, self.calib, self.rng, self.episode = cfg, calib, rng, episode
        law = control if isinstance(control, ControlLaw) else sim_control_law(control, cfg)
        self.law = law
        self.ctl = law.new_state()
        start_contact = False
        if initial is not None:
            self.initial = np.asarray(initial, float).copy()
        elif cfg.probe_behaviour:
            self.initial, start_contact = draw_probe(cfg, rng)
            cfg = dataclasses.replace(cfg, episode=cfg.episode._replace(
                timeout_s=min(cfg.episode.timeout_s, cfg.probe.timeout_s)))
            self.cfg = cfg
        else:
            self.initial = draw_throw(cfg, rng)
        self.perfect = perfect_sensing
        sched = (np.zeros((0, 4)) if poke_schedule is None
                 else np.asarray(poke_schedule, dtype=np.float64).reshape(-1, 4))
        self.poke_schedule = np.ascontiguousarray(sched[np.argsort(sched[:, 0], kind="stable")])
        self.st = np.zeros(1, dtype=STATE_DTYPE)
        self.ob = np.zeros(1, dtype=OBSERVER_DTYPE)
        s = self.st.view(np.recarray)[0]
        s.p[:] = self.initial[:3]
        s.v[:] = self.initial[3:]
        s.contact = 1 if start_contact else 0
        s.q[:] = law.home_q_rad
        s.qr[:] = s.q
        s.mode = HOLD
        s.hold_start = -1.0
        s.time_to_rest = math.nan
        s.next_poke = self._exp(cfg.pokes.rate_hz)
        s.next_false = self._exp(cfg.microphone.false_alarm_rate_hz)
        s.win[:, :] = -1.0
        s.obstacle = -1
        self.boxes = np.ascontiguousarray(cfg.workspace.array(), dtype=np.float64)
        c = cfg.cameras
        self.frames_on = bool(cfg.frames)
        H, W = int(c.height_px), int(c.width_px)
        self.frame_buf = np.zeros((CAP_SAMPLES, 2, H, W), dtype=np.uint8) if self.frames_on else \
            np.zeros((1, 2, 1, 1), dtype=np.uint8)
        if hot_pixels is None:
            hot_pixels = [cam.make_hot_pixels(rng, W, H, c.hot_pixel_fraction) for _ in range(2)]
        self.hot = hot_pixels
        n_hot = max(len(hot_pixels[0][0]), len(hot_pixels[1][0]), 1)
        self.hot_idx = np.full((2, n_hot), -1, dtype=np.int64)
        self.hot_val = np.zeros((2, n_hot), dtype=np.uint8)
        for i in range(2):
            k = len(hot_pixels[i][0])
            self.hot_idx[i, :k] = hot_pixels[i][0]
            self.hot_val[i, :k] = hot_pixels[i][1]
        self.bufs = (np.zeros((CAP_SAMPLES, TRUTH_COLS)), np.zeros((CAP_SAMPLES, OBS_COLS)),
                     np.zeros((CAP_MODES, MODE_COLS)), np.zeros((CAP_SAMPLES, BLOB_COLS)),
                     np.zeros((CAP_SAMPLES, BLOB_COLS)), np.zeros((CAP_JOINTS, JOINT_COLS)),
                     np.zeros((CAP_EVENTS, TIMP_COLS)), np.zeros((CAP_EVENTS, MIC_COLS)),
                     np.zeros((CAP_EVENTS, POKE_COLS)), np.zeros((CAP_SAMPLES, PADDLE_COLS)),
                     np.zeros((CAP_SAMPLES, FRAME_COLS)), np.zeros((CAP_CONTROL, CTRL_COLS)))
        self.counts = np.zeros(12, dtype=np.int64)
        self.n_impacts = 0
        self.n_switches = 0
        self.cal = tuple(np.array(a, dtype=np.float64, order="C", copy=True)
                         for a in (calib.K, calib.D, calib.R, calib.t, calib.centers))

    def _exp(self, rate: float) -> float:
        return self.rng.exponential(1.0 / rate) if rate > 0 else math.inf

    @property
    def done(self) -> bool:
        return int(self.st["outcome"][0]) != NONE

    def segments(self, segment_s: float = SEGMENT_S) -> Iterator[Segment]:
        """Run the episode to its end, yielding the samples of each stretch of segment_s [s]."""
        cfg = self.cfg
        while not self.done:
            t_stop = (math.floor(self.st["t"][0] / segment_s + 1e-9) + 1) * segment_s
            self.counts[:] = 0
            law = self.law
            _advance(self.st, self.ob, t_stop, law.physics, law.robot, law.deployment, cfg.cameras,
                     cfg.microphone, cfg.observer, cfg.episode, cfg.pokes, self.ctl, law.rule.bounds,
                     law.rule.modes, law.limits, law.max_age_ns, *self.cal, self.hot_idx, self.hot_val, self.rng, self.frames_on,
                     self.perfect, self.poke_schedule, self.boxes, self.frame_buf, self.counts, *self.bufs)
            seg = self._segment()
            self.n_impacts += int(np.sum(seg.truth_impacts[:, 5] == 0))
            self.n_switches += int(np.sum(seg.modes[:, 5] > 0))
            yield seg

    def _segment(self) -> Segment:
        b, n = self.bufs, self.counts
        nf = int(n[C_FRAME])
        flags = b[C_FRAME][:nf, 1].astype(np.int64)
        return Segment(
            truth=b[C_TRUTH][: n[C_TRUTH]].copy(), observer=b[C_OBS][: n[C_OBS]].copy(),
            modes=b[C_MODE][: n[C_MODE]].copy(),
            blobs=(b[C_BLOB0][: n[C_BLOB0]].copy(), b[C_BLOB1][: n[C_BLOB1]].copy()),
            joints=b[C_JOINT][: n[C_JOINT]].copy(), truth_impacts=b[C_TIMP][: n[C_TIMP]].copy(),
            mic=b[C_MIC][: n[C_MIC]].copy(), pokes=b[C_POKE][: n[C_POKE]].copy(),
            paddle=b[C_PADDLE][: n[C_PADDLE]].copy(), frame_times=b[C_FRAME][:nf, 0].copy(),
            frame_dropped=np.stack([(flags & 1) > 0, (flags & 2) > 0], axis=1),
            frames=self.frame_buf[:nf] if self.frames_on else None,
            control=b[C_CTRL][: n[C_CTRL]].copy())

    def result(self) -> EpisodeResult:
        s = self.st.view(np.recarray)[0]
        k = int(s.obstacle)
        return EpisodeResult(self.episode, OUTCOMES[int(s.outcome)], float(s.t_end),
                             float(s.time_to_rest), self.initial.copy(), self.n_impacts, self.n_switches,
                             self.cfg.workspace.boxes[k].name if k >= 0 else "",
                             float(s.obstacle_t) if k >= 0 else math.nan,
                             tuple(float(x) for x in s.obstacle_p) if k >= 0 else ())


@njit(cache=True)
def _push(buf, counts, ch):
    """Row index for a new sample in channel ch, or -1 when the buffer is full."""
    i = counts[ch]
    if i >= buf.shape[0]:
        return -1
    counts[ch] = i + 1
    return i


@njit(cache=True)
def _room(counts, bufs_caps):
    for ch in range(counts.shape[0]):
        if counts[ch] >= bufs_caps[ch] - 4:
            return False
    return True


# per-tick motion log: rows (tau [s] since the tick start, p (3,), v (3,), motion, contact):
# each row starts a piece of the tick's motion; motion 0 = ballistic flight from (p, v),
# 1 = resting contact, interpolated to the next row and kept on the blade surface. The last
# row is the state at the end of the tick (its motion unused), or, with motion 2, the ball
# where it touched an obstacle (the episode ends there; later samples of the tick hold it).
TICK_ROWS = 8
TR_TAU, TR_P, TR_V, TR_MOTION, TR_CONTACT = 0, 1, 4, 7, 8


@njit(cache=True)
def _tick_row(rows, n: int, tau: float, p, v, motion: int, contact: int) -> int:
    """Append a row to the tick's motion log; returns the new row count."""
    if n >= rows.shape[0]:
        n = rows.shape[0] - 1
    rows[n, TR_TAU] = tau
    for j in range(3):
        rows[n, TR_P + j] = p[j]
        rows[n, TR_V + j] = v[j]
    rows[n, TR_MOTION] = motion
    rows[n, TR_CONTACT] = contact
    return n + 1


@njit(cache=True)
def _ball_in_tick(rows, n: int, tau: float, q, g: float, r: float, p, v) -> int:
    """True ball state at tau [s] after the tick start from the tick's motion log rows[:n]
    (every event up to tau applied: impacts, contact starts and ends, pokes). q (3,): the
    joints at tau (a contact state is put on the blade surface there). Writes p, v (3,);
    returns the contact flag. A last row of motion 2 (the ball stopped on an obstacle)
    holds from its time on."""
    if n >= 2 and rows[n - 1, TR_MOTION] == 2 and tau >= rows[n - 1, TR_TAU]:
        for j in range(3):
            p[j] = rows[n - 1, TR_P + j]
            v[j] = rows[n - 1, TR_V + j]
        return int(rows[n - 1, TR_CONTACT])
    i = 0
    while i + 2 < n and rows[i + 1, TR_TAU] <= tau:
        i += 1
    dt = tau - rows[i, TR_TAU]
    if rows[i, TR_MOTION] == 0 or i + 1 >= n:
        for j in range(3):
            p[j] = rows[i, TR_P + j] + rows[i, TR_V + j] * dt
            v[j] = rows[i, TR_V + j]
        if rows[i, TR_MOTION] == 0:
            p[2] -= 0.5 * g * dt * dt
            v[2] -= g * dt
        return int(rows[i, TR_CONTACT])
    span = rows[i + 1, TR_TAU] - rows[i, TR_TAU]
    w = dt / span if span > 0.0 else 1.0
    for j in range(3):
        p[j] = (1.0 - w) * rows[i, TR_P + j] + w * rows[i + 1, TR_P + j]
        v[j] = (1.0 - w) * rows[i, TR_V + j] + w * rows[i + 1, TR_V + j]
    nx, ny, nz = blade_normal_xyz(q[0], q[1], q[2])
    gap = nx * p[0] + ny * p[1] + nz * p[2] - r
    p[0] -= gap * nx
    p[1] -= gap * ny
    p[2] -= gap * nz
    return int(rows[i, TR_CONTACT])


@njit(cache=True)
def _remember_tick(hist, tick: int, t: float, q0, qd0, qr, qdr) -> None:
    """Keep the servo motion of a tick (start time t [s], joints and reference) in the ring."""
    row = hist[tick % hist.shape[0]]
    row[0] = t
    row[1:4] = q0
    row[4:7] = qd0
    row[7:10] = qr
    row[10:13] = qdr


@njit(cache=True)
def _joints_at(hist, tick_now: int, t_m: float, dt: float, wn: float, q, qd) -> None:
    """Joints (q, qd) at time t_m [s] from the servo motion of the tick holding it (the
    newest finished tick for a time not yet reached, the oldest kept one for an older time;
    q, qd left as they are before the first tick)."""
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
def _capture(s, ob, tk: float, p, v, contact: int, q, phys, robot, cams, obsp, K, D, R, T, C, hot_idx,
             hot_val, rng, frames_on: bool, perfect: bool, boxes, frame_buf, counts, truth_buf, blob0, blob1,
             paddle_buf, frame_meta):
    """Capture the stereo frame pair at time tk [s], the true ball (p, v, contact) and the
    joints q at that time given: truth log, render or simulate blobs, window search around
    the predicted position, queue the measurement. The ball is hidden from a camera whose
    line of sight to its centre crosses the blade or a workspace box."""
    g, r = phys.gravity_mps2, phys.ball_radius_m
    i = _push(truth_buf, counts, C_TRUTH)
    truth_buf[i, 0] = tk
    truth_buf[i, 1:4] = p
    truth_buf[i, 4:7] = v
    truth_buf[i, 7] = contact
    truth_buf[i, 8:11] = q
    if frames_on:  # the paddle pose goes with the frames; 10 Hz without them
        j = _push(paddle_buf, counts, C_PADDLE)
        paddle_buf[j, 0] = tk
        paddle_buf[j, 1:4] = q
    a, lat, n = blade_axes(q[0], q[1], q[2])
    fi = _push(frame_meta, counts, C_FRAME) if frames_on else 0
    if frames_on:
        frame_meta[fi, 0] = tk
        frame_meta[fi, 1] = 0.0
    pred_ok = ob.tracking == 1
    bp = predict(ob, tk, g) if pred_ok else np.zeros(6)
    found = np.zeros(2, dtype=np.int64)
    uv = np.zeros((2, 2))
    dropped_flags = 0
    for c in range(2):
        blob = blob0 if c == 0 else blob1
        u, vv, depth = cam.project_point(K[c], D[c], R[c], T[c], p)
        occluded = cam.blade_occludes(C[c], p, a, lat, n, robot.blade_s_min_m, robot.blade_s_max_m,
                                      robot.blade_half_width_m) or boxes_occlude(C[c], p, boxes)
        dropped = rng.random() < cams.drop_prob
        ju = u + cams.centroid_jitter_px * rng.standard_normal()
        jv = vv + cams.centroid_jitter_px * rng.standard_normal()
        if dropped:
            dropped_flags |= (1 << c)
        wu, wv, half = -1.0, -1.0, obsp.window_half_px
        fu, fv, mass, ok = math.nan, math.nan, 0.0, False
        if pred_ok:
            pu, pv, _pd = cam.project_point(K[c], D[c], R[c], T[c], bp[:3])
            wu, wv = pu, pv
        if frames_on:
            img = frame_buf[fi, c]
            rad_px = cam.ball_radius_px(K[c], depth, r)
            vis = (not occluded) and depth > 0.0
            cam.render_frame(img, ju, jv, rad_px, vis, cams, hot_idx[c], hot_val[c], rng)
            if not dropped:
                if pred_ok:
                    ok, fu, fv, mass = cam.window_centroid(img, wu, wv, int(half), obsp.threshold_dn)
                else:
                    ok, fu, fv = cam.full_search(img, obsp.threshold_dn, 3)
                    mass = 0.0
        else:
            inside = 0.0 <= ju < cams.width_px and 0.0 <= jv < cams.height_px
            near = (not pred_ok) or (abs(ju - wu) <= half and abs(jv - wv) <= half)
            if (not dropped) and (not occluded) and depth > 0.0 and inside and near:
                ok, fu, fv, mass = True, ju, jv, 1.0
        k = _push(blob, counts, C_BLOB0 + c)
        blob[k, 0] = tk
        blob[k, 1] = fu
        blob[k, 2] = fv
        blob[k, 3] = mass
        blob[k, 4] = 1.0 if ok else 0.0
        blob[k, 5] = wu
        blob[k, 6] = wv
        blob[k, 7] = half
        found[c] = 1 if ok else 0
        uv[c, 0], uv[c, 1] = fu, fv
    if frames_on:
        frame_meta[fi, 1] = dropped_flags
    # queue the measurement for delivery after the latency
    m = s.n_pend
    if m < 8:
        s.pend_t[m] = tk
        s.pend_ok[m] = 0
        if perfect:
            s.pend_X[m] = p
            s.pend_ok[m] = 1
        elif found[0] == 1 and found[1] == 1:
            x0, y0 = cam.undistort_normalized(K[0], D[0], uv[0, 0], uv[0, 1])
            x1, y1 = cam.undistort_normalized(K[1], D[1], uv[1, 0], uv[1, 1])
            s.pend_X[m] = cam.triangulate(R[0], T[0], R[1], T[1], x0, y0, x1, y1)
            s.pend_ok[m] = 1
        s.n_pend = m + 1


@njit(cache=True)
def _deliver(s, ob, t: float, latency: float, phys, obsp, counts, obs_buf):
    """Apply measurements whose latency [s] has elapsed by time t [s]; log the posterior."""
    g = phys.gravity_mps2
    i = 0
    while i < s.n_pend:
        tk = s.pend_t[i]
        if tk + latency > t + 1e-12:
            break
        if s.pend_ok[i] == 1:
            X = s.pend_X[i].copy()
            if ob.tracking == 0:
                start_track(ob, tk, X, obsp.meas_sigma_m, 2.0)
            else:
                update_position(ob, tk, X, obsp.meas_sigma_m,
                                obsp.contact_accel_sigma_mps2 if ob.contact == 1 else obsp.accel_sigma_mps2, g, 0.15)
        else:
            ob.misses += 1
            if ob.misses >= obsp.lost_after_frames:
                ob.tracking = 0
                ob.valid = 0
        if ob.tracking == 1:
            k = _push(obs_buf, counts, C_OBS)
            if k >= 0:
                b = predict(ob, tk, g)
                obs_buf[k, 0] = tk
                obs_buf[k, 1:7] = b
                obs_buf[k, 7:13] = variances(ob, tk, obsp.accel_sigma_mps2)
                obs_buf[k, 13] = ob.valid
        i += 1
    # drop delivered entries
    if i > 0:
        for j in range(i, s.n_pend):
            s.pend_t[j - i] = s.pend_t[j]
            s.pend_X[j - i] = s.pend_X[j]
            s.pend_ok[j - i] = s.pend_ok[j]
        s.n_pend -= i


@njit(cache=True)
def _advance(st, obr, t_stop, phys, robot, dep, cams, mic, obsp, ep, pokes, ctl, bounds, modes, limits,
             max_age_ns, K, D, R, T, C, hot_idx, hot_val, rng, frames_on, perfect, poke_schedule,
             boxes, frame_buf, counts, truth_buf, obs_buf, mode_buf, blob0, blob1, joint_buf, timp_buf,
             mic_buf, poke_buf, paddle_buf, frame_meta, ctrl_buf):
    """Run servo ticks until t_stop [s], the end of the episode, or a full log buffer."""
    s = st[0]
    ob = obr[0]
    cs = ctl[0]
    g, r, alpha = phys.gravity_mps2, phys.ball_radius_m, phys.restitution
    dt = robot.servo_dt_s
    wn = 2.0 * math.pi * robot.servo_bandwidth_hz
    smin, smax, hw = robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m
    lim = np.array([robot.phi_max_rad, robot.theta_max_rad, robot.psi_max_rad])
    vmax = robot.joint_speed_max_radps
    n_boxes = boxes.shape[0]
    frame_dt = 1.0 / cams.rate_hz
    paddle_every = 1.0 / PADDLE_RATE_NO_FRAMES_HZ
    W = np.zeros((16, 3))      # scratch rows for the allocation-free kernels
    Q = np.zeros((12, 3))      # joint-space scratch
    est = np.zeros(6)
    rows = np.zeros((TICK_ROWS, 9))   # the tick's motion log (TR_* columns)
    ps, vs, qs, qds = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    hist = s.joint_hist
    qm, qdm = np.zeros(3), np.zeros(3)
    qr, qdr = Q[2], Q[3]
    q0, qd0, qa, qda, qi, qdi, q1, qd1 = Q[4], Q[5], Q[6], Q[7], Q[8], Q[9], Q[10], Q[11]
    caps = np.array([truth_buf.shape[0], obs_buf.shape[0], mode_buf.shape[0], blob0.shape[0],
                     blob1.shape[0], joint_buf.shape[0], timp_buf.shape[0], mic_buf.shape[0],
                     poke_buf.shape[0], paddle_buf.shape[0], frame_meta.shape[0], ctrl_buf.shape[0]])
    while s.t < t_stop - 1e-9 and s.outcome == 0:
        if not _room(counts, caps):
            break
        t = s.t
        # 1. sensing events due at the start of this tick
        _deliver(s, ob, t, cams.latency_s, phys, obsp, counts, obs_buf)
        k = 0
        while k < s.n_mic:
            if s.mic_deliver[k] <= t + 1e-12:
                if not perfect:
                    # the paddle as it was at the microphone's impact time (the joint history)
                    qm[:] = s.q
                    qdm[:] = s.qd
                    _joints_at(hist, s.tick, s.mic_t[k], dt, wn, qm, qdm)
                    impact_reset(ob, s.mic_t[k], qm, qdm, g, r, alpha, phys.rest_speed_mps, 0.03,
                                 smin, smax, hw, obsp.impact_vel_sigma_mps, obsp.accel_sigma_mps2)
                for j in range(k + 1, s.n_mic):
                    s.mic_t[j - 1] = s.mic_t[j]
                    s.mic_deliver[j - 1] = s.mic_deliver[j]
                s.n_mic -= 1
            else:
                k += 1
        if t >= s.next_false:
            ma = _push(mic_buf, counts, C_MIC)
            mic_buf[ma, 0] = t
            mic_buf[ma, 1] = 0.1 + 0.4 * rng.random()
            if s.n_mic < 16:
                s.mic_t[s.n_mic] = t
                s.mic_deliver[s.n_mic] = t + MIC_LATENCY_S
                s.n_mic += 1
            s.next_false = t + (rng.exponential(1.0 / mic.false_alarm_rate_hz)
                                if mic.false_alarm_rate_hz > 0 else math.inf)
        # 2. pokes (random and scheduled)
        poke = False
        dvx, dvy, dvz = 0.0, 0.0, 0.0
        if t >= s.next_poke:
            ang = rng.uniform(0.0, 2.0 * math.pi)
            el = math.radians(rng.uniform(pokes.elevation_min_deg, pokes.elevation_max_deg))
            dvx = pokes.speed_mps * math.cos(el) * math.cos(ang)
            dvy = pokes.speed_mps * math.cos(el) * math.sin(ang)
            dvz = pokes.speed_mps * math.sin(el)
            poke = True
            s.next_poke = t + rng.exponential(1.0 / pokes.rate_hz)
        if s.poke_i < poke_schedule.shape[0] and poke_schedule[s.poke_i, 0] <= t + 1e-9:
            pi = s.poke_i
            dvx, dvy, dvz = poke_schedule[pi, 1], poke_schedule[pi, 2], poke_schedule[pi, 3]
            poke = True
            s.poke_i += 1
        if poke:
            s.v[0] += dvx
            s.v[1] += dvy
            s.v[2] += dvz
            if s.contact == 1:
                nx, ny, nz = blade_normal_xyz(s.q[0], s.q[1], s.q[2])
                if dvx * nx + dvy * ny + dvz * nz > 0.0:
                    s.contact = 0
            pk = _push(poke_buf, counts, C_POKE)
            poke_buf[pk, 0] = t
            poke_buf[pk, 1] = dvx
            poke_buf[pk, 2] = dvy
            poke_buf[pk, 3] = dvz
        # 3. the control step (the live controller's, pipeline.controller.control_step) on the
        #    observer's prediction (the truth only with perfect sensing); its input is logged
        if perfect:
            est[:3] = s.p
            est[3:] = s.v
            valid = True
            est_t = t
        else:
            blade_constraint(ob, t, s.q, s.qd, g, r, alpha, 0.3, obsp.contact_exit_gap_m, smin, smax, hw,
                             phys.rolling_factor, W)
            predict_into(ob, t, g, est)
            valid = ob.valid == 1
            # the estimate's age is that of its newest measurement (the observer's t_meas,
            # capture time of the newest frame applied; microphone resets and outliers held
            # back do not renew it); never after t
            est_t = min(ob.t_meas, t)
        t_ns = round(t * 1e9)
        e_ns = round(est_t * 1e9)
        control_step(ctl, t_ns, e_ns, est, valid, dep, phys, robot, bounds, modes, limits, max_age_ns)
        ci = _push(ctrl_buf, counts, C_CTRL)
        ctrl_buf[ci, 0] = t_ns
        ctrl_buf[ci, 1] = e_ns
        ctrl_buf[ci, 2:8] = est
        ctrl_buf[ci, 8] = 1.0 if valid else 0.0
        mode = cs.mode
        for j in range(3):
            qr[j] = cs.qr[j]
            qdr[j] = cs.qdr[j]
        switched = mode != s.mode
        s.mode = mode
        if switched or s.tick % 17 == 0:
            mi = _push(mode_buf, counts, C_MODE)
            mode_buf[mi, 0] = t
            mode_buf[mi, 1] = mode
            mode_buf[mi, 2] = cs.feat[0]
            mode_buf[mi, 3] = cs.feat[1]
            mode_buf[mi, 4] = cs.feat[2]
            mode_buf[mi, 5] = 1.0 if switched else 0.0
        s.qr[:] = qr
        s.qdr[:] = qdr
        if not frames_on and (s.tick % int(round(paddle_every / dt)) == 0):
            pj = _push(paddle_buf, counts, C_PADDLE)
            if pj >= 0:
                paddle_buf[pj, 0] = t
                paddle_buf[pj, 1:4] = s.q
        # 4. physics over the tick: ball against the moving blade, servo; every piece of the
        # ball's motion goes into the tick's motion log for the samples taken inside the tick
        n_rows = 0
        rem = dt
        t0 = 0.0
        q0[:] = s.q
        qd0[:] = s.qd
        _remember_tick(hist, s.tick, t, q0, qd0, qr, qdr)
        qa[:] = s.q
        qda[:] = s.qd
        guard = 0
        F = W[8:11]
        wv, u = W[11], W[12]
        while rem > 1e-12 and guard < 4:
            guard += 1
            if t0 > 0.0:
                servo_into(q0, qd0, qr, qdr, wn, t0, qa, qda)
            n_rows = _tick_row(rows, n_rows, t0, s.p, s.v, s.contact, s.contact)
            if s.contact == 0:
                for j in range(3):
                    qi[j] = qr[j] + qdr[j] * t0  # the reference at the start of this sub-step
                gap, bound = gap_bound(s.p, s.v, qa, qda, rem, g, r, smax,
                                       servo_accel_bound(qa, qda, qi, qdr, wn))
                tob, kob = -1.0, -1
                if n_boxes > 0:  # the first touch of a workspace box within this flight piece
                    tob, kob = first_contact(s.p, s.v, rem, g, r, boxes)
                if gap > bound or gap < -0.05:
                    tau = -1.0
                else:
                    tau = find_impact(s.p, s.v, rem, g, qa, qda, qi, qdr, wn, r, smin, smax, hw)
                if tob >= 0.0 and (tau < 0.0 or tob <= tau):
                    flight_inplace(s.p, s.v, tob, g)
                    t0 += tob
                    rem -= tob
                    s.outcome = HIT_OBSTACLE
                    s.obstacle = kob
                    s.obstacle_t = t + t0
                    s.obstacle_p[:] = s.p
                    break
                if tau < 0.0:
                    flight_inplace(s.p, s.v, rem, g)
                    rem = 0.0
                    break
                flight_inplace(s.p, s.v, tau, g)
                servo_into(qa, qda, qi, qdr, wn, tau, qi, qdi)
                blade_frame_into(qi[0], qi[1], qi[2], F)
                n = F[2]
                angular_velocity_into(qi, qdi, wv)
                point_velocity_into(wv, s.p, r, n, u)
                vn = dot3(s.v, n) - dot3(u, n)
                ti = _push(timp_buf, counts, C_TIMP)
                timp_buf[ti, 0] = t + t0 + tau
                timp_buf[ti, 1:4] = s.p
                timp_buf[ti, 4] = vn
                if -vn < phys.rest_speed_mps:
                    for j in range(3):
                        s.v[j] -= vn * n[j]
                    s.contact = 1
                    timp_buf[ti, 5] = 1.0
                    timp_buf[ti, 6] = 0.0
                else:
                    for j in range(3):
                        s.v[j] -= (1.0 + alpha) * vn * n[j]
                    timp_buf[ti, 5] = 0.0
                    amp = min(1.0, -vn / 5.0)
                    timp_buf[ti, 6] = amp
                    if rng.random() >= mic.miss_prob:
                        tm = t + t0 + tau + mic.jitter_s * rng.standard_normal()
                        ma = _push(mic_buf, counts, C_MIC)
                        mic_buf[ma, 0] = tm
                        mic_buf[ma, 1] = amp * (1.0 + 0.1 * rng.standard_normal())
                        if s.n_mic < 16:
                            s.mic_t[s.n_mic] = tm
                            s.mic_deliver[s.n_mic] = t + t0 + tau + MIC_LATENCY_S
                            s.n_mic += 1
                t0 += tau
                rem -= tau
            else:
                for j in range(3):
                    qi[j] = qr[j] + qdr[j] * t0
                servo_into(qa, qda, qi, qdr, wn, rem, q1, qd1)
                sep = contact_step(s.p, s.v, qa, qda, q1, qd1, rem, g, r, phys.rolling_factor, W)
                if not sep:
                    blade_frame_into(q1[0], q1[1], q1[2], F)
                if sep or not on_blade(s.p, F[0], F[1], smin, smax, hw):
                    s.contact = 0
                    ti = _push(timp_buf, counts, C_TIMP)
                    # separation: flight from the sub-step start; off the blade edge: the ball
                    # rolled to the end of the sub-step and flies from there
                    timp_buf[ti, 0] = t + t0 if sep else t + t0 + rem
                    if sep:
                        rows[n_rows - 1, TR_MOTION] = 0
                        rows[n_rows - 1, TR_CONTACT] = 0
                    timp_buf[ti, 1:4] = s.p
                    timp_buf[ti, 4] = 0.0
                    timp_buf[ti, 5] = 2.0
                    timp_buf[ti, 6] = 0.0
                    if sep:
                        flight_inplace(s.p, s.v, rem, g)
                rem = 0.0
                break
        n_rows = _tick_row(rows, n_rows, dt - rem, s.p, s.v, 2 if s.outcome == HIT_OBSTACLE else 0, s.contact)
        # 5. frames captured inside this tick, on their exact grid, from the state at their time
        while s.frame_k * frame_dt < t + dt - 1e-12:
            tk = s.frame_k * frame_dt
            tau = max(tk - t, 0.0)
            servo_into(q0, qd0, qr, qdr, wn, tau, qs, qds)
            c_k = _ball_in_tick(rows, n_rows, tau, qs, g, r, ps, vs)
            _capture(s, ob, tk, ps, vs, c_k, qs, phys, robot, cams, obsp, K, D, R, T, C, hot_idx, hot_val, rng,
                     frames_on, perfect, boxes, frame_buf, counts, truth_buf, blob0, blob1, paddle_buf, frame_meta)
            s.frame_k += 1
        servo_into(q0, qd0, qr, qdr, wn, dt, s.q, s.qd)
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
        if s.tick % JOINT_EVERY == 0:
            ji = _push(joint_buf, counts, C_JOINT)
            joint_buf[ji, 0] = s.t
            joint_buf[ji, 1:4] = qr
            joint_buf[ji, 4:7] = s.q
            joint_buf[ji, 7:10] = qdr
            joint_buf[ji, 10:13] = s.qd
        if n_boxes > 0:
            if s.outcome == NONE:
                _check_obstacles(s, boxes, r, smin, smax, hw, W)
            if s.outcome != NONE:  # the episode ends with this tick, as for every outcome
                s.t_end = s.t
        _check_outcome(s, phys, robot, dep, ep, W)
    return 0


@njit(cache=True)
def _check_obstacles(s, boxes, r: float, smin: float, smax: float, hw: float, W) -> None:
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
    k = paddle_hits(a, lat, smin, smax, hw, boxes, W)
    if k >= 0:
        s.outcome = PADDLE_COLLISION
        s.obstacle = k
        s.obstacle_t = s.t
        s.obstacle_p[:] = s.p


@njit(cache=True)
def _check_outcome(s, phys, robot, dep, ep, W):
    """Success, dropped, out of reach or timeout (SCIENCE.md "Episodes and outcomes");
    nothing when the tick already ended the episode (an obstacle)."""
    if s.outcome != NONE:
        return
    t = s.t
    r = phys.ball_radius_m
    x, y, z = s.p[0], s.p[1], s.p[2]
    rho = math.hypot(x, y)
    if s.contact == 1:
        err = math.hypot(x - dep.goal_x_m, y - dep.goal_y_m)
        F = W[13:16]
        blade_frame_into(s.q[0], s.q[1], s.q[2], F)
        w, u = W[11], W[12]
        angular_velocity_into(s.q, s.qd, w)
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
            rho < robot.blade_s_min_m - r or rho > robot.blade_s_max_m + r
            or abs(math.atan2(y, x)) > robot.phi_max_rad):
        s.outcome = OUT_OF_REACH
    elif t >= ep.timeout_s - 1e-9:
        s.outcome = TIMEOUT
    if s.outcome != NONE:
        s.t_end = t
