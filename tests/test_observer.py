"""The online observer (pipeline/observer.py): track validity, revisable impacts, causality.

A ball falls onto the level blade at the goal (q = 0, normal +z), measured exactly at 60 Hz;
the filter calls are those the simulator makes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.physics import flight
from pipeline.robot import angular_velocity, blade_axes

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


# ---- closed forms: prediction, covariance, Kalman update, impact reset, contact constraint

def _F(dt: float) -> np.ndarray:
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    return F


def _Q(dt: float, accel_sigma: float) -> np.ndarray:
    q, I3 = accel_sigma ** 2, np.eye(3)
    return q * np.block([[dt ** 4 / 4 * I3, dt ** 3 / 2 * I3], [dt ** 3 / 2 * I3, dt ** 2 * I3]])


def _spd(rng, scale: float = 1e-3) -> np.ndarray:
    A = rng.standard_normal((6, 6))
    return scale * (A @ A.T + 6 * np.eye(6))


def _with_state(x, P, t_f: float, contact: int = 0):
    arr = new()
    ob = arr[0]
    ob.x[:] = x
    ob.P[:, :] = P
    ob.t_f = ob.t_P = t_f
    ob.tracking, ob.contact, ob.n_updates = 1, contact, 5
    return arr


def test_prediction_is_the_closed_form_flight_in_flight_and_constant_velocity_in_contact():
    x = np.array([0.6, -0.1, 0.4, 0.3, 0.2, 1.5])
    for contact in (0, 1):
        ob = _with_state(x, np.eye(6), 2.0, contact)[0]
        for dt in (0.0, 0.004, 0.25):
            want = np.concatenate((x[:3] + x[3:] * dt, x[3:]))
            if contact == 0:
                want[2] -= 0.5 * G * dt * dt
                want[5] -= G * dt
            got = obs.predict(ob, 2.0 + dt, G)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
            into = np.zeros(6)
            obs.predict_into(ob, 2.0 + dt, G, into)
            assert np.array_equal(into, got)


def test_the_covariance_propagates_as_F_P_Ft_plus_white_acceleration_noise():
    P = _spd(np.random.default_rng(1))
    for dt in (0.0, 1.0 / 60.0, 0.3):
        np.testing.assert_allclose(obs.propagate_cov(P, dt, ACC), _F(dt) @ P @ _F(dt).T + _Q(dt, ACC),
                                   rtol=1e-13, atol=1e-16)
    ob = _with_state(np.zeros(6), P, 1.0)[0]
    np.testing.assert_allclose(obs.variances(ob, 1.1, ACC), np.diag(_F(0.1) @ P @ _F(0.1).T + _Q(0.1, ACC)),
                               rtol=1e-13, atol=1e-16)


def test_a_measurement_inside_the_gate_is_the_textbook_kalman_update():
    """x+ = x- + K (X - H x-), P+ = (I - K H) P- with x-, P- the ballistic prediction to
    the measurement time, H = [I 0], K = P- H^T (H P- H^T + sigma^2 I)^-1."""
    rng = np.random.default_rng(2)
    x = np.array([0.6, 0.0, 0.5, 0.1, -0.2, 0.8])
    P = _spd(rng, 1e-4)
    dt = 1.0 / 60.0
    arr = _with_state(x, P, 3.0)
    ob = arr[0]
    xm = _F(dt) @ x - np.array([0, 0, 0.5 * G * dt * dt, 0, 0, G * dt])
    Pm = _F(dt) @ P @ _F(dt).T + _Q(dt, ACC)
    X = xm[:3] + np.array([0.004, -0.003, 0.002])
    H = np.hstack((np.eye(3), np.zeros((3, 3))))
    K = Pm @ H.T @ np.linalg.inv(H @ Pm @ H.T + SIG ** 2 * np.eye(3))
    assert obs.update_position(ob, 3.0 + dt, X, SIG, ACC, G, 0.15)
    np.testing.assert_allclose(ob.x, xm + K @ (X - xm[:3]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ob.P, (np.eye(6) - K @ H) @ Pm, rtol=1e-10, atol=1e-15)
    assert ob.t_f == ob.t_P == ob.t_meas == 3.0 + dt
    assert ob.n_updates == 6 and ob.misses == 0 and ob.gate_held == 0


def test_a_measurement_older_than_the_filter_time_in_flight_is_discarded():
    arr = _with_state(np.array([0.6, 0, 0.5, 0, 0, 0]), 1e-4 * np.eye(6), 3.0)
    before = arr.copy()
    assert not obs.update_position(arr[0], 2.99, np.array([0.6, 0, 0.5]), SIG, ACC, G, 0.15)
    assert arr.tobytes() == before.tobytes()


def _tilted_paddle():
    q = np.array([0.15, 0.08, -0.05])
    qd = np.array([0.4, -0.6, 0.3])
    a, lat, n = blade_axes(*q)
    w = angular_velocity(*q, *qd)
    return q, qd, a, lat, n, w


def _arriving(p, v, t_m: float, back: float):
    """An observer whose prediction reaches (p, v) at t_m from back [s] earlier."""
    p0 = p - v * back - np.array([0, 0, 0.5 * G * back * back])
    v0 = v + np.array([0, 0, G * back])
    return _with_state(np.concatenate((p0, v0)), 1e-4 * np.eye(6), t_m - back)


def test_a_microphone_impact_on_a_moving_tilted_blade_is_the_restitution_law():
    """The predicted ball touching the blade at t_m leaves with v' = v - (1 + alpha)
    ((v - u) . n) n, u the blade velocity at the contact point (omega x (p - r n)); the
    velocity variances widen by vel_sigma^2 on the covariance propagated to t_m."""
    q, qd, a, lat, n, w = _tilted_paddle()
    p = 0.6 * a + 0.02 * lat + R * n
    v = np.array([0.1, -0.05, -2.0])
    t_m, back, vel_sigma = 5.0, 0.01, 0.05
    arr = _arriving(p, v, t_m, back)
    ob = arr[0]
    P_at = obs.propagate_cov(ob.P.copy(), back, ACC)
    assert obs.impact_reset(ob, t_m, q, qd, G, R, ALPHA, 0.05, 0.03, SMIN, SMAX, HW, vel_sigma, ACC)
    u = np.cross(w, p - R * n)
    vn = (v - u) @ n
    assert vn < -0.05
    np.testing.assert_allclose(ob.x[:3], p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ob.x[3:], v - (1 + ALPHA) * vn * n, rtol=0, atol=1e-12)
    assert ob.t_f == ob.t_P == t_m and ob.contact == 0 and ob.n_impacts == 1
    assert ob.imp_kind == obs.IMPACT_MIC and ob.imp_t == t_m
    np.testing.assert_allclose(np.diag(ob.P)[3:], np.diag(P_at)[3:] + vel_sigma ** 2, rtol=1e-13)
    np.testing.assert_allclose(np.diag(ob.P)[:3], np.diag(P_at)[:3], rtol=1e-13)
    assert ((ob.x[3:] - u) @ n) == pytest.approx(-ALPHA * vn, abs=1e-12)


def test_a_slow_microphone_impact_puts_the_estimate_in_resting_contact():
    """Approaching slower than the rest speed: the relative normal velocity is removed
    (v' = v - ((v - u) . n) n) and the estimate rests on the blade."""
    q, qd, a, lat, n, w = _tilted_paddle()
    p = 0.5 * a + R * n
    u = np.cross(w, p - R * n)
    v = u - 0.03 * n + 0.1 * lat
    arr = _arriving(p, v, 5.0, 0.002)
    ob = arr[0]
    assert obs.impact_reset(ob, 5.0, q, qd, G, R, ALPHA, 0.05, 0.03, SMIN, SMAX, HW, 0.05, ACC)
    vn = (v - u) @ n
    assert ob.contact == 1
    np.testing.assert_allclose(ob.x[3:], v - vn * n, rtol=0, atol=1e-12)
    assert (ob.x[3:] - u) @ n == pytest.approx(0.0, abs=1e-12)


def test_a_microphone_event_off_the_blade_or_without_a_track_is_rejected():
    q, qd, a, lat, n, _w = _tilted_paddle()
    v = np.array([0.0, 0.0, -2.0])
    for p in (1.1 * a + R * n,                  # beyond the blade's end (s_max 1.0)
              0.6 * a + (HW + 0.03) * lat + R * n):  # beside it
        arr = _arriving(p, v, 5.0, 0.01)
        before = arr.copy()
        assert not obs.impact_reset(arr[0], 5.0, q, qd, G, R, ALPHA, 0.05, 0.03, SMIN, SMAX, HW, 0.05, ACC)
        assert arr.tobytes() == before.tobytes()
    arr = _arriving(0.6 * a + R * n, v, 5.0, 0.01)
    arr[0].tracking = 0
    assert not obs.impact_reset(arr[0], 5.0, q, qd, G, R, ALPHA, 0.05, 0.03, SMIN, SMAX, HW, 0.05, ACC)


W8 = np.zeros((8, 3))
C_ROLL = 5.0 / 7.0


def _constraint(ob, t, q=Q0, qd=QD0):
    obs.blade_constraint(ob, t, q, qd, G, R, ALPHA, 0.3, 0.03, SMIN, SMAX, HW, C_ROLL, W8)


def test_a_slow_landing_through_the_blade_becomes_resting_contact_on_its_surface():
    """The prediction crosses the level blade at 0.2 m/s (< the 0.3 m/s contact speed): the
    estimate is put on the surface (z = r) with the normal velocity removed, in contact,
    recorded as a revisable blade impact."""
    arr = _with_state(np.array([0.6, 0.0, R + 0.0005, 0.1, 0.0, -0.2]), 1e-4 * np.eye(6), 1.0)
    ob = arr[0]
    _constraint(ob, 1.0 + 0.003)   # 0.6 mm below the surface by then
    assert ob.contact == 1 and ob.n_impacts == 1 and ob.imp_kind == obs.IMPACT_BLADE
    assert ob.t_f == 1.003 and ob.x[2] == pytest.approx(R, abs=1e-15) and ob.x[5] == 0.0
    assert ob.x[3] == pytest.approx(0.1, abs=1e-15)


def test_a_fast_crossing_of_the_blade_is_a_missed_impact_with_restitution():
    arr = _with_state(np.array([0.6, 0.0, R + 0.002, 0.0, 0.0, -2.0]), 1e-4 * np.eye(6), 1.0)
    ob = arr[0]
    _constraint(ob, 1.002)
    vz = -2.0 - G * 0.002
    assert ob.contact == 0 and ob.n_impacts == 1 and ob.imp_kind == obs.IMPACT_BLADE
    assert ob.x[5] == pytest.approx(-ALPHA * vz, abs=1e-12) and ob.x[2] == pytest.approx(R, abs=1e-15)


def test_a_prediction_above_the_blade_is_left_alone():
    arr = _with_state(np.array([0.6, 0.0, 0.3, 0.0, 0.0, -1.0]), 1e-4 * np.eye(6), 1.0)
    before = arr.copy()
    _constraint(arr[0], 1.01)
    assert arr.tobytes() == before.tobytes()


def test_in_contact_the_estimate_rolls_down_a_tilted_blade_with_c_roll_gravity():
    """Resting on a blade tilted by theta (no joint motion): p(t) = p + v dt + c g_t dt^2 / 2,
    v(t) = v + c g_t dt with g_t the gravity component along the blade, kept on the
    surface."""
    q = np.array([0.0, 0.2, 0.0])
    a, lat, n = blade_axes(*q)
    p = 0.6 * a + R * n
    v = 0.05 * lat
    arr = _with_state(np.concatenate((p, v)), 1e-4 * np.eye(6), 2.0, contact=1)
    ob = arr[0]
    dt = 0.01
    _constraint(ob, 2.0 + dt, q, QD0)
    gvec = np.array([0.0, 0.0, -G])
    gt = C_ROLL * (gvec - (gvec @ n) * n)
    np.testing.assert_allclose(ob.x[:3], p + v * dt + 0.5 * gt * dt * dt, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ob.x[3:], v + gt * dt, rtol=0, atol=1e-14)
    assert ob.contact == 1 and ob.t_f == 2.0 + dt
    assert ob.x[:3] @ n - R == pytest.approx(0.0, abs=1e-15)


def test_contact_ends_when_the_estimate_is_above_the_exit_gap_or_off_the_blade():
    for p in (np.array([0.6, 0.0, R + 0.05]),   # measured 5 cm above the surface
              np.array([1.05, 0.0, R])):        # rolled past the blade's end
        v = np.array([0.2, 0.0, 0.0])
        arr = _with_state(np.concatenate((p, v)), 1e-4 * np.eye(6), 2.0, contact=1)
        ob = arr[0]
        _constraint(ob, 2.01)
        assert ob.contact == 0 and ob.t_f == 2.01
        np.testing.assert_allclose(ob.x, np.concatenate((p + v * 0.01, v)), rtol=0, atol=1e-15)
        # ballistic from there
        assert obs.predict(ob, 2.11, G)[5] == pytest.approx(-G * 0.1, abs=1e-12)


def test_a_held_outlier_goes_stale_when_an_impact_comes_between():
    """A measurement held back by the gate, then an impact (microphone), then another
    failing measurement: the held one belongs to the flight before the impact, so it is
    not applied with the new one (it is counted as superseded); the new one is held."""
    t_i = impact_time()
    k = int(t_i / FRAME)
    arr = tracked(k)
    ob = arr[0]
    t = (k - 0.5) * FRAME
    assert not obs.update_position(ob, t, truth(t)[0] + np.array([0, 0, 0.1]), SIG, ACC, G, 0.15)
    assert ob.gate_held == 1
    assert mic(ob, t_i) and ob.n_impacts == 1
    t2 = t_i + 0.004
    assert not obs.update_position(ob, t2, np.array([0.6, 0.0, 0.5]), SIG, ACC, G, 0.15)
    assert ob.gate_held == 1 and ob.gate_t == t2 and ob.n_resets == 0 and ob.n_outliers == 1


SCRATCH = ("sx", "sP", "sv", "sS", "sSi", "sK")


def test_the_update_scratch_is_written_before_it_is_read():
    """The Kalman update's scratch fields (OBSERVER_DTYPE: "written before read") carry
    nothing from one call to the next: an observer whose scratch is filled with NaN, inf,
    1e300 and -7 before every call gives the same state, bit for bit, and the same returns
    and variances as one left clean. The calls mix in-order and late measurements, outliers,
    velocity jumps, resting contact, and the poke gates in flight and in contact."""
    bad = np.array([np.nan, np.inf, -np.inf, 1e300, -7.0, 0.0])
    keep = [n for n in obs.OBSERVER_DTYPE.names if n not in SCRATCH]
    assert set(SCRATCH) <= set(obs.OBSERVER_DTYPE.names)
    steps = 0
    for trial in range(12):
        rng = np.random.default_rng([1717, trial])
        junk = np.random.default_rng([99, trial])
        clean, poisoned = new()[0], new()[0]
        p0 = np.array([0.1, 0.0, 1.0]) + rng.normal(0.0, 0.1, 3)
        v = rng.normal(0.0, 1.0, 3)
        v[2] = 3.0
        for ob in (clean, poisoned):
            obs.start_track(ob, 0.0, p0, SIG, 2.0)
        gates = ((0.0, 0.0), (9.0, 0.0), (9.0, 6.0))[trial % 3]
        t = 0.0
        for _ in range(150):
            late = rng.random() < 0.1
            t = max(t - rng.random() / 30.0, 0.0) if late else t + FRAME
            X = p0 + v * t
            X[2] -= 0.5 * G * t * t
            X = X + rng.normal(0.0, SIG, 3)
            if rng.random() < 0.05:
                X = X + rng.normal(0.0, 0.3, 3)        # an outlier
            if rng.random() < 0.03:
                v = v + rng.normal(0.0, 1.5, 3)        # a velocity jump (a poke)
            if rng.random() < 0.05:
                contact = int(rng.random() < 0.5)
                clean.contact = contact
                poisoned.contact = contact
            for name in SCRATCH:
                poisoned[name][...] = junk.choice(bad, size=poisoned[name].shape)
            ra = obs.update_position(clean, t, X, SIG, ACC, G, 0.15, *gates)
            rb = obs.update_position(poisoned, t, X, SIG, ACC, G, 0.15, *gates)
            assert ra == rb
            for name in keep:
                assert np.array_equal(clean[name], poisoned[name], equal_nan=True), (trial, name)
            for name in SCRATCH:
                poisoned[name][...] = junk.choice(bad, size=poisoned[name].shape)
            va = obs.variances(clean, t + 0.01, ACC)
            vb = obs.variances(poisoned, t + 0.01, ACC)
            assert va.tobytes() == vb.tobytes()
            steps += 1
    assert steps == 12 * 150
