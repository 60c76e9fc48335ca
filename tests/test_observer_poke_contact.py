"""The observer's poke detection in contact (pipeline.observer, ``[observer] poke_contact_gate``),
against the simulator's truth: a ball palmed at rest and poked sideways along the blade (low, so
that it stays on it and the contact release does not fire) is registered sooner with it than
without, and the estimate's velocity is closer to the truth after; on the same resting balls
without a poke it fires rarely, and where it never fired the estimate is bit for bit the one
without it; off by default, and then left out of the recorded config."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.camera import default_stereo
from pipeline.params import ConfigError, SimConfig, config_from_toml
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.thresholdsfile import Thresholds

BASE = dataclasses.replace(SimConfig(), frames=False)
BASE = dataclasses.replace(BASE, episode=BASE.episode._replace(success_hold_s=10.0, timeout_s=2.6))
CALIB = default_stereo(BASE.cameras)
DROP = np.array([0.6, 0.0, 0.12, 0.0, 0.0, 0.0])   # dropped 10 cm onto the goal: palmed, at rest by ~1.1 s
T_POKE = 2.0
DV = np.array([0.0, 0.4, 0.08])                    # sideways at 0.4 m/s, 11 degrees up: a 0.3 mm hop
POKE = np.array([[T_POKE, *DV]])
FRAME = 1.0 / 60.0
GATE = 8.0  # the rig's in-flight gate (fixtures/sim_contain.toml), here in contact
RIG_OBS = BASE.observer._replace(contact_release_sigmas=4.0, contact_release_frames=3.0, poke_gate=8.0)


def _run(contact_gate: float, poke, seed: int):
    cfg = dataclasses.replace(BASE, observer=RIG_OBS._replace(poke_contact_gate=contact_gate))
    run = EpisodeRunner(cfg, CALIB, Thresholds(), np.random.default_rng(seed), initial=DROP, poke_schedule=poke)
    segs = list(run.segments())
    return run, concat(segs, "truth"), concat(segs, "observer")


def _registered(truth, est) -> tuple[float, float]:
    """(time from the poke until the estimate's horizontal velocity has taken in half of the
    poke's horizontal jump [s], the RMS horizontal velocity error [m/s] over 0.1-0.2 s after
    the poke), the truth at the estimate's own times."""
    dvh = DV[:2]
    t_half = None
    errs = []
    for row in est:
        if row["t_s"] <= T_POKE:
            continue
        j = int(np.argmin(np.abs(truth["t_s"] - row["t_s"])))
        assert abs(truth["t_s"][j] - row["t_s"]) < 1e-9          # the same samples
        v_true = truth["vel_mps"][j][:2]
        if t_half is None and (row["vel_mps"][:2] - (v_true - dvh)) @ dvh / (dvh @ dvh) >= 0.5:
            t_half = row["t_s"] - T_POKE
        if 0.1 <= row["t_s"] - T_POKE <= 0.2:
            errs.append(np.sum((row["vel_mps"][:2] - v_true) ** 2))
    assert t_half is not None, "never registered"
    return t_half, float(np.sqrt(np.mean(errs)))


def test_a_poke_of_a_resting_ball_is_registered_sooner():
    """Eight noise seeds: the ball at rest on the palm is poked sideways at 2 s and stays on the
    blade (in contact at the poke and 0.1 s later in every seed). With the gate in contact the
    median time until the estimate's velocity has taken in half the jump is at least two
    frames shorter than without it (without it: the contact filter and the innovation gate),
    and the velocity error 0.1-0.2 s after the poke is smaller on average."""
    d, e = {0.0: [], GATE: []}, {0.0: [], GATE: []}
    for seed in range(3, 11):
        for gate in (0.0, GATE):
            run, truth, est = _run(gate, POKE, seed)
            k = int(np.searchsorted(truth["t_s"], T_POKE)) - 1
            assert truth["contact"][k]                               # at rest when poked
            assert truth["contact"][np.searchsorted(truth["t_s"], T_POKE + 0.1)]   # still on the blade
            t_half, err = _registered(truth, est)
            d[gate].append(t_half)
            e[gate].append(err)
            if gate == GATE:
                assert run.ob[0]["n_pokes"] >= 1
    assert np.median(d[GATE]) <= np.median(d[0.0]) - 2 * FRAME + 1e-9, d
    assert np.mean(e[GATE]) < np.mean(e[0.0]), e


@pytest.mark.parametrize("seed", [3, 4, 5, 6, 7, 8])
def test_on_a_resting_ball_it_fires_rarely_and_changes_nothing_where_it_does_not(seed):
    """The same balls, no poke: at rest from ~1.1 s to 2.6 s. Where it never fired, the
    estimate is bit for bit the one without it; it fires at most once in a seed."""
    run_off, truth, est_off = _run(0.0, None, seed)
    run_on, _t, est_on = _run(GATE, None, seed)
    assert truth["contact"][truth["t_s"] > 1.5].all()        # at rest on the blade
    n = int(run_on.ob[0]["n_pokes"])
    assert n <= 1
    if n == 0:
        assert np.array_equal(est_on["pos_m"], est_off["pos_m"])
        assert np.array_equal(est_on["vel_mps"], est_off["vel_mps"])


def test_in_contact_only_with_its_own_gate():
    """Unit level: an observer held in contact (the filter assumes 12 mm noise, fed 4 mm) of
    a ball at rest, then moving sideways at 0.4 m/s from 0.5 s: with the in-flight gate
    alone (poke_gate) nothing fires in contact and the estimate still lags at 1 s (0.34 m/s);
    with the contact gate the pair test fires and the velocity is nearer the truth."""
    g = BASE.physics.gravity_mps2
    out = {}
    for contact_gate in (0.0, GATE):
        arr = obs.new_observer().view(np.recarray)
        ob = arr[0]
        obs.start_track(ob, 0.0, np.array([0.6, 0.0, 0.02]), 0.012, 2.0)
        ob.x[3:] = 0.0
        ob.contact = 1
        rng = np.random.default_rng(1)
        for k in range(1, 60):
            t = k * FRAME
            y = 0.0 if t < 0.5 else 0.4 * (t - 0.5)
            X = np.array([0.6, y, 0.02]) + rng.normal(0.0, 0.004, 3)
            obs.update_position(ob, t, X, 0.012, 0.3, g, 0.15, GATE, contact_gate)
        out[contact_gate] = (int(ob.n_pokes), float(ob.x[4]), int(ob.n_resets))
    assert out[0.0][0] == 0 and out[0.0][2] == 0
    assert out[GATE][0] >= 1
    assert abs(out[GATE][1] - 0.4) < abs(out[0.0][1] - 0.4)
    assert obs.POKE_CONTACT_LAG_S == pytest.approx(0.1)


def test_off_by_default_and_left_out_of_the_recorded_config():
    assert SimConfig().observer.poke_contact_gate == 0.0
    assert "poke_contact_gate" not in SimConfig().to_dict()["observer"]
    assert config_from_toml("[observer]\npoke_contact_gate = 8\n").to_dict()["observer"]["poke_contact_gate"] == 8.0
    with pytest.raises(ConfigError, match="poke_contact_gate"):
        config_from_toml("[observer]\npoke_contact_gate = 20\n")
