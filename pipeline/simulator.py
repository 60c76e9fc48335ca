"""The simulated rig: one episode = one throw, run by a compiled 1 kHz servo loop.

Physics (``physics``), the task (throw distribution, outcomes) and the loop are kept
apart in the dm_control manner: ``EpisodeRunner`` holds the state and the log buffers,
the compiled loop (``simloop.advance``; inside a tick ``simtick``) runs ticks until a stop
time, the episode ends or a log buffer is full, and ``EpisodeRunner.segments()`` yields
``Segment`` objects (typed sample streams, ``segments``; times in seconds since the
episode start) for the recorder to stream to disk, so memory stays bounded whatever the
episode length.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterator

import numpy as np

from . import camera as cam
from . import imaging
from .controller import ControlLaw, control_law
from .features import HOLD
from .observer import OBSERVER_DTYPE
from .observer_deliver import check_ring
from .outcomes import NONE, OUTCOMES
from .params import SimConfig, Thresholds
from .segments import IMPACT_BOUNCE, Segment, new_logs, take_segment  # noqa: F401 (Segment: the runner's output type)
from .simloop import JOINT_EVERY, STATE_DTYPE, Law, Params, Rig, advance, new_scratch

HOT_PIXEL_STREAM = 2**32 - 1  # generator stream of a batch's fixed hot-pixel pattern


SEGMENT_S = 1.0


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
    return control_law(th, cfg.deployment, cfg.physics, cfg.robot, probe=cfg.probe_behaviour,
                       boxes=cfg.workspace.array())


def hot_pixels(cfg: SimConfig, seed: int):
    """The fixed hot-pixel pattern (idx, values) of both cameras for a batch seed."""
    rng = np.random.default_rng([seed, HOT_PIXEL_STREAM])
    c = cfg.cameras
    return [imaging.make_hot_pixels(rng, int(c.width_px), int(c.height_px), c.hot_pixel_fraction) for _ in range(2)]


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


def draw_throw(cfg: SimConfig, rng: np.random.Generator, centre_m: tuple[float, float] | None = None,
               radius_m: float | None = None) -> np.ndarray:
    """Initial ball state (6,) [m, m/s] from the throw distribution: uniform in a disc of
    the config's radius (or ``radius_m``) about the goal (or ``centre_m``, x, y [m])."""
    th, dep = cfg.throw, cfg.deployment
    cx, cy = (dep.goal_x_m, dep.goal_y_m) if centre_m is None else centre_m
    ang = rng.uniform(0.0, 2 * math.pi)
    rad = (th.radius_m if radius_m is None else radius_m) * math.sqrt(rng.uniform())
    h = rng.uniform(th.height_min_m, th.height_max_m)
    vang = rng.uniform(0.0, 2 * math.pi)
    vh = rng.uniform(0.0, th.hspeed_max_mps)
    vz = rng.uniform(th.vz_min_mps, th.vz_max_mps)
    return np.array([cx + rad * math.cos(ang), cy + rad * math.sin(ang), h,
                     vh * math.cos(vang), vh * math.sin(vang), vz])


class EpisodeRunner:
    """Runs one episode and yields its segments.

    ``control``: the thresholds (pipeline.params.Thresholds, as load_thresholds returns
    them; the law is then ``sim_control_law``) or a ready ControlLaw (e.g. one behaviour
    everywhere: ``control_law(..., probe="juggle")``). ``initial`` overrides the thrown state (scenario tests);
    ``perfect_sensing`` feeds the controller the true state (physics tests);
    ``poke_schedule`` adds scheduled pokes (times [s], velocity changes [m/s]) to the
    random ones; ``joint_every`` logs the joints every that many servo ticks (default
    JOINT_EVERY, 200 Hz; 1 logs every tick, so that a replay can rebuild the loop's joint ring
    exactly: benchmarks/observer_release.py)."""

    def __init__(self, cfg: SimConfig, calib: "cam.StereoCalibration", control: "Thresholds | ControlLaw",
                 rng: np.random.Generator, episode: int = 0,
                 initial: np.ndarray | None = None, perfect_sensing: bool = False,
                 poke_schedule: np.ndarray | None = None, hot_pixels=None, joint_every: int = JOINT_EVERY):
        check_ring(cfg.cameras, cfg.microphone, cfg.robot)  # a recorded config read back is not checked for it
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
        s.behaviour = -1
        s.hold_start = -1.0
        s.time_to_rest = math.nan
        s.next_poke = self._exp(cfg.pokes.rate_hz)
        s.next_false = self._exp(cfg.microphone.false_alarm_rate_hz)
        s.win[:, :] = -1.0
        s.obstacle = -1
        self.boxes = np.ascontiguousarray(cfg.workspace.array(), dtype=np.float64)
        self.cup = np.ascontiguousarray(cfg.workspace.cup_array(), dtype=np.float64)
        c = cfg.cameras
        self.frames_on = bool(cfg.frames)
        H, W = int(c.height_px), int(c.width_px)
        if hot_pixels is None:
            hot_pixels = [imaging.make_hot_pixels(rng, W, H, c.hot_pixel_fraction) for _ in range(2)]
        self.hot = hot_pixels
        n_hot = max(len(hot_pixels[0][0]), len(hot_pixels[1][0]), 1)
        self.hot_idx = np.full((2, n_hot), -1, dtype=np.int64)
        self.hot_val = np.zeros((2, n_hot), dtype=np.uint8)
        for i in range(2):
            k = len(hot_pixels[i][0])
            self.hot_idx[i, :k] = hot_pixels[i][0]
            self.hot_val[i, :k] = hot_pixels[i][1]
        self.logs = new_logs((H, W) if self.frames_on else None)
        self.n_impacts = 0
        self.n_switches = 0
        cal = tuple(np.array(a, dtype=np.float64, order="C", copy=True)
                    for a in (calib.K, calib.D, calib.R, calib.t, calib.centers))
        if int(joint_every) < 1:
            raise ValueError(f"EpisodeRunner: joint_every must be a whole number >= 1, got {joint_every}")
        self.rig = Rig(*cal, self.hot_idx, self.hot_val, self.boxes, self.cup, self.poke_schedule, self.frames_on,
                       bool(self.perfect), int(joint_every))
        law = self.law
        self.params = Params(law.physics, law.robot, law.deployment, cfg.cameras, cfg.microphone, cfg.observer,
                             cfg.episode, cfg.pokes)
        self.law_args = Law(*law.kernel_args())
        self.scratch = new_scratch()

    def hand_to(self, law: ControlLaw, timeout_s: float) -> None:
        """From the next segment on, the controller runs ``law`` (its table, limits and
        obstacles) in place of the episode's, with its state, the observer and the ball as
        they are; the episode now ends ``timeout_s`` [s] from the present at the latest
        (pipeline.domainfit's handover probes: a behaviour run alone from where the composite
        handed it the ball)."""
        self.law = law
        self.law_args = Law(*law.kernel_args())
        ep = self.params.ep._replace(timeout_s=min(self.params.ep.timeout_s, float(self.st["t"][0]) + timeout_s))
        self.params = self.params._replace(ep=ep)

    def _exp(self, rate: float) -> float:
        return self.rng.exponential(1.0 / rate) if rate > 0 else math.inf

    @property
    def done(self) -> bool:
        return int(self.st["outcome"][0]) != NONE

    def segments(self, segment_s: float = SEGMENT_S) -> Iterator[Segment]:
        """Run the episode to its end, yielding the samples of each stretch of segment_s [s]."""
        while not self.done:
            t_stop = (math.floor(self.st["t"][0] / segment_s + 1e-9) + 1) * segment_s
            self.logs.buffers["counts"][0] = 0
            advance(self.st, self.ob, self.ctl, self.scratch, t_stop, self.params, self.law_args, self.rig,
                    self.logs.buffers, self.logs.frames, self.rng)
            seg = take_segment(self.logs, self.frames_on)
            self.n_impacts += int(np.sum(seg.truth_impacts["kind"] == IMPACT_BOUNCE))
            self.n_switches += int(np.sum(seg.modes["switched"]))
            yield seg

    def result(self) -> EpisodeResult:
        s = self.st.view(np.recarray)[0]
        k = int(s.obstacle)
        return EpisodeResult(self.episode, OUTCOMES[int(s.outcome)], float(s.t_end),
                             float(s.time_to_rest), self.initial.copy(), self.n_impacts, self.n_switches,
                             self.cfg.workspace.boxes[k].name if k >= 0 else "",
                             float(s.obstacle_t) if k >= 0 else math.nan,
                             tuple(float(x) for x in s.obstacle_p) if k >= 0 else ())
