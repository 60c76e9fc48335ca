"""The true success of a deployment's domains inside the composite itself, on fresh throws
(issue 14: "the fitted domains' true success, truth at invocation start, >= target for
every behaviour"), scored by code of its own (not pipeline.domainfit's).

    python benchmarks/bench_domaincheck.py --config fixtures/workspace_beam.toml \
        --deployment fixtures/deployment_ferry_far_fitted.json --throws 500 --seed 1415 \
        --centre 0.6 0.42 --radius 0.06 --target 0.9

Throw i is bench_workspace.py's throw i (start from ``default_rng([seed, i, 1])`` in the
disc, noise from ``default_rng([seed, i])``), run under the whole deployment. In each
episode the behaviours that ran (the recorded mode samples' behaviour rows, HOLD samples
skipped) form a sequence of *invocations*: maximal runs of one behaviour. An invocation of
behaviour B starts at its first mode sample t0; its evidence is the TRUE ball there (truth
interpolated linearly at t0), its features (eta, phi, kappa) about B's own goal; it counts
for B's domain when those lie strictly inside B's box in the deployment file. It succeeds
when the TRUE ball reaches the domain of B's handover H (pipeline.chain's: the behaviour
that runs at B's goal; features about H's goal) at a truth sample in [t0, t1], where t1 is
the end of the next invocation when that is H's, else the start of the next invocation (a
hand-over to anything but H ends B's chance), or the episode's end when B ran last; for the
task-goal behaviour (no handover) when the episode ends in success with B's the last
invocation. Prints per behaviour the invocations that started inside its box, their true
success with a 95 % Wilson interval against ``--target``, and how many started outside.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from bench_workspace import paired_throws  # noqa: E402
from ingest.deployment import read_deployment  # noqa: E402
from pipeline.chain import chain_report  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.outcomes import TASK_SUCCESSES  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402


def _run(job) -> list[tuple[int, str, np.ndarray, np.ndarray, np.ndarray]]:
    """(episode, outcome, truth (n, 7) t, p, v, mode sample times (m,), behaviour rows (m,))."""
    out = []
    for ep, run in paired_throws(job):
        truth, modes = [], []
        for seg in run.segments():
            truth.append(np.column_stack([seg.truth["t_s"], seg.truth["pos_m"], seg.truth["vel_mps"]]))
            modes.append(np.column_stack([seg.modes["t_s"], seg.modes["behaviour"]]))
        tr, md = np.concatenate(truth), np.concatenate(modes)
        out.append((ep, run.result().outcome, tr, md[:, 0], md[:, 1].astype(int)))
    return out


def invocations(t: np.ndarray, rows: np.ndarray) -> list[tuple[int, float, float]]:
    """(row, start [s], end [s]) of the maximal runs of one behaviour row, HOLD (-1) skipped."""
    keep = rows >= 0
    t, rows = t[keep], rows[keep]
    out = []
    for i in range(len(rows)):
        if i == 0 or rows[i] != rows[i - 1]:
            out.append([int(rows[i]), float(t[i]), float(t[i])])
        else:
            out[-1][2] = float(t[i])
    return [tuple(x) for x in out]


def inside(truth: np.ndarray, goal, upper, g: float) -> np.ndarray:
    """(n,) bool: the states of truth rows (t, p, v) strictly inside the box ``upper``
    (eta [J/kg], phi [m], kappa [m/s]) about ``goal`` (3,) [m]."""
    eta = g * (truth[:, 3] - goal[2]) + 0.5 * truth[:, 6] ** 2
    phi = np.hypot(truth[:, 1] - goal[0], truth[:, 2] - goal[1])
    kappa = np.hypot(truth[:, 4], truth[:, 5])
    return (eta < upper[0]) & (phi < upper[1]) & (kappa < upper[2])


def score(episodes, names, goals, uppers, handover, g: float) -> dict[str, list[int]]:
    """Per behaviour [inside-box invocations, their successes, invocations started outside]."""
    tally = {n: [0, 0, 0] for n in names}
    for _ep, outcome, tr, t, rows in episodes:
        inv = invocations(t, rows)
        for k, (row, t0, _t_end) in enumerate(inv):
            b = names[row]
            x0 = np.array([[t0] + [np.interp(t0, tr[:, 0], tr[:, j]) for j in range(1, 7)]])
            if not inside(x0, goals[b], uppers[b], g)[0]:
                tally[b][2] += 1
                continue
            h = handover[b]
            nxt = inv[k + 1] if k + 1 < len(inv) else None
            if h is None:
                ok = outcome in TASK_SUCCESSES and nxt is None
            else:
                t1 = tr[-1, 0] if nxt is None else (nxt[2] if names[nxt[0]] == h else nxt[1])
                win = (tr[:, 0] >= t0) & (tr[:, 0] <= t1)
                ok = bool(np.any(inside(tr[win], goals[h], uppers[h], g)))
            tally[b][0] += 1
            tally[b][1] += int(ok)
    return tally


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="simulator TOML (the workspace); frames are off here")
    p.add_argument("--deployment", required=True)
    p.add_argument("--throws", type=int, default=500)
    p.add_argument("--seed", type=int, default=14)
    p.add_argument("--centre", type=float, nargs=2, default=None, help="throw centre x y [m] (default: the goal)")
    p.add_argument("--radius", type=float, default=None, help="throw disc radius [m] (default: the config's)")
    p.add_argument("--target", type=float, default=0.9)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    spec = read_deployment(args.deployment).spec
    centre = tuple(args.centre) if args.centre else (cfg.deployment.goal_x_m, cfg.deployment.goal_y_m)
    radius = cfg.throw.radius_m if args.radius is None else args.radius
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    order = list(law.rule.order)
    names = [b.name for b in order]
    rows = {b.name: b for b in spec.behaviours}
    goals = {n: np.array(rows[n].goal_m, float) for n in names}
    uppers = {n: np.array(rows[n].domain.upper(), float) for n in names}
    handover = chain_report(order).handovers
    jobs = [(cfg, spec, args.seed, list(range(i, args.throws, args.workers)), centre, radius)
            for i in range(args.workers)]
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:
            eps = [e for part in ex.map(_run, jobs) for e in part]
    else:
        eps = [e for j in jobs for e in _run(j)]
    tally = score(eps, names, goals, uppers, handover, cfg.physics.gravity_mps2)
    out, met = {}, True
    for n in names:
        k_in, k_ok, k_out = tally[n][0], tally[n][1], tally[n][2]
        lo, hi = wilson_interval(k_ok, k_in) if k_in else (float("nan"), float("nan"))
        ok = k_in > 0 and k_ok / k_in >= args.target
        met &= ok
        out[n] = {"handover": handover[n], "inside": k_in, "successes": k_ok, "interval": [lo, hi],
                  "outside": k_out, "meets_target": ok}
    if args.json:
        print(json.dumps({"deployment": args.deployment, "seed": args.seed, "throws": args.throws,
                          "behaviours": out}, indent=2))
        return 0
    print(f"{args.deployment}: {args.throws} throws, seed {args.seed}, centre {centre}, radius {radius} m")
    for n, r in out.items():
        lo, hi = r["interval"]
        print(f"{n}: invocations started inside its box {r['inside']}, true success {r['successes']}/{r['inside']} = "
              f"{100 * r['successes'] / max(r['inside'], 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
              f"{'>=' if r['meets_target'] else '<'} target {args.target}; hands over to {r['handover'] or '(task goal)'}; "
              f"started outside its box {r['outside']}")
    print("every behaviour meets the target" if met else "target NOT met for every behaviour")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
