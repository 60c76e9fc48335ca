"""Paired throws in a workspace under two deployments (issue 14's figures).

    python benchmarks/bench_workspace.py --config fixtures/workspace_beam.toml \
        --a fixtures/deployment_ferry.json --b fixtures/deployment_default.json \
        --throws 500 --seed 14 --centre 0.6 0.42 --radius 0.06

Throw i of both arms is the same: its start state from ``default_rng([seed, i, 1])``
(uniform in a disc of --radius about --centre, heights and speeds of the config's throw
distribution) and its simulation noise from ``default_rng([seed, i])``, so the arms are
paired. Prints per arm the success rate (95 % Wilson interval), ball-obstacle and
paddle-obstacle collisions and the other outcomes, then exact McNemar tests on success,
on any collision and on out_of_reach (the episodes where exactly one arm had it). A ball
that hits an obstacle before its first blade impact (on the flight it was thrown on: no
behaviour touched it yet) is counted apart too (``hit_before_impact``), and so is a ball
dropped without any blade impact (``dropped_before_impact``: the paddle never reached it);
``--json`` lists the first 50 episodes of each arm that ended in a collision, and every
episode's outcome per arm (``outcomes``, in episode order: for a paired test against a run
of another tree).
``--outward-pokes RATE`` adds pokes aimed away from the goal (pokes.outward = 1;
the config option) at RATE per second for the containment figure. No recordings are written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.simulator import EpisodeRunner, draw_throw  # noqa: E402
from pipeline.stats import mcnemar_exact, wilson_interval  # noqa: E402

OUTCOMES = ("success", "hit_obstacle", "paddle_collision", "dropped", "out_of_reach", "timeout")


def paired_throws(job):
    """(episode, its EpisodeRunner) of every throw of ``job`` (cfg, spec, seed, episodes,
    centre, radius) under the deployment ``spec`` in the config's workspace: throw i starts
    from default_rng([seed, i, 1]) in the disc, its noise from default_rng([seed, i])."""
    cfg, spec, seed, episodes, centre, radius = job
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    calib = cam.default_stereo(cfg.cameras)
    for ep in episodes:
        init = draw_throw(cfg, np.random.default_rng([seed, ep, 1]), centre, radius)
        yield ep, EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep, initial=init)


def _run(job) -> list[tuple[int, str, str, int]]:
    out = []
    for ep, run in paired_throws(job):
        for _ in run.segments():
            pass
        r = run.result()
        out.append((ep, r.outcome, r.obstacle, r.n_impacts))
    return out


def run_arm(cfg, spec, seed, n, centre, radius, workers) -> dict[int, tuple[str, str, int]]:
    chunks = [list(range(i, n, workers)) for i in range(workers)]
    jobs = [(cfg, spec, seed, c, centre, radius) for c in chunks]
    if workers == 1:
        res = [_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(workers) as ex:
            res = list(ex.map(_run, jobs))
    return {ep: (o, ob, k) for part in res for ep, o, ob, k in part}


def arm_row(name: str, res: dict) -> dict:
    n = len(res)
    counts = {o: sum(1 for v in res.values() if v[0] == o) for o in OUTCOMES}
    lo, hi = wilson_interval(counts["success"], n)
    counts["hit_before_impact"] = sum(1 for v in res.values() if v[0] == "hit_obstacle" and v[2] == 0)
    counts["dropped_before_impact"] = sum(1 for v in res.values() if v[0] == "dropped" and v[2] == 0)
    collided = sorted(e for e, v in res.items() if v[0] in ("hit_obstacle", "paddle_collision"))
    return {"arm": name, "throws": n, **counts, "success_rate": counts["success"] / n, "success_interval": [lo, hi],
            "collision_episodes": collided[:50]}


def paired(a: dict, b: dict, pred) -> dict:
    eps = sorted(set(a) & set(b))
    a_only = sum(1 for e in eps if pred(a[e]) and not pred(b[e]))
    b_only = sum(1 for e in eps if pred(b[e]) and not pred(a[e]))
    return {"a_only": a_only, "b_only": b_only, "mcnemar_p": mcnemar_exact(a_only, b_only)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="simulator TOML (the workspace); frames are off here")
    p.add_argument("--a", required=True, help="deployment file of arm A")
    p.add_argument("--b", default="fixtures/deployment_default.json", help="deployment file of arm B")
    p.add_argument("--throws", type=int, default=500)
    p.add_argument("--seed", type=int, default=14)
    p.add_argument("--centre", type=float, nargs=2, default=None, help="throw centre x y [m] (default: the goal)")
    p.add_argument("--radius", type=float, default=None, help="throw disc radius [m] (default: the config's)")
    p.add_argument("--outward-pokes", type=float, default=0.0, help="rate [1/s] of pokes aimed outward")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    if args.outward_pokes > 0:
        cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=args.outward_pokes, outward=1.0))
    centre = tuple(args.centre) if args.centre else (cfg.deployment.goal_x_m, cfg.deployment.goal_y_m)
    radius = cfg.throw.radius_m if args.radius is None else args.radius
    arms = {}
    t0 = time.perf_counter()
    for name, path in (("A", args.a), ("B", args.b)):
        arms[name] = (path, run_arm(cfg, read_deployment(path).spec, args.seed, args.throws, centre, radius,
                                    args.workers))
    a, b = arms["A"][1], arms["B"][1]
    out = {"config": args.config, "throws": args.throws, "seed": args.seed, "centre": centre, "radius": radius,
           "outward_pokes_hz": args.outward_pokes,
           "arms": [dict(arm_row(k, v[1]), deployment=v[0]) for k, v in arms.items()],
           "success": paired(a, b, lambda v: v[0] == "success"),
           "collision": paired(a, b, lambda v: v[0] in ("hit_obstacle", "paddle_collision")),
           "out_of_reach": paired(a, b, lambda v: v[0] == "out_of_reach"),
           "wall_s": time.perf_counter() - t0,
           "outcomes": {k: [v[1][e][0] for e in sorted(v[1])] for k, v in arms.items()}}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{args.throws} paired throws, seed {args.seed}, centre {centre}, radius {radius} m, "
          f"config {args.config}, pokes {cfg.pokes.rate_hz}/s{' outward' if cfg.pokes.outward else ''}, "
          f"observer contact release {cfg.observer.contact_release_sigmas:g} sigmas over "
          f"{cfg.observer.contact_release_frames:g} frames" + ("" if cfg.observer.contact_release_sigmas else " (off)")
          + f", poke gate {cfg.observer.poke_gate:g}" + ("" if cfg.observer.poke_gate else " (off)")
          + (f", in contact {cfg.observer.poke_contact_gate:g}" if cfg.observer.poke_contact_gate else ""))
    cols = OUTCOMES[1:2] + ("hit_before_impact",) + OUTCOMES[2:4] + ("dropped_before_impact",) + OUTCOMES[4:]
    print(f"{'arm':4s}{'success':>10s}{'95 % Wilson':>16s}" + "".join(f"{o:>22s}" for o in cols) + "  deployment")
    for r in out["arms"]:
        lo, hi = r["success_interval"]
        print(f"{r['arm']:4s}{r['success']:>6d}/{r['throws']:<3d}{100 * r['success_rate']:5.1f} % "
              f"[{100 * lo:4.1f}, {100 * hi:4.1f}]" + "".join(f"{r[o]:>22d}" for o in cols) + f"  {r['deployment']}")
    for key in ("success", "collision", "out_of_reach"):
        s = out[key]
        print(f"McNemar {key}: A only {s['a_only']}, B only {s['b_only']}, exact p = {s['mcnemar_p']:.3g}")
    print(f"wall {out['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
