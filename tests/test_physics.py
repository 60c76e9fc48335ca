"""Physics against closed forms (SCIENCE.md "Ball flight and impacts", "Mirror laws").

Every check compares the model with an independent formula written here (flight parabola,
plane-quadratic impact root, restitution law, the apex-to-apex energy map, rolling at
(5/7) g sin(tilt), the critically damped servo ODE), or runs the compiled 1 kHz loop with
perfect sensing on a one-row priority table and measures apexes and lateral errors from the
truth samples. Apexes are exact from any in-flight truth sample: z + vz^2 / (2 g).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pipeline import physics, robot
from pipeline.camera import default_stereo
from pipeline.controller import control_law
from pipeline.mirror import kappa_gain
from pipeline.params import Physics, Robot, SimConfig, Thresholds, config_from_dict
from pipeline.segments import IMPACT_BOUNCE
from pipeline.simulator import EpisodeRunner

PH = Physics()
RB = Robot()
G = PH.gravity_mps2
R = PH.ball_radius_m
ALPHA = PH.restitution
KAPPA0 = (1.0 - ALPHA) / (1.0 + ALPHA)
APEX = 0.8                       # juggle set point above the impact plane (ball's lowest point)
ETA_BAR = G * APEX
KAPPA1_BOUND = 1.0 / ((1.0 + ALPHA) * ETA_BAR)   # ~0.075 (J/kg)^-1
GOAL = (0.6, 0.0)

finite = dict(allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------ helpers (independent)

def normal_of(phi: float, theta: float, psi: float) -> np.ndarray:
    """SCIENCE.md: n = cos psi n0 + sin psi t, n0 = (-s_th c_ph, -s_th s_ph, c_th), t = a x n0."""
    a = np.array([math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta)])
    n0 = np.array([-math.sin(theta) * math.cos(phi), -math.sin(theta) * math.sin(phi), math.cos(theta)])
    t = np.cross(a, n0)
    return math.cos(psi) * n0 + math.sin(psi) * t


def frame_of(phi: float, theta: float, psi: float):
    a = np.array([math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta)])
    n = normal_of(phi, theta, psi)
    return a, np.cross(n, a), n


def flight_closed(p, v, t):
    p = np.asarray(p, float)
    v = np.asarray(v, float)
    return (p + v * t - np.array([0.0, 0.0, 0.5 * G * t * t]), v - np.array([0.0, 0.0, G * t]))


def first_plane_root(p0, v0, n) -> float:
    """Smallest positive root of n.(p0 + v0 t - g t^2 e_z / 2) - r = 0 (closed form)."""
    a = -0.5 * G * n[2]
    b = float(n @ v0)
    c = float(n @ p0) - R
    disc = b * b - 4 * a * c
    roots = [(-b + s * math.sqrt(disc)) / (2 * a) for s in (1.0, -1.0)]
    return min(x for x in roots if x > 0)


def find(p0, v0, dt, q0, qd0, qr=None, qdr=None, w=None):
    q0 = np.asarray(q0, float)
    qd0 = np.asarray(qd0, float)
    qr = q0.copy() if qr is None else np.asarray(qr, float)
    qdr = qd0.copy() if qdr is None else np.asarray(qdr, float)
    w = 2 * math.pi * RB.servo_bandwidth_hz if w is None else w
    return physics.find_impact(np.asarray(p0, float), np.asarray(v0, float), dt, G, q0, qd0, qr, qdr,
                               w, R, RB.blade_s_min_m, RB.blade_s_max_m, RB.blade_half_width_m)


# ------------------------------------------------------------------ 1. flight

vec3_p = st.tuples(*[st.floats(-2.0, 2.0, **finite)] * 3)
vec3_v = st.tuples(*[st.floats(-6.0, 6.0, **finite)] * 3)


@settings(max_examples=200, deadline=None)
@given(p=vec3_p, v=vec3_v, t=st.floats(0.0, 3.0, **finite))
def test_flight_matches_parabola(p, v, t):
    p, v = np.array(p), np.array(v)
    p_in, v_in = p.copy(), v.copy()
    p2, v2 = physics.flight(p, v, t, G)
    pe, ve = flight_closed(p, v, t)
    np.testing.assert_allclose(p2, pe, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(v2, ve, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(p, p_in)   # inputs untouched
    np.testing.assert_array_equal(v, v_in)


@settings(max_examples=200, deadline=None)
@given(p=vec3_p, v=vec3_v, a=st.floats(0.0, 1.5, **finite), b=st.floats(0.0, 1.5, **finite))
def test_flight_composes(p, v, a, b):
    """F^(a+b) = F^a o F^b (the flow property), and energy g z + |v|^2/2 is conserved."""
    p, v = np.array(p), np.array(v)
    pb, vb = physics.flight(p, v, b, G)
    pab, vab = physics.flight(pb, vb, a, G)
    ps, vs = physics.flight(p, v, a + b, G)
    np.testing.assert_allclose(pab, ps, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(vab, vs, rtol=1e-12, atol=1e-11)
    e0 = G * p[2] + 0.5 * v @ v
    e1 = G * ps[2] + 0.5 * vs @ vs
    assert e1 == pytest.approx(e0, rel=1e-11, abs=1e-9)


# ------------------------------------------------------------------ 2. impacts

def test_kinematics_normal_matches_science():
    """robot.blade_axes/blade_normal implement the SCIENCE.md formulas (used by the checks below)."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform([-1.5, -0.78, -0.5], [1.5, 0.78, 0.5])
        a, lat, n = robot.blade_axes(*q)
        ae, le, ne = frame_of(*q)
        np.testing.assert_allclose(n, ne, atol=1e-14)
        np.testing.assert_allclose(a, ae, atol=1e-14)
        np.testing.assert_allclose(robot.blade_normal(*q), ne, atol=1e-14)
        assert abs(a @ n) < 1e-14 and abs(lat @ n) < 1e-14 and abs(lat @ a) < 1e-14


def test_impact_on_level_static_blade_is_analytic_root():
    z0, vz0 = 0.5, -0.3
    p0 = np.array([0.6, 0.01, z0])
    v0 = np.array([0.05, -0.02, vz0])
    t_star = (vz0 + math.sqrt(vz0 ** 2 + 2 * G * (z0 - R))) / G
    tau = find(p0, v0, t_star + 1e-3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert tau == pytest.approx(t_star, abs=1e-9)
    p, v = physics.flight(p0, v0, tau, G)
    assert abs(p[2] - R) < 1e-9
    n = np.array([0.0, 0.0, 1.0])
    vp = physics.restitute(v, np.zeros(3), n, ALPHA)
    assert vp[2] == pytest.approx(-ALPHA * v[2], rel=1e-12)
    np.testing.assert_allclose(vp[:2], v[:2], atol=1e-15)


@settings(max_examples=120, deadline=None)
@given(phi=st.floats(-1.2, 1.2), theta=st.floats(-0.7, 0.7), psi=st.floats(-0.5, 0.5),
       s=st.floats(0.4, 0.95), w=st.floats(-0.09, 0.09), t_back=st.floats(0.05, 0.5),
       v=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1.5, 0.3)))
def test_impact_on_tilted_static_blade(phi, theta, psi, s, w, t_back, v):
    """Ball dropped onto a static tilted blade: tau = the closed-form root of the plane
    quadratic, |gap(tau)| < 1e-9 m, and restitution flips only the normal component (x -alpha)."""
    a, lat, n = frame_of(phi, theta, psi)
    p_hit = s * a + w * lat + R * n            # ball centre when touching (s, w) of the blade
    v_start = np.array(v)                      # released t_back before reaching p_hit
    p0 = p_hit - v_start * t_back + np.array([0.0, 0.0, 0.5 * G * t_back ** 2])
    assume(n @ p0 - R > 1e-4)                   # starts above the plane
    t_star = first_plane_root(p0, v_start, n)
    assume(abs(t_star - t_back) < 1e-9)         # the first crossing is the one we built
    q = (phi, theta, psi)
    tau = find(p0, v_start, t_star + 2e-3, q, (0.0, 0.0, 0.0))
    assert tau == pytest.approx(t_star, abs=1e-9)
    p, vm = physics.flight(p0, v_start, tau, G)
    assert abs(n @ p - R) < 1e-9
    vp = physics.restitute(vm, np.zeros(3), n, ALPHA)
    assert vp @ n == pytest.approx(-ALPHA * (vm @ n), rel=1e-12, abs=1e-14)
    np.testing.assert_allclose(vp - (vp @ n) * n, vm - (vm @ n) * n, atol=1e-13)


@pytest.mark.parametrize("omega", [2.0, 5.0, -1.5])
def test_impact_on_moving_blade_relative_normal_velocity_flips(omega):
    """Servo moving the shoulder at a constant rate (reference = the same ramp, zero error):
    the root lies on the moving plane, is the first crossing, and
    (v+ - u).n = -alpha (v- - u).n with u the blade point velocity; tangential part of v kept."""
    th0, x0 = -0.02, 0.6
    q0 = np.array([0.0, th0, 0.0])
    qd0 = np.array([0.0, omega, 0.0])
    p0 = np.array([x0, 0.0, 0.06])
    v0 = np.array([0.1, 0.02, -2.0])
    dt = 0.1
    tau = find(p0, v0, dt, q0, qd0, q0, qd0, w=2 * math.pi * 25.0)
    assert 0.0 < tau < dt

    def gap(t):  # independent: plane through the origin at theta(t) = th0 + omega t
        p, _ = flight_closed(p0, v0, t)
        return normal_of(0.0, th0 + omega * t, 0.0) @ p - R

    assert abs(gap(tau)) < 1e-9
    ts = np.linspace(0.0, tau - 1e-7, 400)
    assert all(gap(t) > 0 for t in ts)            # first root, not a later one
    q, qd = physics.servo_joints(q0, qd0, q0, qd0, 2 * math.pi * 25.0, tau)
    np.testing.assert_allclose(q, q0 + qd0 * tau, atol=1e-14)   # the servo follows the ramp exactly
    p, vm = physics.flight(p0, v0, tau, G)
    n = robot.blade_normal(*q)
    u = robot.point_velocity(q, qd, p - R * n)
    # independent blade point velocity: rotation about the shoulder axis h = (0, -1, 0) at phi = 0
    c = p - R * n
    np.testing.assert_allclose(u, np.cross([0.0, -omega, 0.0], c), atol=1e-14)
    vp = physics.restitute(vm, u, n, ALPHA)
    assert (vp - u) @ n == pytest.approx(-ALPHA * ((vm - u) @ n), rel=1e-12)
    np.testing.assert_allclose(vp - (vp @ n) * n, vm - (vm @ n) * n, atol=1e-13)
    # a rising blade sends the ball up faster than a static one would
    if omega > 0:
        assert vp @ n > -ALPHA * (vm @ n)


@pytest.mark.parametrize("s, w", [(1.08, 0.0), (0.30, 0.0), (0.7, 0.13), (0.7, -0.13)])
def test_no_impact_outside_blade_rectangle(s, w):
    a, lat, n = frame_of(0.2, 0.1, 0.05)
    q = (0.2, 0.1, 0.05)
    p_hit = s * a + w * lat + R * n
    v0 = np.array([0.0, 0.0, -1.5])
    p0, vs = flight_closed(p_hit, v0, -0.1)
    t_star = first_plane_root(p0, vs, n)
    assert tau_is_none(find(p0, vs, t_star + 1e-3, q, (0, 0, 0)))
    # the same fall onto the blade's inside does hit (the test can fail)
    p_in = 0.7 * a + 0.0 * lat + R * n
    p0, vs = flight_closed(p_in, v0, -0.1)
    assert find(p0, vs, first_plane_root(p0, vs, n) + 1e-3, q, (0, 0, 0)) > 0


def tau_is_none(tau: float) -> bool:
    return tau == -1.0


def test_no_impact_when_moving_away_or_not_reaching():
    q = (0.0, 0.0, 0.0)
    assert tau_is_none(find((0.6, 0, 0.2), (0, 0, 1.0), 0.01, q, (0, 0, 0)))   # rising
    assert tau_is_none(find((0.6, 0, 0.2), (0, 0, -1.0), 0.01, q, (0, 0, 0)))  # does not reach it in dt


def test_gap_bound_is_a_valid_bound():
    """gap > bound must prove no impact within dt: over random states, whenever find_impact
    finds an impact inside dt, the bound was not below the gap."""
    rng = np.random.default_rng(11)
    n_hits = 0
    for _ in range(3000):
        q = rng.uniform([-0.5, -0.6, -0.4], [0.5, 0.6, 0.4])
        qd = rng.uniform(-8, 8, 3)
        a, lat, n = robot.blade_axes(*q)
        p = rng.uniform(0.4, 0.95) * a + rng.uniform(-0.09, 0.09) * lat + (R + rng.uniform(0, 0.03)) * n
        v = rng.uniform(-4, 4, 3)
        dt = 0.001
        gap, bound = physics.gap_bound(p, v, q, qd, dt, G, R, RB.blade_s_max_m)
        tau = physics.find_impact(p, v, dt, G, q, qd, q + qd * 0, qd, 2 * math.pi * 1000.0, R,
                                  RB.blade_s_min_m, RB.blade_s_max_m, RB.blade_half_width_m)
        if tau > 0:
            n_hits += 1
            assert gap <= bound
    assert n_hits > 20



def test_gap_bound_covers_a_servo_accelerating_within_the_tick():
    """The same with a 25 Hz servo that lags its reference: the joint rates grow inside the
    tick, and the bound with servo_accel_bound still covers every impact found (the bound
    of the rates at the tick start alone does not: the ball then tunnelled through a blade
    accelerating towards it, seen in catch probes)."""
    rng = np.random.default_rng(12)
    w = 2 * math.pi * 25.0
    n_hits, n_missed_without = 0, 0
    for _ in range(4000):
        q = rng.uniform([-0.5, -0.6, -0.4], [0.5, 0.6, 0.4])
        qd = rng.uniform(-0.2, 0.2, 3)
        qr = q + rng.uniform(-0.15, 0.15, 3)
        qdr = rng.uniform(-2, 2, 3)
        a, lat, n = robot.blade_axes(*q)
        p = rng.uniform(0.4, 0.95) * a + rng.uniform(-0.09, 0.09) * lat + (R + rng.uniform(0, 0.003)) * n
        v = rng.uniform(-0.2, 0.2, 3)
        dt = 0.001
        acc = physics.servo_accel_bound(q, qd, qr, qdr, w)
        gap, bound = physics.gap_bound(p, v, q, qd, dt, G, R, RB.blade_s_max_m, acc)
        _g0, bound0 = physics.gap_bound(p, v, q, qd, dt, G, R, RB.blade_s_max_m)
        tau = physics.find_impact(p, v, dt, G, q, qd, qr, qdr, w, R,
                                  RB.blade_s_min_m, RB.blade_s_max_m, RB.blade_half_width_m)
        if tau > 0:
            n_hits += 1
            assert gap <= bound
            n_missed_without += gap > bound0
    assert n_hits > 20 and n_missed_without > 0, (n_hits, n_missed_without)

# ------------------------------------------------------------------ simulator helpers

def sim_config(**groups) -> SimConfig:
    """frames=False config with group overrides, validated by config_from_dict (ranges)."""
    return config_from_dict({"frames": False, **groups})


def run_juggle(cfg: SimConfig, initial, seed: int = 0, perfect: bool = True):
    """Juggle-only episode (one-row priority table); returns (runner, truth, impacts)."""
    law = control_law(Thresholds(), cfg.deployment, cfg.physics, cfg.robot, probe="juggle")
    runner = EpisodeRunner(cfg, default_stereo(cfg.cameras), law, np.random.default_rng(seed),
                           initial=np.asarray(initial, float),
                           perfect_sensing=perfect)
    truth, imps = [], []
    for seg in runner.segments():
        truth.append(seg.truth)
        imps.append(seg.truth_impacts)
    return runner, np.concatenate(truth), np.concatenate(imps)


def apexes_after_impacts(truth: np.ndarray, imps: np.ndarray) -> np.ndarray:
    """Apex of the ball's lowest point above z = 0 after each true impact, from the first
    in-flight truth sample that follows it: z - r + vz^2 / (2 g) (exact in flight)."""
    t_imp = imps["t_s"][imps["kind"] == IMPACT_BOUNCE]
    out = []
    for a, b in zip(t_imp, np.append(t_imp[1:], np.inf)):
        m = (truth["t_s"] > a) & (truth["t_s"] < b) & ~truth["contact"]
        if m.any():
            s = truth[m][0]
            out.append(s["pos_m"][2] - R + s["vel_mps"][2] ** 2 / (2 * G))
    return np.array(out)


# ------------------------------------------------------------------ 3. juggle apex holds

def test_kappa_is_kappa0_when_kappa1_is_zero():
    for eta in (0.0, 3.0, ETA_BAR, 12.0):
        k, clipped = kappa_gain(eta, APEX, 0.0, ALPHA, G, -0.33, 1.0)
        assert k == pytest.approx(KAPPA0, abs=1e-15) and not clipped


def test_juggle_apex_holds_with_kappa0_and_perfect_tracking():
    """kappa1 = 0 keeps the energy exactly at any apex in the continuous law: with perfect
    sensing, a 1 kHz servo and no lateral error, the apex stays within 1 % of 0.8 m for 30
    bounces (fails at 1.2-1.4 % while the follow-through generator biases the reference
    velocity at impact; see the report)."""
    cfg = sim_config(robot={"servo_bandwidth_hz": 1000.0},
                     deployment={"juggle_kappa1_kgpj": 0.0},
                     episode={"timeout_s": 25.5})
    runner, truth, imps = run_juggle(cfg, (GOAL[0], GOAL[1], APEX + R, 0.0, 0.0, 0.0))
    assert runner.result().outcome == "timeout"
    ap = apexes_after_impacts(truth, imps)
    assert len(ap) >= 30
    err = np.abs(ap[:30] - APEX) / APEX
    assert err.max() < 0.01, f"apex drifts by {err.max():.2%} over 30 bounces: {ap[[0, 9, 19, 29]]}"


# ------------------------------------------------------------------ 4. energy map

def energy_map(eta: float, kappa1: float) -> float:
    k = KAPPA0 + kappa1 * (ETA_BAR - eta)
    return (ALPHA + (1.0 + ALPHA) * k) ** 2 * eta


def test_energy_map_fixed_point_and_slope():
    assert energy_map(ETA_BAR, 0.05) == pytest.approx(ETA_BAR, rel=1e-14)
    for k1 in (0.02, 0.05, KAPPA1_BOUND, 0.1):
        h = 1e-6
        slope = (energy_map(ETA_BAR + h, k1) - energy_map(ETA_BAR - h, k1)) / (2 * h)
        assert slope == pytest.approx(1.0 - 2.0 * (1.0 + ALPHA) * k1 * ETA_BAR, abs=1e-6)
    h = 1e-6
    at_bound = (energy_map(ETA_BAR + h, KAPPA1_BOUND) - energy_map(ETA_BAR - h, KAPPA1_BOUND)) / (2 * h)
    assert at_bound == pytest.approx(-1.0, abs=1e-6)


@settings(max_examples=150, deadline=None)
@given(frac=st.floats(0.02, 0.95), r0=st.floats(0.3, 2.0))
def test_energy_map_converges_inside_the_bound(frac, r0):
    k1 = frac * KAPPA1_BOUND
    eta = r0 * ETA_BAR
    for _ in range(3000):
        eta = energy_map(eta, k1)
    assert eta == pytest.approx(ETA_BAR, rel=1e-6)


@settings(max_examples=150, deadline=None)
@given(frac=st.one_of(st.floats(1.03, 3.0), st.floats(-2.0, -0.05)), r0=st.floats(0.3, 2.0))
def test_energy_map_does_not_converge_outside_the_bound(frac, r0):
    assume(abs(r0 - 1.0) > 0.01)   # the fixed point itself is (unstably) fixed
    k1 = frac * KAPPA1_BOUND
    eta = r0 * ETA_BAR
    tail = []
    for i in range(3000):
        eta = energy_map(eta, k1)
        if not math.isfinite(eta) or eta > 1e9:
            return                                        # diverged
        if i >= 2900:
            tail.append(eta)
    assert max(abs(e - ETA_BAR) for e in tail) > 1e-3 * ETA_BAR   # oscillates or drifts away


def energy_cfg(kappa1: float) -> SimConfig:
    return sim_config(robot={"servo_bandwidth_hz": 1000.0},
                      deployment={"juggle_kappa1_kgpj": kappa1, "kappa_min": -1.0, "kappa_max": 5.0},
                      episode={"timeout_s": 17.0})


@pytest.mark.parametrize("apex0", [0.5, 1.1])
def test_simulated_apex_converges_for_stable_kappa1(apex0):
    runner, truth, imps = run_juggle(energy_cfg(0.05), (GOAL[0], GOAL[1], apex0 + R, 0.0, 0.0, 0.0))
    ap = apexes_after_impacts(truth, imps)
    assert runner.result().outcome == "timeout" and len(ap) >= 18
    tail = np.abs(ap[8:18] - APEX)
    assert np.all(tail < 0.008), ap[:18]
    assert abs(ap[0] - APEX) > 2 * tail.max()             # it did start away from the set point


@pytest.mark.parametrize("kappa1", [0.08, 0.10])
def test_simulated_apex_does_not_settle_above_the_bound(kappa1):
    """kappa1 above 1/((1+alpha) eta_bar) ~ 0.075: period-2 or chaotic apexes (or the ball is
    lost) instead of settling at 0.8 m."""
    assert kappa1 > KAPPA1_BOUND
    runner, truth, imps = run_juggle(energy_cfg(kappa1), (GOAL[0], GOAL[1], 0.5 + R, 0.0, 0.0, 0.0))
    ap = apexes_after_impacts(truth, imps)
    if runner.result().outcome != "timeout" or len(ap) < 18:
        return                                            # lost the ball: certainly not settled
    tail = ap[8:18]
    assert tail.max() - tail.min() > 0.1, tail


# ------------------------------------------------------------------ 5. lateral terms

def lateral_errors(dx, dy, vx, vy, deployment=None, timeout=11.0):
    cfg = sim_config(episode={"timeout_s": timeout}, **({"deployment": deployment} if deployment else {}))
    runner, truth, imps = run_juggle(cfg, (GOAL[0] + dx, GOAL[1] + dy, APEX + R, vx, vy, 0.0))
    hit = imps["pos_m"][imps["kind"] == IMPACT_BOUNCE]
    return runner, np.hypot(hit[:, 0] - GOAL[0], hit[:, 1] - GOAL[1])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(dx=st.floats(-0.1, 0.1), dy=st.floats(-0.1, 0.1), vx=st.floats(-0.2, 0.2), vy=st.floats(-0.2, 0.2))
def test_lateral_terms_push_a_displaced_ball_back(dx, dy, vx, vy):
    """Perfect sensing, juggle only, default 25 Hz servo. The start error is the larger of the
    horizontal distance at release and at the first impact (both before any regulation); at
    bounces 9-12 the distance is below 0.4 x that + 5 mm: the radial and the roll terms both
    push back. (Observed: <= 0.2 x at the corners of the box. The 5 mm allow the equilibrium
    offset that a lagging servo leaves: ~2.8 mm radially at 25 Hz for a ball dropped exactly
    on the goal, ~0.9 mm of which is the follow-through bias of the report.)"""
    runner, d = lateral_errors(dx, dy, vx, vy)
    assert runner.result().outcome == "timeout" and len(d) >= 12
    start = max(math.hypot(dx, dy), d[0])
    assert d[8:12].max() < 0.4 * start + 0.005, (start, np.round(d[:12], 3))


def test_lateral_terms_with_flipped_signs_push_the_ball_away():
    """Control for the property above: with the lateral gains negated the same throw is not
    regulated (the ball leaves the blade or ends far from the goal)."""
    dep = {"juggle_kp_radpm": -0.08, "juggle_kd_radspm": -0.06}
    runner, d = lateral_errors(0.05, 0.04, 0.0, 0.0, deployment=dep)
    start = math.hypot(0.05, 0.04)
    assert runner.result().outcome != "timeout" or d[-1] > 2 * start


# ------------------------------------------------------------------ 6. resting contact

SCRATCH = np.zeros((16, 3))


def contact(p, v, q0, qd0, q1, qd1, dt):
    """physics.contact_step in place on copies; returns (p, v, separated)."""
    p, v = np.array(p, float), np.array(v, float)
    sep = physics.contact_step(p, v, np.asarray(q0, float), np.asarray(qd0, float), np.asarray(q1, float),
                               np.asarray(qd1, float), dt, G, R, PH.rolling_factor, SCRATCH)
    return p, v, bool(sep)


@pytest.mark.parametrize("q", [(0.0, 0.10, 0.0), (0.0, -0.25, 0.0), (0.0, 0.0, 0.2), (0.0, 0.0, -0.4),
                               (0.4, 0.15, -0.2), (-0.7, -0.3, 0.3)])
def test_resting_ball_rolls_at_five_sevenths_g_sin_tilt(q):
    a, lat, n = frame_of(*q)
    p = 0.65 * a + 0.02 * lat + R * n                  # at rest on the blade surface
    dt = 1e-3
    p1, v1, sep = contact(p, np.zeros(3), q, (0, 0, 0), q, (0, 0, 0), dt)
    assert not sep
    tilt = math.acos(n[2])
    gt = np.array([0.0, 0.0, -G]) - (-G * n[2]) * n     # gravity along the blade
    down = gt / np.linalg.norm(gt)
    acc = v1 / dt
    expected = (5.0 / 7.0) * G * math.sin(tilt)
    assert acc @ down == pytest.approx(expected, rel=1e-6)
    assert np.linalg.norm(acc - (acc @ down) * down) < 1e-9 * G   # no other component
    assert abs(n @ p1 - R) < 1e-12                     # stays on the surface


def test_contact_separates_when_blade_accelerates_down_faster_than_g():
    x = 0.6
    q = (0.0, 0.0, 0.0)
    p = np.array([x, 0.0, R])
    dt = 1e-3
    # theta_ddot * x is the blade point's vertical acceleration (rotation about the shoulder)
    fast = -1.3 * G / x * dt            # theta rate change over the tick
    slow = -0.7 * G / x * dt
    _, _, sep = contact(p, np.zeros(3), q, (0, 0, 0), q, (0, fast, 0), dt)
    assert sep
    _, v, sep = contact(p, np.zeros(3), q, (0, 0, 0), q, (0, slow, 0), dt)
    assert not sep
    assert v[2] == pytest.approx(slow * x, rel=1e-9)   # follows the blade down


# ------------------------------------------------------------------ 7. servo

def servo_rk4(q0, qd0, qr, qdr, w, tau, n=4000):
    """e'' = -w^2 e - 2 w e' for q against the reference qr + qdr t, integrated with RK4."""
    h = tau / n
    y = np.array([q0, qd0], float)

    def f(t, y):
        e = y[0] - (qr + qdr * t)
        ed = y[1] - qdr
        return np.array([y[1], -w * w * e - 2 * w * ed])

    t = 0.0
    for _ in range(n):
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return y


@pytest.mark.parametrize("q0, qd0, qr, qdr, w, tau", [
    (0.1, -2.0, 0.3, 1.5, 2 * math.pi * 25, 0.02),
    (-0.4, 3.0, 0.2, -0.5, 2 * math.pi * 25, 0.001),
    (0.0, 0.0, 0.5, 0.0, 2 * math.pi * 5, 0.3),
    (0.2, 1.0, -0.1, 4.0, 2 * math.pi * 100, 0.01),
])
def test_servo_state_solves_the_critically_damped_ode(q0, qd0, qr, qdr, w, tau):
    q, qd = physics.servo_state(q0, qd0, qr, qdr, w, tau)
    qe, qde = servo_rk4(q0, qd0, qr, qdr, w, tau)
    assert q == pytest.approx(qe, abs=1e-9)
    assert qd == pytest.approx(qde, abs=1e-7)


@settings(max_examples=100, deadline=None)
@given(q0=st.floats(-1, 1), qd0=st.floats(-5, 5), qr=st.floats(-1, 1), qdr=st.floats(-5, 5),
       a=st.floats(0.0, 0.05), b=st.floats(0.0, 0.05))
def test_servo_state_composes(q0, qd0, qr, qdr, a, b):
    """Exact solution: advancing a then b equals advancing a + b (reference continued)."""
    w = 2 * math.pi * 25
    qa, qda = physics.servo_state(q0, qd0, qr, qdr, w, a)
    qab, qdab = physics.servo_state(qa, qda, qr + qdr * a, qdr, w, b)
    qs, qds = physics.servo_state(q0, qd0, qr, qdr, w, a + b)
    assert qab == pytest.approx(qs, abs=1e-11)
    assert qdab == pytest.approx(qds, rel=1e-12, abs=1e-9)


def test_servo_tracks_a_ramp_with_zero_steady_state_error():
    w = 2 * math.pi * 25
    qr, qdr = 0.1, 2.0
    for tau in (0.5, 1.0):
        q, qd = physics.servo_state(-0.3, 0.0, qr, qdr, w, tau)   # starts off the ramp
        assert abs(q - (qr + qdr * tau)) < 1e-12
        assert abs(qd - qdr) < 1e-10
    # on the ramp it stays exactly on it (feedforward of the reference velocity)
    for tau in (1e-4, 0.013, 0.2):
        q, qd = physics.servo_state(qr, qdr, qr, qdr, w, tau)
        assert q == pytest.approx(qr + qdr * tau, abs=1e-15) and qd == pytest.approx(qdr, abs=1e-15)
    # a step is followed without overshoot (critical damping)
    ts = np.linspace(0, 0.3, 301)
    qs = [physics.servo_state(0.0, 0.0, 1.0, 0.0, w, t)[0] for t in ts]
    assert np.all(np.diff(qs) >= -1e-15) and max(qs) <= 1.0 + 1e-12
