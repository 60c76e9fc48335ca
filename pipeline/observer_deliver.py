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
control step ``estimate_now`` keeps the estimate out of the blade as it is now (``constrain``),
predicts it to now and gives its age (the capture time of its newest measurement, never after
now).

One tick of a live loop, in this order: the due measurements (``deliver_measurement``), the
due microphone events (``hear_impact``), ``estimate_now`` with the joints measured now, the
control step on that estimate (pipeline.controller.control_step), then ``remember_tick`` with
the tick's start joints and the reference the control step returned. The simulator's loop
(pipeline.simloop) runs these kernels in that order inside its compiled tick; ``LiveObserver``
below owns the ring and the order for a loop written in Python (a rig's, a replay's:
benchmarks/observer_release.py), and tests/test_observer_deliver.py checks that it gives the
loop's control inputs tick for tick.

The ring holds ``JOINT_HISTORY`` ticks, so the simulated rig's camera latency is refused
beyond ``latency_limit_s`` (``check_ring``: (JOINT_HISTORY - 2) servo periods, 126 ms at
1 kHz), and the microphone's jitter beyond a fifth of the rest; a LiveObserver sizes its own
ring from the oldest capture it is told to take and refuses an older one.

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
from typing import Iterable, NamedTuple

import numpy as np
from numba import njit

from .observer import blade_constraint_trig, impact_reset, start_track, update_position
from .observer_release import contact_release
from .observer_state import predict, predict_into, variances
from .errors import ConfigError, StateError
from .params import Cameras, Microphone, Observer, Physics, Robot
from .physics import servo_state
from .robot import TRIG_COS, TRIG_SIN, angular_velocity, blade_axes, cross, dot3, new_trig, trig_row

# servo ticks of joint motion kept by the simulated rig's loop (simloop.STATE_DTYPE): 126 ms at
# 1 kHz of capture age (latency_limit_s), > a 30 Hz camera with three frames of latency. It was
# 32 (a capture older than ~31 ms was silently given the oldest tick's blade: a review, F1.3)
JOINT_HISTORY = 128
RING_SPARE_TICKS = 2  # a delivery comes up to a tick after its latency, plus a tick for rounding
MIC_JITTER_SDS = 5.0  # a microphone event's time is kept inside the ring up to this many jitter sds early
JOINT_COLS = 13     # t, q (3,), qd (3,), qr (3,), qdr (3,)
# the oldest capture a LiveObserver's ring may be sized for [s]: above any configuration's (camera
# latency <= 1 s, microphone 2 ms + 5 x 0.1 s); at the fastest servo (10 us) a ring of 200 002 rows, 21 MB
LIVE_MAX_AGE_S = 2.0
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
    for j in range(3):
        row[1 + j] = q0[j]
        row[4 + j] = qd0[j]
        row[7 + j] = qr[j]
        row[10 + j] = qdr[j]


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
                    VALID_VEL_SIGMA_MPS, gate, obsp.poke_contact_gate)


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


@njit(cache=True, inline="always")
def constrain(ob, t: float, q, qd, phys, robot, obsp, W, trig) -> None:
    """The blade constraint at time t [s] with the paddle at the joints (q, qd) measured now
    (pipeline.observer.blade_constraint; W: (>= 7, 3) scratch; trig: a trig cache,
    pipeline.robot.new_trig, whose row for q gives the joints' cosines and sines)."""
    tr = trig_row(trig, q)
    blade_constraint_trig(ob, t, q, qd, tr[TRIG_COS], tr[TRIG_SIN], tr[TRIG_COS + 1], tr[TRIG_SIN + 1],
                          tr[TRIG_COS + 2], tr[TRIG_SIN + 2], phys.gravity_mps2, phys.ball_radius_m,
                          phys.restitution, CONTACT_SPEED_MPS, obsp.contact_exit_gap_m, robot.blade_s_min_m,
                          robot.blade_s_max_m, robot.blade_half_width_m, phys.rolling_factor, W,
                          obsp.contact_blade_accel)


@njit(cache=True, inline="always")
def estimate_now(ob, t: float, q, qd, phys, robot, obsp, W, trig, est) -> tuple:
    """The estimate the control step is given at time t [s], the paddle at the joints (q, qd)
    measured now: the blade constraint (``constrain``; W: scratch, trig: a trig cache), then
    the prediction to t into est (6,). Returns (valid, estimate time [s]): the observer's
    validity flag, and the estimate's age as the capture time of its newest measurement (the
    observer's t_meas, the newest frame applied; microphone resets and outliers held back do
    not renew it), never after t."""
    constrain(ob, t, q, qd, phys, robot, obsp, W, trig)
    predict_into(ob, t, phys.gravity_mps2, est)
    return ob.valid == 1, min(ob.t_meas, t)


# ---------------------------------------------------------------------------- the ring's reach

def latency_limit_s(servo_dt_s: float, ticks: int = JOINT_HISTORY) -> float:
    """The oldest capture age [s] at delivery whose blade a ring of ``ticks`` servo ticks of
    servo_dt_s [s] gives exactly: (ticks - RING_SPARE_TICKS) servo periods."""
    return (ticks - RING_SPARE_TICKS) * servo_dt_s


def ring_ticks(max_age_s: float, servo_dt_s: float) -> int:
    """Servo ticks a ring must keep to give the blade of a capture up to max_age_s [s] old."""
    return int(math.ceil(max_age_s / servo_dt_s - 1e-9)) + RING_SPARE_TICKS


def mic_age_s(jitter_s: float) -> float:
    """The oldest a microphone event's time is when it is delivered [s]: its latency plus
    MIC_JITTER_SDS jitter sds early (pipeline.simtick: delivered MIC_LATENCY_S after the true
    impact, its time jittered by jitter_s sd)."""
    from .simtick import MIC_LATENCY_S

    return MIC_LATENCY_S + MIC_JITTER_SDS * jitter_s


def mic_max_lead_s(jitter_s: float) -> float:
    """How far after the tick delivering it a microphone event's time may be [s]: its time is
    the impact's plus noise of jitter_s sd, so an event delivered soon after the impact can
    carry a time after its delivery (in the simulator, which delivers MIC_LATENCY_S after the
    impact, 2.3 % of them at the default 1 ms); kept up to MIC_JITTER_SDS jitter sds late. The
    simulator's latency is not subtracted: a rig's microphone may deliver sooner (review13d 2)."""
    return MIC_JITTER_SDS * jitter_s


def check_ring(cameras: Cameras, microphone: Microphone, robot: Robot, ticks: int = JOINT_HISTORY) -> None:
    """ConfigError naming the key when the camera latency or the microphone's jitter reach
    beyond what a joint ring of ``ticks`` servo ticks holds (latency_limit_s): the release
    test, the quiet rule and the microphone reset would be given the blade at the wrong time."""
    dt = robot.servo_dt_s
    limit = latency_limit_s(dt, ticks)
    where = (f"the observer's joint ring keeps {ticks} servo ticks of the paddle's motion "
             f"(pipeline.observer_deliver.JOINT_HISTORY) at robot.servo_dt_s = {dt!r} s")
    if not cameras.latency_s <= limit:
        raise ConfigError(f"config key 'cameras.latency_s': value {cameras.latency_s!r} out of range, allowed "
                          f"[0, {limit:.6g}] s: {where}, so an older capture would meet the blade at the wrong time")
    if not mic_age_s(0.0) <= limit:  # the microphone's fixed latency alone is older than the ring
        dt_min = mic_age_s(0.0) / (ticks - RING_SPARE_TICKS)
        raise ConfigError(f"config key 'robot.servo_dt_s': value {dt!r} out of range, allowed [{dt_min:.6g}, ...] s: "
                          f"{where}, which holds {limit:.6g} s, and every microphone event is delivered "
                          f"{mic_age_s(0.0):g} s after its impact, so each impact reset would meet the blade at the "
                          f"wrong time")
    jmax = (limit - mic_age_s(0.0)) / MIC_JITTER_SDS
    if not microphone.jitter_s <= jmax:
        raise ConfigError(f"config key 'microphone.jitter_s': value {microphone.jitter_s!r} out of range, allowed "
                          f"[0, {jmax:.6g}] s: {where}, which holds an event {MIC_JITTER_SDS:g} jitter sds early "
                          f"only up to that")


# ---------------------------------------------------------------------------- a live loop's observer

class Posterior(NamedTuple):
    """The observer's posterior after a delivered measurement, as the simulator's loop logs
    it (the recording's observer channel): capture time [s], state (6,) at it [m, m/s], the
    diagonal of its covariance there (6,) [m^2, m^2/s^2], the validity flag."""

    t_s: float
    state: np.ndarray
    var_diag: np.ndarray
    valid: bool


class Estimate(NamedTuple):
    """What the control step is given (LiveObserver.tick): the ball state (6,) at the tick's
    time [m, m/s], the observer's validity flag, and the estimate's time [s] (its newest
    measurement's capture time, never after the tick); posteriors: one per measurement of
    the tick after which a track exists (Posterior, in delivery order)."""

    state: np.ndarray
    valid: bool
    t_s: float
    posteriors: tuple = ()


def _floats(group, cls, what: str):
    if not isinstance(group, cls):
        raise TypeError(f"{what}: expected a pipeline.params.{cls.__name__}, got {type(group).__name__}")
    return cls(*(float(v) for v in group))


def _number(v, what: str) -> float:
    """v as a finite float, else a StateError naming ``what``."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise StateError(f"{what}: expected a finite number, got {v!r} ({type(v).__name__})")
    x = float(v)
    if not math.isfinite(x):
        raise StateError(f"{what}: expected a finite number, got {x!r}")
    return x


def _vector3(v, what: str) -> np.ndarray:
    """v as a contiguous float64 (3,) of finite numbers, else a StateError naming ``what``."""
    try:
        a = np.array(v, dtype=np.float64)   # a copy: the caller's array may change afterwards
    except (TypeError, ValueError) as exc:
        raise StateError(f"{what}: expected 3 finite numbers, got {v!r} ({exc})") from None
    if a.shape != (3,):
        raise StateError(f"{what}: expected 3 finite numbers, shape (3,), got shape {a.shape}: {v!r}")
    if not np.all(np.isfinite(a)):
        raise StateError(f"{what}: expected 3 finite numbers, got {a.tolist()!r}")
    return a


class LiveObserver:
    """The observer of a servo loop written in Python (a rig's, a replay's): it owns the
    observer record, the joint ring and the per-tick order of the simulator's loop.

    observer, physics, robot: pipeline.params records (the rig's observer settings, ball and
    blade); max_age_s [s]: the oldest a capture or microphone event may be when it is handed
    in (the ring is sized from it and the servo period; at most LIVE_MAX_AGE_S); mic_lead_s
    [s]: how far after the tick a microphone event's time may be (its time is noisy:
    ``mic_max_lead_s``); defaults: the default camera latency and microphone,
    ``LiveObserver.of(cfg)`` takes a configuration's. Ticks come every
    robot.servo_dt_s on the observer's clock, the first at 0 s, none skipped: tick n is at
    n * servo_dt_s, and capture and event times are on the same clock.

    Per tick, ``tick`` then ``remember`` (or ``step`` with a controller, both in one):
    ``tick(t, q, qd, measurements, mic)`` delivers the measurements that arrived since the
    last tick (capture time [s], position (3,) [m] or None for a frame without a stereo
    detection), in the order given, then the microphone events (their times [s]), then gives
    the estimate for the control step with the joints (q, qd) measured at the tick's start;
    ``remember(qr, qdr)`` ends the tick with the reference the control step returned.
    Measurements come in capture order, each once. A tick off the grid, joints that are not
    3 finite numbers, a position that is not, a non-finite time, a capture after the tick's
    time, an event more than mic_lead_s after it, a capture or event older than the ring,
    or a capture not after the previous one is a
    StateError naming it, and changes nothing: call ``tick`` again for the same t without
    the faulty item."""

    def __init__(self, observer: Observer = Observer(), physics: Physics = Physics(), robot: Robot = Robot(),
                 max_age_s: float | None = None, mic_lead_s: float | None = None) -> None:
        self.obsp = _floats(observer, Observer, "observer")
        self.phys = _floats(physics, Physics, "physics")
        self.robot = _floats(robot, Robot, "robot")
        if max_age_s is None:
            max_age_s = max(Cameras().latency_s + self.robot.servo_dt_s, mic_age_s(Microphone().jitter_s))
        if isinstance(max_age_s, bool) or not isinstance(max_age_s, (int, float)) \
                or not (math.isfinite(max_age_s) and 0 <= max_age_s <= LIVE_MAX_AGE_S):
            raise ValueError(f"max_age_s: expected a number in [0, {LIVE_MAX_AGE_S}] s (LIVE_MAX_AGE_S), got "
                             f"{max_age_s!r}")
        if mic_lead_s is None:
            mic_lead_s = mic_max_lead_s(Microphone().jitter_s)
        if isinstance(mic_lead_s, bool) or not isinstance(mic_lead_s, (int, float)) \
                or not (math.isfinite(mic_lead_s) and 0 <= mic_lead_s <= LIVE_MAX_AGE_S):
            raise ValueError(f"mic_lead_s: expected a number in [0, {LIVE_MAX_AGE_S}] s, got {mic_lead_s!r}")
        self.mic_lead_s = float(mic_lead_s)
        self.dt = self.robot.servo_dt_s
        self.wn = 2.0 * math.pi * self.robot.servo_bandwidth_hz
        self.hist = np.zeros((max(ring_ticks(float(max_age_s), self.dt), JOINT_HISTORY), JOINT_COLS))
        self.max_age_s = latency_limit_s(self.dt, self.hist.shape[0])
        from .observer_state import new_observer

        self._rec = new_observer().view(np.recarray)
        self.ob = self._rec[0]          # the observer record (pipeline.observer_state.OBSERVER_DTYPE)
        self.ticks = 0                  # ticks remembered
        self._W = np.zeros((16, 3))
        self._trig = new_trig()         # the cosines and sines of the joints (pipeline.robot.trig_row)
        self._qk, self._qdk = np.zeros(3), np.zeros(3)
        self._X = np.zeros(3)
        self._q, self._qd = np.zeros(3), np.zeros(3)
        self._t = math.nan              # the open tick's time (nan: none open)
        self._last_capture = -math.inf  # the newest capture time handed in [s]
        self.estimate: Estimate | None = None  # the last tick's Estimate

    @classmethod
    def of(cls, cfg) -> "LiveObserver":
        """The observer of a configuration (pipeline.params.SimConfig): its observer, physics
        and robot, the ring sized for its camera latency and microphone jitter, the microphone
        event's lead after its tick from that jitter."""
        age = max(cfg.cameras.latency_s + cfg.robot.servo_dt_s, mic_age_s(cfg.microphone.jitter_s))
        return cls(cfg.observer, cfg.physics, cfg.robot, age, mic_max_lead_s(cfg.microphone.jitter_s))

    def tick(self, t: float, q, qd, measurements: Iterable = (), mic: Iterable = ()) -> Estimate:
        """Open tick n = self.ticks at t = n * servo_dt_s [s] (class docstring): deliver, then
        the estimate for the control step. Everything handed in is checked first (``_checked``)
        and a StateError changes nothing."""
        if not math.isnan(self._t):
            raise StateError(f"LiveObserver.tick at {t!r} s: the tick at {self._t!r} s was not ended (remember)")
        n = self.ticks
        t_in = _number(t, f"LiveObserver.tick {n}: the tick time t")
        if not abs(t_in - n * self.dt) <= 1e-9:
            raise StateError(f"LiveObserver.tick: tick {n} is at {n * self.dt!r} s (every robot.servo_dt_s = "
                             f"{self.dt!r} s from 0), got t = {t!r} s")
        t = n * self.dt
        meas, events, q, qd = self._checked(t, q, qd, measurements, mic)
        self._q[:] = q
        self._qd[:] = qd
        if meas:
            self._last_capture = meas[-1][0]
        ob, hist, dt, wn, q, qd = self.ob, self.hist, self.dt, self.wn, self._q, self._qd
        g, r = self.phys.gravity_mps2, self.phys.ball_radius_m
        post = []
        for tk, X in meas:
            deliver_measurement(ob, tk, self._X if X is None else X, X is not None, hist, n, dt, wn, q, qd, r, g,
                                self.obsp, self._qk, self._qdk)
            if ob.tracking == 1:
                post.append(Posterior(tk, predict(ob, tk, g), variances(ob, tk, self.obsp.accel_sigma_mps2),
                                      bool(ob.valid > 0)))
        for tm in events:
            hear_impact(ob, tm, hist, n, dt, wn, q, qd, self.phys, self.robot, self.obsp, self._qk, self._qdk)
        est = np.zeros(6)
        valid, est_t = estimate_now(ob, t, q, qd, self.phys, self.robot, self.obsp, self._W, self._trig, est)
        self._t = t
        self.estimate = Estimate(est, bool(valid), float(est_t), tuple(post))
        return self.estimate

    def _checked(self, t: float, q, qd, measurements: Iterable, mic: Iterable):
        """What ``tick`` at t [s] is handed, checked before anything changes (a rig's clock or
        driver fault, which the simulator never makes, would otherwise be taken silently: a
        review, 12c 3): (measurements [(capture time, position (3,) or None)], microphone
        event times, q, qd), or a StateError naming the item, what was expected and what
        came. Joints: 3 finite numbers each. A measurement: a (capture time, position or
        None) pair; its capture time finite, not after the tick, not older than the ring,
        after the previous capture handed in (capture order); its position 3 finite numbers
        [m]. A microphone event: a finite time, at most mic_lead_s after the tick (its time is
        noisy, the simulated loop's are up to MIC_JITTER_SDS sds late), not older than the ring."""
        where = f"LiveObserver.tick at {t!r} s"
        q = _vector3(q, f"{where}: the joints q [rad]")
        qd = _vector3(qd, f"{where}: the joint rates qd [rad/s]")
        oldest = t - self.max_age_s - 1e-12
        ring = f"the joint ring keeps {self.hist.shape[0]} ticks: {self.max_age_s!r} s; LiveObserver max_age_s"
        meas = []
        last = self._last_capture
        for i, item in enumerate(list(measurements)):
            what = f"{where}: measurements[{i}]"
            try:
                tk, X = item
            except (TypeError, ValueError):
                raise StateError(f"{what}: expected a (capture time [s], position (3,) [m] or None) pair, "
                                 f"got {item!r}") from None
            tk = _number(tk, f"{what}: the capture time")
            if tk > t + 1e-9:
                raise StateError(f"{what}: the capture time {tk!r} s is {tk - t:.6g} s after the tick: expected a "
                                 f"capture at or before the tick's time (the camera's and the loop's clocks disagree)")
            if tk < oldest:
                raise StateError(f"{what}: the capture time {tk!r} s is older than the joint ring ({ring})")
            if not tk > last:
                raise StateError(f"{what}: the capture time {tk!r} s is not after the previous capture handed in "
                                 f"({last!r} s): expected the measurements in capture order, each once")
            last = tk
            meas.append((tk, None if X is None else _vector3(X, f"{what}: the position [m] (None: no stereo "
                                                                 f"detection in that frame)")))
        events = []
        for i, tm in enumerate(list(mic)):
            what = f"{where}: mic[{i}]"
            tm = _number(tm, f"{what}: the microphone event's time")
            if tm > t + self.mic_lead_s + 1e-9:
                raise StateError(f"{what}: the microphone event's time {tm!r} s is {tm - t:.6g} s after the tick: "
                                 f"expected at most {self.mic_lead_s:.6g} s after it (LiveObserver mic_lead_s: its "
                                 f"jitter; else the microphone's and the loop's clocks disagree)")
            if tm < oldest:
                raise StateError(f"{what}: the microphone event's time {tm!r} s is older than the joint ring ({ring})")
            events.append(tm)
        return meas, events, q, qd

    def remember(self, qr, qdr) -> None:
        """End the open tick: its start joints (those given to tick) and the reference qr (3,)
        [rad], qdr (3,) [rad/s] the control step returned for it go into the ring."""
        if math.isnan(self._t):
            raise StateError("LiveObserver.remember: no tick open (tick first)")
        remember_tick(self.hist, self.ticks, self._t, self._q, self._qd, np.ascontiguousarray(qr, dtype=np.float64),
                      np.ascontiguousarray(qdr, dtype=np.float64))
        self.ticks += 1
        self._t = math.nan

    def step(self, controller, t: float, q, qd, measurements: Iterable = (), mic: Iterable = ()):
        """One whole tick with a pipeline.controller.Controller: ``tick``, the controller's
        step on the estimate (times in integer ns, as the loop), ``remember`` with its
        reference; returns the controller's ControlOutput. When the controller raises (a
        StateError: its state is then unchanged) the tick stays open: end it with
        ``remember`` and the reference the servo went on following."""
        e = self.tick(t, q, qd, measurements, mic)
        out = controller.step_ns(round(self._t * 1e9), round(e.t_s * 1e9), e.state, e.valid)
        self.remember(out.q_ref_rad, out.qd_ref_radps)
        return out
