"""The observer's contact release (pipeline.observer_release), against the simulator's truth:
it fires on a ball hopping over the blade and the estimate then shows the hop; on a ball
resting on the blade it fires at the false-alarm rate of its test (a per-frame test of the
mean of the last frames against k sigmas: about 60 Hz x Phi(-k)), and where it has not fired
the estimate is bit for bit the one without it; off by default, and then left out of the
recorded config. The fault a review found (7f64acc): at 2.5 sigmas over 2 frames a resting
ball was falsely released 0.37 times a second with a +-1 m/s slope, which made phantom
bounces, switched palm to catch and once struck the resting ball 105 mm up; with the rig's
setting (4 sigmas over 3 frames, a falling fit never released) 12 drops held for 12 s are
not disturbed."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.camera import default_stereo
from ingest.stages.simulate import config_from_json, config_json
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


RIG = Path(__file__).parent.parent / "fixtures" / "sim_contain.toml"
RIG_OBS = config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)).observer


def _run(sigmas: float, poke):
    cfg = dataclasses.replace(BASE, observer=BASE.observer._replace(contact_release_sigmas=sigmas,
                                                                    contact_release_frames=RIG_OBS.contact_release_frames))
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
    run_on, truth_on, est_on = _run(RIG_OBS.contact_release_sigmas, POKE)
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
    # with it, the estimate follows the hop (14 mm RMS at the rig's 3.5 sigmas over 3 frames;
    # 2.5 over 2 followed it within 1 cm, but fired falsely on resting balls 0.37 times a second)
    assert e_on < 0.015 and e_on < e_off / 2, (e_on, e_off)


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
    twelve noise seeds. At 2.5 sigmas over 3 frames (looser than the rig's, so that it fires)
    the release fires at about its designed false-alarm rate, 60 Hz x Phi(-2.5) / 2 = 0.19/s
    (half the false means have falling heights, which are not released), and a seed's
    estimate is bit for bit the release-off one exactly when it never fired."""
    from math import erfc, sqrt

    fired, rest_s = 0, 0.0
    for seed in range(12):
        (run_off, truth, est_off), (run_on, _t, est_on) = _rest_runs(2.5, 3.0, seed)
        after = truth["t_s"] > 1.5
        assert truth["contact"][after].all() and after.sum() > 80   # truly at rest from 1.5 s at the latest (60 Hz truth)
        rest_s += float(truth["t_s"][-1] - truth["t_s"][0]) * float(np.mean(truth["contact"]))
        n = int(run_on.ob[0]["n_released"])
        assert run_off.ob[0]["n_released"] == 0
        same = np.array_equal(est_on["pos_m"], est_off["pos_m"]) and np.array_equal(est_on["vel_mps"], est_off["vel_mps"])
        assert same == (n == 0), (seed, n)
        fired += n
    expected = 60.0 * 0.25 * erfc(2.5 / sqrt(2.0)) * rest_s   # ~4 over ~22 s in contact
    assert expected / 4 <= fired <= 3 * expected, (fired, expected)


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
    assert ob.release_t == pytest.approx(0.6 + 1 / 60)
    # off: nothing happens, nothing is kept
    arr = _resting_observer()
    assert not obs.contact_release(arr[0], 0.6, high, q, 0.02, 9.81, 0.012, 0.3, 0.0, 2)
    assert arr[0].rel_n == 0


def test_off_by_default_and_left_out_of_the_recorded_config():
    assert SimConfig().observer.contact_release_sigmas == 0.0
    assert "contact_release_sigmas" not in SimConfig().to_dict()["observer"]
    cfg = config_from_toml("[observer]\ncontact_release_sigmas = 2.5\ncontact_release_frames = 3\n")
    assert cfg.to_dict()["observer"]["contact_release_frames"] == 3.0
    with pytest.raises(ConfigError, match="contact_release_frames"):
        config_from_toml("[observer]\ncontact_release_frames = 2.5\n")
    with pytest.raises(ConfigError, match="contact_release_frames"):
        config_from_toml("[observer]\ncontact_release_frames = 9\n")
    with pytest.raises(ConfigError, match="contact_release_frames"):   # 2 frames: a slope sd of 1 m/s
        config_from_toml("[observer]\ncontact_release_frames = 2\n")
    assert RIG_OBS.contact_release_sigmas == 4.0 and RIG_OBS.contact_release_frames == 3.0
    # frames set while the release is off is kept in the recorded config, so it round-trips
    # (it was dropped with the sigmas, and came back as 3)
    cfg = config_from_toml("[observer]\ncontact_release_frames = 4\n")
    assert cfg.to_dict()["observer"]["contact_release_frames"] == 4.0
    assert "contact_release_sigmas" not in cfg.to_dict()["observer"]
    assert config_from_json(config_json(cfg)) == cfg


def test_a_falling_fit_is_not_released():
    """Measured above the blade but coming down (60, 45, 30 mm: mean 45 mm, over 4 sigmas
    of a 3-frame mean) is not released: it lands before a release helps, and a false release
    with a falling fit crossed the blade at once (a phantom bounce; review of 7f64acc).
    Rising heights with the same mean are released (before the fix both were)."""
    q = np.zeros(3)
    for hs, released in (((0.060, 0.045, 0.030), False), ((0.030, 0.045, 0.060), True)):
        arr = _resting_observer()
        ob = arr[0]
        out = [obs.contact_release(ob, 0.6 + k / 60, np.array([0.6, 0.0, 0.02 + h]), q, 0.02, 9.81, 0.012, 0.3,
                                   4.0, 3) for k, h in enumerate(hs)]
        assert out == [False, False, released] and ob.contact == (0 if released else 1)


def _held_drops(obsp, seeds, hold_s: float):
    """Per seed (releases, mode switches after 1.5 s, highest true height above the blade
    after 1.5 s [m], seconds at rest): a ball dropped 10 cm onto the goal under the default
    deployment, closed loop, held to hold_s, the observer settings obsp."""
    cfg = dataclasses.replace(BASE, observer=obsp)
    cfg = dataclasses.replace(cfg, episode=cfg.episode._replace(success_hold_s=1e3, timeout_s=hold_s))
    r = cfg.physics.ball_radius_m
    out = []
    for seed in seeds:
        run = EpisodeRunner(cfg, CALIB, Thresholds(), np.random.default_rng(seed), initial=DROP)
        segs = list(run.segments())
        tr, md = concat(segs, "truth"), concat(segs, "modes")
        late = tr["t_s"] > 1.5
        h = np.array([blade_normal(*q) @ p - r for q, p in zip(tr["q_rad"][late], tr["pos_m"][late])])
        rest = float(np.mean(tr["contact"][late]) * (tr["t_s"][-1] - 1.5))
        out.append((int(run.ob[0]["n_released"]), int(np.sum(md["switched"][md["t_s"] > 1.5])), float(h.max()), rest))
    return out


def test_a_ball_held_on_the_palm_is_not_disturbed_by_the_rigs_observer():
    """Review of 7f64acc, D1, the closed-loop check: 12 drops held for 12 s (rng seeds 0-11)
    with the rig's observer (fixtures/sim_contain.toml: the release and poke detection on, in contact too since session 17).
    Before the fix (2.5 sigmas over 2 frames, no slope rule) 46 false releases in 124 s at
    rest, palm -> catch on 4 of 12, seed 4's ball struck 105 mm up. Now: at most 2 releases
    (designed 60 Hz x Phi(-4) / 2 = 0.002/s, ~0.2 in 126 s), no mode switch, the ball
    never more than 5 mm off the blade."""
    res = _held_drops(RIG_OBS, range(12), 12.0)
    assert sum(x[3] for x in res) > 120.0                    # truly at rest ~10.5 s of each 12
    assert sum(x[0] for x in res) <= 2, res
    assert all(x[1] == 0 for x in res), res
    assert max(x[2] for x in res) < 0.005, res
    # the test can fail: the setting before the fix releases falsely again and again
    old = _held_drops(RIG_OBS._replace(contact_release_sigmas=2.5, contact_release_frames=2.0), range(4), 12.0)
    assert sum(x[0] for x in old) >= 5, old
