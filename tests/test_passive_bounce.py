"""The passive bounce off the held blade (issue 14, the beam task's one ball-beam hit).

Seed 1415, throw 238 of the far-side benchmark: a low throw met the blade waiting at the
far-side ready pose 4 ms after the ferry had started on the observer's first estimate; the
blade, caught moving by the servo, gave a weak rebound that flew into the beam. From a hold
the safe rule now leaves a ball that will meet the held blade within the servo's settling
time to bounce off it still, and the hold is a latch in the control state
(safety.passive_hold): it lets go only once the impact is past by measurement, when the
contact moves beyond the window, or at its time bound (review12b 1: deciding afresh on every
estimate, it let go on the observer's own early prediction of the bounce). Closed forms for
the still-blade contact and the window; the latch through the one control path (the live
Controller's control_step) on constructed estimates; the episodes themselves; the ready-pose
search (benchmarks/readypose_search.py, measured and not adopted).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import camera as cam
from pipeline.bat import ON_BLADE_SPEED_MPS
from pipeline.controller import Controller, deployment_law
from pipeline.deployment import load_deployment
from pipeline.params import Physics, Robot, config_from_toml
from pipeline.physics import restitute, servo_state, still_blade_contact
from pipeline.robot import blade_frame_into
from pipeline.safety import PASSIVE_FREE, PASSIVE_HELD, PASSIVE_SPENT, passive_window_s, safety_boxes
from pipeline.segments import IMPACT_BOUNCE, concat
from pipeline.simulator import EpisodeRunner, draw_throw

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from readypose_search import choose_ready_pose, passive_bounce_hits, score_pose, throw_grid  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PHYS, ROBOT = Physics(), Robot()
G, R, ALPHA = PHYS.gravity_mps2, PHYS.ball_radius_m, PHYS.restitution
CFG = dataclasses.replace(config_from_toml((ROOT / "fixtures/workspace_beam.toml").read_text(), "beam"), frames=False)
BOXES = safety_boxes(CFG.workspace.array())
FITTED = load_deployment((ROOT / "fixtures/deployment_ferry_far_fitted.json").read_text())[0]
READY = np.array(FITTED.ready_q_rad)
BLADE = (ROBOT.blade_s_min_m, ROBOT.blade_s_max_m, ROBOT.blade_half_width_m)


def _contact(q, b):
    F, p, v = np.empty((3, 3)), np.empty(3), np.empty(3)
    t = still_blade_contact(np.asarray(q, float), np.asarray(b, float), G, R, *BLADE, F, p, v)
    return t, F, p, v


def test_the_still_blade_contact_is_the_root_of_the_flight_on_the_blade_plane():
    # level blade: the ball centre comes down to z = r
    b = np.array([0.6, 0.0, 0.5, 0.1, 0.0, 0.3])
    t, _F, p, v = _contact([0.0, 0.0, 0.0], b)
    assert t == pytest.approx((0.3 + math.sqrt(0.09 + 2 * G * (0.5 - R))) / G, abs=1e-12)
    assert p[2] == pytest.approx(R, abs=1e-12) and v[2] == pytest.approx(0.3 - G * t, abs=1e-12)
    # the tilted ready pose: on the plane n . p = r, inside the rectangle, coming down onto it
    b = np.array([0.62, 0.44, 0.6, -0.1, 0.05, -0.5])
    t, F, p, v = _contact(READY, b)
    assert t > 0 and F[2] @ p == pytest.approx(R, abs=1e-12) and F[2] @ v < 0
    c = p - R * F[2]
    assert ROBOT.blade_s_min_m <= F[0] @ c <= ROBOT.blade_s_max_m and abs(F[1] @ c) <= ROBOT.blade_half_width_m
    # beside the rectangle (beyond its tip), and starting under the blade plane: not met
    assert _contact([0.0, 0.0, 0.0], [1.2, 0.0, 0.5, 0.0, 0.0, 0.0])[0] == -1.0
    assert _contact([0.0, 0.2, 0.0], [0.9, 0.0, 0.1, 0.0, 0.0, 0.0])[0] == -1.0


def test_the_window_is_the_servo_settling_time_to_five_percent():
    w = 2 * math.pi * ROBOT.servo_bandwidth_hz
    T = passive_window_s(ROBOT)
    assert T == pytest.approx(0.0302, abs=1e-4)
    q, _qd = servo_state(0.0, 0.0, 1.0, 0.0, w, T)  # a unit step of the reference, from rest
    assert 1.0 - q == pytest.approx(0.05, abs=1e-4)


LAW = deployment_law(FITTED, CFG.deployment, CFG.physics, CFG.robot, boxes=CFG.workspace.array())
NAMES = LAW.behaviour_names
FERRY = next(NAMES[i] for i in range(len(NAMES)) if LAW.rule.table[i]["ferry"] == 1)
MS = 1_000_000  # ns


def _step(c, t_ms: float, b, e_ms: float) -> str:
    """One step of the live controller (the one control path) at t_ms with the estimate b whose
    newest measurement is from e_ms; the behaviour that runs ("hold" for HOLD)."""
    return c.step_ns(round(t_ms * MS), round(e_ms * MS), np.asarray(b, float)).behaviour or "hold"


def _running(name: str) -> Controller:
    """A controller whose step before ran behaviour ``name`` (not from a hold)."""
    c = Controller.of(LAW)
    c.state["behaviour"][0] = NAMES.index(name)
    return c


# throw 238's first valid estimate (seed 1415, at 0.117 s): 2 cm above the waiting blade, falling at 1.6 m/s
B238 = np.array([0.674, 0.407, 0.229, 0.272, -0.305, -1.618])


def _still_rebound(b, dt_after: float) -> np.ndarray:
    """The state dt_after [s] after b's bounce off the still blade at the ready pose (the
    observer's own prediction of that bounce: its blade constraint)."""
    t, F, p, v = _contact(READY, b)
    out = restitute(v.copy(), np.zeros(3), F[2].copy(), ALPHA)
    q = p + out * dt_after
    q[2] -= 0.5 * G * dt_after ** 2
    return np.concatenate((q, out - np.array([0.0, 0.0, G * dt_after])))


def test_from_a_hold_a_ball_about_to_meet_the_held_blade_is_left_to_bounce_off_it():
    t, *_ = _contact(READY, B238)
    assert 0.0 < t < passive_window_s(ROBOT)
    c = Controller.of(LAW)
    assert _step(c, 117.0, B238, 100.0) == "hold"          # HOLD: the blade stays still for the bounce
    assert c.state["passive"][0] == PASSIVE_HELD
    assert c.state["passive_t_ns"][0] == 117 * MS + round(t * 1e9)
    assert _step(_running(FERRY), 117.0, B238, 100.0) == FERRY  # not from a hold: the rule as before
    high = B238.copy()
    high[2] += 0.15                                         # 0.08 s from the blade: outside the window
    assert _contact(READY, high)[0] > passive_window_s(ROBOT)
    assert _step(Controller.of(LAW), 117.0, high, 100.0) == FERRY
    # without boxes the rule does not apply (a free workspace: nothing for a rebound to hit)
    free = Controller.of(deployment_law(FITTED, CFG.deployment, CFG.physics, CFG.robot))
    assert _step(free, 117.0, B238, 100.0) != "hold"


def test_the_hold_is_not_let_go_on_the_observers_own_early_prediction_of_the_bounce():
    """review12b 1: when the estimate puts the bounce before the true one, the next estimates
    already rise off the blade (the observer's blade constraint bounced its prediction) while
    the ball is still above it; deciding afresh, the rule started the ferry there (11 of the
    24 held throws of seed 1416, 1.8-15 ms before the true impact). The latch lets go only on
    an estimate whose newest measurement is after the predicted contact."""
    t, *_ = _contact(READY, B238)
    c = Controller.of(LAW)
    assert _step(c, 117.0, B238, 100.0) == "hold"
    contact_ms = 117.0 + 1e3 * t
    rising = _still_rebound(B238, 0.002)
    assert _step(Controller.of(LAW), contact_ms + 2, rising, 100.0) == FERRY  # deciding afresh: the ferry
    for k in range(1, 25):                                  # every step up to a frame taken after the contact
        e_ms = 100.0 if contact_ms + k < 134.0 else 117.0   # the newest measurements: before the contact
        assert _step(c, contact_ms + k, _still_rebound(B238, k / 1e3), e_ms) == "hold", k
    # a rebound straight up, which would come down onto the blade again 0.2 s later: not a contact to wait for
    up = _still_rebound(B238, 0.002)
    up[3:5] = 0.0
    up[5] = 1.0
    t_up, *_ = _contact(READY, up)
    assert t_up > passive_window_s(ROBOT)
    assert _step(c, contact_ms + 24.5, up, 117.0) == "hold"
    # a frame taken 1 ms after the predicted contact: the rebound is measured, the rule decides on it
    assert _step(c, contact_ms + 25, _still_rebound(B238, 0.025), contact_ms + 1) == FERRY
    assert c.state["passive"][0] == PASSIVE_FREE


def test_a_later_contact_keeps_the_hold_and_one_beyond_the_window_ends_it():
    t, *_ = _contact(READY, B238)
    c = Controller.of(LAW)
    assert _step(c, 117.0, B238, 100.0) == "hold"
    later = B238.copy()
    later[2] += 0.01                                        # a new frame: the ball 1 cm higher, the contact later
    t2, *_ = _contact(READY, later)
    assert t2 > t and 0.0 < t2 < passive_window_s(ROBOT)
    assert _step(c, 118.0, later, 110.0) == "hold"
    assert c.state["passive_t_ns"][0] == 118 * MS + round(t2 * 1e9)
    # an estimate rising off the blade, measured after the first predicted contact but before the new one: held
    assert _step(c, 140.0, _still_rebound(B238, 0.005), 117.0 + 1e3 * t + 1) == "hold"
    high = B238.copy()
    high[2] += 0.15                                         # the contact 80 ms away: the blade has time
    assert _step(c, 141.0, high, 130.0) == FERRY
    assert c.state["passive"][0] == PASSIVE_FREE


def test_the_hold_is_bounded_by_the_oldest_usable_estimate_after_the_predicted_contact():
    """An estimate that closes on the blade for ever (none does in flight; the bound is what
    makes the hold end whatever the observer says): held until the first predicted contact
    plus max_estimate_age_s, then the rule decides; no new latch until a behaviour has run."""
    t, *_ = _contact(READY, B238)
    c = Controller.of(LAW)
    assert _step(c, 117.0, B238, 100.0) == "hold"
    end_ns = 117 * MS + round(t * 1e9) + LAW.max_age_ns
    assert c.state["passive_end_ns"][0] == end_ns
    k = 118
    while k * MS < end_ns:
        assert _step(c, k, B238, k - 17) == "hold", k
        k += 1
    assert _step(c, k, B238, k - 17) == FERRY                # the bound: the rule as without the latch
    assert c.state["passive"][0] == PASSIVE_FREE              # a behaviour ran: the latch may start again
    d = Controller.of(LAW)
    d.state["passive"][0] = PASSIVE_SPENT                   # spent, still holding: no new latch
    assert _step(d, 117.0, B238, 100.0) == FERRY
    c.reset()
    assert c.state["passive"][0] == PASSIVE_FREE and _step(c, 117.0, B238, 100.0) == "hold"


def test_a_ball_resting_on_the_held_blade_is_not_held_for():
    """review12b 3: the rule's own HOLD met its own condition for a ball on the blade (an
    estimate 0.5-4 mm over the held ready blade, at rest: contact in 10-29 ms), so no safe
    behaviour would ever start; a ball closing slower than bat.ON_BLADE_SPEED_MPS is on the
    blade, not about to bounce, and the rule is as without the passive bounce."""
    F = np.empty((3, 3))
    blade_frame_into(READY[0], READY[1], READY[2], F)
    for h in (0.0005, 0.001, 0.003, 0.004):
        b = np.concatenate((0.5 * F[0] + (R + h) * F[2], np.zeros(3)))
        t, F2, _p, v = _contact(READY, b)
        assert 0.0 < t < passive_window_s(ROBOT) and -(F2[2] @ v) < ON_BLADE_SPEED_MPS  # met, slowly
        held = _step(Controller.of(LAW), 500.0, b, 480.0)
        assert held != "hold", h                              # a behaviour takes it: not held for
        assert held == _step(_running(held), 500.0, b, 480.0)  # the same row as when not from a hold


def _episode(seed: int, ep: int):
    init = draw_throw(CFG, np.random.default_rng([seed, ep, 1]), (0.6, 0.42), 0.06)
    run = EpisodeRunner(CFG, cam.default_stereo(CFG.cameras), LAW, np.random.default_rng([seed, ep]), episode=ep,
                        initial=init)
    segs = list(run.segments())
    modes, imp = concat(segs, "modes"), concat(segs, "truth_impacts")
    return run.result(), modes["t_s"][modes["behaviour"] >= 0], imp[imp["kind"] == IMPACT_BOUNCE]["t_s"]


def test_throw_238_of_seed_1415_is_brought_to_rest_without_hitting_the_beam():
    # bench_workspace.py's throw 238 (--seed 1415 --centre 0.6 0.42 --radius 0.06): before the passive
    # bounce rule it ended hit_obstacle (the beam's top at 0.345 s) after one blade impact
    init = draw_throw(CFG, np.random.default_rng([1415, 238, 1]), (0.6, 0.42), 0.06)
    law = deployment_law(FITTED, CFG.deployment, CFG.physics, CFG.robot, boxes=CFG.workspace.array())
    run = EpisodeRunner(CFG, cam.default_stereo(CFG.cameras), law, np.random.default_rng([1415, 238]), episode=238,
                        initial=init)
    for _ in run.segments():
        pass
    res = run.result()
    assert res.outcome == "success", res


def test_throw_128_of_seed_1416_is_held_until_its_true_impact():
    """review12b 1's largest early release: seed 1416, throw 128 of the far-side benchmark (the
    same draws as bench_workspace.py --seed 1416 --centre 0.6 0.42 --radius 0.06). The first
    estimates met the waiting blade within the window; the observer's prediction bounced at
    0.131 s, the true impact came at 0.146 s, and deciding afresh on the rising estimate the
    rule started the ferry 15 ms before it. Latched, the first behaviour starts after it."""
    res, ran, bounces = _episode(1416, 128)
    assert len(bounces) and len(ran), res
    assert ran[0] > bounces[0], (float(ran[0]), float(bounces[0]), res)


def test_a_passive_rebound_towards_a_box_is_counted_and_one_away_from_it_is_not():
    box = safety_boxes(np.array([[0.3, -0.5, -0.8, 1.1, -0.15, 0.05]]))  # a low bar 15 cm to the right of the arm
    f = np.array([0.0, 0.5, 1.0])
    towards = np.array([0.6, -0.05, 0.1, 0.0, -0.3, 0.0])  # meets the level blade at y -0.088, 4 cm from the inflated bar
    away = np.array([0.6, -0.05, 0.1, 0.0, 0.3, 0.0])
    # the rebounds 0.5 and 1 of restitution reach the bar; the one of 0 rolls along the blade
    assert passive_bounce_hits(np.zeros(3), towards, G, R, ALPHA, *BLADE, box, f) == 2
    assert passive_bounce_hits(np.zeros(3), away, G, R, ALPHA, *BLADE, box, f) == 0
    assert passive_bounce_hits(np.zeros(3), np.array([1.3, 0, 0.4, 0, 0, 0]), G, R, ALPHA, *BLADE, box, f) == -1
    # a blade raised 0.2 rad sends a drop back along the arm, towards the base; rolled -0.3 rad its
    # normal leans to +y, away from the bar, and the same drop's rebounds clear it
    bar = safety_boxes(np.array([[0.3, -0.5, -0.8, 1.1, -0.12, 0.05]]))
    F = np.empty((3, 3))
    blade_frame_into(-0.25, 0.2, -0.3, F)
    assert F[2, 1] > 0
    drop = np.array([0.6, -0.1, 0.5, 0.0, -0.1, 0.0])
    assert passive_bounce_hits(np.array([-0.25, 0.2, 0.0]), drop, G, R, ALPHA, *BLADE, bar, f) > 0
    assert passive_bounce_hits(np.array([-0.25, 0.2, -0.3]), drop, G, R, ALPHA, *BLADE, bar, f) == 0


def test_the_far_side_ready_pose_and_the_pose_whose_passive_bounces_all_clear_the_beam():
    grid = throw_grid((0.6, 0.42), 0.06, CFG.throw)
    assert len(grid) == 17 * 4 * 4 * 9
    met, failing = score_pose(READY, grid, PHYS, ROBOT, BOXES)
    assert met > 0.8 * len(grid) and failing > 0.5 * met  # the shipped pose: most rebounds head for the beam
    best, best_met, table = choose_ready_pose(grid, PHYS, ROBOT, BOXES, [0.61, 0.7], [0.25], [0.0, -0.5], READY)
    assert best is not None and best.tolist() == [0.7, 0.25, -0.5] and score_pose(best, grid, PHYS, ROBOT, BOXES)[1] == 0
    assert best_met == score_pose(best, grid, PHYS, ROBOT, BOXES)[0] < met
