"""The passive bounce off the held blade (issue 14, the beam task's one ball-beam hit).

Seed 1415, throw 238 of the far-side benchmark: a low throw met the blade waiting at the
far-side ready pose 4 ms after the ferry had started on the observer's first estimate; the
blade, caught moving by the servo, gave a weak rebound that flew into the beam. From a hold
the safe rule now leaves a ball that will meet the held blade within the servo's settling
time to bounce off it still (safety.meets_held_blade). Closed forms for the still-blade
contact and the window; the switching rule on constructed states; the episode itself.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline import camera as cam
from pipeline.controller import deployment_law
from pipeline.deployment import load_deployment
from pipeline.params import Physics, Robot, config_from_toml
from pipeline.physics import servo_state
from pipeline.readypose import (choose_ready_pose, passive_bounce_hits, score_pose, still_blade_contact,
                                throw_grid)
from pipeline.robot import blade_frame_into
from pipeline.safety import choose_safe_behaviour, passive_window_s, safety_boxes
from pipeline.simulator import EpisodeRunner, draw_throw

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


def _rule(b, prev):
    law = deployment_law(FITTED, CFG.deployment, CFG.physics, CFG.robot, boxes=CFG.workspace.array())
    st = law.new_state()
    st["behaviour"][0] = prev
    table = law.rule.table
    return choose_safe_behaviour(np.asarray(b, float), table, law.deployment, law.physics, law.robot, law.limits,
                                 law.boxes, st[0]), table


def test_from_a_hold_a_ball_about_to_meet_the_held_blade_is_left_to_bounce_off_it():
    # throw 238's first estimate (1415): 2 cm above the waiting blade, falling at 1.6 m/s
    b = np.array([0.674, 0.407, 0.229, 0.272, -0.305, -1.618])
    t, *_ = _contact(READY, b)
    assert 0.0 < t < passive_window_s(ROBOT)
    held, table = _rule(b, -1)
    assert held == -1                                        # HOLD: the blade stays still for the bounce
    ferry = [i for i in range(table.shape[0]) if table[i]['ferry'] == 1][0]
    assert _rule(b, ferry)[0] == ferry                      # not from a hold: the rule as before
    high = b.copy()
    high[2] += 0.15                                         # 0.08 s from the blade: outside the window
    assert _contact(READY, high)[0] > passive_window_s(ROBOT)
    assert _rule(high, -1)[0] == ferry
    # without boxes the rule does not apply (a free workspace: nothing for a rebound to hit)
    law = deployment_law(FITTED, CFG.deployment, CFG.physics, CFG.robot)
    st = law.new_state()
    assert choose_safe_behaviour(b, law.rule.table, law.deployment, law.physics, law.robot, law.limits, law.boxes,
                                 st[0]) >= 0


def test_a_ball_resting_on_the_held_blade_is_not_held_for():
    """review12b 3: the rule's own HOLD met its own condition for a ball on the blade (an
    estimate 0.5-4 mm over the held ready blade, at rest: contact in 10-29 ms), so no safe
    behaviour would ever start; a ball closing slower than bat.ON_BLADE_SPEED_MPS is on the
    blade, not about to bounce, and the rule is as without the passive bounce."""
    from pipeline.bat import ON_BLADE_SPEED_MPS
    from pipeline.robot import blade_frame_into

    F = np.empty((3, 3))
    blade_frame_into(READY[0], READY[1], READY[2], F)
    for h in (0.0005, 0.001, 0.003, 0.004):
        b = np.concatenate((0.5 * F[0] + (R + h) * F[2], np.zeros(3)))
        t, F2, _p, v = _contact(READY, b)
        assert 0.0 < t < passive_window_s(ROBOT) and -(F2[2] @ v) < ON_BLADE_SPEED_MPS  # met, slowly
        held, table = _rule(b, -1)
        assert held >= 0, h                                   # a behaviour takes it: not held for
        assert held == _rule(b, held)[0]                      # the same row as when not from a hold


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
