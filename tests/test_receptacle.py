"""The receptacle's contacts and capture against closed forms (pipeline.receptacle)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import receptacle as rc
from pipeline.errors import ConfigError

G = 9.81
R_BALL = 0.02
E_CUP = 0.5
# x, y, floor z, inner radius, wall, rim height [m]
CUP = np.array([0.8, 0.3, 0.0, 0.06, 0.004, 0.08])


def test_a_ball_dropped_inside_stays_and_rests_at_the_closed_form_time():
    H = 0.5  # fall of the centre to the floor contact [m]
    p0 = np.array([CUP[0], CUP[1], CUP[2] + R_BALL + H])
    t_end, x, y, z, vx, vy, vz, at_rest, n, first = rc.fly(p0, np.zeros(3), 5.0, G, R_BALL, E_CUP, CUP)
    u = math.sqrt(2 * G * H)
    t_rest, k = math.sqrt(2 * H / G), 1
    while E_CUP * u >= rc.REST_SPEED_MPS:  # bounce k leaves e u; it flies 2 e u / g
        u *= E_CUP
        t_rest += 2 * u / G
        k += 1
    assert at_rest and first == rc.FLOOR and n == k
    assert t_end == pytest.approx(t_rest, rel=1e-6)
    assert rc.inside(np.array([x, y, z]), R_BALL, CUP) and z == pytest.approx(CUP[2] + R_BALL)
    assert (vx, vy, vz) == (0.0, 0.0, 0.0)


def test_a_ball_on_the_rims_outer_side_does_not_enter():
    rho_corner = CUP[3] + CUP[4]
    top = CUP[2] + CUP[5]
    p0 = np.array([CUP[0] + rho_corner + R_BALL / 2, CUP[1], top + 0.3])
    t_hit = rc.first_contact(p0, np.zeros(3), 2.0, G, R_BALL, CUP)
    z_contact = top + math.sqrt(R_BALL ** 2 - (R_BALL / 2) ** 2)  # touching the rounded outer edge
    assert t_hit == pytest.approx(math.sqrt(2 * (p0[2] - z_contact) / G), rel=1e-6)
    t_end, x, y, z, vx, vy, vz, at_rest, n, first = rc.fly(p0, np.zeros(3), 1.0, G, R_BALL, E_CUP, CUP)
    assert first == rc.RIM and not at_rest
    assert vx > 0 and x > CUP[0] + rho_corner + R_BALL  # knocked outward, falls past the outside
    assert not rc.inside(np.array([x, y, z]), R_BALL, CUP)


def test_a_horizontal_throw_meets_the_outer_wall_at_the_analytic_time():
    D, speed = 0.25, 3.0
    p0 = np.array([CUP[0] + CUP[3] + CUP[4] + R_BALL + D, CUP[1], CUP[2] + CUP[5] / 2])
    v0 = np.array([-speed, 0.0, 0.0])
    tau = rc.first_contact(p0, v0, 1.0, 0.0, R_BALL, CUP)
    assert tau == pytest.approx(D / speed, abs=1e-8)
    p = p0 + v0 * tau
    vx, vy, vz, part, vn = rc.bounce(p, v0, R_BALL, E_CUP, CUP)
    assert part == rc.OUTER_WALL and vx == pytest.approx(E_CUP * speed) and vn == pytest.approx(E_CUP * speed)


def test_a_lob_through_the_opening_is_placed_where_its_bounces_drift_to():
    # apex 0.4 m above the rim, first floor contact on the axis, launched 0.05 m to the side;
    # a cushioned floor (e 0.3): the bounces drift vx * (their flight times) and stay clear of
    # the wall, so the rest point is a closed form
    e, top = 0.3, CUP[2] + CUP[5]
    p0 = np.array([CUP[0] - 0.05, CUP[1], top + 0.1])
    t_up = math.sqrt(2 * 0.3 / G)
    t_down = math.sqrt(2 * (top + 0.4 - (CUP[2] + R_BALL)) / G)  # apex to the floor contact of the centre
    v0 = np.array([0.05 / (t_up + t_down), 0.0, G * t_up])
    t_end, x, y, z, vx, vy, vz, at_rest, n, first = rc.fly(p0, v0, 5.0, G, R_BALL, e, CUP)
    u, drift_t = G * t_down, 0.0
    while e * u >= rc.REST_SPEED_MPS:
        u *= e
        drift_t += 2 * u / G
    assert at_rest and first == rc.FLOOR and rc.inside(np.array([x, y, z]), R_BALL, CUP)
    assert t_end == pytest.approx(t_up + t_down + drift_t, rel=1e-6)
    assert x == pytest.approx(CUP[0] + v0[0] * drift_t, abs=1e-7) and y == pytest.approx(CUP[1])


def test_no_flight_penetrates_the_cup():
    rng = np.random.default_rng(11)
    n_checked = 0
    for _ in range(3000):
        p0 = np.array([CUP[0], CUP[1], CUP[2]]) + rng.uniform([-0.15, -0.15, 0.05], [0.15, 0.15, 0.4])
        v0 = 2.0 * (CUP[:3] + [0.0, 0.0, 0.04] - p0) + rng.normal(0.0, 0.5, 3)  # roughly at the cup
        if rc.cup_distance(*p0, CUP)[0] <= R_BALL:
            continue
        T = 0.6
        tau = rc.first_contact(p0, v0, T, G, R_BALL, CUP)
        ts = np.linspace(0.0, T if tau < 0 else tau, 200)
        gaps = [rc.cup_distance(p0[0] + v0[0] * t, p0[1] + v0[1] * t, p0[2] + v0[2] * t - 0.5 * G * t * t,
                                CUP)[0] - R_BALL for t in ts]
        assert min(gaps) >= -1e-7, "the ball entered the solid before the reported contact"
        if tau >= 0:
            assert gaps[-1] == pytest.approx(0.0, abs=1e-7)
            n_checked += 1
    assert n_checked > 300  # enough flights actually touched the cup


def test_bad_cups_are_refused_with_the_field_named():
    with pytest.raises(ConfigError, match="inner_radius_m"):
        rc.check_cup([0, 0, 0, 0.01, 0.004, 0.08], R_BALL)
    with pytest.raises(ConfigError, match="rim_height_m"):
        rc.check_cup([0, 0, 0, 0.06, 0.004, 0.03], R_BALL)
    with pytest.raises(ConfigError, match="6 finite numbers"):
        rc.check_cup([0, 0, 0, 0.06], R_BALL)
    assert rc.check_cup(CUP, R_BALL).shape == (6,)
