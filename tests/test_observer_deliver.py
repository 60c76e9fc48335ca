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
from pipeline.observer_deliver import (JOINT_COLS, JOINT_HISTORY, LiveObserver, joints_at,  # noqa: E402
                                       latency_limit_s, remember_tick)
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.physics import servo_state  # noqa: E402
from pipeline.segments import concat  # noqa: E402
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

def _live_agrees(cfg, law, rng_key, initial=None) -> tuple[int, int, int]:
    """One episode of the loop (joints logged every tick), then the same sensing handed to a
    LiveObserver and a Controller of the same law, tick by tick in the loop's order: every
    tick's control input (time, estimate time, state, validity), reference and rate, and
    every posterior are the loop's, bit for bit. The microphone's jitter is 0 in these
    configurations, so an event's delivery (its true impact + MIC_LATENCY_S) is its logged
    time + MIC_LATENCY_S exactly. Returns (ticks, posteriors, microphone events)."""
    calib = default_stereo(cfg.cameras)
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng(rng_key), initial=initial, joint_every=1)
    q, qd = run.st["q"][0].copy(), run.st["qd"][0].copy()
    segs = list(run.segments())
    ctrl, joints, logged = concat(segs, "control"), concat(segs, "joints"), concat(segs, "observer")
    mic = np.sort(concat(segs, "mic")["t_s"], kind="stable")
    t_k, X, ok = measurements(segs, calib)
    assert len(ctrl) == len(joints) > 0
    live, controller = LiveObserver.of(cfg), Controller.of(law)
    dt, lat = cfg.robot.servo_dt_s, cfg.cameras.latency_s
    k = m = n_post = 0
    for tick in range(len(joints)):
        t = tick * dt
        k0, m0 = k, m
        while k < len(t_k) and t_k[k] + lat <= t + 1e-12:
            k += 1
        while m < len(mic) and mic[m] + MIC_LATENCY_S <= t + 1e-12:
            m += 1
        out = live.step(controller, t, q, qd, [(t_k[i], X[i] if ok[i] else None) for i in range(k0, k)], mic[m0:m])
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
    assert n_post == len(logged)
    return len(joints), n_post, m


def _no_jitter(cfg, **cams):
    return dataclasses.replace(cfg, frames=False, microphone=cfg.microphone._replace(jitter_s=0.0),
                               cameras=cfg.cameras._replace(**cams), episode=cfg.episode._replace(timeout_s=8.0))


def test_a_live_observer_and_controller_give_the_loops_control_inputs_tick_for_tick():
    """Review F1.2: the order of a tick (due measurements, due microphone events, the blade
    constraint, the prediction, the estimate's age, the control step, the joint ring) lives in
    LiveObserver as well as in the compiled loop; they agree on every tick of two throws of
    the containment rig (release and poke detection on, outward pokes), two of the default
    rig under the hand-tuned thresholds, and one with a 50 ms camera latency (beyond the
    ring of before, 32 ticks)."""
    rig = _no_jitter(config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)))
    spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain.json")).spec
    law = deployment_law(spec, rig.deployment, rig.physics, rig.robot, boxes=rig.workspace.array())
    th = load_thresholds((ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text())[0]
    totals = np.zeros(3, int)
    for ep in (0, 1):
        init = draw_throw(rig, np.random.default_rng([8, ep, 1]), (0.6, 0.0), rig.throw.radius_m)
        totals += _live_agrees(rig, law, [8, ep], init)
    for cfg, key in ((_no_jitter(SimConfig()), [31, 0]), (_no_jitter(SimConfig()), [31, 1]),
                     (_no_jitter(SimConfig(), latency_s=0.05), [31, 2])):
        totals += _live_agrees(cfg, sim_control_law(th, cfg), key)
    ticks, posts, events = totals
    assert ticks > 10_000 and posts > 500 and events >= 10, totals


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
