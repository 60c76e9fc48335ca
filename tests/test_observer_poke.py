"""The observer's poke detection (pipeline.observer, ``[observer] poke_gate``), against the
simulator's truth: a scheduled poke in flight is registered (the estimate's velocity takes
in half the jump) sooner with it than without, and the estimate is closer to the truth
after; on the same free flights without a poke it does not fire (then the estimate is bit
for bit the one without it), and over 40 of them it fires falsely at most twice; off by
default, and then left out of the recorded config. The faults a review found (047d49b): a
gross misdetection after a merely noisy frame is dropped, not taken in; with the noise at
meas_sigma_m (not the simulator's, which is below it) the rig's gate fires falsely at a
rate that does not matter; it is quiet near a predicted impact and just after a release."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.camera import default_stereo
from pipeline.observer_deliver import JOINT_COLS, JOINT_HISTORY, deliver_measurement, poke_quiet
from pipeline.params import ConfigError, SimConfig, config_from_toml
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.thresholdsfile import Thresholds

BASE = dataclasses.replace(SimConfig(), frames=False)
BASE = dataclasses.replace(BASE, episode=BASE.episode._replace(timeout_s=0.7))  # ends at the first impact
CALIB = default_stereo(BASE.cameras)
HIGH = np.array([0.6, 0.0, 1.5, 0.0, 0.0, 1.0])   # apex 1.55 m: in flight until about 0.75 s
T_POKE = 0.35
DV = np.array([0.4, 0.0, 0.45])                   # 0.6 m/s, 48 degrees up: the rig's poke
POKE = np.array([[T_POKE, *DV]])
FRAME = 1.0 / 60.0
GATE = 8.0  # as in fixtures/sim_contain.toml


def _run(gate: float, poke, seed: int):
    cfg = dataclasses.replace(BASE, observer=BASE.observer._replace(poke_gate=gate))
    run = EpisodeRunner(cfg, CALIB, Thresholds(), np.random.default_rng(seed), initial=HIGH, poke_schedule=poke)
    segs = list(run.segments())
    return run, concat(segs, "truth"), concat(segs, "observer"), concat(segs, "truth_impacts")


def _registered(truth, est, t_first_impact: float) -> tuple[float, float]:
    """(time from the poke until the estimate's velocity has taken in half of DV [s], the
    RMS velocity error [m/s] over the 5 frames after that), truth at the estimate's times."""
    for i, row in enumerate(est):
        if row["t_s"] <= T_POKE:
            continue
        assert row["t_s"] < t_first_impact, "not registered before the flight ended"
        j = int(np.argmin(np.abs(truth["t_s"] - row["t_s"])))
        assert abs(truth["t_s"][j] - row["t_s"]) < 1e-9          # the same samples
        v_true = truth["vel_mps"][j]
        if (row["vel_mps"] - (v_true - DV)) @ DV / (DV @ DV) >= 0.5:
            after = est[i + 1: i + 6]
            jj = [int(np.argmin(np.abs(truth["t_s"] - t))) for t in after["t_s"]]
            return row["t_s"] - T_POKE, float(np.sqrt(np.mean((after["vel_mps"] - truth["vel_mps"][jj]) ** 2)))
    raise AssertionError("never registered")


def test_a_poke_in_flight_is_registered_sooner():
    """40 free flights with the noise AT meas_sigma_m, each poked by the rig's 0.6 m/s at
    48 degrees up at 0.5 s: with the rig's gate the median time until the estimate's velocity
    has taken in half the jump (the truth at the measurement's own time) is at least a frame
    shorter than without, and the velocity error 0.1 s after the poke is smaller on average.
    (In the simulator's high flight the noise is below meas_sigma_m, so there the pair test
    fires less, on the poke too: the rig's gate is set by the false-fire rate at
    meas_sigma_m, test_false_fire_rate_with_the_noise_the_filter_assumes.)"""
    delays, errs = {}, {}
    for gate in (0.0, GATE):
        d, e = _poked_flights(gate, 40, 5)
        delays[gate], errs[gate] = np.median(d), np.mean(e)
    assert delays[GATE] <= delays[0.0] - FRAME + 1e-9, delays
    assert errs[GATE] < errs[0.0], errs


def test_false_detections_in_free_flight_are_rare():
    fires = [int(_run(GATE, None, seed)[0].ob[0]["n_pokes"]) for seed in range(3, 43)]
    assert sum(fires) <= 2       # 40 flights of ~0.65 s, ~1500 frames: measured 1


@pytest.mark.parametrize("seed", [3, 4, 5, 6, 7, 8])
def test_no_poke_no_detection_and_the_estimate_is_unchanged(seed):
    run_off, truth, est_off, imps = _run(0.0, None, seed)
    run_on, _t, est_on, _ = _run(GATE, None, seed)
    assert len(imps) <= 1 and truth["t_s"][-1] > 0.6   # a free flight to the first impact
    assert run_on.ob[0]["n_pokes"] == 0
    assert np.array_equal(est_on["pos_m"], est_off["pos_m"])
    assert np.array_equal(est_on["vel_mps"], est_off["vel_mps"])


def test_off_by_default_and_left_out_of_the_recorded_config():
    assert SimConfig().observer.poke_gate == 0.0
    assert "poke_gate" not in SimConfig().to_dict()["observer"]
    assert config_from_toml("[observer]\npoke_gate = 5\n").to_dict()["observer"]["poke_gate"] == 5.0
    with pytest.raises(ConfigError, match="poke_gate"):
        config_from_toml("[observer]\npoke_gate = 20\n")
    rig = Path(__file__).parent.parent / "fixtures" / "sim_contain.toml"
    assert config_from_toml(rig.read_text(encoding="utf-8"), str(rig)).observer.poke_gate == GATE


def _converged_flight(gate: float, n: int = 30):
    """An observer fed n exact frames of a free flight high above any blade (1.5 m up at
    1 m/s up), and the flight (t0 [s], p0 (3,), v0 (3,)): t -> (p, v)."""
    g = BASE.physics.gravity_mps2
    p0, v0 = np.array([0.6, 0.0, 1.5]), np.array([0.0, 0.0, 1.0])

    def at(t):
        return p0 + v0 * t - np.array([0, 0, 0.5 * g * t * t]), v0 - np.array([0, 0, g * t])
    arr = obs.new_observer().view(np.recarray)
    ob = arr[0]
    obs.start_track(ob, 0.0, at(0.0)[0], 0.012, 2.0)
    for k in range(1, n):
        obs.update_position(ob, k * FRAME, at(k * FRAME)[0], 0.012, 0.3, g, 0.15, gate)
    return arr, at


def test_a_gross_misdetection_after_a_noisy_frame_is_dropped_not_taken_in():
    """Review of 047d49b, D1: one +30 mm frame (chi-square above 5), then a +100 mm
    misdetection. It fails the innovation gate, so the hold rule drops it as a lone outlier
    when the next frame agrees; before the fix it was applied as the second half of a poke
    (the estimate 98 mm off at +2.8 m/s)."""
    g = BASE.physics.gravity_mps2
    for gate in (5.0, GATE):
        arr, at = _converged_flight(gate)
        ob = arr[0]
        k = 30
        for dx in (0.030, 0.100, 0.0, 0.0):
            t = k * FRAME
            obs.update_position(ob, t, at(t)[0] + np.array([dx, 0.0, 0.0]), 0.012, 0.3, g, 0.15, gate)
            k += 1
        est = obs.predict(ob, ob.t_f, g)
        p, v = at(ob.t_f)
        assert ob.n_pokes == 0 and ob.n_outliers == 1
        assert np.linalg.norm(est[3:] - v) < 0.15 and np.linalg.norm(est[:3] - p) < 0.01


def _poked_flights(gate: float, flights: int, seed: int):
    """(registration delays [s], |velocity error| 0.1 s after the poke [m/s]) of free flights
    with Gaussian noise at meas_sigma_m poked by DV at 0.5 s (the same draws for every gate)."""
    g, sigma = BASE.physics.gravity_mps2, BASE.observer.meas_sigma_m
    rng = np.random.default_rng(seed)
    t = np.arange(60) * FRAME
    delays, errs = [], []
    for _ in range(flights):
        p0 = np.array([0.6, 0.0, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        v0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 2.0)])
        tau = np.clip(t - 0.5, 0.0, None)[:, None]
        P = p0 + v0 * t[:, None] - np.outer(0.5 * g * t * t, [0, 0, 1]) + DV * tau
        V = v0 - np.outer(g * t, [0, 0, 1]) + DV * (tau > 0)
        X = P + rng.normal(0.0, sigma, P.shape)
        arr = obs.new_observer().view(np.recarray)
        ob = arr[0]
        obs.start_track(ob, 0.0, X[0], sigma, 2.0)
        delay, err = np.inf, np.nan
        for k in range(1, len(t)):
            obs.update_position(ob, t[k], X[k], sigma, 0.3, g, 0.15, gate)
            v_est = obs.predict(ob, max(t[k], ob.t_f), g)[3:]
            if t[k] > 0.5 and delay == np.inf and (v_est - (V[k] - DV)) @ DV / (DV @ DV) >= 0.5:
                delay = t[k] - 0.5
            if abs(t[k] - 0.6) < 1e-9 or (np.isnan(err) and t[k] > 0.6):
                err = float(np.linalg.norm(v_est - V[k]))
        delays.append(delay)
        errs.append(err)
    return np.array(delays), np.array(errs)


def _noisy_flights(gate: float, flights: int, seed: int):
    """(false fires, seconds of flight): free flights with Gaussian noise AT meas_sigma_m."""
    g, sigma = BASE.physics.gravity_mps2, BASE.observer.meas_sigma_m
    rng = np.random.default_rng(seed)
    fires, secs = 0, 0.0
    t = np.arange(60) * FRAME
    for _ in range(flights):
        p0 = np.array([0.6, 0.0, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        v0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 2.0)])
        X = p0 + v0 * t[:, None] - np.outer(0.5 * g * t * t, [0, 0, 1]) + rng.normal(0.0, sigma, (len(t), 3))
        arr = obs.new_observer().view(np.recarray)
        ob = arr[0]
        obs.start_track(ob, 0.0, X[0], sigma, 2.0)
        for k in range(1, len(t)):
            obs.update_position(ob, t[k], X[k], sigma, 0.3, g, 0.15, gate)
        fires += int(ob.n_pokes)
        secs += t[-1]
    return fires, secs


def test_false_fire_rate_with_the_noise_the_filter_assumes():
    """Review of 047d49b, D2: with the noise at meas_sigma_m the pair test fires on ordinary
    noise at about 60 Hz x P(chi2_3 > gate)^2 / 4. At 5 (the rig's gate before) that is
    0.44/s of flight (measured 0.38/s); the rig's gate, 8, gives 0.032/s nominal (measured
    0.025/s over 2000 flights, benchmarks/poke_false_rate.py). Here 400 s of flight."""
    rig = Path(__file__).parent.parent / "fixtures" / "sim_contain.toml"
    gate = config_from_toml(rig.read_text(encoding="utf-8"), str(rig)).observer.poke_gate
    fires, secs = _noisy_flights(gate, 400, 11)
    assert fires / secs <= 0.06, (fires, secs)
    fires5, _ = _noisy_flights(5.0, 100, 11)     # the test can fail: gate 5 fires ~0.4/s
    assert fires5 / (secs / 4) > 0.2


def _ring(q):
    """A joint ring of a paddle standing still at q for JOINT_HISTORY ticks (1 kHz)."""
    hist = np.zeros((JOINT_HISTORY, JOINT_COLS))
    for k in range(JOINT_HISTORY):
        hist[k, 0] = k * 1e-3
        hist[k, 1:4] = q
        hist[k, 7:10] = q
    return hist


def test_quiet_near_a_predicted_impact_and_after_a_release():
    """Review of 047d49b, D3: a false fire on ordinary noise 75 ms before a bounce put the
    estimate 20 mm low and 0.8 m/s fast, and the blade constraint bounced it early (a
    phantom bounce, six mode switches). A ball falling at about 1.5 m/s onto a level still
    blade (its centre 0.155 m over it, under 0.1 s from the impact): two frames 40 and 50 mm
    low (chi-square above 8, inside the innovation gate, the same direction) are applied as
    ordinary measurements, no poke; the same two frames 1.2 m above the blade fire. Quiet too
    for 0.1 s after a release."""
    g, r = BASE.physics.gravity_mps2, BASE.physics.ball_radius_m
    q = np.zeros(3)
    hist = _ring(q)
    for z0, fires in ((0.02 + 0.12 + 0.11, 0), (1.2, 1)):
        v0 = np.array([0.0, 0.0, -0.8])

        def at(t):
            return np.array([0.6, 0.0, z0 + v0[2] * t - 0.5 * g * t * t])
        arr = obs.new_observer().view(np.recarray)
        ob = arr[0]
        obs.start_track(ob, 0.0, at(0.0), 0.012, 2.0)
        ob.x[3:] = v0
        ob.P[3:, 3:] = np.eye(3) * 0.05 ** 2
        cfg = BASE.observer._replace(poke_gate=GATE)
        qk, qdk = np.zeros(3), np.zeros(3)
        ticks = [1e-3 * (1 + k) for k in range(JOINT_HISTORY)]
        for k in range(1, 6):
            t = k * FRAME
            low = {4: -0.040, 5: -0.050}.get(k, 0.0)
            deliver_measurement(ob, t, at(t) + np.array([0.0, 0.0, low]), True, hist, len(ticks), 1e-3, 100.0,
                                q, q, r, g, cfg, qk, qdk)
        assert ob.n_pokes == fires, (z0, ob.n_pokes)
    # after a release: quiet for POKE_QUIET_AFTER_RELEASE_S
    arr = obs.new_observer().view(np.recarray)
    ob = arr[0]
    obs.start_track(ob, 0.5, np.array([0.6, 0.0, 1.5]), 0.012, 2.0)   # 1.5 m over the blade, at its apex
    assert not poke_quiet(ob, 0.55, q, q, g, r)
    ob.n_released, ob.release_t = 1, 0.5
    assert poke_quiet(ob, 0.55, q, q, g, r) and not poke_quiet(ob, 0.62, q, q, g, r)
