"""Probe experiments: `dpp simulate --probe B` starts from wide feature states and runs B alone."""

import json
import math

import numpy as np
import pytest

from dpp.cli import main
from ingest.recording.reader import iter_decoded, read_info
from pipeline.simulator import sim_control_law
from pipeline.features import CATCH, JUGGLE, PALM, features
from pipeline.params import PROBE_PRESETS, SimConfig, Thresholds, config_from_dict, with_probe
from pipeline.simulator import draw_probe


@pytest.mark.parametrize("behaviour", ["palm", "catch", "juggle"])
def test_probe_start_states_cover_the_configured_feature_box(behaviour):
    cfg = with_probe(SimConfig(frames=False), behaviour)
    pr, dep, g = cfg.probe, cfg.deployment, cfg.physics.gravity_mps2
    rng = np.random.default_rng(0)
    feats, contacts = [], []
    for _ in range(400):
        b, contact = draw_probe(cfg, rng)
        feats.append(features(b, dep.goal_x_m, dep.goal_y_m, dep.goal_z_m, g))
        contacts.append(contact)
    f = np.array(feats)
    r = cfg.physics.ball_radius_m
    assert np.all(f[:, 0] <= pr.eta_max_jpkg + 1e-9) and np.all(f[:, 0] >= 0.0)
    assert np.all(f[:, 1] <= pr.phi_max_m + 1e-12) and np.all(f[:, 2] <= pr.kappa_max_mps + 1e-12)
    # wide: the samples reach the top and the bottom of each range
    assert f[:, 0].max() > 0.8 * pr.eta_max_jpkg and f[:, 0].min() < max(0.1 * pr.eta_max_jpkg, g * r + 0.05)
    assert f[:, 1].max() > 0.8 * pr.phi_max_m and f[:, 2].max() > 0.8 * pr.kappa_max_mps


def test_probe_control_law_runs_one_behaviour_everywhere():
    th = Thresholds()
    for name, mode in (("palm", PALM), ("catch", CATCH), ("juggle", JUGGLE)):
        rule = sim_control_law(th, with_probe(SimConfig(), name)).rule
        assert rule.bounds.shape == (1, 3) and np.all(np.isinf(rule.bounds)) and list(rule.modes) == [mode]
        assert rule.probe == name and rule.problems == ()
    rule = sim_control_law(th, SimConfig()).rule
    assert list(rule.modes) == [PALM, CATCH, JUGGLE] and rule.probe == ""


def test_probe_preset_and_toml_override():
    cfg = config_from_dict({"probe_behaviour": "catch", "probe": {"eta_max_jpkg": 3.0}})
    assert cfg.probe == PROBE_PRESETS["catch"]._replace(eta_max_jpkg=3.0)
    assert config_from_dict({"probe_behaviour": "palm"}).probe == PROBE_PRESETS["palm"]


def test_probe_recording_says_probe_and_records_only_that_mode(tmp_path, capsys):
    out = tmp_path / "p"
    rc = main(["simulate", "--probe", "catch", "--episodes", "3", "--seed", "9", "--out", str(out),
               "--no-frames", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["probe"] == "catch" and d["episodes"] == 3
    f = sorted(out.glob("*.mcap"))
    assert len(f) == 1 and f[0].name.startswith("probe-catch-s9-")
    info = read_info(f[0])
    run = info.metadata["dpp.run"]
    assert json.loads(run["config_json"])["probe_behaviour"] == "catch"
    assert "--probe catch" in run["created_by"]
    modes = np.concatenate([m.data["mode"] for m in iter_decoded(f[0], ["/controller/mode"])])
    assert set(np.unique(modes)) <= {CATCH, 3}  # catch, or hold before the observer locks on
    assert np.mean(modes == CATCH) > 0.8  # the rest: hold while the observer locks on (~0.1 s per episode)
    # probe episodes are short: bounded by the probe timeout
    assert all(e.end_t_ns - e.start_t_ns <= PROBE_PRESETS["catch"].timeout_s * 1e9 + 1e6 for e in info.episodes)


def test_probe_low_energy_states_start_resting_on_the_blade():
    cfg = with_probe(SimConfig(frames=False), "palm")
    rng = np.random.default_rng(1)
    r = cfg.physics.ball_radius_m
    n_rest = 0
    for _ in range(500):
        b, contact = draw_probe(cfg, rng)
        if contact:
            n_rest += 1
            assert math.isclose(b[2], cfg.deployment.goal_z_m + r) and b[5] == 0.0
        else:
            assert b[2] >= cfg.deployment.goal_z_m + r - 1e-12
    assert n_rest > 0


def test_a_catch_probe_summary_says_why_its_success_rate_is_zero(tmp_path, capsys):
    """A catch probe never brings the ball to rest, so its success rate is 0; the summary
    says so and how dpp fit scores it instead (a palm probe's summary does not)."""
    for b, said in (("catch", True), ("palm", False)):
        assert main(["simulate", "--probe", b, "--episodes", "1", "--seed", "9", "--out", str(tmp_path / b),
                     "--no-frames"]) == 0
        out = capsys.readouterr().out
        assert ("which catch alone never does" in out) is said and ("next behaviour's domain" in out) is said
