"""Deployments of N behaviours: the file, backchaining over own goals, the live controller."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from ingest.deployment import read_deployment
from pipeline import camera as cam
from pipeline.composition import deployment_rule, prepares_graph, switching_rule
from pipeline.controller import Controller, control_law, deployment_law
from pipeline.deployment import default_deployment, dump_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.params import Deployment, Physics, Robot, SimConfig, Thresholds
from pipeline.simulator import EpisodeRunner

DEFAULT_FILE = "fixtures/deployment_default.json"


def _ferry() -> dict:
    """palm/catch/juggle at the goal (0.6, 0) plus a juggle that ferries the ball in from
    (0.6, -0.1) (listed first: the priority order is computed, not the file order)."""
    g = [0.6, 0.0, 0.0]
    return {"format": "dpp.deployment", "version": 1, "behaviours": [
        {"name": "juggle_far", "law": "juggle", "goal_m": [0.6, -0.1, 0.0], "apex_m": 0.6, "kappa1_kgpj": 0.05,
         "kp_radpm": 0.08, "kd_radspm": 0.06},
        {"name": "juggle", "law": "juggle", "goal_m": g, "apex_m": 0.8, "kappa1_kgpj": 0.05, "kp_radpm": 0.08,
         "kd_radspm": 0.06, "domain": {"phi_m": 0.12}},
        {"name": "catch", "law": "catch", "goal_m": g, "apex_m": 0.1, "kappa1_kgpj": 0.3, "kp_radpm": 0.3,
         "kd_radspm": 0.2, "domain": {"eta_jpkg": 9.0, "phi_m": 0.06, "kappa_mps": 0.25}},
        {"name": "palm", "law": "palm", "goal_m": g, "kp_radpm": 0.35, "kd_radspm": 0.25,
         "follow_through_tau_s": 0.15, "task_goal": True, "domain": {"eta_jpkg": 1.5}}]}


def test_default_file_is_the_thresholds_controller():
    f = read_deployment(DEFAULT_FILE)
    assert f.spec == default_deployment(Thresholds())
    a, b = deployment_law(f.spec).rule, switching_rule(Thresholds())
    assert a.table.tobytes() == b.table.tobytes()
    assert [x.name for x in a.order] == ["palm", "catch", "juggle"]
    rng = np.random.default_rng(5)
    c1, c2 = Controller(Thresholds()), Controller.of(deployment_law(f.spec))
    for k in range(400):
        bs = np.array([0.6, 0.0, 0.3, 0.0, 0.0, 0.0]) + rng.normal(0, [0.05, 0.05, 0.3, 0.2, 0.2, 2.0])
        o1, o2 = c1.step_ns(k * 1_000_000, k * 1_000_000, bs), c2.step_ns(k * 1_000_000, k * 1_000_000, bs)
        assert (o1.mode, o1.behaviour) == (o2.mode, o2.behaviour)
        assert o1.q_ref_rad.tobytes() == o2.q_ref_rad.tobytes() and o1.qd_ref_radps.tobytes() == o2.qd_ref_radps.tobytes()


def test_dump_load_round_trip():
    spec = load_deployment(json.dumps(_ferry()))[0]
    assert load_deployment(dump_deployment(spec))[0] == spec


def test_priority_and_prepares_are_computed_from_goals():
    spec = load_deployment(json.dumps(_ferry()))[0]
    rule = deployment_rule(spec)
    assert [b.name for b in rule.order] == ["palm", "catch", "juggle", "juggle_far"]
    assert rule.problems == ()
    g = prepares_graph(list(rule.order))
    assert g["juggle_far"] == ["juggle"]  # its goal is 0.1 m from the goal, inside juggle's phi < 0.12
    assert "catch" in g["juggle"] and "palm" in g["catch"]
    # moved out of juggle's domain, the ferry no longer prepares anything: the chain breaks
    doc = _ferry()
    doc["behaviours"][0]["goal_m"] = [0.6, -0.2, 0.0]
    rule = deployment_rule(load_deployment(json.dumps(doc))[0])
    assert any("juggle_far does not prepare juggle: goal phi" in p for p in rule.problems)


def test_ferry_brings_the_ball_home_through_every_behaviour():
    spec = load_deployment(json.dumps(_ferry()))[0]
    cfg = SimConfig(frames=False)
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, cam.default_stereo(cfg.cameras), law, np.random.default_rng(2),
                        initial=np.array([0.6, -0.16, 0.7, 0.0, 0.0, 0.0]), perfect_sensing=True)
    ctl = np.concatenate([s.control for s in run.segments()])
    assert run.result().outcome == "success"
    replay = Controller.of(law)
    seen = []
    for row in ctl:
        name = replay.step_ns(int(row["t_ns"]), int(row["estimate_t_ns"]), row["state"], bool(row["valid"])).behaviour
        if not seen or seen[-1] != name:
            seen.append(name)
    assert seen[0] == "juggle_far" and seen[-1] == "palm"
    assert {"juggle", "catch"} <= set(seen)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(version=2), "key 'version': expected 1"),
    (lambda d: d.update(extra=1), "key 'extra' is unknown"),
    (lambda d: d["behaviours"][0].pop("apex_m"), r"key 'behaviours\[0\].apex_m' \(juggle_far\) is missing"),
    (lambda d: d["behaviours"][3].update(apex_m=0.1), r"'behaviours\[3\].apex_m' \(palm\) is unknown"),
    (lambda d: d["behaviours"][1].update(law="swat"), r"'behaviours\[1\].law' \(juggle\): expected one of"),
    (lambda d: d["behaviours"][1].update(name="palm"), "unique name, got 'palm' twice"),
    (lambda d: d["behaviours"][1].update(task_goal=True), "exactly one behaviour with the task goal, got 2"),
    (lambda d: d["behaviours"][1]["domain"].update(phi_m=-1), r"'behaviours\[1\].domain.phi_m': expected a positive"),
    (lambda d: d["behaviours"][1]["domain"].update(rho=1), r"'behaviours\[1\].domain.rho' is unknown"),
    (lambda d: d["behaviours"][2].update(goal_m=[0.6, 0.0]), r"'behaviours\[2\].goal_m' \(catch\): expected \[x, y, z\]"),
    (lambda d: d["behaviours"][2].update(kp_radpm=True), r"'behaviours\[2\].kp_radpm': expected a number, got True"),
])
def test_bad_documents_name_the_key(edit, match):
    doc = copy.deepcopy(_ferry())
    edit(doc)
    with pytest.raises(DeploymentError, match=match):
        load_deployment(json.dumps(doc))


def test_non_standard_numbers_and_files(tmp_path):
    text = json.dumps(_ferry()).replace('"kp_radpm": 0.3,', '"kp_radpm": NaN,', 1)
    with pytest.raises(DeploymentError, match=r"behaviours\[2\].kp_radpm': expected a finite number, got NaN"):
        load_deployment(text)
    p = tmp_path / "bad.json"
    p.write_bytes(b"\xff")
    with pytest.raises(DeploymentError, match="bad.json: not UTF-8"):
        read_deployment(p)
    with pytest.raises(DeploymentError, match="missing.json: cannot read deployment file"):
        read_deployment(tmp_path / "missing.json")
    p.write_text("{}")
    with pytest.raises(DeploymentError, match="bad.json: key 'format' is missing"):
        read_deployment(p)


def test_thresholds_law_is_the_default_deployment_law():
    dep = Deployment(goal_x_m=0.55, goal_y_m=0.1, juggle_apex_m=0.7)
    th = Thresholds(2.0, 0.05, 0.3, 8.0)
    a = control_law(th, dep, Physics(), Robot())
    b = deployment_law(default_deployment(th, dep), dep, Physics(), Robot())
    assert a.rule.table.tobytes() == b.rule.table.tobytes() and a.deployment == b.deployment
    assert a.home_q_rad.tolist() == [math.atan2(0.1, 0.55), 0.0, 0.0]
