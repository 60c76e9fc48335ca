"""Safe domains: a behaviour applies only where, under it, ball and paddle stay clear of
every obstacle (issue 14 item 3).

A behaviour marked ``safe`` in its deployment is chosen only when its domain box contains
the state (pipeline.behaviours.in_domain) *and* ``behaviour_is_safe``: with the workspace
boxes inflated by SAFETY_MARGIN_M (``safety_boxes``; the ControlLaw holds them),

1. **the flight to the next impact** — ballistic from the estimate until the ball centre
   comes down to the impact plane z = r — touches no box (obstacles.first_contact: exact
   for the ballistic flight of the estimate, to 1 nm, against the inflated boxes);
2. **the paddle's sweep** under this behaviour over that flight — the behaviour's mirror
   reference at SWEEP_SAMPLES + 1 evenly spaced times of the predicted flight, clipped to
   the joint limits — meets no box (obstacles.paddle_hits, exact for each sampled pose:
   blade rectangle and arm link);
3. **the next flight after the impact** — from the predicted impact point, the estimate's
   horizontal velocity, rising to the behaviour's set-point apex — touches no box
   (first_contact again; juggle and catch only).

What is exact: the contact tests of each predicted flight and each sampled paddle pose.
What is conservative: the 2 cm margin on every box (a ball or blade passing closer than
that counts as a collision). What is a model, neither exact nor guaranteed conservative:
the estimate is taken as the truth (observer error is covered by the margin only), the
paddle is assumed to follow the mirror reference (follow-through smoothing and servo lag
ignored), its motion between the sampled poses is not tested, and the flight after the
impact assumes the law reaches its apex in one bounce with unchanged horizontal velocity.
When no behaviour's (safe) domain contains the state the controller holds (mode HOLD).

**The passive bounce** (``passive_hold``, a latch in the control state): in a workspace with
boxes, when the step before held (before the first estimate: the ready pose) and the
estimate's flight meets the still blade at the held pose within ``passive_window_s`` (the
servo's settling time to 5 % of a step, 30 ms at 25 Hz), closing on it at
bat.ON_BLADE_SPEED_MPS or faster, the hold latches and no safe behaviour starts until the
impact is past: a blade set moving then is caught half way at the impact (seed 1415, throw
238 of the far-side benchmark: the ferry started 4 ms before a low throw met the waiting
blade, whose weak rebound flew into the beam), so the ball is left to bounce off the still
blade and the rule decides on the rebound. The latch lets go when an estimate whose newest
measurement is after the (latest) predicted contact no longer comes down onto the blade,
when a still-closing estimate puts the contact beyond the window, or at the first predicted
contact plus the oldest usable estimate's age (max_estimate_age_s), whichever comes first.
It does not let go on the observer's own prediction of the bounce (an estimate rising off
the blade whose newest measurement is from before the contact: review12b found the rule,
deciding afresh on every estimate, let go 1.8-15 ms before the true impact in 11 of the 24
throws it held on seed 1416). What is exact: the contact time of the estimate's ballistic
flight with the still blade (physics.still_blade_contact, for the simulator's blade model:
the centre's projection inside the rectangle). What is a model: the estimate taken as the
truth at the latch (its timing error is covered only by the release waiting for a
measurement after the contact), the held blade taken as still (after a hold that ends a
motion the servo still settles), the 5 % settling time as "in time" (a convention, not shown
safe), and nothing about where that passive rebound goes
(benchmarks/readypose_search.py scores a ready pose by it).
Pure computation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bat import ON_BLADE_SPEED_MPS
from .behaviours import behaviour_reference_into, in_domain, in_domain_of
from .ferry import ferry_is_safe
from .modes import PALM, TOSS
from .obstacles import first_contact, paddle_hits
from .physics import still_blade_contact
from .reach import escaping, time_to_plane
from .errors import DeploymentError
from .robot import blade_frame_into, same_float
from .toss import tossed


SAFETY_MARGIN_M = 0.02  # every box is inflated by this much for the safe-domain tests
SWEEP_SAMPLES = 12      # paddle poses tested over the predicted flight (plus its start)
SERVO_SETTLE = 4.744    # the critically damped servo's error after a step is 5 % at this many 1/omega


@njit(cache=True)
def passive_window_s(robot) -> float:
    """The time [s] the servo needs to follow a step of its reference to within 5 % (the
    critically damped follower of bandwidth f: (1 + w t) exp(-w t) = 0.05, w t = 4.744,
    w = 2 pi f; 30 ms at 25 Hz): a blade set moving from a hold less than this before the
    ball meets it is caught half way, and the impact is neither the still blade's nor the
    one the behaviour planned."""
    return SERVO_SETTLE / (2.0 * math.pi * robot.servo_bandwidth_hz)


@njit(cache=True)
def held_blade_contact(b, q, phys, robot, sc) -> float:
    """The time [s] from now at which the ball estimate b (6,) in flight meets the still blade
    at the held pose q (3,) [rad] (physics.still_blade_contact, exact for the ballistic flight
    and the simulator's blade model) closing on it along its normal at ON_BLADE_SPEED_MPS or
    faster; -1.0 when it does not meet it, or closes slower: a ball that slow at the contact is
    on the blade (pipeline.bat's test), resting or rolling, not about to bounce (review12b: a
    ball 0.5-4 mm over the ready blade at rest would have been held for for ever). Uses the
    scratch rows sc.sw[0:5]."""
    F, v = sc.sw[0:3], sc.sw[4]
    t = still_blade_contact(q, b, phys.gravity_mps2, phys.ball_radius_m, robot.blade_s_min_m, robot.blade_s_max_m,
                            robot.blade_half_width_m, F, sc.sw[3], v)
    if t < 0.0 or -(F[2, 0] * v[0] + F[2, 1] * v[1] + F[2, 2] * v[2]) < ON_BLADE_SPEED_MPS:
        return -1.0
    return t


PASSIVE_FREE, PASSIVE_HELD, PASSIVE_SPENT = 0, 1, 2  # the control state's ``passive`` latch


@njit(cache=True)
def passive_hold(b, t_ns: int, estimate_t_ns: int, max_age_ns: int, phys, robot, boxes, sc) -> bool:
    """THE passive-hold latch (module docstring), run by the control step on every valid,
    fresh estimate b (6,) at t_ns [ns] whose newest measurement is from estimate_t_ns [ns],
    before the switching rule; True while the hold applies (no behaviour that moves the blade
    starts). Its state is the control state's (sc.passive, sc.passive_t_ns, sc.passive_end_ns):

    * it latches (PASSIVE_HELD) when, with boxes, the step before held (sc.behaviour < 0) and
      held_blade_contact at sc.qr lies within passive_window_s: passive_t_ns is the predicted contact, passive_end_ns that
      plus max_age_ns (the oldest usable estimate: past it an estimate whose newest
      measurement is not after the contact is stale and held for anyway);
    * while latched, an estimate still coming down onto the held blade (moving towards its
      plane now, held_blade_contact >= 0) moves passive_t_ns to its own predicted contact and
      keeps the hold, unless that contact is beyond passive_window_s (the blade then has time
      to settle: the hold ends, FREE); an estimate that does not (rising off the blade, even
      if it would come down onto it again later, or passing beside it) ends
      the hold only when its newest measurement is after passive_t_ns (a frame taken after the
      predicted contact; when the prediction is early the true impact can still be ahead, and
      the release has no margin for that: review13e 1); before that the rise is the observer's own prediction of
      the bounce (its blade constraint), which may come early (review12b: 11 of 24 held throws
      of seed 1416 let go 1.8-15 ms before the true impact), and the hold stays;
    * it ends at passive_end_ns whatever the estimate (PASSIVE_SPENT: no new latch until a
      behaviour has run, so the hold is bounded).

    The control step sets PASSIVE_SPENT back to FREE when a behaviour runs. Pure, allocation
    free; uses the scratch rows sc.sw[0:5]."""
    if boxes.shape[0] == 0:
        return False
    if sc.passive == PASSIVE_HELD:
        if t_ns >= sc.passive_end_ns:
            sc.passive = PASSIVE_SPENT
            return False
        t = held_blade_contact(b, sc.qr, phys, robot, sc)
        F = sc.sw[0:3]  # the held blade's frame (held_blade_contact wrote it)
        if t >= 0.0 and F[2, 0] * b[3] + F[2, 1] * b[4] + F[2, 2] * b[5] < 0.0:  # coming down onto it now
            if t > passive_window_s(robot):
                sc.passive = PASSIVE_FREE
                return False
            sc.passive_t_ns = t_ns + int(round(t * 1e9))
            return True
        if estimate_t_ns > sc.passive_t_ns:
            sc.passive = PASSIVE_FREE
            return False
        return True
    if sc.passive == PASSIVE_FREE and sc.behaviour < 0:
        t = held_blade_contact(b, sc.qr, phys, robot, sc)
        if 0.0 <= t <= passive_window_s(robot):
            sc.passive = PASSIVE_HELD
            sc.passive_t_ns = t_ns + int(round(t * 1e9))
            sc.passive_end_ns = sc.passive_t_ns + max_age_ns
            return True
    return False


def safety_boxes(boxes: np.ndarray, margin_m: float = SAFETY_MARGIN_M) -> np.ndarray:
    """(m, 6) rows min x, y, z, max x, y, z [m] of the boxes inflated by margin_m."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 6)
    b[:, :3] -= margin_m
    b[:, 3:] += margin_m
    return np.ascontiguousarray(b)


@njit(cache=True)
def _ballistic(b, t: float, g: float, out) -> None:
    out[0] = b[0] + b[3] * t
    out[1] = b[1] + b[4] * t
    out[2] = b[2] + b[5] * t - 0.5 * g * t * t
    out[3] = b[3]
    out[4] = b[4]
    out[5] = b[5] - g * t


@njit(cache=True)
def behaviour_is_safe(b, row, dep, phys, robot, limits, boxes, sc) -> bool:
    """The safe-domain test (module docstring) of behaviour ``row`` for ball estimate b (6,)
    against the inflated boxes (m, 6); sc: scratch record (CONTROL_STATE_DTYPE fields sb,
    sq, sqd, sw). True without boxes."""
    if boxes.shape[0] == 0:
        return True
    if row.ferry == 1:
        return ferry_is_safe(b, row, phys, robot, limits, boxes)
    g, r = phys.gravity_mps2, phys.ball_radius_m
    T = time_to_plane(b[2], b[5], g, r)
    if T > 0.0:
        tob, _k = first_contact(b[:3], b[3:], T, g, r, boxes)
        if tob >= 0.0:
            return False
    F = sc.sw[13:16]
    for k in range(SWEEP_SAMPLES + 1):
        _ballistic(b, T * k / SWEEP_SAMPLES, g, sc.sb)
        behaviour_reference_into(row, sc.sb, dep, phys, robot, limits, boxes, sc.qr, sc.qdr, sc.sq, sc.sqd)
        for j in range(3):
            sc.sq[j] = min(max(sc.sq[j], -limits[j]), limits[j])
        blade_frame_into(sc.sq[0], sc.sq[1], sc.sq[2], F)
        if paddle_hits(F[0], F[1], robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m,
                       boxes, sc.sw) >= 0:
            return False
    if row.law != PALM:
        _ballistic(b, T, g, sc.sb)  # the predicted impact point
        rise = max(row.apex_m + r - sc.sb[2], 0.0)
        vz = math.sqrt(2.0 * g * rise)
        sc.sb[5] = vz
        tob, _k = first_contact(sc.sb[:3], sc.sb[3:], vz / g, g, r, boxes)
        if tob >= 0.0:
            return False
    return True


@njit(cache=True)
def choose_safe_behaviour(b, table, dep, phys, robot, limits, boxes, sc) -> int:
    """THE switching rule of a deployment: the row of the first behaviour (priority order)
    that is a toss whose aim b's flight falls into (pipeline.toss.tossed), or whose domain
    contains b, for a containing behaviour whose test reach.escaping holds (the ball's next
    impact, or the one after it, on a flight to the apex of the behaviour the chain would
    run, ``chain_apex``, out of reach), and for a safe behaviour that passes
    behaviour_is_safe and the passive hold is not latched (sc.passive, set by passive_hold in
    the control step: a ball about to meet the held blade is left to bounce off it, so no safe
    row starts; a row that is not safe still does: the passive bounce is part of the safe
    rule, and a deployment without safe rows runs as without it); -1 (HOLD) for none. When the row of the step before (sc.behaviour) is
    a keeping one (``keeps``) only the rows before it are asked, and it keeps the ball when
    none of them takes it. (choose_safe_behaviour_of with b's features about the task goal.)"""
    gx, gy = dep.goal_x_m, dep.goal_y_m
    return choose_safe_behaviour_of(b, table, gx, gy, math.hypot(b[0] - gx, b[1] - gy), math.hypot(b[3], b[4]),
                                    dep, phys, robot, limits, boxes, sc)


@njit(cache=True, inline="always")
def choose_safe_behaviour_of(b, table, gx: float, gy: float, phi: float, kap: float, dep, phys, robot, limits, boxes,
                             sc) -> int:
    """choose_safe_behaviour given b's phi [m] about the point (gx, gy) [m] and its kappa
    [m/s] (the features the control step took about the task goal; pipeline.features): each
    row's domain test (behaviours.in_domain_of) takes phi again only for a row whose goal is
    not the last one it was taken about, with the same operations (the same values)."""
    g = phys.gravity_mps2
    kept = keeps(table, sc.behaviour)
    # the passive bounce (passive_hold, run by the control step): the ball is left to bounce off the still blade
    passive = boxes.shape[0] > 0 and sc.passive == PASSIVE_HELD
    for i in range(sc.behaviour if kept else table.shape[0]):
        row = table[i]
        if row.law == TOSS and row.ferry == 0 and row.bat == 0 and tossed(b, row.target_m, row.radius_m, g):
            return i  # on its way into the cup: the toss lets it go, nothing else may touch it
        if not (same_float(row.goal_m[0], gx) and same_float(row.goal_m[1], gy)):
            gx, gy = row.goal_m[0], row.goal_m[1]
            phi = math.hypot(b[0] - gx, b[1] - gy)  # features' phi about this row's goal
        if not in_domain_of(b, row, g, phi, kap):
            continue
        if row.contain == 1 and not escaping(b, chain_apex(b, table, row.apex_m, g), robot, g, phys.ball_radius_m,
                                             row.reach_margin_m):
            continue
        if row.safe == 0:
            return i  # a row that is not safe is not held back by the passive bounce (review12b 5)
        if passive:
            continue
        if behaviour_is_safe(b, row, dep, phys, robot, limits, boxes, sc):
            return i
    return sc.behaviour if kept else -1


@njit(cache=True, inline="always")
def keeps(table, prev: int) -> bool:
    """True when row ``prev`` (the behaviour of the step before, -1 for HOLD) is a keeping
    toss or place (``"keep": true``): once it has run, no behaviour after it in priority
    order takes the ball from it, whatever the estimate's features, until the controller
    holds; one before it (place's handover, the toss) still takes the ball where its rule
    says. Its run is then the run its handover probes score (pipeline.domainfit: the
    behaviour alone from the hand-over on). Without it the composite takes the ball back
    whenever the estimate of the behaviour's own motion leaves its fitted box (the toss's
    pop flight, whose estimated kappa wanders past a bound fitted at the hand-over; place's
    carry, which palm took over above place's kappa bound)."""
    return 0 <= prev < table.shape[0] and table[prev].keep == 1


def ready_pose(ready_q_rad, goal_m, robot, limits: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The pose (3,) [rad] the arm waits at before its first estimate: ``ready_q_rad`` (a
    deployment's declared ready pose) or, when None, the blade level pointing at goal_m
    (x, y [m]). A declared pose must lie within the joint limits (limits[:3] [rad]) and its
    paddle (blade and link) must meet none of ``boxes`` (the law's inflated boxes), else a
    DeploymentError naming the key."""
    if ready_q_rad is None:
        return np.array([math.atan2(goal_m[1], goal_m[0]), 0.0, 0.0])
    q = np.array(ready_q_rad, dtype=np.float64)
    for j, joint in enumerate(("phi", "theta", "psi")):
        if not abs(q[j]) <= limits[j]:
            raise DeploymentError(f"key 'ready_q_rad[{j}]' ({joint}): expected |{joint}| <= {limits[j]:.6g} rad "
                                  f"(the robot's limit), got {q[j]!r}")
    F, W = np.empty((3, 3)), np.empty((5, 3))
    blade_frame_into(q[0], q[1], q[2], F)
    k = paddle_hits(F[0], F[1], robot.blade_s_min_m, robot.blade_s_max_m, robot.blade_half_width_m, boxes, W)
    if k >= 0:
        raise DeploymentError(f"key 'ready_q_rad': the paddle at {q.tolist()} rad meets workspace box {k} "
                              f"(inflated by {SAFETY_MARGIN_M} m); expected a pose clear of every box")
    return q


@njit(cache=True)
def chain_apex(b, table, own_apex_m: float, g: float) -> float:
    """The apex [m] of the flight after the next impact that the containment test predicts:
    the set-point apex of the behaviour the chain would run on b (the first row that is not
    a containing one whose domain contains b), or the containing row's own own_apex_m when
    that is higher or none does (palm's is 0: a palmed ball is followed for as long as the
    containing law's flight)."""
    for i in range(table.shape[0]):
        row = table[i]
        if row.contain == 0 and in_domain(b, row, g):
            return max(row.apex_m, own_apex_m)
    return own_apex_m
