"""The online observer (pipeline/observer.py): track validity, revisable impacts, causality.

A ball falls onto the level blade at the goal (q = 0, normal +z), measured exactly at 60 Hz;
the filter calls are those the simulator makes.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline import observer as obs
from pipeline.physics import flight

G, R, ALPHA = 9.81, 0.02, 0.7
SIG, ACC = 0.012, 0.3
FRAME = 1.0 / 60.0
Q0, QD0 = np.zeros(3), np.zeros(3)
SMIN, SMAX, HW = 0.35, 1.0, 0.1


def truth(t: float, z0: float = 0.3, vz0: float = 0.0):
    p, v = flight(np.array([0.6, 0.0, z0]), np.array([0.05, 0.0, vz0]), t, G)
    return p, v


def new():
    """A fresh observer record array (recarray: fields as attributes)."""
    return obs.new_observer().view(np.recarray)


def tracked(n_frames: int, z0: float = 0.3):
    """An observer that has seen n_frames exact measurements of the falling ball."""
    arr = new()
    ob = arr[0]
    obs.start_track(ob, 0.0, truth(0.0, z0)[0], SIG, 2.0)
    for k in range(1, n_frames):
        obs.update_position(ob, k * FRAME, truth(k * FRAME, z0)[0], SIG, ACC, G, 0.15)
    return arr


def mic(ob, t_m):
    return obs.impact_reset(ob, t_m, Q0, QD0, G, R, ALPHA, 0.05, 0.03, SMIN, SMAX, HW, 0.05, ACC)


def impact_time(z0: float = 0.3) -> float:
    return math.sqrt(2 * (z0 - R) / G)


def test_valid_only_after_the_velocity_converged_then_until_the_track_is_lost():
    arr = new()
    ob = arr[0]
    obs.start_track(ob, 0.0, truth(0.0)[0], SIG, 2.0)
    assert ob.valid == 0
    obs.update_position(ob, FRAME, truth(FRAME)[0], SIG, ACC, G, 0.15)
    assert ob.valid == 0                       # two updates: velocity still unknown
    k = 2
    while ob.valid == 0 and k < 30:
        obs.update_position(ob, k * FRAME, truth(k * FRAME)[0], SIG, ACC, G, 0.15)
        k += 1
    assert ob.valid == 1 and k >= 3
    assert math.sqrt(ob.P[5, 5]) < 0.15
    assert ob.t_meas == (k - 1) * FRAME


def test_a_lone_measurement_off_the_prediction_is_dropped():
    """One measurement 10 cm off the prediction fails the innovation gate and is held
    back; the next one agrees with the prediction, so the held one was an outlier: dropped,
    the estimate and its covariance exactly as if it had never come, valid stays 1."""
    arr = tracked(12)
    ref = tracked(12)
    ob, rb = arr[0], ref[0]
    t = 12 * FRAME
    p, _v = truth(t)
    assert not obs.update_position(ob, t, p + np.array([0.0, 0.0, 0.10]), SIG, ACC, G, 0.15)
    assert ob.gate_held == 1 and ob.valid == 1
    t2 = 13 * FRAME
    assert obs.update_position(ob, t2, truth(t2)[0], SIG, ACC, G, 0.15)
    obs.update_position(rb, t2, truth(t2)[0], SIG, ACC, G, 0.15)
    assert ob.n_resets == 0 and ob.n_outliers == 1 and ob.gate_held == 0
    assert np.array_equal(ob.x, rb.x) and np.array_equal(ob.P, rb.P)


def test_two_measurements_off_the_prediction_widen_the_velocity_but_keep_the_track_valid():
    """Two measurements in a row 10 cm off the prediction: the model broke; both are
    applied, the first with the velocity variance widened (the filter follows the
    measurements faster), and valid stays 1 (the paddle is not frozen by a variance
    spike)."""
    arr = tracked(12)
    ob = arr[0]
    assert ob.valid == 1 and ob.n_resets == 0
    off = np.array([0.0, 0.0, 0.10])
    t = 12 * FRAME
    obs.update_position(ob, t, truth(t)[0] + off, SIG, ACC, G, 0.15)
    assert ob.n_resets == 0
    t2 = 13 * FRAME
    assert obs.update_position(ob, t2, truth(t2)[0] + off, SIG, ACC, G, 0.15)
    assert ob.n_resets >= 1 and ob.n_outliers == 0
    assert ob.t_f == t2 and ob.t_meas == t2
    assert abs(obs.predict(ob, t2, G)[2] - (truth(t2)[0][2] + 0.10)) < 0.03  # it follows the new level
    assert math.sqrt(ob.P[5, 5]) > 0.15
    assert ob.valid == 1


def test_a_late_measurement_before_the_impact_revises_it_exactly():
    """The microphone resets the estimate at the impact; the frame captured 5 ms before the
    impact arrives a frame later. It updates the flight before the impact, which is applied
    again: the result equals the filter that saw that frame before the impact."""
    t_i = impact_time()
    k_last = int(t_i / FRAME)            # the last frame before the impact
    assert t_i - k_last * FRAME > 0.001
    late = tracked(k_last)               # frames 0 .. k_last - 1
    in_order = tracked(k_last + 1)       # ... and frame k_last, before the impact
    X = truth(k_last * FRAME)[0]
    assert mic(late[0], t_i) and late[0].n_impacts == 1
    assert mic(in_order[0], t_i)
    assert obs.update_position(late[0], k_last * FRAME, X, SIG, ACC, G, 0.15)
    assert late[0].n_revised == 1
    np.testing.assert_allclose(late[0].x, in_order[0].x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late[0].P, in_order[0].P, rtol=0, atol=1e-12)
    assert late[0].t_f == in_order[0].t_f == t_i
    # the revised estimate leaves the blade upwards with the restituted speed
    _p, v_in = truth(t_i)
    assert late[0].x[5] > 0 and abs(late[0].x[5] + ALPHA * v_in[2]) < 0.05


def test_a_measurement_after_the_impact_confirms_it():
    """Once a measurement after the impact has been applied, the impact is part of the track:
    an older measurement is discarded (measurements arrive in capture order)."""
    t_i = impact_time()
    arr = tracked(int(t_i / FRAME))
    ob = arr[0]
    assert mic(ob, t_i)
    k = int(t_i / FRAME) + 1
    p1, v1 = truth(t_i)
    post = flight(np.array([p1[0], p1[1], R]), np.array([v1[0], v1[1], -ALPHA * v1[2]]), k * FRAME - t_i, G)[0]
    assert obs.update_position(ob, k * FRAME, post, SIG, ACC, G, 0.15)
    assert ob.imp_kind == 0
    assert not obs.update_position(ob, (k - 2) * FRAME, truth((k - 2) * FRAME)[0], SIG, ACC, G, 0.15)


def test_a_microphone_event_replaces_an_early_blade_constraint_impact():
    """The estimate is 1.5 cm low: its prediction crosses the blade ~6 ms before the true impact and
    the blade constraint bounces it there. The microphone then reports the impact at its
    true time: the constraint impact is undone and the impact applied at the microphone's
    time, exactly as if the constraint had never fired."""
    t_i = impact_time()
    k = int(t_i / FRAME)
    lagging = tracked(k)
    reference = tracked(k)
    for a in (lagging, reference):           # the same error in both
        a[0].x[2] -= 0.015
    ob = lagging[0]
    W = np.zeros((8, 3))
    t_c = None
    for tick in range(int(k * FRAME * 1000), int(t_i * 1000) + 1):
        t = tick / 1000.0
        obs.blade_constraint(ob, t, Q0, QD0, G, R, ALPHA, 0.3, 0.03, SMIN, SMAX, HW, 5 / 7, W)
        if ob.n_impacts == 1:
            t_c = t
            break
    assert t_c is not None and t_i - t_c > 0.002 and ob.imp_kind == obs.IMPACT_BLADE
    assert ob.x[5] > 0                        # bounced at the constraint
    assert mic(ob, t_i) and ob.n_revised == 1
    assert mic(reference[0], t_i)
    np.testing.assert_allclose(ob.x, reference[0].x, rtol=0, atol=1e-12)
    assert ob.t_f == t_i and ob.imp_kind == obs.IMPACT_MIC


def test_a_false_alarm_far_from_the_ball_is_rejected_and_changes_nothing():
    arr = tracked(10)
    before = arr.copy()
    assert not mic(arr[0], 10 * FRAME)      # the ball is ~25 cm above the blade
    assert arr.tobytes() == before.tobytes()


def test_the_estimate_is_causal():
    """The observer's state after a sequence of calls depends only on those calls: feeding
    a future measurement later does not change what the estimate was before it."""
    a = tracked(8)
    snap = a.copy()
    b = tracked(8)
    obs.update_position(b[0], 8 * FRAME, truth(8 * FRAME)[0], SIG, ACC, G, 0.15)
    assert a.tobytes() == snap.tobytes()
    assert not np.array_equal(a[0].x, b[0].x)
