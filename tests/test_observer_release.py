"""The observer's contact release (pipeline.observer_release), against the simulator's truth:
it fires on a ball hopping over the blade and the estimate then shows the hop; on a ball
resting on the blade it fires at the false-alarm rate of its test (a per-frame test of the
mean of the last frames against k sigmas: about 60 Hz x Phi(-k)), and where it has not fired
the estimate is bit for bit the one without it; off by default, and then left out of the
recorded config."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.camera import default_stereo
from pipeline.params import ConfigError, SimConfig, config_from_toml
from pipeline.robot import blade_normal
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.thresholdsfile import Thresholds

BASE = dataclasses.replace(SimConfig(), frames=False)
BASE = dataclasses.replace(BASE, episode=BASE.episode._replace(success_hold_s=10.0, timeout_s=3.0))
CALIB = default_stereo(BASE.cameras)
DROP = np.array([0.6, 0.0, 0.12, 0.0, 0.0, 0.0])   # dropped 10 cm onto the goal: palmed, at rest by ~1.1 s
POKE = np.array([[2.0, 0.0, 0.0, 0.9]])           # straight up at 0.9 m/s at 2 s: a 41 mm hop, 0.18 s


def _run(sigmas: float, poke):
    cfg = dataclasses.replace(BASE, observer=BASE.observer._replace(contact_release_sigmas=sigmas,
                                                                    contact_release_frames=2.0))
    run = EpisodeRunner(cfg, CALIB, Thresholds(), np.random.default_rng(3), initial=DROP, poke_schedule=poke)
    segs = list(run.segments())
    return run, concat(segs, "truth"), concat(segs, "observer")


def _heights(truth, est):
    """(true, estimated) ball heights above the true blade [m] at the estimate's times
    (the nearest truth sample, within half a frame)."""
    r = BASE.physics.ball_radius_m
    out = []
    for row in est:
        j = int(np.argmin(np.abs(truth["t_s"] - row["t_s"])))
        assert abs(truth["t_s"][j] - row["t_s"]) < 1.0 / 120.0
        n = blade_normal(*truth["q_rad"][j])
        out.append((float(n @ truth["pos_m"][j]) - r, float(n @ row["pos_m"]) - r, bool(truth["contact"][j])))
    return np.array(out)


def test_release_fires_on_a_hop_and_the_estimate_shows_it():
    run_off, truth_off, est_off = _run(0.0, POKE)
    run_on, truth_on, est_on = _run(2.5, POKE)
    assert run_off.ob[0]["n_released"] == 0
    assert run_on.ob[0]["n_released"] >= 1
    for truth, est in ((truth_off, est_off), (truth_on, est_on)):
        hop = (truth["t_s"] > 2.0) & (truth["t_s"] < 2.18)
        assert not truth["contact"][hop].any()           # the truth: in flight over the blade
        assert np.max(blade_normal(*truth["q_rad"][hop][0]) @ truth["pos_m"][hop].T) - 0.02 > 0.035
    # from the third frame of the hop until it comes down (true height above 20 mm)
    def err(truth, est):
        h = _heights(truth, est[(est["t_s"] > 2.03) & (est["t_s"] < 2.2)])
        up = h[:, 0] > 0.02
        assert up.sum() >= 6
        return np.sqrt(np.mean((h[up, 1] - h[up, 0]) ** 2)), h[up]
    e_off, h_off = err(truth_off, est_off)
    e_on, _ = err(truth_on, est_on)
    assert np.max(h_off[:5, 1]) < 0.01       # without the release the estimate stays on the blade
    assert e_off > 0.02
    assert e_on < 0.01                        # with it, the estimate follows the hop


def _rest_runs(sigmas: float, frames: float, seed: int):
    runs = []
    for k in (0.0, sigmas):
        cfg = dataclasses.replace(BASE, observer=BASE.observer._replace(contact_release_sigmas=k,
                                                                        contact_release_frames=frames))
        run = EpisodeRunner(cfg, CALIB, Thresholds(), np.random.default_rng(seed), initial=DROP, poke_schedule=None)
        segs = list(run.segments())
        runs.append((run, concat(segs, "truth"), concat(segs, "observer")))
    return runs


def test_on_a_resting_ball_it_fires_at_its_tests_false_alarm_rate_and_changes_nothing_where_it_does_not():
    """A ball palmed by about 1.1 s and at rest (by 1.5 s at the latest) to the 3 s timeout,
    six noise seeds. At 2.5 sigmas over 2
    frames the release fires at about its designed false-alarm rate (60 Hz x Phi(-2.5) =
    0.37/s: it is a price of the setting, README "Contact release"), and a seed's estimate is
    bit for bit the release-off one exactly when it never fired; at 4 sigmas over 4 frames
    (designed 0.002/s) it never fires."""
    from math import erfc, sqrt

    fired, rest_s = 0, 0.0
    for seed in range(6):
        (run_off, truth, est_off), (run_on, _t, est_on) = _rest_runs(2.5, 2.0, seed)
        after = truth["t_s"] > 1.5
        assert truth["contact"][after].all() and after.sum() > 80   # truly at rest from 1.5 s at the latest (60 Hz truth)
        rest_s += float(truth["t_s"][-1] - truth["t_s"][0]) * float(np.mean(truth["contact"]))
        n = int(run_on.ob[0]["n_released"])
        assert run_off.ob[0]["n_released"] == 0
        same = np.array_equal(est_on["pos_m"], est_off["pos_m"]) and np.array_equal(est_on["vel_mps"], est_off["vel_mps"])
        assert same == (n == 0), (seed, n)
        fired += n
        (_r, _t, _e), (run4, _t4, _e4) = _rest_runs(4.0, 4.0, seed)
        assert run4.ob[0]["n_released"] == 0, seed
    expected = 60.0 * 0.5 * erfc(2.5 / sqrt(2.0)) * rest_s   # ~4 over ~11 s in contact
    assert 1 <= fired <= 3 * expected, (fired, expected)


def _resting_observer():
    arr = obs.new_observer().view(np.recarray)
    ob = arr[0]
    obs.start_track(ob, 0.0, np.array([0.6, 0.0, 0.02]), 0.012, 2.0)
    ob.contact = 1
    ob.contact_t = 0.5
    ob.valid = 1
    return arr


def test_release_counts_only_measurements_after_the_contact_began():
    arr = _resting_observer()
    ob = arr[0]
    q = np.zeros(3)
    high = np.array([0.6, 0.0, 0.02 + 0.05])   # 5 cm over the level blade: 4 sigmas
    for k in range(4):   # captured before the contact began (delivered late): not counted
        assert not obs.contact_release(ob, 0.4 + k / 60, high, q, 0.02, 9.81, 0.012, 0.3, 2.5, 2)
    assert ob.contact == 1 and ob.rel_n == 0
    assert not obs.contact_release(ob, 0.6, high, q, 0.02, 9.81, 0.012, 0.3, 2.5, 2)
    assert obs.contact_release(ob, 0.6 + 1 / 60, high, q, 0.02, 9.81, 0.012, 0.3, 2.5, 2)
    assert ob.contact == 0 and ob.n_released == 1 and ob.t_f == pytest.approx(0.6 + 1 / 60)
    assert ob.x[2] == pytest.approx(0.07, abs=1e-9)   # the fit's height: both measurements at 5 cm
    # off: nothing happens, nothing is kept
    arr = _resting_observer()
    assert not obs.contact_release(arr[0], 0.6, high, q, 0.02, 9.81, 0.012, 0.3, 0.0, 2)
    assert arr[0].rel_n == 0


def test_off_by_default_and_left_out_of_the_recorded_config():
    assert SimConfig().observer.contact_release_sigmas == 0.0
    assert "contact_release_sigmas" not in SimConfig().to_dict()["observer"]
    cfg = config_from_toml("[observer]\ncontact_release_sigmas = 2.5\ncontact_release_frames = 2\n")
    assert cfg.to_dict()["observer"]["contact_release_frames"] == 2.0
    with pytest.raises(ConfigError, match="contact_release_frames"):
        config_from_toml("[observer]\ncontact_release_frames = 2.5\n")
    with pytest.raises(ConfigError, match="contact_release_frames"):
        config_from_toml("[observer]\ncontact_release_frames = 9\n")
