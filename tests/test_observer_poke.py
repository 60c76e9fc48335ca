"""The observer's poke detection (pipeline.observer, ``[observer] poke_gate``), against the
simulator's truth: a scheduled poke in flight is registered (the estimate's velocity takes
in half the jump) sooner with it than without, and the estimate is closer to the truth
after; on the same free flights without a poke it does not fire (then the estimate is bit
for bit the one without it), and over 40 of them it fires falsely at most twice; off by
default, and then left out of the recorded config."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.camera import default_stereo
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
GATE = 5.0                                        # as in fixtures/sim_contain.toml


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


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_a_poke_in_flight_is_registered_sooner(seed):
    run_off, truth, est_off, imps = _run(0.0, POKE, seed)
    run_on, truth_on, est_on, _ = _run(GATE, POKE, seed)
    t_imp = float(imps["t_s"][0])
    assert t_imp > T_POKE + 0.2                      # the truth: a free flight well past the poke
    assert np.array_equal(truth["pos_m"][truth["t_s"] < T_POKE], truth_on["pos_m"][truth_on["t_s"] < T_POKE])
    assert run_off.ob[0]["n_pokes"] == 0 and run_on.ob[0]["n_pokes"] >= 1
    d_off, e_off = _registered(truth, est_off, t_imp)
    d_on, e_on = _registered(truth_on, est_on, t_imp)
    assert d_on <= d_off - FRAME + 1e-9              # at least a frame sooner
    assert e_on < e_off and e_on < 0.3               # and closer after, not thrown past the jump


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
