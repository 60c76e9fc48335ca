"""The simulator tick's trig cache (pipeline.robot.trig_row) and the kinematics and
physics taken through it give bit for bit what the functions computing afresh give; so do
the control step's features taken once per step (pipeline.safety.choose_safe_behaviour_of)
and the behaviour table's goals in polar form. These compare the cached with the uncached
functions, which share their formulas: that the formulas are the ones before the caches is
tests/test_golden.py's to show (recordings byte for byte)."""

from __future__ import annotations

import math

import numpy as np

from pipeline import physics, robot


def _bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def test_cached_kinematics_are_bit_for_bit_the_fresh_ones():
    rng = np.random.default_rng(3)
    trig = robot.new_trig()
    poses = [rng.uniform(-1.5, 1.5, 3) for _ in range(40)]
    poses += [np.array([0.0, -0.0, 0.0]), np.array([-0.0, 0.0, -0.0]), poses[3].copy(), poses[3].copy()]
    for q in poses:  # new poses, a pose again, the two signs of zero one after the other
        qd = rng.normal(size=3)
        F0, F1, w0, w1 = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
        robot.blade_frame_into(q[0], q[1], q[2], F0)
        robot.blade_frame_cached(trig, q, F1)
        assert _bits(F0) == _bits(F1)
        robot.angular_velocity_into(q, qd, w0)
        robot.angular_velocity_cached(trig, q, qd, w1)
        assert _bits(w0) == _bits(w1)
        assert _bits(robot.blade_normal_xyz(q[0], q[1], q[2])) == _bits(robot.blade_normal_cached(trig, q))
        A = np.zeros((3, 3))
        robot.blade_axes_into(q[0], q[1], q[2], A)
        assert _bits(np.array(robot.blade_axes(q[0], q[1], q[2]))) == _bits(A)
        assert np.array_equal(A, F0)  # the frame's other body (frame_of_trig): equal up to the sign of a zero


def test_a_kept_row_is_given_only_for_the_same_angles():
    trig = robot.new_trig()
    row = robot.trig_row(trig, np.array([0.0, 0.1, 0.2]))
    assert _bits(row[6:9]) == _bits([math.sin(0.0), math.sin(0.1), math.sin(0.2)])  # libm, as the cache (numpy may not be)
    row = robot.trig_row(trig, np.array([-0.0, 0.1, 0.2]))  # -0.0 == 0.0, but sin(-0.0) is -0.0
    assert np.signbit(row[6]) and row[0] == 0.0 and np.signbit(row[0])
    row = robot.trig_row(trig, np.array([0.0, 0.1, 0.2]))
    assert not np.signbit(row[6])


def test_cached_contact_step_and_gap_bound_are_bit_for_bit_the_fresh_ones():
    rng = np.random.default_rng(5)
    trig = robot.new_trig()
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
        sb = physics.contact_step_cached(pb, vb, q0, qd0, q1, qd1, 1e-3, g, r, c, Wb, trig)
        assert sa == sb and _bits(pa) == _bits(pb) and _bits(va) == _bits(vb)
        assert _bits(physics.gap_bound(p, v, q0, qd0, 1e-3, g, r, 1.0, 0.5)) == \
            _bits(physics.gap_bound_cached(p, v, q0, qd0, 1e-3, g, r, 1.0, 0.5, trig))


def test_a_pose_matching_in_some_joints_only_is_not_a_hit():
    """review14d: a cache keyed on some of the joints only passed the tests above. Here the
    kept rows match the query in one or two joints (one joint at rest while the others move,
    common in the simulator): each query gets its own cosines and sines, against math's;
    and a hit does not refill the cache (its round-robin slot stays)."""

    trig = robot.new_trig()
    base = (0.3, -0.4, 0.5)
    robot.trig_row(trig, np.array(base))
    for q in [(0.3, -0.4, 0.7), (0.3, 0.2, 0.5), (0.9, -0.4, 0.5), (0.3, 0.2, 0.7), (0.9, -0.4, 0.7), (0.9, 0.2, 0.5)]:
        robot.trig_row(trig, np.array(base))  # the base kept in one row, the last query in the other
        row = robot.trig_row(trig, np.array(q))
        assert _bits(row[0:3]) == _bits(q)
        assert _bits(row[3:6]) == _bits([math.cos(x) for x in q])
        assert _bits(row[6:9]) == _bits([math.sin(x) for x in q])
    slot = trig[-1, 0]
    row = robot.trig_row(trig, np.array(q))
    assert trig[-1, 0] == slot and _bits(row[6:9]) == _bits([math.sin(x) for x in q])


def _rule_table():
    """The default deployment's rows (palm, catch, juggle) as palm at goal A, catch at goal B,
    catch at goal A, juggle at goal A: the rule's phi must be taken again at the second row
    and again at the third."""
    from pipeline.controller import control_law
    from pipeline.mirror import goal_polar
    from pipeline.params import Thresholds

    law = control_law(Thresholds())
    t = law.rule.table
    assert list(t["law"]) == [2, 1, 0]  # palm, catch, juggle (pipeline.modes)
    table = np.concatenate([t[0:1], t[1:2], t[1:2], t[2:3]]).copy()
    table[1]["goal_m"] = (0.45, 0.12, 0.0)
    # the row's goal in polar form goes with it (behaviour_table fills both; review15c 2)
    table[1]["goal_rho_m"], table[1]["goal_phi_rad"] = goal_polar(0.45, 0.12)
    return law, table


def test_the_rule_given_the_steps_features_is_the_rule_of_each_rows_own():
    """choose_safe_behaviour_of (the control step's: phi about the task goal and kappa as the
    step took them, phi again only where a row's goal differs) picks the row that the first
    in_domain (each row's features afresh, pipeline.features) picks, for balls about both goals."""
    from pipeline.behaviours import in_domain
    from pipeline.features import features
    from pipeline.safety import choose_safe_behaviour, choose_safe_behaviour_of

    law, table = _rule_table()
    dep, phys = law.deployment, law.physics
    g = phys.gravity_mps2
    rng = np.random.default_rng(11)
    st = law.new_state()
    seen = set()
    for k in range(400):
        goal = table[k % 2]["goal_m"] if k % 4 else table[1]["goal_m"]
        b = np.array([goal[0] + rng.normal(scale=0.04), goal[1] + rng.normal(scale=0.04), rng.uniform(0.0, 1.2),
                      rng.normal(scale=0.2), rng.normal(scale=0.2), rng.normal(scale=2.0)])
        want = next(i for i in range(table.shape[0]) if in_domain(b, table[i], g))
        gx, gy = dep.goal_x_m, dep.goal_y_m
        _eta, phi, kap = features(b, gx, gy, dep.goal_z_m, g)  # as the control step takes them
        assert choose_safe_behaviour_of(b, table, gx, gy, phi, kap, dep, phys, law.robot, law.limits, law.boxes,
                                        st[0]) == want
        assert choose_safe_behaviour(b, table, dep, phys, law.robot, law.limits, law.boxes, st[0]) == want
        seen.add(want)
    assert seen == {0, 1, 2, 3}  # every row chosen, the one of the other goal included


def test_the_tables_polar_goal_is_the_mirror_laws_own():
    """A row's goal_rho_m, goal_phi_rad are the goal's radius and angle as mirror_law_into
    takes them (bit for bit), so behaviour_reference_into of a palm, catch and juggle row, and
    of a place row (its moving goal: taken afresh when the step moves it), gives what the
    mirror law of the goal point gives."""
    import dataclasses

    from pipeline.behaviours import behaviour_reference_into, behaviour_table
    from pipeline.deployment import default_deployment
    from pipeline.mirror import goal_polar, mirror_law_into
    from pipeline.modes import PALM, PLACE
    from pipeline.params import Deployment, Physics, Robot, Thresholds

    spec = default_deployment(Thresholds(), Deployment())
    palm = next(b for b in spec.behaviours if b.law == "palm")
    place = dataclasses.replace(palm, name="place", law="place", step_m=0.05)
    table = behaviour_table(list(spec.behaviours) + [place])
    assert table[-1]["law"] == PLACE
    dep, phys, rob = Deployment(), Physics(), Robot()
    limits, boxes = np.array([3.0, 1.5, 1.5, 20.0]), np.zeros((0, 6))
    rng = np.random.default_rng(12)
    for row in table:
        rho, ang = goal_polar(row["goal_m"][0], row["goal_m"][1])
        assert _bits([row["goal_rho_m"], row["goal_phi_rad"]]) == _bits([rho, ang])
        assert abs(row["goal_rho_m"] - math.hypot(row["goal_m"][0], row["goal_m"][1])) < 1e-15
        for k in range(20):
            near = k % 2 == 0  # a place row's goal: the row's own (near) or a step towards it (far)
            b = np.array([row["goal_m"][0] + rng.normal(scale=0.02 if near else 0.3), rng.normal(scale=0.3),
                          rng.uniform(0.05, 1.0), *rng.normal(size=3)])
            q0, qd0, q1, qd1 = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
            behaviour_reference_into(row, b, dep, phys, rob, limits, boxes, q0, qd0, q1, qd1)
            gx, gy, law = row["goal_m"][0], row["goal_m"][1], row["law"]
            if law == PLACE:
                law = PALM
                dx, dy = gx - b[0], gy - b[1]
                d = goal_polar(dx, dy)[0]  # the compiled hypot (libm's), as behaviours.py's (review15c 3)
                if d > row["step_m"]:
                    gx, gy = b[0] + dx * row["step_m"] / d, b[1] + dy * row["step_m"] / d
            q2, qd2 = np.zeros(3), np.zeros(3)
            mirror_law_into(law, b, gx, gy, row["kp_radpm"], row["kd_radspm"], row["apex_m"], row["kappa1_kgpj"],
                            dep.kappa_min, dep.kappa_max, phys, q2, qd2)
            assert _bits(q1) == _bits(q2) and _bits(qd1) == _bits(qd2)


def test_kept_kappa_is_bit_for_bit_the_fresh_one():
    """features.kappa_kept (the control step's kappa, kept while xdot, ydot are) against
    features' own kappa taken afresh: runs of equal velocities, the other signs of the same
    magnitudes (libm's hypot depends on |xdot|, |ydot| only), signed zeros, NaN and inf, and
    magnitudes one ulp apart (a stale value for them would show here)."""
    from pipeline.features import features, kappa_kept

    rng = np.random.default_rng(17)
    memo = np.zeros(3)
    vs = []
    for _ in range(60):
        vx, vy = rng.normal(scale=2.0, size=2)
        vs += [(vx, vy)] * 3 + [(-vx, vy), (vx, -vy), (np.nextafter(vx, np.inf), vy), (vx, np.nextafter(vy, -np.inf))]
    vs += [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (math.nan, 1.0), (math.nan, 1.0), (1.0, math.nan), (math.inf, 2.0),
           (-math.inf, 2.0), (3.0, 4.0), (3.0, 4.0), (1e-310, 0.0), (1e-310, 0.0), (5e-324, -0.0)]
    seen_kept = 0
    for vx, vy in vs:
        b = np.array([0.1, 0.2, 0.3, vx, vy, -1.0])
        kept_before = memo[0] == vx and memo[1] == vy
        got = kappa_kept(b, memo)
        want = features(b, 0.0, 0.0, 0.0, 9.81)[2]
        assert _bits(got) == _bits(want), (vx, vy, got, want)
        seen_kept += kept_before
    assert seen_kept >= 120  # the memo was used (runs of equal and sign-flipped velocities), not only refilled
