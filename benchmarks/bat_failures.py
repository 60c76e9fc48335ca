"""Why a containing behaviour fails where it is handed the ball, by cause, from the truth
(issue 14: the containing bat's true success over drawn invocations).

    python benchmarks/bat_failures.py --deployment fixtures/deployment_contain.json \
        --config fixtures/sim_contain_nogate.toml --behaviour contain --to catch \
        --probes 1500 --seed 2014 --workers 2 [--no-pokes-after] [--list]

The probes of ``benchmarks/bat_truth.py --drawn-invocation`` (the same episodes, the
same hand-over, the same scoring: counted when the true start lies strictly inside the
file's box, a success when a truth sample from then on lies in ``--to``'s box about its
goal), and every failure put in exactly one cause, read from the truth, the pokes, the
true blade events and the mode samples (not from the law's own tests). The episode after
the hand-over ends out of reach, dropped, or at the probe's timeout; the cause is its last
true event before the end:

- ``poked_out`` / ``poked_dropped``: a poke, and the ball then flew out of reach / to the
  floor with no blade event after it;
- ``struck_out`` / ``struck_dropped``: a bounce off the blade (the bat's strike or the
  bounce of its brake: ``:braked``, ``:achievable``, ``:blind``, ``:at_plane``, the bat's
  branch replayed from the control log STRIKE_LOOK_S before it, as
  benchmarks/contain_causes.py --strikes does);
- ``slid_out`` / ``slid_dropped``: the ball leaving the blade's contact (rolled or slid off);
- ``timeout:<where>``: the probe's time ran out with the ball still in play and never in
  the target's box; ``on_blade`` (in contact at the end: braked on the blade, not brought
  to the goal), ``in_flight``;
- ``other:<outcome>``.

Each failure also records whether a poke came after the hand-over (``poked during``), the
pokes' count, and the truth at the start (eta, phi, kappa about the behaviour's goal, and
whether the ball was in contact). ``--no-pokes-after`` runs the same probes with no random
poke after the hand-over (the runner's next poke time set to infinity there; the episode's
noise after it then differs, so it is a counterfactual, not a pairing): how much of the
failure the pokes during the bat cause.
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

from bat_truth import count_starts, feats, inside, segments_to_nth_invocation  # noqa: E402
from contain_causes import STRIKE_LOOK_S, _interp, law_state  # noqa: E402
from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.params import PROBE_PRESETS, config_from_toml, SimConfig  # noqa: E402
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LANDING, IMPACT_LIFTOFF, concat  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402

VERR_MPS = 0.25  # an estimate this far off the true velocity [m/s] is counted as the observer's part
BRANCH = {"braked": "braked", "achievable": "achievable", "blind": "blind", "blind, at the plane": "at_plane"}


def probe_segments(cfg, calib, law, alone, row: int, timeout_s: float, seed: int, ep: int, nth: int,
                   no_pokes_after: bool):
    """(hand-over time [s] or NaN, every segment) of one probe episode, handed over at the
    start of the ``nth`` invocation of ``row`` (benchmarks/bat_truth.py's probe)."""
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep)
    segs, t0 = segments_to_nth_invocation(run, row, nth)
    if t0 == t0:
        run.hand_to(alone, timeout_s)
        if no_pokes_after:
            run.st["next_poke"][0] = math.inf
        segs.extend(run.segments())
    return t0, segs, run.result().outcome


def classify(t0: float, segs, outcome: str, row: int, law) -> tuple[str, dict]:
    """The cause of one failed probe (module docstring) and its details."""
    truth, pokes, imps = concat(segs, "truth"), concat(segs, "pokes"), concat(segs, "truth_impacts")
    ctl, joints = concat(segs, "control"), concat(segs, "joints")
    pk = pokes[pokes["t_s"] >= t0]
    im = imps[imps["t_s"] >= t0]
    t_end = float(truth["t_s"][-1])
    t_ctl = ctl["t_ns"] / 1e9
    info = {"pokes": len(pk), "first_poke_s": float(pk["t_s"][0] - t0) if len(pk) else math.nan,
            "dur_s": t_end - t0, "bounces": int(np.sum(im["kind"] == IMPACT_BOUNCE))}
    lp = float(pk["t_s"][-1]) if len(pk) else -1.0
    li = float(im["t_s"][-1]) if len(im) else -1.0
    t_ev = max(lp, li, t0)
    # the estimate's error in velocity on the control steps from the last event (or the
    # hand-over) to STRIKE_LOOK_S before the end, median [m/s]: the observer's part
    sel = (t_ctl >= t_ev) & (t_ctl <= max(t_end - STRIKE_LOOK_S, t_ev)) & ctl["valid"]
    if li > lp and li >= t0:
        sel = (t_ctl >= li - 0.1) & (t_ctl <= li - STRIKE_LOOK_S) & ctl["valid"]
    if sel.any():
        vt = np.column_stack([np.interp(t_ctl[sel], truth["t_s"], truth["vel_mps"][:, j]) for j in range(3)])
        info["est_verr"] = float(np.median(np.linalg.norm(ctl["state"][sel, 3:] - vt, axis=1)))
    else:
        info["est_verr"] = math.nan
    if outcome == "timeout":
        return f"timeout:{'on_blade' if truth['contact'][-1] else 'in_flight'}", info
    if outcome not in ("out_of_reach", "dropped"):
        return f"other:{outcome}", info
    end = "out" if outcome == "out_of_reach" else "dropped"
    if lp < 0 and li < 0:
        return f"free_{end}", info
    if lp > li:
        info["event_before_end_s"] = t_end - lp
        return f"poked_{end}", info
    imp = im[-1]
    info["event_before_end_s"] = t_end - li
    if imp["kind"] == IMPACT_LIFTOFF:
        return f"slid_{end}", info
    if imp["kind"] == IMPACT_LANDING:
        return f"landed_{end}", info
    k = min(int(np.searchsorted(t_ctl, li - STRIKE_LOOK_S)), len(ctl) - 1)
    kind, t_c = law_state(ctl["state"][k], _interp(joints, t_ctl[k], "q_ref_rad"), law.rule.table[row], law)
    info["planned_s"] = t_c
    return f"struck_{end}:{BRANCH[kind]}", info


def _run(job):
    cfg, spec, name, to_name, seed, episodes, no_pokes_after = job
    by = {b.name: b for b in spec.behaviours}
    me, to = by[name], by[to_name]
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    alone = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=name, boxes=cfg.workspace.array())
    row = list(law.behaviour_names).index(name)
    arow = list(alone.behaviour_names).index(name)
    calib = cam.default_stereo(cfg.cameras)
    g = cfg.physics.gravity_mps2
    out = []
    for ep in episodes:
        count = count_starts(cfg, calib, law, row, seed, ep)
        nth = 1 + int(np.random.default_rng([seed, ep, 2]).integers(count)) if count else 0
        if not nth:
            out.append((ep, "never", None, {}))
            continue
        t0, segs, outcome = probe_segments(cfg, calib, law, alone, row, PROBE_PRESETS[me.law].timeout_s, seed, ep,
                                           nth, no_pokes_after)
        if t0 != t0:
            out.append((ep, "never", None, {}))
            continue
        tr = concat(segs, "truth")
        x0 = np.array([[np.interp(t0, tr["t_s"], tr[f][:, j]) for f in ("pos_m", "vel_mps") for j in range(3)]])
        f0 = feats(x0[:, :3], x0[:, 3:], me.goal_m, g)[0]
        if not inside(f0[None, :], me.domain.upper())[0]:
            out.append((ep, "outside", None, {}))
            continue
        after = tr["t_s"] >= t0
        hit = inside(feats(tr["pos_m"][after], tr["vel_mps"][after], to.goal_m, g), to.domain.upper())
        ok = bool(hit.any())
        i0 = min(int(np.searchsorted(tr["t_s"], t0)), len(tr) - 1)
        start = {"eta": float(f0[0]), "phi": float(f0[1]), "kappa": float(f0[2]), "contact0": bool(tr["contact"][i0]),
                 "z0": float(x0[0, 2]), "nth": nth, "count": count}
        if ok:
            t_ok = float(tr["t_s"][after][int(np.argmax(hit))])
            pk = concat(segs, "pokes")["t_s"]
            start.update(pokes=int(np.sum((pk >= t0) & (pk <= t_ok))), dur_s=t_ok - t0)
            out.append((ep, "ok", None, start))
            continue
        c, info = classify(t0, segs, outcome, arow, alone)
        info.update(start)
        out.append((ep, "fail", c, info))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--deployment", required=True)
    p.add_argument("--config", help="simulator TOML (the rig: pokes); frames are off here")
    p.add_argument("--behaviour", default="contain")
    p.add_argument("--to", default="catch")
    p.add_argument("--probes", type=int, default=1500)
    p.add_argument("--first", type=int, default=0, help="first probe index")
    p.add_argument("--seed", type=int, default=2014)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-pokes-after", action="store_true", help="no random poke after the hand-over (counterfactual)")
    p.add_argument("--list", action="store_true", help="print every failure")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    spec = read_deployment(args.deployment).spec
    eps = list(range(args.first, args.first + args.probes))
    jobs = [(cfg, spec, args.behaviour, args.to, args.seed, eps[i::args.workers], args.no_pokes_after)
            for i in range(args.workers)]
    if args.workers == 1:
        parts = [_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(args.workers) as ex:
            parts = list(ex.map(_run, jobs))
    rows = sorted((x for part in parts for x in part), key=lambda x: x[0])
    kinds = Counter(k for _e, k, _c, _i in rows)
    n = kinds["ok"] + kinds["fail"]
    lo, hi = wilson_interval(kinds["ok"], n) if n else (math.nan, math.nan)
    print(f"{args.deployment}: {args.behaviour}, {len(rows)} probes {eps[0]}-{eps[-1]}, seed {args.seed}, rig "
          f"{args.config}, drawn invocation{', no pokes after the hand-over' if args.no_pokes_after else ''}")
    print(f"  started inside {n}; reached {args.to}'s domain {kinds['ok']} = {100 * kinds['ok'] / max(n, 1):.1f} % "
          f"[{100 * lo:.1f}, {100 * hi:.1f}]; never handed over {kinds['never']}, started outside {kinds['outside']}")
    fails = [x for x in rows if x[1] == "fail"]
    print(f"  failures {len(fails)}, by cause (poked during the bat / not; the estimate's median velocity error "
          f"before the last event over {VERR_MPS} m/s)")
    for c, k in Counter(x[2] for x in fails).most_common():
        pd = sum(1 for x in fails if x[2] == c and x[3]["pokes"] > 0)
        ve = sum(1 for x in fails if x[2] == c and x[3].get("est_verr", 0.0) > VERR_MPS)
        print(f"    {c:28s}{k:5d}   {pd:4d} / {k - pd:4d}   {ve:4d}")
    pd = sum(1 for x in fails if x[3]["pokes"] > 0)
    oks = [x for x in rows if x[1] == "ok"]
    print(f"  poked after the hand-over (before success): failures {pd} of {len(fails)}; successes "
          f"{sum(1 for x in oks if x[3]['pokes'] > 0)} of {len(oks)}; time to success median "
          f"{np.median([x[3]['dur_s'] for x in oks]) if oks else math.nan:.2f} s")
    for lab, sel in (("contact at the start", lambda i: i["contact0"]), ("in flight at the start",
                                                                          lambda i: not i["contact0"])):
        a = [x for x in rows if x[1] in ("ok", "fail") and sel(x[3])]
        k = sum(1 for x in a if x[1] == "ok")
        print(f"  {lab}: {k} / {len(a)} = {100 * k / max(len(a), 1):.1f} %")
    if args.list:
        for ep, _k, c, info in fails:
            print(ep, c, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in info.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
