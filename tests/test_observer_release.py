"""The observer's contact release (pipeline.observer_release), against the simulator's truth:
it fires on a ball hopping over the blade and the estimate then shows the hop; it does not
fire on a ball resting on the blade (the estimate is then bit for bit the one without it);
off by default, and then left out of the recorded config."""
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


def test_no_release_on_a_resting_ball_and_the_estimate_is_unchanged():
    run_off, truth, est_off = _run(0.0, None)
    run_on, _truth, est_on = _run(2.5, None)
    rest = truth["contact"] & (truth["t_s"] > 1.2)
    assert rest.sum() > 100 and truth["contact"][truth["t_s"] > 1.2].all()   # at rest from 1.2 s to the end
    assert run_on.ob[0]["n_released"] == 0
    assert np.array_equal(est_on["pos_m"], est_off["pos_m"])
    assert np.array_equal(est_on["vel_mps"], est_off["vel_mps"])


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
