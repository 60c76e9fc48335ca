"""The simulator tick's trig cache (pipeline.robot.trig_row) and the kinematics and
physics taken through it give bit for bit what the functions computing afresh give."""

from __future__ import annotations

import numpy as np

from pipeline import physics, robot


def _bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def test_cached_kinematics_are_bit_for_bit_the_fresh_ones():
    rng = np.random.default_rng(3)
    T = robot.new_trig()
    poses = [rng.uniform(-1.5, 1.5, 3) for _ in range(40)]
    poses += [np.array([0.0, -0.0, 0.0]), np.array([-0.0, 0.0, -0.0]), poses[3].copy(), poses[3].copy()]
    for q in poses:  # new poses, a pose again, the two signs of zero one after the other
        qd = rng.normal(size=3)
        F0, F1, w0, w1 = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
        robot.blade_frame_into(q[0], q[1], q[2], F0)
        robot.blade_frame_cached(T, q, F1)
        assert _bits(F0) == _bits(F1)
        robot.angular_velocity_into(q, qd, w0)
        robot.angular_velocity_cached(T, q, qd, w1)
        assert _bits(w0) == _bits(w1)
        assert _bits(robot.blade_normal_xyz(q[0], q[1], q[2])) == _bits(robot.blade_normal_cached(T, q))
        A = np.zeros((3, 3))
        robot.blade_axes_into(q[0], q[1], q[2], A)
        assert _bits(np.array(robot.blade_axes(q[0], q[1], q[2]))) == _bits(A)


def test_a_kept_row_is_given_only_for_the_same_angles():
    T = robot.new_trig()
    row = robot.trig_row(T, np.array([0.0, 0.1, 0.2]))
    assert _bits(row[6:9]) == _bits([np.sin(0.0), np.sin(0.1), np.sin(0.2)])
    row = robot.trig_row(T, np.array([-0.0, 0.1, 0.2]))  # -0.0 == 0.0, but sin(-0.0) is -0.0
    assert np.signbit(row[6]) and row[0] == 0.0 and np.signbit(row[0])
    row = robot.trig_row(T, np.array([0.0, 0.1, 0.2]))
    assert not np.signbit(row[6])


def test_cached_contact_step_and_gap_bound_are_bit_for_bit_the_fresh_ones():
    rng = np.random.default_rng(5)
    T = robot.new_trig()
    g, r, c = 9.81, 0.02, 5.0 / 7.0
    for _ in range(30):
        q0 = rng.uniform(-0.3, 0.3, 3)
        qd0 = rng.normal(scale=0.5, size=3)
        q1, qd1 = q0 + 1e-3 * qd0, qd0 + rng.normal(scale=0.1, size=3)
        nx, ny, nz = robot.blade_normal_xyz(*q0)
        p = 0.6 * np.array([np.cos(q0[0]), np.sin(q0[0]), 0.0]) + r * np.array([nx, ny, nz])
        v = rng.normal(scale=0.1, size=3)
        pa, va, pb, vb = p.copy(), v.copy(), p.copy(), v.copy()
        Wa, Wb = np.zeros((16, 3)), np.zeros((16, 3))
        sa = physics.contact_step(pa, va, q0, qd0, q1, qd1, 1e-3, g, r, c, Wa)
        sb = physics.contact_step_cached(pb, vb, q0, qd0, q1, qd1, 1e-3, g, r, c, Wb, T)
        assert sa == sb and _bits(pa) == _bits(pb) and _bits(va) == _bits(vb)
        assert _bits(physics.gap_bound(p, v, q0, qd0, 1e-3, g, r, 1.0, 0.5)) == \
            _bits(physics.gap_bound_cached(p, v, q0, qd0, 1e-3, g, r, 1.0, 0.5, T))


def test_a_pose_matching_in_some_joints_only_is_not_a_hit():
    """review14d: a cache keyed on some of the joints only passed the tests above. Here the
    kept rows match the query in one or two joints (one joint at rest while the others move,
    common in the simulator): each query gets its own cosines and sines, against math's;
    and a hit does not refill the cache (its round-robin slot stays)."""
    import math

    T = robot.new_trig()
    base = (0.3, -0.4, 0.5)
    robot.trig_row(T, np.array(base))
    for q in [(0.3, -0.4, 0.7), (0.3, 0.2, 0.5), (0.9, -0.4, 0.5), (0.3, 0.2, 0.7), (0.9, -0.4, 0.7), (0.9, 0.2, 0.5)]:
        robot.trig_row(T, np.array(base))  # the base kept in one row, the last query in the other
        row = robot.trig_row(T, np.array(q))
        assert _bits(row[0:3]) == _bits(q)
        assert _bits(row[3:6]) == _bits([math.cos(x) for x in q])
        assert _bits(row[6:9]) == _bits([math.sin(x) for x in q])
    slot = T[-1, 0]
    row = robot.trig_row(T, np.array(q))
    assert T[-1, 0] == slot and _bits(row[6:9]) == _bits([math.sin(x) for x in q])
