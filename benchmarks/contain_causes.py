"""Where a containing deployment's out-of-reach episodes come from, by cause (issue 14).

    python benchmarks/contain_causes.py --a fixtures/deployment_contain.json \
        --throws 200 --seed 7 --outward-pokes 0.2 [--list] [--strikes]

The same throws as benchmarks/bench_workspace.py (throw i: start from
``default_rng([seed, i, 1])``, noise from ``default_rng([seed, i])``), arm A only. Every
episode that ends out of reach is put in exactly one cause, read from the truth, the
joints and the mode samples (not from the containing law's own tests):

- ``slid_off``: the last event before the end was the ball leaving the blade's contact;
- ``struck_out`` (by the containing row): the last event was a blade impact made while the
  containing row ran. Split by a replay of that impact with the restitution law on the
  true incoming velocity: ``servo_lag`` when the blade at the commanded reference (q_r,
  qd_r) would have sent the ball to a reachable next impact but the measured blade did
  not; ``strike_error`` when the commanded blade too sends it out (the plan from the
  estimate, or its apex choice, was wrong);
- ``hit_out_by_<behaviour>``: the last event was a blade impact made by a chain behaviour,
  and the containing row did not run afterwards (``..._bat_ran`` when it did);
- after the last event (a poke or a chain behaviour's impact) the ball flew freely out:
  ``never_invoked`` (the containing row never ran after it), ``too_late`` (it ran, but no
  point of the remaining true flight was within the blade's reach in time from its first
  step, though one was from the event), ``no_time`` (no point of the remaining flight was
  reachable even from the event itself: the ball out of the arm's reach before anything
  could act), ``no_strike`` (a reachable point existed from the containing row's first
  step, and no impact came).

Reachable in time (an optimistic bound, the blade as a line): a true ball centre at distance
s in [s_min, s_max] from the base, elevation within theta_max, bearing within phi_max,
whose yaw and pitch move from the measured joints at the start takes no longer than the
time to it at the joint rate limit. No recordings are written; --list prints each episode.

``--strikes`` also accounts for every blade bounce made while the containing row ran (a
bat's strikes and the bounces of its brake), by the law's state STRIKE_LOOK_S before it,
replayed through pipeline.bat from the control log (the estimate that step acted on) and
the commanded reference interpolated from the joints log (every 5 ms; so the replayed
achievability can differ from the live one near its threshold): ``braked`` (on the
blade or resting: the palm-law brake), ``achievable`` (pipeline.bat.achievable for the
apex it chose) or ``blind`` (none achievable: the nominal apex's strike made anyway;
``blind, at the plane`` when that strike's planned time was under AT_PLANE_S, the ball
already at the strike's plane). Each bounce's outcome is the ballistic landing at
z = r of the first truth sample after it (a clean flight: no poke or other blade event
before that sample, not in contact; else not scored), its distance from the row's goal;
``fatal`` counts the bounces that were the last event of an out-of-reach episode.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.bat import achievable, bat_plan, on_blade  # noqa: E402
from pipeline.behaviours import follow_through_rate  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402
from pipeline.reach import reachable, time_to_plane  # noqa: E402
from pipeline.robot import angular_velocity, blade_normal  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LIFTOFF, concat  # noqa: E402
from pipeline.simulator import EpisodeRunner, draw_throw  # noqa: E402
from pipeline.toss import landing_point, resting, strike_plan  # noqa: E402

STRIKE_LOOK_S = 0.03  # the law's state is read this long before each bounce [s]
AT_PLANE_S = 0.01     # a blind strike planned sooner than this: the ball already at its plane [s]
STRIKE_KINDS = ("braked", "achievable", "blind", "blind, at the plane")


def reachable_in_time(truth, joints, t0: float, robot, r: float) -> bool:
    """Some true ball centre after t0 [s] reachable in time from the joints at t0 (module docstring)."""
    i = min(int(np.searchsorted(joints["t_s"], t0)), len(joints) - 1)
    q0 = joints["q_rad"][i]
    for t, p in zip(truth["t_s"], truth["pos_m"]):
        if t < t0:
            continue
        rho = math.hypot(p[0], p[1])
        s, th, ph = math.hypot(rho, p[2] - r), math.atan2(p[2] - r, rho), math.atan2(p[1], p[0])
        if not (robot.blade_s_min_m <= s <= robot.blade_s_max_m) or abs(ph) > robot.phi_max_rad \
                or abs(th) > robot.theta_max_rad:
            continue
        if max(abs(ph - q0[0]), abs(th - q0[1])) / robot.joint_speed_max_radps <= t - t0:
            return True
    return False


def replay_lands_in_reach(imp, truth, q, qd, phys, robot) -> bool:
    """Whether the ball of blade impact ``imp`` (IMPACT_DTYPE row) would have its next impact
    in reach (margin 0) off a blade at joints q, rates qd (3,): restitution on the true
    incoming velocity (the truth sample before the impact, carried ballistically)."""
    g, r, alpha = phys.gravity_mps2, phys.ball_radius_m, phys.restitution
    k = max(int(np.searchsorted(truth["t_s"], imp["t_s"])) - 1, 0)
    v = truth["vel_mps"][k].copy()
    v[2] -= g * (imp["t_s"] - truth["t_s"][k])
    p = imp["pos_m"]
    n = blade_normal(q[0], q[1], q[2])
    u = np.cross(angular_velocity(q[0], q[1], q[2], qd[0], qd[1], qd[2]), p - r * n)
    vo = v + (1.0 + alpha) * (u @ n - v @ n) * n
    T = time_to_plane(p[2], vo[2], g, r)
    return bool(reachable(p[0] + vo[0] * T, p[1] + vo[1] * T, robot, 0.0))


def _interp(joints, t: float, field: str) -> np.ndarray:
    return np.array([np.interp(t, joints["t_s"], joints[field][:, j]) for j in range(3)])


def cause(segs, names, contain: set[int], cfg) -> tuple[str, dict]:
    """The cause of one out-of-reach episode (module docstring) and its details."""
    modes, pokes, imps = concat(segs, "modes"), concat(segs, "pokes"), concat(segs, "truth_impacts")
    truth, joints = concat(segs, "truth"), concat(segs, "joints")
    phys, robot, r = cfg.physics, cfg.robot, cfg.physics.ball_radius_m
    t_end = float(truth["t_s"][-1])
    lp = float(pokes["t_s"][-1]) if len(pokes) else -1.0
    li = float(imps["t_s"][-1]) if len(imps) else -1.0

    def row_at(t: float) -> int:
        i = int(np.searchsorted(modes["t_s"], t, side="right")) - 1
        return int(modes["behaviour"][i]) if i >= 0 else -1

    t_ev = max(lp, li)
    later = modes["behaviour"][modes["t_s"] > t_ev]
    ran_after = bool(np.isin(later, list(contain)).any())
    info = {"t_end": t_end, "t_event": t_ev, "poked": lp > li, "row_at_event": names.get(row_at(t_ev), "hold")}
    if li >= lp and len(imps):
        imp = imps[-1]
        if imp["kind"] == IMPACT_LIFTOFF:
            return "slid_off", info
        if imp["kind"] == IMPACT_BOUNCE:
            row = row_at(li)
            if row in contain:
                ref = replay_lands_in_reach(imp, truth, _interp(joints, li, "q_ref_rad"),
                                            _interp(joints, li, "qd_ref_radps"), phys, robot)
                act = replay_lands_in_reach(imp, truth, _interp(joints, li, "q_rad"),
                                            _interp(joints, li, "qd_radps"), phys, robot)
                info.update(ref_in_reach=ref, measured_in_reach=act)
                return ("struck_out:servo_lag" if ref and not act else "struck_out:strike_error"), info
            if not ran_after:
                return f"hit_out_by_{names.get(row, 'hold')}", info
    if not ran_after:
        return "never_invoked", info
    t_b = float(modes["t_s"][(modes["t_s"] > t_ev) & np.isin(modes["behaviour"], list(contain))][0])
    info["invoked_after_s"] = t_b - t_ev
    if reachable_in_time(truth, joints, t_b, robot, r):
        return "no_strike", info
    if reachable_in_time(truth, joints, t_ev, robot, r):
        return "too_late", info
    return "no_time", info


def law_state(b, q_now, row, law) -> tuple[str, float]:
    """The bat's branch for estimate b (6,) and commanded reference q_now (3,) (pipeline.bat:
    module docstring, steps 2-3) and the planned strike time [s] (NaN when braked)."""
    phys, robot, r = law.physics, law.robot, law.physics.ball_radius_m
    if on_blade(b, q_now, r) or resting(b, r):
        return "braked", math.nan
    target = np.array([row["goal_m"][0], row["goal_m"][1], row["goal_m"][2] + r])
    plan = np.empty(14)
    rate = follow_through_rate(row, robot)
    apex = bat_plan(b, row, phys, robot, law.limits, rate, q_now, target, plan)
    strike_plan(b, target, apex, row["pop_mps"], phys.gravity_mps2, r, phys.restitution, plan)
    if achievable(plan, r, row["lead_s"], robot, law.limits, rate, q_now):
        return "achievable", float(plan[0])
    return ("blind, at the plane" if plan[0] < AT_PLANE_S else "blind"), float(plan[0])


def clean_landing(t_imp: float, truth, events: np.ndarray, g: float, r: float):
    """(x, y) [m] where the flight of the first truth sample after t_imp [s] comes down
    through z = r (from below too: a ball centre under r at a tilted blade), or None when that flight is not clean (an event in events (times [s]) in
    (t_imp, sample], the ball in contact, or never coming down)."""
    j = int(np.searchsorted(truth["t_s"], t_imp, side="right"))
    if j >= len(truth) or truth["contact"][j] or np.any((events > t_imp) & (events <= truth["t_s"][j])):
        return None
    xy = np.empty(2)
    T = landing_point(truth["pos_m"][j], truth["vel_mps"][j], r, g, xy)
    return None if not math.isfinite(T) else (float(xy[0]), float(xy[1]))


def strike_records(segs, ci: int, law, out_of_reach: bool) -> list[tuple[str, float, bool]]:
    """(kind, landing distance from the row's goal [m] or NaN, fatal) of every blade bounce
    made while row ci ran (module docstring, --strikes)."""
    modes, imps, truth = concat(segs, "modes"), concat(segs, "truth_impacts"), concat(segs, "truth")
    joints, ctl, pokes = concat(segs, "joints"), concat(segs, "control"), concat(segs, "pokes")
    row, g, r = law.rule.table[ci], law.physics.gravity_mps2, law.physics.ball_radius_m
    t_ctl = ctl["t_ns"] / 1e9
    events = np.concatenate([imps["t_s"], pokes["t_s"]])
    last = max(float(imps["t_s"][-1]) if len(imps) else -1.0, float(pokes["t_s"][-1]) if len(pokes) else -1.0)
    out = []
    for imp in imps[imps["kind"] == IMPACT_BOUNCE]:
        t = float(imp["t_s"])
        i = int(np.searchsorted(modes["t_s"], t, side="right")) - 1
        if i < 0 or modes["behaviour"][i] != ci:
            continue
        k = min(int(np.searchsorted(t_ctl, t - STRIKE_LOOK_S)), len(ctl) - 1)
        kind, _t_c = law_state(ctl["state"][k], _interp(joints, t_ctl[k], "q_ref_rad"), row, law)
        xy = clean_landing(t, truth, events, g, r)
        d = math.nan if xy is None else math.hypot(xy[0] - row["goal_m"][0], xy[1] - row["goal_m"][1])
        out.append((kind, d, out_of_reach and t == last))
    return out


def strike_table(records) -> list[str]:
    """The printed --strikes table: per kind, bounces, clean flights, median landing
    distance, shares within 0.1 m and beyond 0.3 m, fatal."""
    lines = [f"  {'state ' + str(STRIKE_LOOK_S) + ' s before':24s}{'bounces':>8s}{'clean':>7s}{'median m':>10s}"
             f"{'< 0.1 m':>9s}{'> 0.3 m':>9s}{'fatal':>7s}"]
    for kind in STRIKE_KINDS:
        mine = [x for x in records if x[0] == kind]
        d = np.array([x[1] for x in mine if math.isfinite(x[1])])
        med, near, far = (np.median(d), np.mean(d < 0.1), np.mean(d > 0.3)) if len(d) else (math.nan,) * 3
        lines.append(f"  {kind:24s}{len(mine):8d}{len(d):7d}{med:10.3f}{near:9.2f}{far:9.2f}"
                     f"{sum(x[2] for x in mine):7d}")
    return lines


def _run(job):
    cfg, spec, seed, episodes, strikes = job
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    names = dict(enumerate(law.behaviour_names))
    contain = {i for i, b in enumerate(law.rule.order) if next(x for x in spec.behaviours if x.name == b.name).contain}
    calib = cam.default_stereo(cfg.cameras)
    centre = (cfg.deployment.goal_x_m, cfg.deployment.goal_y_m)
    goal = np.array(next((b.goal_m for b in spec.behaviours if b.contain), spec.behaviours[0].goal_m))
    out, feats, recs = [], [], []
    for ep in episodes:
        init = draw_throw(cfg, np.random.default_rng([seed, ep, 1]), centre, cfg.throw.radius_m)
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep, initial=init)
        segs = list(run.segments())
        res = run.result()
        feats.extend(invocation_features(segs, contain, goal, cfg.physics.gravity_mps2))
        if strikes:
            recs.extend(x for c in contain for x in strike_records(segs, c, law, res.outcome == "out_of_reach"))
        if res.outcome == "out_of_reach":
            c, info = cause(segs, names, contain, cfg)
            out.append((ep, res.outcome, c, info))
        else:
            out.append((ep, res.outcome, "", {}))
    return out, feats, recs


def invocation_features(segs, contain: set[int], goal: np.ndarray, g: float) -> list[tuple[float, float, float]]:
    """(eta [J/kg], phi [m], kappa [m/s]) about ``goal`` of the true ball at every start of
    a containing row's run (its first mode sample after another row's), truth interpolated."""
    modes, truth = concat(segs, "modes"), concat(segs, "truth")
    mine = np.isin(modes["behaviour"], list(contain))
    starts = modes["t_s"][mine & ~np.concatenate(([False], mine[:-1]))]
    out = []
    for t in starts:
        p = [np.interp(t, truth["t_s"], truth["pos_m"][:, j]) for j in range(3)]
        v = [np.interp(t, truth["t_s"], truth["vel_mps"][:, j]) for j in range(3)]
        out.append((g * (p[2] - goal[2]) + 0.5 * v[2] ** 2, math.hypot(p[0] - goal[0], p[1] - goal[1]),
                    math.hypot(v[0], v[1])))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="deployment file (with a containing row)")
    p.add_argument("--throws", type=int, default=200)
    p.add_argument("--first", type=int, default=0, help="first throw index")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--outward-pokes", type=float, default=0.2, help="rate [1/s] of pokes aimed outward")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--list", action="store_true", help="print every out-of-reach episode")
    p.add_argument("--strikes", action="store_true", help="account for every blade bounce under the containing row")
    args = p.parse_args(argv)
    cfg = dataclasses.replace(SimConfig(), frames=False)
    cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=args.outward_pokes, outward=1.0))
    spec = read_deployment(args.a).spec
    eps = list(range(args.first, args.first + args.throws))
    jobs = [(cfg, spec, args.seed, eps[i::args.workers], args.strikes) for i in range(args.workers)]
    if args.workers == 1:
        parts = [_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(args.workers) as ex:
            parts = list(ex.map(_run, jobs))
    rows = sorted((x for part, _f, _r in parts for x in part), key=lambda x: x[0])
    feats = np.array([f for _p, fs, _r in parts for f in fs]).reshape(-1, 3)
    print(f"{args.a}: {len(rows)} throws {eps[0]}-{eps[-1]}, seed {args.seed}, outward pokes {args.outward_pokes}/s")
    print("outcomes:", dict(sorted(Counter(o for _e, o, _c, _i in rows).items())))
    oor = [x for x in rows if x[1] == "out_of_reach"]
    print(f"out of reach {len(oor)}, by cause:")
    for c, k in Counter(c for _e, _o, c, _i in oor).most_common():
        print(f"  {c:28s}{k:4d}")
    if len(feats):
        qs = (0.5, 0.9, 0.99, 1.0)
        print(f"the containing row's runs: {len(feats)}; truth at their starts, quantiles {qs}:")
        for j, name in enumerate(("eta_jpkg", "phi_m", "kappa_mps")):
            print(f"  {name:10s}" + "".join(f"{v:9.3f}" for v in np.quantile(feats[:, j], qs)))
    if args.strikes:
        recs = [x for _p, _f, rs in parts for x in rs]
        print(f"blade bounces under the containing row: {len(recs)}; landing of the clean next flight from its goal:")
        print("\n".join(strike_table(recs)))
    if args.list:
        for ep, _o, c, info in oor:
            print(ep, c, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in info.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
