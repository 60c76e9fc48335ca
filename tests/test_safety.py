"""Safe domains, the reach model, containment and outward pokes (issue 14 items 3-4)."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from pipeline import camera as cam
from pipeline.behaviours import behaviour_table
from pipeline.composition import deployment_rule
from pipeline.controller import CONTROL_STATE_DTYPE, Controller, deployment_law
from pipeline.deployment import BehaviourSpec, default_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.params import Deployment, Physics, Robot, SimConfig, Thresholds, config_from_dict
from pipeline.reach import escaping, reachable, time_to_plane
from pipeline.safety import SAFETY_MARGIN_M, behaviour_is_safe, safety_boxes
from pipeline.simulator import EpisodeRunner

PHYS, ROBOT, DEP = Physics(), Robot(), Deployment()
LIMITS = np.array([ROBOT.phi_max_rad, ROBOT.theta_max_rad, ROBOT.psi_max_rad])


def _safe_default() -> "object":
    spec = default_deployment(Thresholds())
    return dataclasses.replace(spec, behaviours=tuple(dataclasses.replace(b, safe=True) for b in spec.behaviours))


def _juggle_row():
    spec = _safe_default()
    return behaviour_table([b for b in spec.behaviours if b.name == "juggle"])[0]


def test_time_to_plane_closed_form():
    g, r = 9.81, 0.02
    assert time_to_plane(0.02, -1.0, g, r) == 0.0
    z, vz = 1.0, 0.5
    t = time_to_plane(z, vz, g, r)
    assert z + vz * t - 0.5 * g * t * t == pytest.approx(r, abs=1e-12) and t > 0


def test_reach_boundaries():
    m = 0.05
    assert reachable(0.6, 0.0, ROBOT, m)
    assert not reachable(0.36, 0.0, ROBOT, m) and not reachable(0.97, 0.0, ROBOT, m)
    assert not reachable(-0.01, 0.6, ROBOT, m) and reachable(0.0, 0.6, ROBOT, 0.0)
    # at rest at the goal: not escaping; moving outward at 0.5 m/s with a 0.5 m apex: escaping
    assert not escaping(np.array([0.6, 0, 0.02, 0, 0, 0]), 0.5, ROBOT, 9.81, 0.02, m)
    assert escaping(np.array([0.6, 0, 0.5, 0.5, 0, 0]), 0.5, ROBOT, 9.81, 0.02, m)


def test_flight_into_a_box_is_unsafe_and_clear_flight_is_safe():
    row = _juggle_row()
    sc = np.zeros(1, CONTROL_STATE_DTYPE)[0]
    b = np.array([0.6, 0.0, 0.8, 0.0, 0.3, 0.0])  # drifts +y: 0.4 s to the blade plane, y -> 0.12
    wall = safety_boxes(np.array([[0.3, 0.08, 0.3, 1.0, 0.12, 0.9]]))  # a wall in that flight, above the blade
    far = safety_boxes(np.array([[0.3, 0.5, 0.3, 1.0, 0.55, 0.9]]))
    assert not behaviour_is_safe(b, row, DEP, PHYS, ROBOT, LIMITS, wall, sc)
    assert behaviour_is_safe(b, row, DEP, PHYS, ROBOT, LIMITS, far, sc)
    assert behaviour_is_safe(b, row, DEP, PHYS, ROBOT, LIMITS, np.zeros((0, 6)), sc)
    # the margin: a ball falling straight down beside a box whose face is 1 cm from the ball's
    # surface is unsafe (the box is inflated by 2 cm), 3 cm from it is safe
    down = np.array([0.6, 0.0, 0.8, 0.0, 0.0, 0.0])
    for gap, ok in ((0.01, False), (0.03, True)):
        lo = PHYS.ball_radius_m + gap
        box = safety_boxes(np.array([[0.3, lo, 0.2, 1.0, lo + 0.05, 0.9]]))
        assert behaviour_is_safe(down, row, DEP, PHYS, ROBOT, LIMITS, box, sc) is ok, gap
    assert SAFETY_MARGIN_M == 0.02


def test_paddle_sweep_into_a_box_is_unsafe():
    row = _juggle_row()
    sc = np.zeros(1, CONTROL_STATE_DTYPE)[0]
    b = np.array([0.6, 0.0, 0.6, 0.0, 0.0, 0.0])
    # a low box under the blade tip: the juggle pitches the blade down while the ball is high
    under_tip = safety_boxes(np.array([[0.9, -0.05, -0.3, 1.1, 0.05, -0.1]]))
    assert not behaviour_is_safe(b, row, DEP, PHYS, ROBOT, LIMITS, under_tip, sc)
    beside = safety_boxes(np.array([[0.9, 0.5, -0.3, 1.1, 0.6, -0.1]]))
    assert behaviour_is_safe(b, row, DEP, PHYS, ROBOT, LIMITS, beside, sc)


def test_controller_holds_where_no_safe_behaviour_applies():
    boxes = np.array([[0.3, 0.08, 0.3, 1.0, 0.12, 0.9]])
    b = np.array([0.6, 0.0, 0.8, 0.0, 0.3, 0.0])
    safe = Controller.of(deployment_law(_safe_default(), boxes=boxes))
    plain = Controller.of(deployment_law(default_deployment(Thresholds()), boxes=boxes))
    assert safe.step(0.0, 0.0, b).hold and safe.step(0.001, 0.001, b).behaviour == ""
    assert plain.step(0.0, 0.0, b).behaviour == "juggle"


def test_safe_deployment_has_no_paddle_collisions_at_the_beam():
    """The beam workspace, throws about the goal: the plain deployment swings the blade into
    the beam; the safe one never does (it holds instead)."""
    from dpp.resources import WORKSPACES, default_text
    from pipeline.params import config_from_toml

    cfg = dataclasses.replace(config_from_toml(default_text(WORKSPACES["beam"])), frames=False)
    calib = cam.default_stereo(cfg.cameras)
    out = {}
    for name, spec in (("safe", _safe_default()), ("plain", default_deployment(Thresholds()))):
        law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
        res = []
        for ep in range(40):
            run = EpisodeRunner(cfg, calib, law, np.random.default_rng([14, ep]), episode=ep)
            for _ in run.segments():
                pass
            res.append(run.result().outcome)
        out[name] = res
    assert out["safe"].count("paddle_collision") == 0
    assert out["plain"].count("paddle_collision") >= 4
    assert out["safe"].count("success") >= 25


def test_containing_behaviour_runs_first_and_only_when_escaping():
    spec = default_deployment(Thresholds())
    c = BehaviourSpec("contain", "juggle", (0.6, 0.0, 0.0), 0.15, 0.15, 0.5, 0.05, contain=True)
    spec = dataclasses.replace(spec, behaviours=spec.behaviours + (c,))
    rule = deployment_rule(spec)
    assert [b.name for b in rule.order] == ["contain", "palm", "catch", "juggle"] and rule.problems == ()
    ctl = Controller.of(deployment_law(spec))
    assert ctl.step(0.0, 0.0, np.array([0.6, 0.0, 0.5, 0.0, 0.0, 0.0])).behaviour == "catch"
    assert ctl.step(0.001, 0.001, np.array([0.6, 0.0, 0.5, 0.6, 0.0, 0.0])).behaviour == "contain"
    assert ctl.step(0.002, 0.002, np.array([0.97, 0.0, 0.5, 0.0, 0.0, 0.0])).behaviour == "contain"


def test_contain_is_refused_on_palm_and_margin_only_with_contain():
    doc = json.loads(open("fixtures/deployment_default.json").read())
    doc["behaviours"][0]["contain"] = True
    with pytest.raises(DeploymentError, match=r"behaviours\[0\].contain' \(palm\): expected a juggle, catch or bat"):
        load_deployment(json.dumps(doc))
    doc = json.loads(open("fixtures/deployment_default.json").read())
    doc["behaviours"][2]["reach_margin_m"] = 0.1
    with pytest.raises(DeploymentError, match="only a containing behaviour"):
        load_deployment(json.dumps(doc))


def test_outward_pokes_point_away_from_the_goal():
    cfg = config_from_dict({"frames": False, "pokes": {"rate_hz": 5.0, "outward": 1}})
    assert "outward" in cfg.to_dict()["pokes"]
    assert "outward" not in SimConfig().to_dict()["pokes"]  # recordings without it are unchanged
    calib = cam.default_stereo(cfg.cameras)
    run = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng(4), initial=np.array([0.7, 0.1, 0.8, 0, 0, 0]))
    segs = list(run.segments())
    pokes = np.concatenate([s.pokes for s in segs])
    truth = np.concatenate([s.truth for s in segs])
    assert len(pokes) >= 3
    goal = np.array([cfg.deployment.goal_x_m, cfg.deployment.goal_y_m])
    for t, dv in zip(pokes["t_s"], pokes["dv_mps"]):
        p = truth["pos_m"][max(np.searchsorted(truth["t_s"], t) - 1, 0), :2]
        out = p - goal
        # the direction is taken at the poke's tick; the truth sample is up to a frame older
        assert dv[0] * out[0] + dv[1] * out[1] > 0.9 * math.hypot(dv[0], dv[1]) * np.linalg.norm(out) - 0.01
