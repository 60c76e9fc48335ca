"""The observer's re-initialisation in contact (pipeline.observer_refit): when the estimate of a
ball resting on the blade loses it (the innovation gate fails twice, or the in-contact pair test
of ``poke_contact_gate`` fires), the velocity comes from a fit of the contact's newest
measurements, not from one innovation over a guessed lag. Unit level, an observer held in
contact of a ball at rest that starts rolling sideways (a poke of a resting ball, low enough to
stay on the blade): the velocity it reports after the jump is bounded by the roll's; before the
fix the one-frame widening read a 0.4 m/s roll as 1.7-2.3 m/s, and the pair test's 0.1 s lag
overshot when it fired late."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline import observer_refit as refit

FRAME = 1.0 / 60.0
G = 9.81
SIGMA = 0.012          # the filter's measurement sigma (the rig's meas_sigma_m)
T_JUMP = 0.5 + FRAME / 3.0   # the roll starts between two frames


def _roll(v: float, contact_gate: float, noise: float = 0.0, seed: int = 0, t_end: float = 1.3):
    """(times [s], the estimate's velocity along the roll [m/s], re-initialisations, pair fires) per frame:
    the ball at rest at (0.6, 0, 0.02) rolls along +y at v [m/s] from T_JUMP; measurements with
    noise [m] per axis; the in-flight poke gate 8 (the rig's), contact_gate in contact."""
    ob = obs.new_observer().view(np.recarray)[0]
    obs.start_track(ob, 0.0, np.array([0.6, 0.0, 0.02]), SIGMA, 2.0)
    ob.x[3:] = 0.0
    ob.contact = 1
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(1, int(t_end / FRAME)):
        t = k * FRAME
        y = 0.0 if t < T_JUMP else v * (t - T_JUMP)
        X = np.array([0.6, y, 0.02])
        if noise > 0.0:
            X = X + rng.normal(0.0, noise, 3)
        r0, p0 = int(ob.n_resets), int(ob.n_pokes)
        obs.update_position(ob, t, X, SIGMA, 0.3, G, 0.15, 8.0, contact_gate)
        rows.append((t, float(ob.x[4]), int(ob.n_resets) - r0, int(ob.n_pokes) - p0))
    return np.array(rows)


def _first_jump(rows, column: int):
    """(time after T_JUMP of the first frame after it with an event in column (2 resets, 3 pair
    fires) [s], the largest velocity over the 0.3 s from that frame on [m/s]), or None."""
    ev = np.nonzero((rows[:, column] > 0) & (rows[:, 0] >= T_JUMP))[0]
    if not len(ev):
        return None
    t0 = rows[ev[0], 0]
    win = (rows[:, 0] >= t0) & (rows[:, 0] <= t0 + 0.3)
    return t0 - T_JUMP, float(rows[win, 1].max())


@pytest.mark.parametrize("v", [0.6, 0.8, 1.0])
def test_a_roll_after_a_poke_is_not_overshot_when_the_gate_fails(v):
    """No contact gate (the default observer): a clean roll the contact filter lags until the
    innovation gate fails twice (0.1-0.2 s after it starts). The velocity after the widening
    is within 10 % of the roll's (the one-frame widening read 2.3-3.2 times it)."""
    rows = _roll(v, 0.0)
    got = _first_jump(rows, 2)
    assert got is not None, "the gate never failed"
    assert got[1] <= 1.1 * v, got


def test_a_roll_after_a_poke_with_measurement_noise():
    """The same with the filter's own noise (12 mm per axis), 0.4 m/s, 30 seeds: in the seeds where
    the gate fails (at least 15), the largest velocity in the 0.3 s after it is at most 1.25 times
    the roll's in the median and twice it in every seed (the one-frame widening: 4.4 times in
    the median)."""
    v = 0.4
    peaks = []
    for seed in range(1, 31):
        got = _first_jump(_roll(v, 0.0, SIGMA, seed), 2)
        if got is not None:
            peaks.append(got[1])
    assert len(peaks) >= 15
    assert np.median(peaks) <= 1.25 * v, peaks
    assert max(peaks) <= 2.0 * v, peaks


@pytest.mark.parametrize("v", [0.4, 0.42])
def test_a_late_firing_contact_jump_is_not_overshot(v):
    """The contact gate (8, the rig's): a clean roll slow enough that the pair test fires late
    (more than 0.15 s after it starts, the contact filter having taken in part of it): the
    velocity after is within 5 % of the roll's (the 0.1 s lag: 1.09-1.18 times it, the more the later it fires)."""
    rows = _roll(v, 8.0)
    got = _first_jump(rows, 3)
    assert got is not None, "the pair test never fired"
    assert got[0] > 0.15, got
    assert got[1] <= 1.05 * v, got


def test_a_late_firing_contact_jump_with_measurement_noise():
    """The contact gate, 0.3 m/s, 8 mm noise, 40 seeds: where the pair test fires late (> 0.15 s,
    at least 8 seeds) the largest velocity in the 0.3 s after is at most 1.3 times the roll's in
    the median (the 0.1 s lag: 1.5)."""
    v = 0.3
    late = []
    for seed in range(1, 41):
        got = _first_jump(_roll(v, 8.0, 0.008, seed), 3)
        if got is not None and got[0] > 0.15:
            late.append(got[1])
    assert len(late) >= 8
    assert np.median(late) <= 1.3 * v, late


def test_the_fit_takes_the_hinge_and_the_ring_forgets_an_outlier():
    """The fit itself: measurements at rest, then moving at (0, 0.5, 0) m/s from between two frames
    (seven frames after), 2 mm noise assumed: the re-initialised state is the motion after the hinge; a measurement
    forgotten leaves the ring; fewer than REFIT_MIN_FRAMES in the contact: no re-initialisation."""
    ob = obs.new_observer().view(np.recarray)[0]
    ob.contact = 1
    ob.contact_t = 0.0
    ob.x[2] = 0.02   # the estimate's height on the blade, the measurements' (not rising)
    tj = 0.2 + FRAME / 2.0
    for k in range(1, 20):
        t = k * FRAME
        refit.push(ob, t, np.array([0.6, 0.5 * max(t - tj, 0.0), 0.02]))
    assert ob.ms_n == refit.RING
    t_k = 19 * FRAME
    assert refit.refit_contact(ob, t_k, 0.002, 0.3)   # 2 mm: a hinge of this size is significant
    assert ob.x[4] == pytest.approx(0.5, abs=1e-9)
    assert ob.x[1] == pytest.approx(0.5 * (t_k - tj), abs=1e-9)
    assert ob.x[3] == pytest.approx(0.0, abs=1e-9) and ob.x[5] == pytest.approx(0.0, abs=1e-9)
    assert ob.P[4, 4] >= refit.REFIT_VEL_FLOOR_MPS ** 2 - 1e-15
    refit.forget(ob, 18 * FRAME)
    assert ob.ms_n == refit.RING - 1 and 18 * FRAME not in list(ob.ms_t[:ob.ms_n])
    ob.contact_t = 16.5 * FRAME   # the contact began three frames ago
    x0 = ob.x.copy()
    assert not refit.refit_contact(ob, t_k, 0.002, 0.3)
    assert np.array_equal(ob.x, x0)


def test_a_false_fire_at_rest_does_not_throw_the_estimate():
    """A ball at rest, the filter's own noise (12 mm), the contact gate 8, 10 seeds of 59 s: the pair
    test fires falsely (about once a minute); the estimate's horizontal speed in the 0.2 s after each
    fire stays below 0.25 m/s (the 0.1 s lag: up to 0.44; a hinge taken at 10 sigma^2: 0.84, which
    lifted a palmed ball 23 mm in the closed loop of tests/test_observer_release.py). The blade
    constraint's projection is played by holding the height (a level blade)."""
    peaks = []
    for seed in range(1, 11):
        ob = obs.new_observer().view(np.recarray)[0]
        obs.start_track(ob, 0.0, np.array([0.6, 0.0, 0.02]), SIGMA, 2.0)
        ob.x[3:] = 0.0
        ob.contact = 1
        rng = np.random.default_rng(seed)
        speed, fired = [], []
        for k in range(1, int(59.0 / FRAME)):
            n0 = int(ob.n_resets) + int(ob.n_pokes)
            obs.update_position(ob, k * FRAME, np.array([0.6, 0.0, 0.02]) + rng.normal(0.0, SIGMA, 3), SIGMA, 0.3,
                                G, 0.15, 8.0, 8.0)
            ob.x[2], ob.x[5] = 0.02, 0.0
            speed.append(float(np.hypot(ob.x[3], ob.x[4])))
            fired.append(k * FRAME > 1.0 and int(ob.n_resets) + int(ob.n_pokes) > n0)
        peaks += [max(speed[i:i + 12]) for i in np.nonzero(fired)[0]]
    assert len(peaks) >= 5
    assert max(peaks) < 0.25, peaks


# The vertical case (observer_refit.rising): a ball poked up off the blade from rest must leave it in
# the estimate. 5338c34's re-initialisation held the height on the blade at every jump, so such a
# ball (a poke up off the palm; each cup toss's pop from rest, with no microphone event) stayed
# on the blade in the estimate (tests/test_scenarios.py, tests/test_cup.py failed with it).
R, Q0, QD0 = 0.02, np.zeros(3), np.zeros(3)   # the level blade at the goal (normal +z), the ball's radius
SMIN, SMAX, HW, EXIT_GAP = 0.35, 1.0, 0.1, 0.03
TICK = 0.002                                   # the blade constraint runs at the control rate


def _pop(vz: float, poke_gate: float, contact_gate: float, noise: float = 0.0, seed: int = 0) -> float | None:
    """The time [s] after T_JUMP at which the estimate leaves the blade (contact 0), or None by
    T_JUMP + 0.4 s: the ball at rest on the level blade at (0.6, 0, R), in contact in the
    estimate, flies straight up at vz [m/s] from T_JUMP; measurements at 60 Hz with noise [m]
    per axis; the blade constraint (exit gap 3 cm) at every TICK."""
    ob = obs.new_observer().view(np.recarray)[0]
    obs.start_track(ob, 0.0, np.array([0.6, 0.0, R]), SIGMA, 2.0)
    ob.x[3:] = 0.0
    ob.contact = 1
    W = np.zeros((8, 3))
    rng = np.random.default_rng(seed)
    n_frames = int((T_JUMP + 0.4) / FRAME)
    k_next = 1
    for tick in range(1, int(round(n_frames * FRAME / TICK)) + 1):
        t = tick * TICK
        while k_next * FRAME <= t and k_next < n_frames:
            tk = k_next * FRAME
            tau = max(tk - T_JUMP, 0.0)
            X = np.array([0.6, 0.0, R + vz * tau - 0.5 * G * tau * tau])
            if noise > 0.0:
                X = X + rng.normal(0.0, noise, 3)
            obs.update_position(ob, tk, X, SIGMA, 0.3, G, 0.15, poke_gate, contact_gate)
            k_next += 1
        obs.blade_constraint(ob, t, Q0, QD0, G, R, 0.7, 0.3, EXIT_GAP, SMIN, SMAX, HW, 5.0 / 7.0, W)
        if ob.contact == 0:
            return t - T_JUMP if t >= T_JUMP else -1.0
    return None


@pytest.mark.parametrize("vz", [2.0, 1.2])
@pytest.mark.parametrize("gates", [(0.0, 0.0), (8.0, 8.0)])
def test_a_ball_poked_up_off_the_blade_leaves_it_in_the_estimate(vz, gates):
    """A clean poke straight up from rest (2 m/s, 1.2 m/s), without the poke gates (the default
    observer) and with both at 8 (the containment rig's): the estimate leaves the blade within
    0.1 s (the height held on the blade at every jump: never)."""
    got = _pop(vz, *gates)
    assert got is not None and 0.0 <= got <= 0.1, got


@pytest.mark.parametrize("vz", [2.0, 1.2])
@pytest.mark.parametrize("gates", [(0.0, 0.0), (8.0, 8.0)])
def test_a_ball_poked_up_off_the_blade_with_measurement_noise(vz, gates):
    """The same with the filter's own noise (12 mm per axis), 20 seeds: the estimate leaves the
    blade within 0.15 s in every seed (0.03-0.13 s, the same frames as the observer before the
    re-initialisation existed)."""
    got = [_pop(vz, *gates, SIGMA, seed) for seed in range(1, 21)]
    assert all(g is not None and 0.0 <= g <= 0.15 for g in got), got


def test_the_observers_measurement_ring_is_as_long_as_the_refit_reads():
    """The ring's length is written twice: the state's fields (pipeline.observer_state, a literal in
    the dtype) and ``observer_refit.RING``, which the compiled code indexes with and without bounds
    checks. They must agree (review19b)."""
    from pipeline.observer_state import OBSERVER_DTYPE
    assert OBSERVER_DTYPE["ms_X"].shape == (refit.RING, 3)
    assert OBSERVER_DTYPE["ms_t"].shape == (refit.RING,)
