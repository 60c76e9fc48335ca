"""Runs of a deployment file: dpp simulate / evaluate --deployment, the deployment and the
behaviour that ran recorded (two juggles told apart), ingest's behaviours table."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dpp.cli import main
from ingest.dataset import Dataset
from ingest.deployment import read_deployment
from ingest.recording import channels as ch
from ingest.recording.reader import iter_decoded, read_info
from pipeline.controller import Controller, deployment_law
from pipeline.modes import MODE_NAMES
from pipeline.params import SimConfig
from test_deployment import _ferry


def _episode_rows(path: str, topic: str) -> dict[int, dict[str, np.ndarray]]:
    out: dict[int, dict[str, list]] = {}
    for m in iter_decoded(path, [topic]):
        d = out.setdefault(m.scalars["episode"], {})
        for k, v in m.data.items():
            d.setdefault(k, []).append(np.asarray(v))
    return {e: {k: np.concatenate(v) for k, v in d.items()} for e, d in out.items()}


@pytest.fixture(scope="module")
def ferry_run(tmp_path_factory):
    """Four throws (seed 1) under the ferry: palm, catch, juggle (phi < 0.12) and juggle_far
    (its goal 10 cm off), recorded and ingested."""
    tmp = tmp_path_factory.mktemp("ferry")
    path = tmp / "ferry.json"
    path.write_text(json.dumps(_ferry(), indent=1))
    rec, ds = tmp / "rec", tmp / "ds"
    assert main(["simulate", "--episodes", "4", "--per-file", "4", "--seed", "1", "--no-frames", "--deployment",
                 str(path), "--out", str(rec), "--quiet"]) == 0
    assert main(["ingest", str(rec), "--out", str(ds), "--quiet"]) == 0
    return path, next(rec.glob("*.mcap")), Dataset(ds)


def test_the_deployment_and_its_behaviour_names_are_in_dpp_run(ferry_run):
    path, mcap, _ds = ferry_run
    run = read_info(str(mcap)).metadata[ch.METADATA_RUN]
    assert run["deployment_json"] == path.read_text()
    assert run["deployment_sha256"] == read_deployment(path).sha256
    # the backchained priority order, then hold: what /controller/behaviour indexes
    assert json.loads(run["behaviour_names"]) == ["palm", "catch", "juggle", "juggle_far", "hold"]
    assert "--deployment" in run["created_by"]
    from ingest.recording.info import format_info

    text = format_info(read_info(str(mcap)))  # dpp info
    assert f"deployment_sha256={run['deployment_sha256'][:16]}" in text
    assert "behaviours palm, catch, juggle, juggle_far (priority order" in text


def test_the_recorded_behaviour_is_the_live_controllers_and_tells_the_juggles_apart(ferry_run):
    path, mcap, _ds = ferry_run
    names = json.loads(read_info(str(mcap)).metadata[ch.METADATA_RUN]["behaviour_names"])
    beh = _episode_rows(str(mcap), ch.CONTROLLER_BEHAVIOUR)
    modes = _episode_rows(str(mcap), ch.CONTROLLER_MODE)
    inputs = _episode_rows(str(mcap), ch.CONTROL_INPUT)
    cfg = SimConfig()
    spec = read_deployment(path).spec
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot)
    goals = {b.name: b.goal_m for b in spec.behaviours}
    seen = set()
    for ep, b in beh.items():
        m = modes[ep]
        assert np.array_equal(b["t_ns"], m["t_ns"])  # one behaviour sample per mode sample
        got = [names[i] for i in b["mode"]]
        # the behaviour's law is the recorded mode (hold <-> hold)
        laws = {x.name: x.law for x in spec.behaviours} | {"hold": "hold"}
        assert [laws[n] for n in got] == [MODE_NAMES[i] for i in m["mode"]]
        # the first sample of an episode is no switch; a switch wherever the behaviour changed
        idx = b["mode"].astype(int)
        assert not b["switched"][0] and np.array_equal(b["switched"][1:], idx[1:] != idx[:-1])
        # replay the recorded control inputs through the live controller: the same behaviour
        ctl, c = inputs[ep], Controller.of(law)
        out = {}
        for k in range(len(ctl["t_ns"])):
            st = np.array([ctl[x][k] for x in ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")])
            o = c.step_ns(int(ctl["t_ns"][k]), int(ctl["estimate_t_ns"][k]), st, bool(ctl["valid"][k]))
            out[int(ctl["t_ns"][k])] = (o.behaviour or "hold", st)
        assert got == [out[int(t)][0] for t in b["t_ns"]]
        # the features are about the behaviour's own goal (NaN for hold)
        for k, n in enumerate(got):
            st = out[int(b["t_ns"][k])][1]
            if n == "hold":
                assert math.isnan(b["phi_m"][k])
            else:
                gx, gy, _gz = goals[n]
                assert b["phi_m"][k] == pytest.approx(math.hypot(st[0] - gx, st[1] - gy), abs=1e-12)
        seen |= set(got)
    assert {"juggle", "juggle_far"} <= seen  # both juggles ran, and the recording says which


def test_ingest_carries_the_behaviours(ferry_run):
    _path, mcap, ds = ferry_run
    b = ds.load("behaviours")
    beh = _episode_rows(str(mcap), ch.CONTROLLER_BEHAVIOUR)
    assert len(b) == sum(len(v["t_ns"]) for v in beh.values())
    names = ["palm", "catch", "juggle", "juggle_far", "hold"]
    assert (b["behaviour_name"] == [names[i] for i in b["behaviour"]]).all()
    assert int(b["switched"].sum()) == sum(int(v["switched"].sum()) for v in beh.values())
    run = json.loads(ds.load("runs")["metadata_json"].iloc[0])[ch.METADATA_RUN]  # the deployment travels here
    assert json.loads(run["deployment_json"])["format"] == "dpp.deployment"


def test_a_thresholds_run_records_no_deployment(tmp_path):
    rec = tmp_path / "rec"
    assert main(["simulate", "--episodes", "1", "--seed", "1", "--no-frames", "--out", str(rec), "--quiet"]) == 0
    mcap = str(next(rec.glob("*.mcap")))
    info = read_info(mcap)
    assert not {"deployment_json", "deployment_sha256", "behaviour_names"} & set(info.metadata[ch.METADATA_RUN])
    assert ch.CONTROLLER_BEHAVIOUR not in {c.topic for c in info.channels}


def test_evaluate_compares_two_deployments_on_the_same_throws(tmp_path, capsys):
    ferry = tmp_path / "ferry.json"
    ferry.write_text(json.dumps(_ferry()))
    out = tmp_path / "eval"
    assert main(["evaluate", "--deployment", str(ferry), "--vs-deployment", "fixtures/deployment_default.json",
                 "--episodes", "2", "--seed", "2", "--no-frames", "--out", str(out), "--json", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["A"]["thresholds"], res["A"]["deployment"]) == (str(ferry), True)
    assert res["B"]["deployment"] and res["paired"]["paired_episodes"] == 2
    run_a = read_info(str(next((out / "A").glob("*.mcap")))).metadata[ch.METADATA_RUN]
    assert run_a["deployment_json"] == ferry.read_text()


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--probe", "palm", "--deployment", "fixtures/deployment_default.json"],
     "--deployment with --probe"),
    (["simulate", "--deployment", "fixtures/thresholds_hand_tuned.json"], "thresholds_hand_tuned.json"),
    (["evaluate", "--thresholds", "fixtures/thresholds_hand_tuned.json", "--deployment",
      "fixtures/deployment_default.json", "--vs", "fixtures/thresholds_hand_tuned.json"],
     "--thresholds or --deployment: expected exactly one"),
    (["evaluate", "--deployment", "fixtures/deployment_default.json"], "--vs or --vs-deployment: expected exactly one"),
])
def test_deployment_flags_are_checked(tmp_path, capsys, argv, message):
    rc = main(argv + ["--episodes", "1", "--seed", "1", "--out", str(tmp_path / "o"), "--no-frames"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert not list(tmp_path.glob("o/*.mcap"))


def test_behaviour_records_are_checked(tmp_path):
    from ingest.recording.recorder import Recorder
    from ingest.recording.runmeta import RunMetadata
    from pipeline.errors import RecordingError

    with pytest.raises(RecordingError, match="deployment_json and behaviour_names go together"):
        RunMetadata(source="sim", deployment_json="{}")
    with pytest.raises(RecordingError, match='ending with \\\\"hold\\\\"|ending with "hold"'):
        RunMetadata(source="sim", deployment_json="{}", behaviour_names='["palm"]')
    with Recorder.open(tmp_path / "plain.mcap", RunMetadata(source="sim")) as rec:
        with pytest.raises(RecordingError, match="has no deployment"):
            rec.add_behaviours(0, np.array([0]), np.array([0]), np.zeros(1), np.zeros(1), np.zeros(1))
    meta = RunMetadata(source="sim", deployment_json="{}", behaviour_names='["palm", "hold"]')
    with Recorder.open(tmp_path / "dep.mcap", meta) as rec:
        with pytest.raises(RecordingError, match=r"expected mode in 0..1"):
            rec.add_behaviours(0, np.array([0]), np.array([2]), np.zeros(1), np.zeros(1), np.zeros(1))


# --- reported --------------------------------------------------------------------------

def test_the_report_draws_the_prepares_graph_of_the_deployment_run(ferry_run, tmp_path):
    _path, _mcap, ds = ferry_run
    assert main(["report", ds.path, "--out", str(tmp_path / "rep"), "--quiet"]) == 0
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "Deployment file in force (1 run(s)" in page
    assert "4 behaviours, each about its own goal point" in page
    assert "juggle_far prepares juggle" in page  # the ferry's own edge, computed from the recorded file
    assert "Thresholds in force" not in page  # the recorded thresholds were not applied


def test_obstacle_spans_are_the_stretches_over_each_footprint():
    import pandas as pd

    from reports.tables import obstacle_spans

    boxes = pd.DataFrame([{"obstacle": "lid", "min_x_m": 0.5, "max_x_m": 0.7, "min_y_m": -0.1, "max_y_m": 0.1,
                           "min_z_m": 1.4, "max_z_m": 1.45}])
    t = np.arange(6.0)
    x = np.array([0.0, 0.6, 0.6, 0.0, 0.71, 0.73])  # 0.71 is within the 2 cm radius, 0.73 is not
    spans = obstacle_spans(t, x, np.zeros(6), boxes, 0.02)
    assert spans == [("lid", 1.0, 2.0, 1.4, 1.45), ("lid", 4.0, 4.0, 1.4, 1.45)]


def test_the_episode_traces_draw_the_obstacles_the_ball_passes_under(tmp_path):
    cfg = tmp_path / "lid.toml"
    cfg.write_text('frames = false\n[[workspace.boxes]]\nname = "lid"\nmin_m = [0.3, -0.3, 1.40]\n'
                   'max_m = [0.9, 0.3, 1.45]\n')
    rec, ds = tmp_path / "rec", tmp_path / "ds"
    assert main(["simulate", "--episodes", "1", "--seed", "2", "--config", str(cfg), "--out", str(rec),
                 "--quiet"]) == 0
    assert main(["ingest", str(rec), "--out", str(ds), "--quiet"]) == 0
    assert main(["report", str(ds), "--out", str(tmp_path / "rep"), "--quiet"]) == 0
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "obstacle lid (ball over it)" in page and "Shaded: the height range of each workspace obstacle" in page


def test_relabel_and_fit_do_not_take_a_deployment_run_for_palm_catch_juggle(ferry_run, tmp_path, capsys):
    """Not done yet for N behaviours: both say so instead of replaying the recorded thresholds."""
    _path, _mcap, ds = ferry_run
    assert main(["estimate", ds.path, "--quiet"]) == 0
    assert main(["relabel", ds.path, "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "ran a deployment file of N behaviours" in err and "not relabelled" in err
    assert main(["fit", ds.path, "--out", str(tmp_path / "th.json")]) != 0
    err = capsys.readouterr().err
    assert "every run ran a deployment file" in err and not (tmp_path / "th.json").exists()
