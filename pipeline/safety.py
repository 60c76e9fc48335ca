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

**The passive bounce** (``meets_held_blade``): in a workspace with boxes, when the step
before held (before the first estimate: the ready pose) and the estimate's flight meets the
still blade at the held pose within ``passive_window_s`` (the servo's settling time to 5 %
of a step, 30 ms at 25 Hz), no safe behaviour starts: a blade set moving then is caught
half way at the impact (seed 1415, throw 238 of the far-side benchmark: the ferry started
4 ms before a low throw met the waiting blade, whose weak rebound flew into the beam), so
the ball is left to bounce off the still blade and the rule decides on the rebound. What is
exact: the contact time of the estimate's ballistic flight with the still blade
(readypose.still_blade_contact). What is a model: the estimate taken as the truth, the
held blade taken as still (after a hold that ends a motion the servo still settles), and
nothing about where that passive rebound goes (readypose scores a ready pose by it).
Pure computation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bat import ON_BLADE_SPEED_MPS
from .behaviours import behaviour_reference_into, in_domain
from .ferry import ferry_is_safe
from .modes import PALM, TOSS
from .obstacles import first_contact, paddle_hits
from .reach import escaping, time_to_plane
from .readypose import still_blade_contact
from .errors import DeploymentError
from .robot import blade_frame_into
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
def meets_held_blade(b, q, phys, robot, sc) -> bool:
    """True when the ball estimate b (6,) in flight meets the still blade at the held pose
    q (3,) [rad] (readypose.still_blade_contact, exact for the ballistic flight) within
    passive_window_s, closing on it along its normal at ON_BLADE_SPEED_MPS or faster: a ball
    slower than that at the contact is on the blade (pipeline.bat's test), resting or rolling,
    not about to bounce, and holding for it would hold for ever (the rule's own HOLD meets
    its own condition; review12b: a ball 0.5-4 mm over the ready blade at rest was held).
    Uses the scratch rows sc.sw[0:5]."""
    F, v = sc.sw[0:3], sc.sw[4]
    t = still_blade_contact(q, b, phys.gravity_mps2, phys.ball_radius_m, robot.blade_s_min_m, robot.blade_s_max_m,
                            robot.blade_half_width_m, F, sc.sw[3], v)
    if not 0.0 <= t <= passive_window_s(robot):
        return False
    return -(F[2, 0] * v[0] + F[2, 1] * v[1] + F[2, 2] * v[2]) >= ON_BLADE_SPEED_MPS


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
    behaviour_is_safe and the passive bounce does not apply (module docstring: from a hold, with
    boxes, a ball meeting the held blade sc.qr within passive_window_s is left to bounce off
    it, so no safe row starts); -1 (HOLD) for none. When the row of the step before (sc.behaviour) is
    a keeping one (``keeps``) only the rows before it are asked, and it keeps the ball when
    none of them takes it."""
    g = phys.gravity_mps2
    kept = keeps(table, sc.behaviour)
    # the passive bounce: from a hold, a ball about to meet the held blade is left to bounce off it still
    passive = boxes.shape[0] > 0 and sc.behaviour < 0 and meets_held_blade(b, sc.qr, phys, robot, sc)
    for i in range(sc.behaviour if kept else table.shape[0]):
        row = table[i]
        if row.law == TOSS and row.ferry == 0 and row.bat == 0 and tossed(b, row.target_m, row.radius_m, g):
            return i  # on its way into the cup: the toss lets it go, nothing else may touch it
        if not in_domain(b, row, g):
            continue
        if row.contain == 1 and not escaping(b, chain_apex(b, table, row.apex_m, g), robot, g, phys.ball_radius_m,
                                             row.reach_margin_m):
            continue
        if row.safe == 0:
            return i
        if passive:
            continue
        if behaviour_is_safe(b, row, dep, phys, robot, limits, boxes, sc):
            return i
    return sc.behaviour if kept else -1


@njit(cache=True)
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
