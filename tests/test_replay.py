"""One control path: recorded simulator runs replay through the live controller.

The simulator's 1 kHz loop calls pipeline.controller.control_step and records what it was
given at every tick (/controller/input). Feeding those recorded inputs through
``Controller.step`` (seconds, as a rig would call it) must reproduce every recorded mode
sample (mode, features, switch flag) and every recorded joint reference and rate, bit for
bit, for runs with and without frames, with pokes, and for probe runs.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pandas as pd
import pytest

from ingest.dataset import Dataset
from ingest.ingest import ingest
from ingest.recording import channels as ch
from ingest.recording.reader import batch_columns
from ingest.stages.simulate import config_from_json, simulate_batch
from pipeline.controller import Controller, load_thresholds
from pipeline.errors import RecordingError
from pipeline.features import HOLD
from pipeline.params import SimConfig, with_probe
from pipeline.simulator import sim_control_law

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
POKES = SimConfig().pokes._replace(rate_hz=0.5)


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Dataset:
    root = tmp_path_factory.mktemp("replay")
    files = []
    for name, eps, seed, cfg in (
            ("frames", 2, 21, dataclasses.replace(SimConfig(), pokes=POKES)),
            ("noframes", 4, 22, dataclasses.replace(SimConfig(frames=False), pokes=POKES)),
            ("probe", 3, 23, with_probe(SimConfig(frames=False), "catch"))):
        files += simulate_batch(root / name, eps, seed, cfg, THRESHOLDS, per_file=eps).files
    summary = ingest(files, str(root / "ds"))
    assert summary.exit_code == 0 and summary.ingested == 3, summary.failed
    return Dataset(str(root / "ds"))


def _law(ds: Dataset, run_id: str, **robot_changes):
    row = ds.runs().set_index("run_id").loc[run_id]
    cfg = config_from_json(row["config_json"])
    if robot_changes:
        cfg = dataclasses.replace(cfg, robot=cfg.robot._replace(**robot_changes))
    th, _version, _sha = load_thresholds(row["thresholds_json"])
    return sim_control_law(th, cfg), cfg


def _replay(ctl: Controller, inputs: pd.DataFrame):
    """Controller.step over the recorded inputs -> (t_ns, mode, features (n, 3), q (n, 3), qd (n, 3))."""
    n = len(inputs)
    t = inputs["t_ns"].to_numpy(np.int64)
    est_t = inputs["estimate_t_ns"].to_numpy(np.int64)
    b = np.ascontiguousarray(inputs[["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]].to_numpy(np.float64))
    valid = inputs["valid"].to_numpy(bool)
    mode = np.empty(n, np.int64)
    feat, q, qd = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        out = ctl.step(t[i] / 1e9, est_t[i] / 1e9, b[i], bool(valid[i]))
        mode[i] = out.mode
        feat[i] = (out.eta_jpkg, out.phi_m, out.kappa_mps)
        q[i], qd[i] = out.q_ref_rad, out.qd_ref_radps
    return t, mode, feat, q, qd


def _inputs(ds: Dataset, run_id: str, episode: int) -> pd.DataFrame:
    """The episode's recorded control inputs at the recording's precision (float64: the dataset
    keeps them as float32, ingest.tables.FLOAT32_COLUMNS), read from the recording itself."""
    cols = pd.DataFrame(batch_columns(ds.recording_path(run_id), ch.CONTROL_INPUT))
    return cols[cols["episode"] == episode].reset_index(drop=True)


def _episodes(ds: Dataset):
    eps = ds.episodes(columns=["run_id", "episode"])
    return list(zip(eps.run_id, eps.episode))


def test_recording_holds_the_input_of_every_tick(ds):
    for run_id, ep in _episodes(ds):
        law, cfg = _law(ds, run_id)
        dt_ns = round(cfg.robot.servo_dt_s * 1e9)
        inp = ds.load("control_inputs", runs=run_id, episodes=ep)
        start = int(ds.episodes(runs=run_id).set_index("episode").loc[ep, "start_t_ns"])
        t = inp["t_ns"].to_numpy(np.int64)
        assert t[0] == start and np.all(np.diff(t) == dt_ns)
        assert np.all(inp["estimate_t_ns"].to_numpy(np.int64) <= t)


@pytest.mark.parametrize("kind", ["frames", "noframes", "probe"])
def test_replay_reproduces_modes_and_joint_references(ds, kind):
    runs = ds.runs(columns=["run_id", "path"])
    run_ids = [r for r, p in zip(runs.run_id, runs.path) if kind in pathlib.PurePath(p).parts]
    assert len(run_ids) == 1
    run_id = run_ids[0]
    n_modes = n_joints = n_hold = n_switch = n_invalid = 0
    for ep in ds.episodes(runs=run_id)["episode"]:
        law, cfg = _law(ds, run_id)
        assert law.rule.probe == cfg.probe_behaviour == ("catch" if kind == "probe" else "")
        inputs = _inputs(ds, run_id, int(ep))
        t, mode, feat, q, qd = _replay(Controller.of(law), inputs)
        n_invalid += int((~inputs["valid"]).sum())
        # every mode sample: same mode, same features (NaN where nothing was evaluated), same switch flag
        md = ds.load("modes", runs=run_id, episodes=int(ep))
        i = np.searchsorted(t, md["t_ns"].to_numpy(np.int64))
        assert np.all(t[i] == md["t_ns"].to_numpy(np.int64))
        np.testing.assert_array_equal(mode[i], md["mode"].to_numpy(np.int64))
        np.testing.assert_array_equal(feat[i], md[["eta_jpkg", "phi_m", "kappa_mps"]].to_numpy(np.float64))
        prev = np.concatenate([[HOLD], mode[:-1]])
        np.testing.assert_array_equal((mode != prev)[i], md["switched"].to_numpy(bool))
        # every joint sample: the reference of the tick that ended at its time
        jt = ds.load("joints", runs=run_id, episodes=int(ep))
        dt_ns = round(cfg.robot.servo_dt_s * 1e9)
        k = np.searchsorted(t, jt["t_ns"].to_numpy(np.int64) - dt_ns)
        assert np.all(t[k] == jt["t_ns"].to_numpy(np.int64) - dt_ns)
        # (the dataset keeps joints as float32, ingest.tables.FLOAT32_COLUMNS: the replayed reference
        # rounded to nearest float32 is the stored one, exactly)
        np.testing.assert_array_equal(q[k].astype(np.float32),
                                      jt[["phi_ref_rad", "theta_ref_rad", "psi_ref_rad"]].to_numpy())
        np.testing.assert_array_equal(qd[k].astype(np.float32),
                                      jt[["phi_ref_radps", "theta_ref_radps", "psi_ref_radps"]].to_numpy())
        n_modes += len(md)
        n_joints += len(jt)
        n_hold += int((md["mode"] == HOLD).sum())
        n_switch += int(md["switched"].sum())
    # the runs exercise what the replay must get right: switches, holds, invalid estimates
    assert n_modes > 200 and n_joints > 500 and n_switch >= 3 and n_hold >= 1 and n_invalid >= 1
    if kind != "probe":
        assert len(ds.load("pokes", runs=run_id)) >= 1


def test_replay_detects_a_different_controller(ds):
    """Not vacuous: a controller with another follow-through time constant does not replay."""
    run_id, ep = _episodes(ds)[0]
    law, _cfg = _law(ds, run_id, follow_through_tau_s=0.05)
    inputs = _inputs(ds, run_id, ep)
    t, _mode, _feat, q, _qd = _replay(Controller.of(law), inputs)
    jt = ds.load("joints", runs=run_id, episodes=ep)
    k = np.searchsorted(t, jt["t_ns"].to_numpy(np.int64) - 1_000_000)
    assert not np.array_equal(q[k].astype(np.float32), jt[["phi_ref_rad", "theta_ref_rad", "psi_ref_rad"]].to_numpy())


def test_batch_columns_names_the_file_and_topic_of_what_is_not_a_batch(ds):
    path = ds.recording_path(ds.run_ids[0])
    cols = batch_columns(path, ch.CONTROL_INPUT)
    assert cols["x_m"].dtype == np.float64 and len(cols["episode"]) == len(cols["t_ns"]) > 1000
    with pytest.raises(RecordingError, match=f"{ch.EPISODE}: expected a batch of samples with t_ns"):
        batch_columns(path, ch.EPISODE)
    with pytest.raises(RecordingError, match="expected samples on /no/such/topic, found none"):
        batch_columns(path, "/no/such/topic")
