"""True success of a behaviour's deployed domain on fresh hand-over probes, scored by code
of its own (issue 14: the containing bat's fitted domain; not pipeline.domainfit's labels).

    python benchmarks/bat_truth.py --deployment fixtures/deployment_contain_fitted.json \
        --config fixtures/sim_contain.toml --behaviour contain --to catch \
        --probes 1500 --seed S --drawn-invocation

Probe episode i: the deployment itself, its domains as in the file, on the default throw
``default_rng([seed, i])`` in the config's rig (outward pokes for a bat), until the mode
samples first show the behaviour's row (with ``--drawn-invocation``: the episode is run
to its end first and the invocations of the row it starts are counted, a start being a
mode sample of the row after one of another; then it is run again until the start of one
of them drawn uniform by ``default_rng([seed, i, 2])``, the hand-over a containing
behaviour's fit probes it at); from there that behaviour alone
(``EpisodeRunner.hand_to`` with its probe law) for at most its law's probe timeout
(pipeline.params.PROBE_PRESETS). Scored from the truth stream only: the start is that
first mode sample, the true state interpolated there; the probe counts when the start's
features about the behaviour's goal (eta = g (z - z_goal) + vz^2 / 2, phi the horizontal
distance, kappa the horizontal speed) lie strictly inside the file's domain box; it
succeeds when the true ball at some truth sample from the start on has its features about
``--to``'s goal inside ``--to``'s domain box. Prints the count, the successes and the 95 %
Wilson interval, and every drawn episode not counted (never handed over, started outside).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig, config_from_toml  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402

WATCH_S = 0.01  # the composite's stretches while it is watched for the behaviour [s]


def feats(p: np.ndarray, v: np.ndarray, goal, g: float) -> np.ndarray:
    """(n, 3) eta [J/kg], phi [m], kappa [m/s] of positions p, velocities v (n, 3) about goal."""
    return np.column_stack([g * (p[:, 2] - goal[2]) + 0.5 * v[:, 2] ** 2,
                            np.sqrt((p[:, 0] - goal[0]) ** 2 + (p[:, 1] - goal[1]) ** 2),
                            np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)])


def inside(f: np.ndarray, upper) -> np.ndarray:
    """Rows of f (n, 3) strictly below the box's upper bounds (3,)."""
    return np.all(f < np.asarray(upper, dtype=float)[None, :], axis=1)


def invocation_starts(rows, last: int, row: int) -> list[int]:
    """Indices of the mode samples ``rows`` (behaviour rows) that start an invocation of
    ``row``: a sample of it after one of another row (``last``: the row before them)."""
    return [i for i in range(len(rows)) if rows[i] == row and (rows[i - 1] if i else last) != row]


def count_starts(cfg, calib, law, row: int, seed: int, ep: int) -> int:
    """The invocations of ``row`` the composite's episode ``ep`` starts, run to its end."""
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep)
    k, last = 0, -1
    for seg in run.segments(WATCH_S):
        rows = seg.modes["behaviour"]
        k += len(invocation_starts(rows, last, row))
        last = int(rows[-1]) if len(rows) else last
    return k


def segments_to_nth_invocation(run, row: int, nth: int):
    """(segments, start time [s]) of the composite's episode ``run`` (an EpisodeRunner)
    watched in WATCH_S stretches up to the one in which the ``nth`` invocation of ``row``
    starts, and that start's mode-sample time; NaN when the episode ends first (every
    segment then). The runner is left there, for ``hand_to``."""
    segs, last, seen = [], -1, 0
    for seg in run.segments(WATCH_S):
        segs.append(seg)
        rows = seg.modes["behaviour"]
        starts = invocation_starts(rows, last, row)
        last = int(rows[-1]) if len(rows) else last
        if seen + len(starts) >= nth:
            return segs, float(seg.modes["t_s"][starts[nth - seen - 1]])
        seen += len(starts)
    return segs, math.nan


def probe(cfg, calib, law, alone, row: int, timeout_s: float, seed: int, ep: int, nth: int = 1):
    """(start time [s] or NaN when never handed over, truth samples) of one probe episode,
    handed over at the start of the ``nth`` invocation of the row."""
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep)
    segs, t0 = segments_to_nth_invocation(run, row, nth)
    truth = [seg.truth for seg in segs]
    if t0 == t0:
        run.hand_to(alone, timeout_s)
        truth.extend(s.truth for s in run.segments())
    return t0, np.concatenate(truth)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--deployment", required=True)
    p.add_argument("--config", help="simulator TOML (the rig: pokes); frames are off here")
    p.add_argument("--behaviour", default="contain", help="the behaviour whose domain is checked")
    p.add_argument("--to", default="catch", help="the behaviour it hands over to (success: the truth reaches its domain)")
    p.add_argument("--probes", type=int, default=1500)
    p.add_argument("--seed", type=int, default=2001)
    p.add_argument("--target", type=float, default=0.9)
    p.add_argument("--drawn-invocation", action="store_true",
                   help="hand over at an invocation drawn uniform among those the composite's episode starts "
                        "(default_rng([seed, i, 2])), as a containing behaviour's fit probes it; default: the first")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    spec = read_deployment(args.deployment).spec
    by = {b.name: b for b in spec.behaviours}
    for name in (args.behaviour, args.to):
        if name not in by:
            p.error(f"behaviour {name!r} not in {args.deployment}; expected one of {', '.join(by)}")
    me, to = by[args.behaviour], by[args.to]
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    alone = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=me.name, boxes=cfg.workspace.array())
    row = list(law.behaviour_names).index(me.name)
    calib = cam.default_stereo(cfg.cameras)
    g = cfg.physics.gravity_mps2
    n = k = never = outside = 0
    for ep in range(args.probes):
        nth = 1
        if args.drawn_invocation:
            count = count_starts(cfg, calib, law, row, args.seed, ep)
            nth = 1 + int(np.random.default_rng([args.seed, ep, 2]).integers(count)) if count else 0
        t0, tr = probe(cfg, calib, law, alone, row, PROBE_PRESETS[me.law].timeout_s, args.seed, ep, nth) if nth else \
            (math.nan, None)
        if t0 != t0:
            never += 1
            continue
        x0 = np.array([[np.interp(t0, tr["t_s"], tr[f][:, j]) for f in ("pos_m", "vel_mps") for j in range(3)]])
        if not inside(feats(x0[:, :3], x0[:, 3:], me.goal_m, g), me.domain.upper())[0]:
            outside += 1
            continue
        after = tr["t_s"] >= t0
        n += 1
        k += int(inside(feats(tr["pos_m"][after], tr["vel_mps"][after], to.goal_m, g), to.domain.upper()).any())
    lo, hi = wilson_interval(k, n) if n else (math.nan, math.nan)
    rate = k / n if n else math.nan
    print(f"{args.deployment}: {args.behaviour}'s domain {tuple(round(float(u), 4) for u in me.domain.upper())} "
          f"(eta, phi, kappa), {args.probes} fresh hand-over probes, seed {args.seed}, rig {args.config}, handed "
          f"over at {'a drawn invocation' if args.drawn_invocation else 'the first invocation'}")
    print(f"  started inside: {n}; reached {args.to}'s domain: {k} = {100 * rate:.1f} % [{100 * lo:.1f}, "
          f"{100 * hi:.1f}] {'>=' if rate >= args.target else '<'} target {args.target}")
    print(f"  not counted: never handed over {never}, true start outside the domain {outside}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
