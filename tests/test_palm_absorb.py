"""Palm's absorbing term (pipeline.mirror.absorb_into; deployment keys absorb_kappa and
absorb_window_m): a ball dropped onto the passive palm against the closed
form of its bounce-down, the absorbing palm bringing the same ball to rest sooner, the
term's rate against the chain rule, and the file's validation of the keys.

Closed form (SCIENCE.md "Ball flight and impacts"): a ball dropped from h onto a fixed level
blade lands after t0 = sqrt(2 h / g) at v0 = g t0 and leaves each impact at alpha times its
speed, so impact k + 1 follows impact k after 2 alpha^(k+1) v0 / g; the infinite series sums
to t0 (1 + alpha) / (1 - alpha). The model ends it: an impact slower than rest_speed_mps
(relative normal speed) is resting contact, so the landing is at impact K, the first with
alpha^K v0 < rest_speed, t0 + 2 v0 / g * alpha (1 - alpha^K) / (1 - alpha); the ideal series is
longer by the tail, at most 2 rest_speed / (g (1 - alpha)).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from pipeline.camera import default_stereo
from pipeline.controller import deployment_law
from pipeline.deployment import BehaviourSpec, DeploymentSpec, dump_deployment, load_deployment
from pipeline.errors import DeploymentError
from pipeline.mirror import absorb_into
from pipeline.params import Physics, config_from_dict
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LANDING
from pipeline.simulator import EpisodeRunner

from palm_catch_doc import palm_catch_doc  # tests/palm_catch_doc.py

PH = Physics()
G, R, ALPHA, REST = PH.gravity_mps2, PH.ball_radius_m, PH.restitution, PH.rest_speed_mps
GOAL = (0.6, 0.0, 0.0)


def drop(h_m: float, x_m: float = GOAL[0], **absorb):
    """A ball dropped from rest at (x_m, 0), its lowest point h_m above the impact plane, onto
    a palm-only deployment (goal GOAL), perfect sensing: (outcome, landing time [s], bounce
    speeds |vn| [m/s], truth)."""
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": 6.0}})
    palm = BehaviourSpec("palm", "palm", GOAL, 0.35, 0.25, follow_through_tau_s=0.15, task_goal=True, **absorb)
    law = deployment_law(DeploymentSpec((palm,)), cfg.deployment, cfg.physics, cfg.robot)
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(0),
                        initial=np.array([x_m, GOAL[1], h_m + R, 0.0, 0.0, 0.0]), perfect_sensing=True)
    truth, imps = [], []
    for seg in run.segments():
        truth.append(seg.truth)
        imps.append(seg.truth_impacts)
    truth, imps = np.concatenate(truth), np.concatenate(imps)
    land = imps["t_s"][imps["kind"] == IMPACT_LANDING]
    return run.result().outcome, float(land[0]), -imps["vn_rel_mps"][imps["kind"] == IMPACT_BOUNCE], truth


def closed_form_landing(h_m: float) -> tuple[float, int]:
    """(landing time [s], bounces) of the model's bounce-down on a fixed level blade."""
    t0 = math.sqrt(2.0 * h_m / G)
    v0 = G * t0
    k = 0
    while v0 * ALPHA ** k >= REST:
        k += 1
    return t0 + 2.0 * v0 / G * ALPHA * (1.0 - ALPHA ** k) / (1.0 - ALPHA), k


@pytest.mark.parametrize("h_m", [0.3, 1.0])
def test_the_passive_palm_bounces_the_ball_down_as_the_closed_form(h_m):
    outcome, t_land, speeds, _truth = drop(h_m)
    t_cf, bounces = closed_form_landing(h_m)
    assert outcome == "success"
    assert len(speeds) == bounces
    assert t_land == pytest.approx(t_cf, abs=2e-3)
    ideal = math.sqrt(2.0 * h_m / G) * (1.0 + ALPHA) / (1.0 - ALPHA)
    assert 0.0 < ideal - t_land <= 2.0 * REST / (G * (1.0 - ALPHA)) + 2e-3
    np.testing.assert_allclose(speeds[1:] / speeds[:-1], ALPHA, rtol=1e-3)  # the fixed blade: alpha per bounce


@pytest.mark.parametrize("h_m", [0.3, 1.0])
def test_the_absorbing_palm_brings_the_same_ball_to_rest_sooner(h_m):
    _o, t_passive, _s, _t = drop(h_m)
    outcome, t_land, speeds, truth = drop(h_m, absorb_kappa=0.41, absorb_window_m=0.2)
    assert outcome == "success"
    assert t_land < 0.7 * t_passive and t_passive - t_land > 0.4, (t_land, t_passive)
    # the first impact leaves the ball slower than the passive palm's alpha: the blade moved down with it
    assert speeds[1] / speeds[0] < ALPHA - 0.2, speeds[:3]
    # and the blade is back at the passive palm's level pose at the goal height once the ball rests
    end = truth[-1]
    assert abs(end["q_rad"][1]) < 0.005 and abs(end["pos_m"][2] - R) < 0.005


@pytest.mark.parametrize("x_m", [0.85, 0.9])
def test_off_the_goal_radius_the_absorbing_blade_meets_the_ball_coming_down_not_rising(x_m):
    """A ball dropped 0.25-0.3 m beyond the goal radius: the palm's radial gain has tilted the
    blade, whose surface under the ball stands several cm above the impact plane. The term
    measures its window from that blade, so at the first impact the blade moves down with
    the ball (the impact's relative speed below the free fall's, the rebound below alpha)
    and the ball is palmed, as by the passive palm. (With the window measured from the
    level impact plane the blade rose into the ball here at +0.4 m/s and sent it out of
    reach: the review of 591484c.)"""
    outcome_p, _t, speeds_p, _tr = drop(1.0, x_m)
    outcome, _t, speeds, _tr = drop(1.0, x_m, absorb_kappa=0.41, absorb_window_m=0.2)
    assert outcome_p == "success" and outcome == "success"
    assert speeds[0] < speeds_p[0] - 0.3, (speeds[:2], speeds_p[:2])   # the blade moving down at the impact
    assert speeds[1] / speeds[0] < ALPHA - 0.2, speeds[:3]


def _flight(b, t):
    x, y, z, vx, vy, vz = b
    return np.array([x + vx * t, y + vy * t, z + vz * t - 0.5 * G * t * t, vx, vy, vz - G * t])


def _term(b, **kw):
    q, qd = np.zeros(3), np.zeros(3)
    absorb_into(np.asarray(b, float), kw.get("k", 0.33), kw.get("h", 0.2), PH, q, qd)
    return q, qd


def test_the_term_rate_is_its_derivative_along_the_flight_and_it_acts_only_on_a_falling_ball_near_the_blade():
    for b in ([0.6, 0.0, R + 0.1, 0.0, 0.0, -1.5], [0.55, 0.05, R + 0.03, 0.2, -0.1, -2.0],
              [0.7, -0.1, R + 0.15, -0.3, 0.2, -2.5], [0.6, 0.0, R + 0.05, 0.0, 0.0, -2.2]):
        b = np.array(b)
        q, qd = _term(b)
        assert q[0] == 0.0 and q[2] == 0.0 and q[1] > 0.0  # elevation only, raised to meet the ball
        dt = 1e-6
        fd = (_term(_flight(b, dt))[0][1] - _term(_flight(b, -dt))[0][1]) / (2 * dt)
        assert qd[1] == pytest.approx(fd, rel=1e-5, abs=1e-9)
    assert not _term([0.6, 0.0, R + 0.1, 0.0, 0.0, 1.0])[0].any()     # rising
    assert not _term([0.6, 0.0, R + 0.1, 0.0, 0.0, -0.1])[0].any()    # its apex below the window (or at rest)
    # the weight: half at an apex of 1.5 windows, full from 2
    vz = -math.sqrt(2 * G * (0.3 - 0.1))
    half, full = _term([0.6, 0.0, R + 0.1, 0.0, 0.0, vz])[0][1], _term([0.6, 0.0, R + 0.1, 0.0, 0.0, -5.0])[0][1]
    assert half == pytest.approx(0.5 * full, rel=1e-9)
    assert not _term([0.6, 0.0, R + 0.25, 0.0, 0.0, -2.0])[0].any()   # above the window
    assert not _term([0.6, 0.0, R - 0.01, 0.0, 0.0, -2.0])[0].any()   # at or below the impact plane
    # at the plane the blade is level and moves down at kappa_a times the ball's speed (the normal there)
    q, qd = _term([0.6, 0.0, R + 1e-9, 0.0, 0.0, -3.0])
    assert abs(q[1]) < 1e-8 and 0.6 * qd[1] == pytest.approx(0.33 * -3.0, rel=1e-6)
    # the blade never outruns the ball: its height at the ball's radius stays below the ball's
    for zr in np.linspace(1e-4, 0.2, 50):
        assert 0.6 * _term([0.6, 0.0, R + zr, 0.0, 0.0, -3.0], k=0.9)[0][1] < zr


def _doc(palm_extra=None, catch_extra=None) -> str:
    return palm_catch_doc(0.35, 0.25, palm_extra, catch_extra)


def test_the_absorb_keys_are_palms_validated_and_left_out_of_a_file_at_their_defaults():
    spec = load_deployment(_doc({"absorb_kappa": 0.3, "absorb_window_m": 0.15}))[0]
    palm = spec.behaviours[0]
    assert (palm.absorb_kappa, palm.absorb_window_m) == (0.3, 0.15)
    assert load_deployment(dump_deployment(spec))[0] == spec
    plain = load_deployment(_doc())[0]
    assert plain.behaviours[0].absorb_kappa == 0.0
    assert "absorb" not in dump_deployment(plain)  # today's files dump as before
    for extra, match in (({"absorb_kappa": 1.5}, r"absorb_kappa': expected a number in \[0.0, 0.9\]"),
                         ({"absorb_kappa": -0.1}, "absorb_kappa"),
                         ({"absorb_window_m": 0.0}, "absorb_window_m"),
                         ({"absorb_window_m": "high"}, "absorb_window_m': expected a number")):
        with pytest.raises(DeploymentError, match=match):
            load_deployment(_doc(extra))
    with pytest.raises(DeploymentError, match=r"absorb_kappa' \(catch\) is unknown for a catch"):
        load_deployment(_doc(catch_extra={"absorb_kappa": 0.2}))


def test_the_search_moves_palms_absorption_from_zero():
    from pipeline import deploy as dp
    from pipeline.params import Robot

    spec = load_deployment(_doc())[0]
    space = dp.search_space(spec)
    lo, hi = space["palm.absorb_kappa"]
    assert lo == 0.0 < hi and "palm.absorb_window_m" in space and "catch.absorb_kappa" not in space
    assert dp.base_point(spec, Robot())["palm.absorb_kappa"] == 0.0
    c = dp.candidate(spec, {"palm.absorb_kappa": 0.25})
    assert c.behaviours[0].absorb_kappa == 0.25 and '"absorb_kappa": 0.25' in dump_deployment(c)
    doc = copy.deepcopy(json.loads(_doc()))
    assert load_deployment(json.dumps(doc))[0] == dp.candidate(spec, {"palm.absorb_kappa": 0.0})


def _term_on(b, q0, qd0, k=0.33, h=0.2):
    q, qd = np.array(q0, float), np.array(qd0, float)
    absorb_into(np.asarray(b, float), k, h, PH, q, qd)
    return q - q0, qd - qd0


def test_on_a_tilted_blade_the_window_is_measured_from_the_blade_and_the_rate_follows_the_gap():
    """The palm law's output q tilts the blade (radial error) and qd moves it: the term's
    gap is n.p - r to that blade, not the height over the level impact plane. On a tilted
    still blade its rate is the derivative of its offset along the flight (exact: the
    approach energy is constant there); on a tilted moving blade (q advancing at qd) the
    same within the weight's neglected rate; a ball just above the tilted blade gets no
    offset and the blade moving down at kappa_a times the ball's approach speed."""
    from pipeline.robot import blade_normal

    q0, still, moving = np.array([0.02, 0.09, -0.04]), np.zeros(3), np.array([0.1, -0.4, 0.3])
    dt = 1e-6
    for b in ([0.85, 0.02, R + 0.16, 0.1, 0.0, -2.5], [0.8, -0.05, R + 0.12, -0.2, 0.1, -3.0]):
        b = np.array(b)
        n = blade_normal(*q0)
        assert 0.0 < n @ b[:3] - R < 0.2 < b[2] - R + 0.2   # inside the window above the tilted blade
        for qd0, rel in ((still, 1e-5), (moving, 3e-2)):   # moving: an approximate rate (1.2 and 2.3 % on these states)
            off, rate = _term_on(b, q0, qd0)
            assert off[1] != 0.0 and off[0] == 0.0 and off[2] == 0.0
            fd = (_term_on(_flight(b, dt), q0 + qd0 * dt, qd0)[0][1]
                  - _term_on(_flight(b, -dt), q0 - qd0 * dt, qd0)[0][1]) / (2 * dt)
            assert rate[1] == pytest.approx(fd, rel=rel), (qd0, rate[1], fd)
    # a ball 1e-9 m above the tilted blade, well above the level plane: no offset, blade moving down
    n = blade_normal(*q0)
    p = np.array([0.85, 0.0, 0.0])
    p[2] = (R + 1e-9 - n[0] * p[0] - n[1] * p[1]) / n[2]
    assert p[2] - R > 0.05                                      # the old rule would see it 5+ cm up
    b = np.concatenate((p, [0.0, 0.0, -3.0]))
    off, rate = _term_on(b, q0, still)
    rho = math.hypot(p[0], p[1])
    assert abs(off[1]) < 1e-8 and rate[1] * rho == pytest.approx(0.33 * (n @ b[3:]), rel=1e-6)
