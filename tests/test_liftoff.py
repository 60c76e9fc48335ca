"""A ball resting on the moving blade leaves it only into free flight that stays off the
blade (pipeline.simtick._contact_piece; SCIENCE.md "Ball flight and impacts").

The servo ticks are run directly on a hand-set state (the ball in resting contact, the
joints and their rates, a reference moving linearly), with the loop's own tick
(simtick.ball_over_tick) and servo end (simloop._servo_end); the gap of the ball surface
above the blade plane is taken from the tick's motion log at 11 times in every tick
(simtick.ball_in_tick, the blade pose from the servo's closed form), as the frames and
truth samples are.

The marginal case is a state of session 17's sampling failure (tests/test_sampling.py, a
throw with pokes: the blade lifting a rolling ball and slowing down, the normal force at
the tick start -0.45 m/s^2 by the contact step's estimate and about -0.023 with the Coriolis term,
the servo's jerk pressing the blade back up within the tick). Before the fix the ball was
flown free from that tick start, sank 1.2e-7 m into the blade by the tick's end, and the
impact search (which needs the ball on the +n side at its start) never found it again: it
fell through the blade, 5 mm below after 40 ms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from pipeline import simtick as stk
from pipeline.camera import default_stereo
from pipeline.params import Thresholds, config_from_dict
from pipeline.robot import TRIG_ROWS, blade_axes, blade_normal_xyz, point_velocity
from pipeline.segments import C_TIMP, IMPACT_LIFTOFF
from pipeline.simloop import _servo_end
from pipeline.simulator import EpisodeRunner

SAMPLES = 11  # gap samples per tick, at both ends and between


@njit
def _drive(st, scr, lg, phys, robot, mic, qr0, qdr0, n, rng, out):
    """n servo ticks from the state st[0] against the reference qr0 + qdr0 t (t from the
    first tick); out[k] = (time at the tick end, lowest gap [m] in the tick, contact at the
    tick end)."""
    s, sc, logs = st[0], scr[0], lg[0]
    W, Q, rows, trig = sc.W, sc.Q, sc.rows, sc.trig
    trig[:TRIG_ROWS] = math.nan
    trig[TRIG_ROWS, 0] = 0.0
    boxes, cup = np.zeros((0, 7)), np.zeros(0)
    dt, wn = robot.servo_dt_s, 2.0 * math.pi * robot.servo_bandwidth_hz
    r, g = phys.ball_radius_m, phys.gravity_mps2
    qs, qds, p, v = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    t0 = s.t
    for k in range(n):
        for j in range(3):
            Q[stk.Q_REF, j] = qr0[j] + qdr0[j] * (s.t - t0)
            Q[stk.QD_REF, j] = qdr0[j]
            Q[stk.Q_START, j] = s.q[j]
            Q[stk.QD_START, j] = s.qd[j]
        n_rows = stk.ball_over_tick(s, s.t, phys, robot, mic, boxes, cup, logs.counts, logs.impacts, logs.mic, rng,
                                    W, Q, rows, trig)
        low = math.inf
        for i in range(SAMPLES):
            tau = dt * i / (SAMPLES - 1)
            stk.servo_into(Q[stk.Q_START], Q[stk.QD_START], Q[stk.Q_REF], Q[stk.QD_REF], wn, tau, qs, qds)
            stk.ball_in_tick(rows, n_rows, tau, qs, g, r, p, v)
            nx, ny, nz = blade_normal_xyz(qs[0], qs[1], qs[2])
            low = min(low, nx * p[0] + ny * p[1] + nz * p[2] - r)
        _servo_end(s, robot, False, logs.counts, logs.joints, Q)
        out[k, 0] = s.t
        out[k, 1] = low
        out[k, 2] = s.contact


def run_ticks(p, v, q, qd, qr, qdr, n: int):
    """(out (n, 3) as _drive's, the logged impacts, the final loop state) of n ticks from
    the ball (p, v) resting on the blade at joints q, rates qd."""
    cfg = config_from_dict({"frames": False})
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), Thresholds(), np.random.default_rng(0))
    st = run.st
    st["p"][0], st["v"][0], st["q"][0], st["qd"][0], st["contact"][0] = p, v, q, qd, 1
    out = np.zeros((n, 3))
    pr = run.params
    _drive(st, run.scratch, run.logs.buffers, pr.phys, pr.robot, pr.mic, np.asarray(qr, float),
           np.asarray(qdr, float), n, run.rng, out)
    lg = run.logs.buffers[0]
    return out, lg["impacts"][:lg["counts"][C_TIMP]].copy(), st[0]


# session 17's episode (seed 92 of tests/test_sampling.py's throws, episode 81, on the reverted
# observer change 5338c34) at t = 12.465 s: the ball in contact, the tick's reference
MARGINAL = dict(
    p=[0.710872655958516, 0.08794938080752315, 0.0491392634330458],
    v=[0.39475005877418357, 0.41552921987149566, 0.8181942002685796],
    q=[0.057881535209078204, 0.03872957241178186, 0.030355301953874977],
    qd=[0.8456756642542352, 1.0905302945034594, 0.535505510452028],
    qr=[0.058695223235655555, 0.039949622523162434, 0.030950166062484866],
    qdr=[0.7527720472340087, 0.9480093164797141, 0.46492157698834613])


def test_no_liftoff_into_the_blade():
    """The marginal liftoff: the ball is never below the blade (beyond rounding, 1e-12 m)
    in any tick, and it is still on it after 40 ms (the blade keeps rising with the
    reference: no liftoff at all)."""
    out, imp, s = run_ticks(**MARGINAL, n=40)
    assert out[:, 1].min() >= -1e-12, out[:, 1].min()
    assert out[-1, 2] == 1
    assert not np.any(imp["kind"] == IMPACT_LIFTOFF)


@pytest.mark.parametrize("qdr_theta", [-2.0, 0.0, 1.0])
def test_a_ball_on_a_decelerating_blade_still_leaves(qdr_theta):
    """A ball carried up at 1.2 m/s by the level blade (theta rate 2 rad/s at 0.6 m) whose
    reference slows (theta rate 1, 0 or -2 rad/s): the servo decelerates the blade faster
    than gravity, the ball leaves in the first tick (a liftoff logged at t = 0) and flies
    above the blade (never below it; 2 mm or more above after 20 ms)."""
    q, qd = np.zeros(3), np.array([0.0, 2.0, 0.0])
    _a, _lat, n = blade_axes(*q)
    p = 0.6 * np.asarray(_a) + 0.02 * np.asarray(n)
    v = point_velocity(q, qd, p - 0.02 * np.asarray(n))  # the blade point's velocity: at rest on it
    out, imp, s = run_ticks(p, v, q, qd, q, (0.0, qdr_theta, 0.0), n=20)
    assert imp["kind"][0] == IMPACT_LIFTOFF and imp["t_s"][0] == 0.0
    assert np.all(out[:, 2] == 0)
    assert out[:, 1].min() >= -1e-12
    assert out[-1, 1] > 0.002, out[-1, 1]
