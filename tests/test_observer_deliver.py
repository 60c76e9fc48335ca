"""The one delivery path (pipeline.observer_deliver): an episode of the containment rig (the
contact release and poke detection on, outward pokes) replayed from its logs through the
same calls the loop makes (benchmarks/observer_release.py's replay) gives the loop's observer
bit for bit; logging the joints at every tick for that replay changes nothing else. The
LiveObserver (the order of a tick, for a loop written in Python) with a Controller, fed the
loop's logged sensing, gives the loop's control inputs and references tick for tick. The
joint ring gives the blade exactly at every capture age the configuration allows, and a
latency beyond it is refused."""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

from observer_release import measurements, replay  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline.camera import default_stereo  # noqa: E402
from pipeline.controller import Controller, deployment_law  # noqa: E402
from pipeline.errors import ConfigError, StateError  # noqa: E402
from pipeline.observer_deliver import (JOINT_COLS, JOINT_HISTORY, LIVE_MAX_AGE_S, LiveObserver,  # noqa: E402
                                       joints_at, latency_limit_s, remember_tick)
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.physics import servo_state  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE, concat  # noqa: E402
from pipeline.simtick import MIC_LATENCY_S  # noqa: E402
from pipeline.simulator import EpisodeRunner, draw_throw, sim_control_law  # noqa: E402
from pipeline.thresholdsfile import Thresholds, load_thresholds  # noqa: E402

ROOT = Path(__file__).parent.parent
RIG = ROOT / "fixtures" / "sim_contain.toml"


def _episode(ep: int, joint_every: int):
    cfg = dataclasses.replace(config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)), frames=False)
    spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain.json")).spec
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    calib = default_stereo(cfg.cameras)
    init = draw_throw(cfg, np.random.default_rng([8, ep, 1]), (0.6, 0.0), cfg.throw.radius_m)
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng([8, ep]), episode=ep, initial=init,
                        joint_every=joint_every)
    q0, qd0 = run.st["q"][0].copy(), run.st["qd"][0].copy()
    return cfg, calib, run, q0, qd0, list(run.segments())


def _replayed_is_the_loops(ep: int) -> tuple[int, int, int]:
    cfg, calib, run, q0, qd0, segs = _episode(ep, 1)
    _c, _k, run5, _q, _qd, segs5 = _episode(ep, 5)
    for ch in ("truth", "observer", "control"):   # the joint log's period changes nothing else
        assert np.array_equal(concat(segs, ch), concat(segs5, ch)), ch
    assert np.array_equal(concat(segs, "joints")[4::5], concat(segs5, "joints"))   # every tick, the 5th ones as before
    o = cfg.observer
    _est, _held, post = replay(segs, cfg, calib, q0, qd0, o.contact_release_sigmas, int(o.contact_release_frames))
    logged = concat(segs, "observer")
    t_k, _X, _ok = measurements(segs, calib)
    idx = np.searchsorted(t_k, logged["t_s"])
    assert np.array_equal(t_k[idx], logged["t_s"])
    assert np.array_equal(post[idx, :3], logged["pos_m"]) and np.array_equal(post[idx, 3:], logged["vel_mps"])
    return int(run.ob[0]["n_released"]), int(run.ob[0]["n_pokes"]), int(run.ob[0]["n_impacts"])


def test_a_replay_through_the_delivery_functions_is_the_loops_observer():
    """Throws 0, 1 and 6 of bench_workspace's seed 8 under the containing deployment: between
    them a contact release, poke detections and 68 impacts, every posterior identical."""
    counts = np.array([_replayed_is_the_loops(ep) for ep in (0, 1, 6)])
    assert counts[:, 0].sum() >= 1 and counts[:, 1].sum() >= 1 and counts[:, 2].sum() >= 30


def test_joint_every_is_checked():
    cfg = dataclasses.replace(config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)), frames=False)
    with pytest.raises(ValueError, match="joint_every"):
        EpisodeRunner(cfg, default_stereo(cfg.cameras), Thresholds(), np.random.default_rng(1), joint_every=0)


# ---------------------------------------------------------------------------- LiveObserver

def _live_agrees(cfg, law, rng_key, initial=None) -> np.ndarray:
    """One episode of the loop (joints logged every tick), then the same sensing handed to a
    LiveObserver and a Controller of the same law, tick by tick in the loop's order: every
    tick's control input (time, estimate time, state, validity), reference and rate, and
    every posterior are the loop's, bit for bit. The microphone events are handed in at the
    ticks the loop delivered them, in its order (its trace, Segment.mic_delivered); that
    trace is checked on its own against the microphone stream and the true bounces (each
    bounce's event due MIC_LATENCY_S after the true impact, a false alarm after its own
    time). Returns (ticks, posteriors, microphone events delivered, ticks with both a
    measurement and an event, events handed in out of their time order)."""
    calib = default_stereo(cfg.cameras)
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng(rng_key), initial=initial, joint_every=1)
    q, qd = run.st["q"][0].copy(), run.st["qd"][0].copy()
    segs = list(run.segments())
    ctrl, joints, logged = concat(segs, "control"), concat(segs, "joints"), concat(segs, "observer")
    heard, mic = concat(segs, "mic_delivered"), concat(segs, "mic")
    t_k, X, ok = measurements(segs, calib)
    assert len(ctrl) == len(joints) > 0
    dt, lat = cfg.robot.servo_dt_s, cfg.cameras.latency_s
    # the trace: every logged event delivered once (none was still queued at the episode's end), at the
    # first tick at or after it was due
    bounces = concat(segs, "truth_impacts")
    bounces = bounces["t_s"][bounces["kind"] == IMPACT_BOUNCE]
    left = list(mic["t_s"])
    for t_ev in heard["event_t_s"]:
        left.remove(t_ev)   # a ValueError: delivered but never logged, or delivered twice
    assert all(t + 0.02 > len(joints) * dt for t in left), left
    assert np.all(np.diff(heard["t_s"]) >= 0)
    for t_del, t_ev in zip(heard["t_s"], heard["event_t_s"]):
        due = [t_ev] + [b for b in bounces if abs(b - t_ev) <= 6 * cfg.microphone.jitter_s + 1e-12]
        assert any(d + MIC_LATENCY_S - 1e-12 <= t_del < d + MIC_LATENCY_S + dt - 1e-12 for d in due), (t_del, t_ev)
    live, controller = LiveObserver.of(cfg), Controller.of(law)
    k = m = n_post = both = 0
    for tick in range(len(joints)):
        t = tick * dt
        k0, m0 = k, m
        while k < len(t_k) and t_k[k] + lat <= t + 1e-12:
            k += 1
        while m < len(heard) and heard["t_s"][m] <= t + 1e-12:
            m += 1
        both += k > k0 and m > m0
        out = live.step(controller, t, q, qd, [(t_k[i], X[i] if ok[i] else None) for i in range(k0, k)],
                        heard["event_t_s"][m0:m])
        e, c, jr = live.estimate, ctrl[tick], joints[tick]
        assert (c["t_ns"], c["estimate_t_ns"], bool(c["valid"])) == (round(t * 1e9), round(e.t_s * 1e9), e.valid), tick
        assert np.array_equal(c["state"], e.state), tick
        assert np.array_equal(out.q_ref_rad, jr["q_ref_rad"]) and np.array_equal(out.qd_ref_radps, jr["qd_ref_radps"])
        for p in e.posteriors:
            row = logged[n_post]
            assert row["t_s"] == p.t_s and bool(row["valid"]) == p.valid, tick
            assert np.array_equal(row["pos_m"], p.state[:3]) and np.array_equal(row["vel_mps"], p.state[3:])
            assert np.array_equal(row["var_diag"], p.var_diag)
            n_post += 1
        q, qd = jr["q_rad"].copy(), jr["qd_radps"].copy()
    assert n_post == len(logged) and m == len(heard)
    swapped = int(np.sum(np.diff(heard["event_t_s"]) < 0))
    return np.array([len(joints), n_post, m, both, swapped])


def _capped(cfg, mic=None, **cams):
    return dataclasses.replace(cfg, frames=False, microphone=cfg.microphone._replace(**(mic or {})),
                               cameras=cfg.cameras._replace(**cams), episode=cfg.episode._replace(timeout_s=8.0))


def test_a_live_observer_and_controller_give_the_loops_control_inputs_tick_for_tick():
    """Review F1.2: the order of a tick (due measurements, due microphone events, the blade
    constraint, the prediction, the estimate's age, the control step, the joint ring) lives in
    LiveObserver as well as in the compiled loop; they agree on every tick of two throws of
    the containment rig (release and poke detection on, outward pokes), two of the default
    rig under the hand-tuned thresholds, two of the cup (goals other than the task goal, place,
    the toss), one with a 50 ms camera latency (beyond the ring of
    before, 32 ticks), and one with 100 false alarms a second and 4 ms of jitter, so that many
    ticks deliver a measurement and an event together (the order between them matters: a
    review, 12c 1) and events are delivered out of their time order. F1.5: the microphone's
    jitter is the configurations' own (1 ms; it was 0, because the loop did not log when it
    delivered an event)."""
    # the containment rig without poke detection in contact (sim_contain.toml until session 17); with it, below
    nogate_path = ROOT / "fixtures" / "sim_contain_nogate.toml"
    rig = _capped(config_from_toml(nogate_path.read_text(encoding="utf-8"), str(nogate_path)))
    assert rig.observer.poke_contact_gate == 0 and rig.observer.poke_gate > 0
    spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain.json")).spec
    law = deployment_law(spec, rig.deployment, rig.physics, rig.robot, boxes=rig.workspace.array())
    th = load_thresholds((ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text())[0]
    assert rig.microphone.jitter_s > 0 and SimConfig().microphone.jitter_s > 0
    totals = np.zeros(5, int)
    for ep in (0, 1):
        init = draw_throw(rig, np.random.default_rng([8, ep, 1]), (0.6, 0.0), rig.throw.radius_m)
        totals += _live_agrees(rig, law, [8, ep], init)
    busy = _capped(SimConfig(), mic=dict(false_alarm_rate_hz=100.0, jitter_s=0.004))
    for cfg, key in ((_capped(SimConfig()), [31, 0]), (_capped(SimConfig()), [31, 1]),
                     (_capped(SimConfig(), latency_s=0.05), [31, 2]), (busy, [31, 3])):
        totals += _live_agrees(cfg, sim_control_law(th, cfg), key)
    # the cup (review15c 1): rows whose goals differ from the task goal, place's moving goal, the toss
    cup_path = ROOT / "fixtures" / "workspace_cup.toml"
    cup = _capped(config_from_toml(cup_path.read_text(encoding="utf-8"), str(cup_path)))
    cup_spec = read_deployment(str(ROOT / "fixtures" / "deployment_cup.json")).spec
    cup_law = deployment_law(cup_spec, cup.deployment, cup.physics, cup.robot, boxes=cup.workspace.array())
    for ep in (0, 1):
        totals += _live_agrees(cup, cup_law, [44, ep])
    # session 16 (review16b 3): the containment rig with poke detection in contact (sim_contain.toml since session 17), and palm's roll on its own gains
    gate_path = ROOT / "fixtures" / "sim_contain.toml"
    gate = _capped(config_from_toml(gate_path.read_text(encoding="utf-8"), str(gate_path)))
    assert gate.observer.poke_contact_gate > 0
    roll_spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain_roll.json")).spec
    assert any(b.roll_kp_radpm is not None for b in roll_spec.behaviours if b.law == "palm")
    roll_law = deployment_law(roll_spec, gate.deployment, gate.physics, gate.robot, boxes=gate.workspace.array())
    for ep in (0, 1):
        init = draw_throw(gate, np.random.default_rng([8, ep, 1]), (0.6, 0.0), gate.throw.radius_m)
        totals += _live_agrees(gate, roll_law, [8, ep], init)
    # session 21: the rig whose in-contact estimate takes the blade's own motion (contact_blade_accel: the blade's
    # angular velocity kept from one constraint step to the next, in the observer's state) and its palm gains
    rolling_path = ROOT / "fixtures" / "sim_contain_rolling.toml"
    rolling = _capped(config_from_toml(rolling_path.read_text(encoding="utf-8"), str(rolling_path)))
    assert rolling.observer.contact_blade_accel > 0
    rolling_spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain_rolling.json")).spec
    rolling_law = deployment_law(rolling_spec, rolling.deployment, rolling.physics, rolling.robot,
                                 boxes=rolling.workspace.array())
    for ep in (0, 1):
        init = draw_throw(rolling, np.random.default_rng([8, ep, 1]), (0.6, 0.0), rolling.throw.radius_m)
        totals += _live_agrees(rolling, rolling_law, [8, ep], init)
    ticks, posts, events, both, swapped = totals
    # session 13: 42,736 ticks, 2,558 posteriors, 845 events, 45 ticks with both, 7 events out of order
    assert ticks > 10_000 and posts > 500 and events >= 500 and both >= 30 and swapped >= 3, totals


def test_live_observer_refuses_what_it_cannot_do():
    live = LiveObserver.of(SimConfig())
    assert live.hist.shape[0] >= JOINT_HISTORY and live.max_age_s >= SimConfig().cameras.latency_s + 1e-3
    with pytest.raises(StateError, match="tick 0 is at"):
        live.tick(0.001, np.zeros(3), np.zeros(3))
    live.tick(0.0, np.zeros(3), np.zeros(3))
    with pytest.raises(StateError, match="not ended"):
        live.tick(0.001, np.zeros(3), np.zeros(3))
    live.remember(np.zeros(3), np.zeros(3))
    with pytest.raises(StateError, match="no tick open"):
        live.remember(np.zeros(3), np.zeros(3))
    t = 0.5
    for n in range(1, 501):   # to 0.5 s
        live.tick(n * 1e-3, np.zeros(3), np.zeros(3))
        live.remember(np.zeros(3), np.zeros(3))
    before = live._rec.tobytes()
    with pytest.raises(StateError, match="older than the joint ring"):   # and nothing delivered
        live.tick(t + 1e-3, np.zeros(3), np.zeros(3), [(t - 0.05, np.array([0.6, 0.0, 0.5])),
                                                        (t - live.max_age_s - 0.01, None)])
    assert live._rec.tobytes() == before
    big = LiveObserver.of(dataclasses.replace(SimConfig(), cameras=SimConfig().cameras._replace(latency_s=0.4)))
    assert big.max_age_s >= 0.401 and big.hist.shape[0] >= 402   # sized from the latency


def _at_half_second(cfg=SimConfig()) -> LiveObserver:
    live = LiveObserver.of(cfg)
    for n in range(500):   # ticks 0..499 ended, ring filled with a still paddle
        live.tick(n * 1e-3, np.zeros(3), np.zeros(3))
        live.remember(np.zeros(3), np.zeros(3))
    return live


@pytest.mark.parametrize("args, names", [
    # review12c 3: a capture 59 ms after the tick was taken (its age clamped to the tick)
    (dict(measurements=[(0.559, np.array([0.6, 0.0, 0.5]))]), ["measurements[0]", "0.559", "after the tick"]),
    (dict(measurements=[(0.45, np.array([0.6, np.nan, 0.5]))]), ["measurements[0]", "position", "nan"]),
    (dict(measurements=[(np.nan, None)]), ["measurements[0]", "capture time", "finite", "nan"]),
    (dict(measurements=[(0.45, np.array([0.6, 0.0]))]), ["measurements[0]", "position", "shape (2,)"]),
    (dict(measurements=[(0.45, "up")]), ["measurements[0]", "position", "'up'"]),
    (dict(measurements=[0.45]), ["measurements[0]", "pair", "0.45"]),
    (dict(measurements=[(0.45, None), (0.44, None)]), ["measurements[1]", "0.44", "capture order", "0.45"]),
    (dict(measurements=[(0.45, None), (0.45, None)]), ["measurements[1]", "capture order"]),
    (dict(mic=[0.6]), ["mic[0]", "0.6", "after the tick", "at most 0.005 s"]),
    (dict(mic=[0.5055]), ["mic[0]", "0.5055", "at most 0.005 s"]),   # beyond 5 jitter sds (1 ms)
    (dict(mic=[np.inf]), ["mic[0]", "finite", "inf"]),
    (dict(q=np.array([0.0, np.nan, 0.0])), ["joints q", "nan"]),
    (dict(qd=np.zeros(4)), ["joint rates qd", "shape (4,)"]),
    (dict(q=0.0), ["joints q", "shape ()"]),
    (dict(t=np.nan), ["tick time", "finite", "nan"]),
])
def test_live_observer_refuses_impossible_input_and_changes_nothing(args, names):
    """Review12c 3: a rig's clock or driver fault (a capture or event after the tick, a NaN
    position, time or joint, a wrong shape, captures out of order) was taken silently: the
    NaN position absorbed, the future capture's age clamped, a scalar joint broadcast. Each
    is a StateError naming the item, what was expected and what came; nothing changes, and
    the tick is then taken without the faulty item."""
    live = _at_half_second()
    before = (live._rec.tobytes(), live.hist.tobytes(), live.ticks, getattr(live, "_last_capture", None))
    call = dict(t=0.5, q=np.zeros(3), qd=np.zeros(3), measurements=(), mic=())
    call.update(args)
    with pytest.raises(StateError) as exc:
        live.tick(call["t"], call["q"], call["qd"], call["measurements"], call["mic"])
    msg = str(exc.value)
    assert "LiveObserver.tick" in msg and all(n in msg for n in names), msg
    assert (live._rec.tobytes(), live.hist.tobytes(), live.ticks, getattr(live, "_last_capture", None)) == before
    e = live.tick(0.5, np.zeros(3), np.zeros(3), [(0.45, np.array([0.6, 0.0, 0.5]))], [0.499])   # then taken
    assert e.posteriors and e.posteriors[0].t_s == 0.45 and live.ob.tracking == 1
    live.remember(np.zeros(3), np.zeros(3))
    # an event up to 5 jitter sds late is after its delivery (delivered 2 ms after the impact): the loop's own
    live.tick(0.501, np.zeros(3), np.zeros(3), mic=[0.5035])
    live.remember(np.zeros(3), np.zeros(3))
    with pytest.raises(StateError, match=r"measurements\[0\].*not after the previous capture handed in \(0.45 s\)"):
        live.tick(0.502, np.zeros(3), np.zeros(3), [(0.45, None)])


# ---------------------------------------------------------------------------- the joint ring's reach

def _servo_ring(n_ticks: int, rows: int, dt: float, wn: float):
    """A ring of ``rows`` rows after n_ticks ticks of a servo following a 0.3 rad sine (the
    review's reproducer), and the true joints at every tick start."""
    hist = np.zeros((rows, JOINT_COLS))
    q, qd = np.zeros(3), np.zeros(3)
    starts = []
    for tick in range(n_ticks):
        t = tick * dt
        qr = np.array([0.0, 0.3 * np.sin(8 * t), 0.1 * np.cos(5 * t)])
        qdr = np.array([0.0, 2.4 * np.cos(8 * t), -0.5 * np.sin(5 * t)])
        remember_tick(hist, tick, t, q, qd, qr, qdr)
        starts.append((q.copy(), qd.copy(), qr, qdr))
        nxt = [servo_state(q[j], qd[j], qr[j], qdr[j], wn, dt) for j in range(3)]
        q, qd = np.array([a for a, _ in nxt]), np.array([b for _, b in nxt])
    return hist, starts


def test_the_joint_ring_gives_the_blade_at_every_allowed_capture_age():
    """Review F1.3: the ring kept 32 ticks, so a capture older than ~31 ms (a 30 Hz camera
    with a frame of latency) was given the oldest tick's blade, extrapolated: 1.1 mrad off at
    33 ms, 12.8 mrad at 50 ms. Every capture age up to latency_limit_s plus a tick is exact
    now (the servo model from the true joints of the tick holding it)."""
    dt, wn = 1e-3, 2 * np.pi * 25.0
    hist, starts = _servo_ring(400, JOINT_HISTORY, dt, wn)
    tick_now = 400
    limit = latency_limit_s(dt)
    assert limit >= 0.1   # a 30 Hz camera with three frames of latency
    worst = 0.0
    for age in list(np.arange(0.0, limit + dt, 0.0037)) + [1 / 60, 1 / 30, 0.05, limit + dt * 0.999]:
        t_m = tick_now * dt - age
        q, qd = np.full(3, np.nan), np.full(3, np.nan)
        joints_at(hist, tick_now, t_m, dt, wn, q, qd)
        k = min(int(np.floor(t_m / dt + 1e-9)), tick_now - 1)   # now: the end of the last tick
        q0, qd0, qr, qdr = starts[k]
        tau = t_m - k * dt
        want = np.array([servo_state(q0[j], qd0[j], qr[j], qdr[j], wn, tau) for j in range(3)])
        worst = max(worst, float(np.max(np.abs(q - want[:, 0]))), float(np.max(np.abs(qd - want[:, 1]))))
    assert worst <= 1e-12, worst


def test_a_camera_latency_beyond_the_ring_is_refused_for_a_run():
    """A new configuration whose camera latency (or microphone jitter) reaches beyond the
    ring is refused naming the key, the value and the range; so is a run of one (a recorded
    configuration read back, which is not refused, cannot be simulated)."""
    limit = latency_limit_s(SimConfig().robot.servo_dt_s)
    ok = config_from_toml(f"[cameras]\nlatency_s = {limit!r}\n")
    assert ok.cameras.latency_s == limit
    with pytest.raises(ConfigError) as exc:
        config_from_toml("[cameras]\nlatency_s = 0.2\n", source="rig.toml")
    msg = str(exc.value)
    assert "cameras.latency_s" in msg and "0.2" in msg and f"[0, {limit:.6g}]" in msg and "JOINT_HISTORY" in msg, msg
    with pytest.raises(ConfigError, match="robot.servo_dt_s = 0.0001"):   # the ring is ticks: a faster servo
        config_from_toml("[robot]\nservo_dt_s = 0.0001\n")
    with pytest.raises(ConfigError, match="microphone.jitter_s"):
        config_from_toml("[microphone]\njitter_s = 0.05\n")
    # review12c 2: at the fastest allowed servo the ring (126 ticks) is shorter than the
    # microphone's fixed delivery latency, whatever the camera latency and jitter: refused
    # by the servo period's name (it passed with latency 0 and jitter 0 before)
    with pytest.raises(ConfigError, match=r"'robot.servo_dt_s': value 1e-05 out of range") as exc:
        config_from_toml("[robot]\nservo_dt_s = 1e-5\n[cameras]\nlatency_s = 0.0\n[microphone]\njitter_s = 0.0\n")
    assert "microphone event" in str(exc.value)
    from ingest.stages.simulate import config_from_json

    far = config_from_json('{"cameras": {"latency_s": 0.2}}', recorded=True)
    assert far.cameras.latency_s == 0.2
    with pytest.raises(ConfigError, match="cameras.latency_s"):
        EpisodeRunner(far, default_stereo(far.cameras), Thresholds(), np.random.default_rng(1))


_SLOW_RIG_MAP = """
version = 1
[run]
source = "rig"
config = "slow_rig.toml"
[cameras.left]
image = "/rig/left/image"
info = "/rig/left/camera_info"
[cameras.right]
image = "/rig/right/image"
info = "/rig/right/camera_info"
[joints]
topic = "/rig/joint_states"
names = ["phi_joint", "theta_joint", "psi_joint"]
[episodes]
source = "times"
times = [[0.0, 5.0]]
"""


def test_a_real_rigs_slow_camera_is_described_but_not_simulated(tmp_path):
    """Review12c 4: a ROS 2 topic map's run.config describes the real rig the bag was recorded
    on; the simulator's ring limit (126 ms at 1 kHz) refused a rig with a slower camera, so
    its bag could not be converted, although a LiveObserver of that configuration sizes its
    ring for it. The map reads now; the same configuration is still refused for a
    simulation (a new config, and a run of one), and a LiveObserver's ring has a hard bound."""
    from ingest.ros2.topicmap import load_map, with_run_files
    from ingest.stages.simulate import config_from_json

    rig = "[cameras]\nlatency_s = 0.2\nrate_hz = 30.0\n[microphone]\njitter_s = 0.03\n"
    (tmp_path / "slow_rig.toml").write_text(rig)
    (tmp_path / "map.toml").write_text(_SLOW_RIG_MAP)
    tmap = load_map(tmp_path / "map.toml")
    cfg = config_from_json(tmap.config_json, recorded=True)   # as a run's recorded config is read back
    assert (cfg.cameras.latency_s, cfg.microphone.jitter_s) == (0.2, 0.03)
    assert with_run_files(tmap, config=str(tmp_path / "slow_rig.toml")).config_json == tmap.config_json
    live = LiveObserver.of(cfg)
    assert live.max_age_s >= 0.2 + cfg.robot.servo_dt_s
    for n in range(300):
        live.tick(n * 1e-3, np.zeros(3), np.zeros(3), [(n * 1e-3 - 0.2, None)] if n == 250 else ())
        live.remember(np.zeros(3), np.zeros(3))
    with pytest.raises(ConfigError, match="cameras.latency_s"):   # a simulation of it
        config_from_toml(rig, "slow_rig.toml")
    with pytest.raises(ConfigError, match="cameras.latency_s"):
        EpisodeRunner(cfg, default_stereo(cfg.cameras), Thresholds(), np.random.default_rng(1))
    (tmp_path / "bad_rig.toml").write_text("[cameras]\nlatency_s = 1.5\n")   # the ranges still hold
    (tmp_path / "map.toml").write_text(_SLOW_RIG_MAP.replace("slow_rig", "bad_rig"))
    with pytest.raises(ConfigError, match=r"cameras.latency_s.*1.5 out of range"):
        load_map(tmp_path / "map.toml")
    with pytest.raises(ValueError, match="max_age_s"):
        LiveObserver(max_age_s=LIVE_MAX_AGE_S + 0.1)
    assert LiveObserver(max_age_s=LIVE_MAX_AGE_S).hist.shape[0] == 2002
