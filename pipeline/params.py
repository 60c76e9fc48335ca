"""Every parameter of the simulated rig, grouped, with units in the field names.

Each group is an immutable ``typing.NamedTuple`` of floats so that the compiled
simulator core (numba) can take it as an argument unchanged. ``SimConfig`` bundles the
groups; ``config_from_toml`` / ``config_from_dict`` override defaults from a TOML file and
refuse unknown keys, wrong types and out-of-range values with a message that names the
key, the value and what is allowed. Values marked (est.) in SCIENCE.md are defaults
here, never constants in code.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import Any, NamedTuple

from .errors import ConfigError
from .workspace import Workspace, workspace_from_dict


class Physics(NamedTuple):
    gravity_mps2: float = 9.81
    restitution: float = 0.7
    ball_radius_m: float = 0.02
    rest_speed_mps: float = 0.05  # relative normal speed below which an impact becomes contact
    rolling_factor: float = 5.0 / 7.0  # solid ball
    floor_z_m: float = -0.8


class Robot(NamedTuple):
    blade_s_min_m: float = 0.35
    blade_s_max_m: float = 1.0
    blade_half_width_m: float = 0.1
    phi_max_rad: float = math.pi / 2
    theta_max_rad: float = math.pi / 4
    psi_max_rad: float = math.pi / 6
    joint_speed_max_radps: float = 10.0
    servo_bandwidth_hz: float = 25.0
    servo_dt_s: float = 0.001
    follow_through_tau_s: float = 0.03  # decay of the jump-absorbing offset of the reference
    follow_through_rate_max_radps: float = 3.0  # fastest fade of that offset


class Deployment(NamedTuple):
    """Set points and gains of the three mirror laws (a "deployment")."""

    goal_x_m: float = 0.6
    goal_y_m: float = 0.0
    goal_z_m: float = 0.0
    juggle_apex_m: float = 0.8
    juggle_kappa1_kgpj: float = 0.05
    juggle_kp_radpm: float = 0.08
    juggle_kd_radspm: float = 0.06
    catch_apex_m: float = 0.10
    catch_kappa1_kgpj: float = 0.3
    catch_kp_radpm: float = 0.30  # 30 % of the one-bounce gain g/(4 v^2) at the 0.1 m apex
    catch_kd_radspm: float = 0.20  # 60 % of 1/(2 v) at the 0.1 m apex
    palm_kp_radpm: float = 0.35
    palm_kd_radspm: float = 0.25
    palm_follow_through_tau_s: float = 0.15  # palm is a slow regulator: smooth its reference more
    kappa_min: float = -0.33
    kappa_max: float = 1.0
    # oldest estimate the controller acts on (age = now - newest measurement in it); older is a
    # safe hold. Six frames at 60 Hz: the observer's own track-loss horizon (lost_after_frames)
    max_estimate_age_s: float = 0.1


class Thresholds(NamedTuple):
    """Domain thresholds K1-K4 (SCIENCE.md), hand-tuned defaults."""

    k1_jpkg: float = 1.5
    k2_m: float = 0.06
    k3_mps: float = 0.25
    k4_jpkg: float = 9.0


class Cameras(NamedTuple):
    """Two pinhole cameras above and outside the workspace, looking down at it."""

    width_px: float = 320.0
    height_px: float = 240.0
    rate_hz: float = 60.0
    focal_px: float = 180.0  # wide enough that the whole flight region is seen by both cameras
    baseline_m: float = 1.5
    distance_m: float = 2.0  # from the workspace centre, along the line of sight
    pitch_deg: float = 35.0  # looking down
    k1_distortion: float = -0.05  # radial distortion (plumb_bob k1)
    black_level_dn: float = 4.0
    read_noise_dn: float = 0.6
    ball_peak_dn: float = 230.0
    hot_pixel_fraction: float = 0.0005
    centroid_jitter_px: float = 0.5  # unmodelled effects (blur, shutter) on the centroid
    drop_prob: float = 0.01
    latency_s: float = 1.0 / 60.0


class Microphone(NamedTuple):
    jitter_s: float = 0.001
    miss_prob: float = 0.02
    false_alarm_rate_hz: float = 0.1


class Observer(NamedTuple):
    window_half_px: float = 12.0
    threshold_dn: float = 40.0
    meas_sigma_m: float = 0.012  # triangulated position noise (0.5 px at f = 180 px)
    accel_sigma_mps2: float = 0.3
    contact_accel_sigma_mps2: float = 0.3  # while the estimate rests on the blade
    contact_exit_gap_m: float = 0.03
    # the contact release (pipeline.observer_release): let go of the blade constraint when the
    # mean measured height of the last contact_release_frames frames above the blade exceeds
    # contact_release_sigmas x meas_sigma_m / sqrt(frames) and their fitted slope is not
    # negative (frames 3-8). 0: off (the observer as before; left out of the recorded config
    # at 0, so recordings without it are as before)
    contact_release_sigmas: float = 0.0
    contact_release_frames: float = 3.0
    # poke detection (pipeline.observer): in flight, two consecutive measurements whose
    # innovations both exceed this chi-square (3 dof; both inside the innovation gate) and
    # point the same way are a velocity jump: the second is applied with the velocity
    # widened, as a doubly failed gate is (at most as much); quiet near a predicted impact
    # and after a release (pipeline.observer_deliver). With noise at meas_sigma_m it fires
    # falsely at about 15 x P(chi2_3 > gate)^2 per second of flight (README "Poke detection").
    # 0: off (the observer as before; left out of the recorded config at 0)
    poke_gate: float = 0.0
    # poke detection in contact (pipeline.observer._poked): the same pair test while the estimate rests
    # on the blade, with this chi-square gate; 0: off (in contact a poke waits for the innovation gate)
    poke_contact_gate: float = 0.0
    # the blade's own motion in the estimate of a ball in contact (pipeline.observer_impacts.blade_constraint):
    # this share of the (1 - rolling_factor) part of the blade point's tangential acceleration under the ball (from
    # the measured joint rates, differenced tick to tick) is added to the rolling model's c g sin(tilt), as the
    # simulator's rolling ball takes it (pipeline.physics.contact_step). 0: off (gravity only, as before; left out of
    # the recorded config at 0), 1: the rolling ball's
    contact_blade_accel: float = 0.0
    impact_vel_sigma_mps: float = 0.05
    lost_after_frames: float = 6.0


class Throw(NamedTuple):
    """Distribution of the initial ball state (relative to the goal)."""

    radius_m: float = 0.15
    height_min_m: float = 0.3
    height_max_m: float = 1.2
    hspeed_max_mps: float = 0.3
    vz_min_mps: float = -1.0
    vz_max_mps: float = 0.5


class Episode(NamedTuple):
    timeout_s: float = 30.0
    success_radius_m: float = 0.03
    success_speed_mps: float = 0.02
    success_hold_s: float = 1.0
    gap_s: float = 0.5  # idle time between episodes in one recording


class Pokes(NamedTuple):
    rate_hz: float = 0.0
    speed_mps: float = 0.6
    elevation_min_deg: float = 20.0
    elevation_max_deg: float = 70.0
    # 1: pokes aimed horizontally away from the goal (containment tests), 0: uniform direction.
    # Left out of the recorded config at 0, so recordings without it are as before
    outward: float = 0.0


class Probe(NamedTuple):
    """Start-state distribution of probe episodes (``dpp simulate --probe B``): features
    drawn uniformly over [0, max] around the goal, one behaviour run alone for timeout_s."""

    eta_max_jpkg: float = 12.0
    phi_max_m: float = 0.2
    kappa_max_mps: float = 0.6
    timeout_s: float = 8.0


PROBE_BEHAVIOURS = ("palm", "catch", "juggle")
PROBE_PRESETS = {
    "palm": Probe(eta_max_jpkg=10.0, phi_max_m=0.12, kappa_max_mps=0.4, timeout_s=8.0),
    "catch": Probe(eta_max_jpkg=14.0, phi_max_m=0.10, kappa_max_mps=0.8, timeout_s=6.0),
    "juggle": Probe(eta_max_jpkg=20.0, phi_max_m=0.3, kappa_max_mps=0.6, timeout_s=8.0),
    # the cup task's laws (probed by pipeline.domainfit only, about the launch point):
    # place from near rest anywhere its palm-to-launch carry may start, toss from rest or
    # a fall onto the launch point: within 0.08 m of it (its hand-set bound), because its
    # handover probes are handed the ball where the estimate enters this box, a fit of them
    # is capped at it (pipeline.domainfit.CAPPED_LAWS), and the toss places fewer balls
    # popped farther out (cup task, seed 17: 97 % of those handed over at 0.06-0.10 m, 92 %
    # at 0.11-0.13 m with the 0.12 m box of before)
    "place": Probe(eta_max_jpkg=3.0, phi_max_m=0.35, kappa_max_mps=0.5, timeout_s=8.0),
    "toss": Probe(eta_max_jpkg=18.0, phi_max_m=0.08, kappa_max_mps=0.6, timeout_s=5.0),
    # the beam task's ferry (probed by pipeline.domainfit from the composite's far-side
    # throws, about its goal): every throw of that disc (heights to 1.2 m, 0.36-0.48 m
    # from the goal) and its own crossing arcs (1.5-2.5 m/s), for the time its crossing
    # and receive strikes take
    "ferry": Probe(eta_max_jpkg=20.0, phi_max_m=0.6, kappa_max_mps=3.0, timeout_s=4.0),
    # the containing bat (pipeline.domainfit only, from the composite's handovers: the box
    # its domain is widened to): beyond every state it is handed under outward pokes (its
    # invocations' true starts, seed 7 of benchmarks/contain_causes.py: 99 % quantiles eta
    # 12.2 J/kg, phi 0.41 m, kappa 1.57 m/s; largest 24.9, 1.35, 1.68)
    "bat": Probe(eta_max_jpkg=30.0, phi_max_m=1.5, kappa_max_mps=3.0, timeout_s=4.0),
}

THROW_PRESETS = {
    "default": Throw(),
    "wide": Throw(radius_m=0.30, hspeed_max_mps=0.6),
}

# (low, high) allowed closed ranges per group and field; fields not listed must be finite.
_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "physics": {"gravity_mps2": (0.1, 100), "restitution": (0.0, 1.0), "ball_radius_m": (0.001, 0.2),
                "rest_speed_mps": (0.0, 1.0), "rolling_factor": (0.0, 1.0), "floor_z_m": (-10, 0)},
    "robot": {"blade_s_min_m": (0.0, 5), "blade_s_max_m": (0.01, 5), "blade_half_width_m": (0.005, 1),
              "phi_max_rad": (0.0, math.pi), "theta_max_rad": (0.0, 1.5), "psi_max_rad": (0.0, 1.5),
              "joint_speed_max_radps": (0.01, 1000), "servo_bandwidth_hz": (0.1, 1000),
              "servo_dt_s": (1e-5, 0.01), "follow_through_tau_s": (1e-4, 1.0),
              "follow_through_rate_max_radps": (0.01, 1000)},
    "cameras": {"width_px": (32, 4096), "height_px": (32, 4096), "rate_hz": (1, 1000), "focal_px": (10, 10000),
                "baseline_m": (0.01, 20), "distance_m": (0.1, 50), "pitch_deg": (0, 90),
                "k1_distortion": (-1, 1), "black_level_dn": (0, 255), "read_noise_dn": (0, 50),
                "ball_peak_dn": (1, 255), "hot_pixel_fraction": (0, 0.1), "centroid_jitter_px": (0, 10),
                "drop_prob": (0, 1), "latency_s": (0, 1)},
    "microphone": {"jitter_s": (0, 0.1), "miss_prob": (0, 1), "false_alarm_rate_hz": (0, 100)},
    "observer": {"window_half_px": (2, 200), "threshold_dn": (1, 254), "meas_sigma_m": (1e-5, 1),
                 "accel_sigma_mps2": (0, 100), "contact_accel_sigma_mps2": (0, 100),
                 "contact_exit_gap_m": (0, 1), "contact_release_sigmas": (0, 100),
                 "contact_release_frames": (3, 8), "poke_gate": (0, 16.3), "poke_contact_gate": (0, 16.3),
                 "contact_blade_accel": (0, 1), "impact_vel_sigma_mps": (0, 10), "lost_after_frames": (1, 1000)},
    "throw": {"radius_m": (0, 1), "height_min_m": (0.0, 5), "height_max_m": (0.0, 5), "hspeed_max_mps": (0, 10),
              "vz_min_mps": (-10, 10), "vz_max_mps": (-10, 10)},
    "episode": {"timeout_s": (0.1, 3600), "success_radius_m": (0, 1), "success_speed_mps": (0, 1),
                "success_hold_s": (0, 60), "gap_s": (0, 60)},
    "pokes": {"rate_hz": (0, 100), "speed_mps": (0, 10), "outward": (0, 1), "elevation_min_deg": (-90, 90),
              "elevation_max_deg": (-90, 90)},
    "probe": {"eta_max_jpkg": (0.0, 100), "phi_max_m": (0.0, 1.0), "kappa_max_mps": (0.0, 5.0),
              "timeout_s": (0.1, 600)},
    "deployment": {"palm_follow_through_tau_s": (1e-4, 5.0), "juggle_apex_m": (0.01, 5), "catch_apex_m": (0.0, 5), "kappa_min": (-1, 0), "kappa_max": (0, 5),
                   "max_estimate_age_s": (0.0, 10.0)},
}


# Values a recorded configuration may hold that a new one may not: the ranges as they were
# when those recordings were made. ``config_from_dict(..., recorded=True)`` (reading a run's
# recorded config: ingest.stages.runner.run_config) takes these; new configs are held to
# _RANGES. contact_release_frames 2: fixtures/sim_contain.toml between 7f64acc and aa7a750.
_RECORDED_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "observer": {"contact_release_frames": (2, 8)},
}
_NARROWED = {("observer", "contact_release_frames"): "aa7a750: over 2 frames the fitted normal speed has an sd "
                                                     "of about 1 m/s"}

_INTEGRAL = {"cameras": ("width_px", "height_px"), "observer": ("window_half_px", "lost_after_frames", "contact_release_frames"),
             "pokes": ("outward",)}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """All parameters of one simulated rig. Groups are NamedTuples of floats."""

    physics: Physics = Physics()
    robot: Robot = Robot()
    deployment: Deployment = Deployment()
    cameras: Cameras = Cameras()
    microphone: Microphone = Microphone()
    observer: Observer = Observer()
    throw: Throw = Throw()
    episode: Episode = Episode()
    pokes: Pokes = Pokes()
    probe: Probe = Probe()
    workspace: Workspace = Workspace()
    probe_behaviour: str = ""  # "" (ordinary throws) or palm | catch | juggle
    throw_preset: str = "default"
    frames: bool = True
    frame_encoding: str = "jpeg"  # raw | png | jpeg; jpeg q90 meets both the size and the decode-speed goal
    jpeg_quality: int = 90

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (TOML/JSON-ready) of every parameter."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Workspace):
                if v.boxes or v.cup is not None:  # without either the config (and the recording) is as before workspaces
                    out[f.name] = v.to_dict()
                continue
            out[f.name] = dict(v._asdict()) if hasattr(v, "_asdict") else v
            if f.name == "pokes" and not v.outward:  # as before outward pokes existed
                del out[f.name]["outward"]
            if f.name == "observer" and not v.contact_release_sigmas:  # as before the contact release
                del out[f.name]["contact_release_sigmas"]
                if v.contact_release_frames == Observer().contact_release_frames:  # else kept: it round-trips
                    del out[f.name]["contact_release_frames"]
            if f.name == "observer" and not v.poke_gate:  # as before poke detection
                del out[f.name]["poke_gate"]
            if f.name == "observer" and not v.poke_contact_gate:  # as before poke detection in contact
                del out[f.name]["poke_contact_gate"]
            if f.name == "observer" and not v.contact_blade_accel:  # as before the blade's motion in contact
                del out[f.name]["contact_blade_accel"]
        return out


_GROUPS = {f.name: type(f.default) for f in dataclasses.fields(SimConfig) if hasattr(f.default, "_fields")}
_SCALARS = {"throw_preset": (str, tuple(THROW_PRESETS)), "probe_behaviour": (str, ("",) + PROBE_BEHAVIOURS),
            "frames": (bool, None),
            "frame_encoding": (str, ("raw", "png", "jpeg")), "jpeg_quality": (int, (1, 100))}


def _check_group(name: str, cls: type, values: dict[str, Any], base: Any, recorded: bool = False) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"config section [{name}]: expected a table of keys, got {values!r}")
    fields = cls._fields
    for key, val in values.items():
        where = f"{name}.{key}"
        if key not in fields:
            raise ConfigError(f"config key {where!r} is unknown; allowed keys in [{name}]: {', '.join(fields)}")
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ConfigError(f"config key {where!r}: expected a number, got {val!r} ({type(val).__name__})")
        if not math.isfinite(val):
            raise ConfigError(f"config key {where!r}: expected a finite number, got {val!r}")
        lo, hi = _RANGES.get(name, {}).get(key, (-math.inf, math.inf))
        old = _RECORDED_RANGES.get(name, {}).get(key)
        if recorded and old is not None:
            lo, hi = old
        if not lo <= val <= hi:
            note = ""
            if old is not None and old[0] <= val <= old[1]:
                note = (f" (narrowed in {_NARROWED[(name, key)]}; a run recorded with {val!r} still reads, "
                        f"a new config must be in range)")
            raise ConfigError(f"config key {where!r}: value {val!r} out of range, allowed [{lo}, {hi}]{note}")
        if key in _INTEGRAL.get(name, ()) and isinstance(val, float) and not val.is_integer():
            raise ConfigError(f"config key {where!r}: expected a whole number, got {val!r}")
    return base._replace(**{k: float(v) for k, v in values.items()})


def config_from_dict(data: dict[str, Any], base: SimConfig | None = None, *, recorded: bool = False,
                     runnable: bool = True) -> SimConfig:
    """Override ``base`` (default config) with the nested dict ``data``; validate everything.
    recorded=True reads a run's recorded configuration: values once allowed are taken
    (_RECORDED_RANGES) and the checks of what the simulator can run now are left to it
    (pipeline.simulator.EpisodeRunner refuses what it cannot run). runnable=False: a new
    configuration that describes a real rig, not one to simulate (a ROS 2 topic map's
    run.config): every range and cross-field check, but not what only the simulator's loop
    needs (validate_config)."""
    cfg = base or SimConfig()
    changes: dict[str, Any] = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a table of sections, got {data!r}")
    # scalar keys first, so that throw_preset is validated before the [throw] section uses it
    items = sorted(data.items(), key=lambda kv: kv[0] not in _SCALARS)
    preset = cfg.throw_preset
    probe_b = cfg.probe_behaviour
    for key, val in items:
        if key in _SCALARS:
            typ, allowed = _SCALARS[key]
            if type(val) is not typ:
                raise ConfigError(f"config key {key!r}: expected {typ.__name__}, got {val!r} ({type(val).__name__})")
            if typ is str and val not in allowed:
                raise ConfigError(f"config key {key!r}: value {val!r} not allowed; one of {', '.join(allowed)}")
            if typ is int and not allowed[0] <= val <= allowed[1]:
                raise ConfigError(f"config key {key!r}: value {val!r} out of range, allowed {list(allowed)}")
            changes[key] = val
            if key == "throw_preset":
                preset = val
            if key == "probe_behaviour":
                probe_b = val
        elif key in _GROUPS:
            if key == "throw":
                base_group = THROW_PRESETS[preset]
            elif key == "probe" and probe_b:
                base_group = PROBE_PRESETS[probe_b]
            else:
                base_group = getattr(cfg, key)
            changes[key] = _check_group(key, _GROUPS[key], val, base_group, recorded)
        elif key == "workspace":
            changes[key] = workspace_from_dict(val)
        else:
            raise ConfigError(f"config key {key!r} is unknown; allowed: {', '.join([*_GROUPS, 'workspace', *_SCALARS])}")
    if "throw" not in changes and preset != cfg.throw_preset:
        changes["throw"] = THROW_PRESETS[preset]
    if "probe" not in changes and probe_b and probe_b != cfg.probe_behaviour:
        changes["probe"] = PROBE_PRESETS[probe_b]
    out = dataclasses.replace(cfg, **changes)
    validate_config(out, runnable=runnable and not recorded)
    return out


def config_from_toml(text: str, source: str = "<config>", *, runnable: bool = True) -> SimConfig:
    """Parse TOML text into a validated SimConfig; ``source`` names the file in errors;
    runnable as in config_from_dict."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    try:
        return config_from_dict(data, runnable=runnable)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def with_probe(cfg: SimConfig, behaviour: str) -> SimConfig:
    """cfg set up for probe episodes of ``behaviour`` (its preset start distribution)."""
    if behaviour not in PROBE_BEHAVIOURS:
        raise ConfigError(f"--probe: expected one of {', '.join(PROBE_BEHAVIOURS)}, got {behaviour!r}")
    return dataclasses.replace(cfg, probe_behaviour=behaviour, probe=PROBE_PRESETS[behaviour])


def validate_config(cfg: SimConfig, runnable: bool = True) -> None:
    """Cross-field checks that single-key ranges cannot express; runnable (a new config to
    simulate, not a recorded one read back nor a real rig's description): also what the
    simulator can run, the camera latency and the microphone's jitter within its loop's joint
    ring (pipeline.observer_deliver.check_ring; a rig's LiveObserver.of(cfg) sizes its own)."""
    r, t = cfg.robot, cfg.throw
    if r.blade_s_min_m >= r.blade_s_max_m:
        raise ConfigError(f"robot.blade_s_min_m ({r.blade_s_min_m}) must be below robot.blade_s_max_m ({r.blade_s_max_m})")
    if t.height_min_m > t.height_max_m:
        raise ConfigError(f"throw.height_min_m ({t.height_min_m}) must not exceed throw.height_max_m ({t.height_max_m})")
    if t.vz_min_mps > t.vz_max_mps:
        raise ConfigError(f"throw.vz_min_mps ({t.vz_min_mps}) must not exceed throw.vz_max_mps ({t.vz_max_mps})")
    if cfg.workspace.cup is not None:
        from .receptacle import check_cup

        try:
            check_cup(cfg.workspace.cup.array(), cfg.physics.ball_radius_m)
        except ConfigError as exc:
            raise ConfigError(f"config section [workspace.cup]: {exc}") from None
    p = cfg.pokes
    if p.elevation_min_deg > p.elevation_max_deg:
        raise ConfigError(f"pokes.elevation_min_deg ({p.elevation_min_deg}) must not exceed "
                          f"pokes.elevation_max_deg ({p.elevation_max_deg})")
    if runnable:
        from .observer_deliver import check_ring

        check_ring(cfg.cameras, cfg.microphone, cfg.robot)
