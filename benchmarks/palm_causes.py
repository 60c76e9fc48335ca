"""Palm's probe failures by cause, from the truth (issue 14; README "Palm's recovery after a poke").

    python benchmarks/palm_causes.py --deployment fixtures/deployment_contain.json \\
        --config fixtures/sim_contain_nogate.toml --probes 400 --seed 8810 --workers 2

The probes are drawn as ``pipeline.domainfit.probe_behaviour`` draws the behaviour's (default
palm): episode i from default_rng([seed, i]), the behaviour alone (a one-row table, so no ball
is ever handed to another behaviour), its law's probe preset, the config's rig, frames off.
Independent of the fit's labels, each probe is read from the simulator's truth:

- *lost in the lock-on*: the behaviour never ran (no evidence);
- *invoked*: its start t0 is the first mode sample not HOLD, its features (eta, phi, kappa)
  the truth at t0 about the behaviour's goal; *poked*: a poke at or after t0;
- the outcome (success, timeout, dropped, out of reach), unpoked and poked, in all invoked
  probes, inside the behaviour's own domain (the hand-set box) and inside ``--near``
  (phi, kappa strict upper bounds; default 0.06 m, 0.2 m/s);
- for a drop or an out of reach, where the ball left the blade: from its last touch (the
  later of the last truth frame in contact and the last blade impact) the first truth frame
  at which its centre is off the blade's rectangle in the blade's frame at that time (over
  the inner end, the outer end or a side) or more than 1 cm below its plane; ``never
  touched`` when it never touched the blade; ``in flight`` when it rose more than 1 cm above
  the blade on the way; and the time from the last poke to the last touch.

``--perfect`` feeds the controller the true state instead of the observer's estimate
(``EpisodeRunner(perfect_sensing=True)``: no cameras, no lock-on; the behaviour runs from the
first step): what the same law would do with perfect sensing. The draws' start states are
the same; the pokes are the same Poisson process but not the same times (the sensing's
random numbers are not drawn, so the pokes' are drawn from another point of the stream).
``--set KEY=VALUE`` (repeatable) overrides a key of the behaviour's row in the deployment
(a number, JSON), e.g. ``--set kp_radpm=0.5``, to read a variant without writing a file.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from ingest.deployment import read_deployment  # noqa: E402
from pipeline.deployment import parse_deployment  # noqa: E402
from pipeline.errors import DeploymentError, DppError  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.domainfit import _features  # noqa: E402
from pipeline.features import HOLD  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig, config_from_toml  # noqa: E402
from pipeline.robot import blade_frame_into  # noqa: E402
from pipeline.segments import concat  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402

BELOW_M = 0.01   # a ball this far below the blade's plane left it (through the plane's edge region)
FLIGHT_M = 0.01  # ... and one this far above it on the way left in flight


def where_off(t, s, lat, h, t_last: float, robot) -> tuple[str, float]:
    """(where the ball left the blade after its last touch at t_last [s], the highest it was
    above the blade before [m]) from the truth frames' times t and blade-frame coordinates s,
    lat (along the arm, sideways) and h (height of the ball's surface above the plane)."""
    k0 = min(int(np.searchsorted(t, t_last)), len(t) - 1)
    for k in range(k0, len(t)):
        for off, name in ((s[k] < robot.blade_s_min_m, "inner end"), (s[k] > robot.blade_s_max_m, "outer end"),
                          (abs(lat[k]) > robot.blade_half_width_m, "side"), (h[k] < -BELOW_M, "below the plane")):
            if off:
                return name, float(h[k0:k + 1].max())
    return "not off", float(h[k0:].max())


def _spec(path, name, over):
    """The deployment at path, the row ``name``'s keys overridden by ``over`` (dict), validated as
    a deployment file is (``pipeline.deployment.parse_deployment``)."""
    spec = read_deployment(path).spec  # (a file that cannot be read or is not a deployment: named here)
    if not over:
        return spec
    import json
    with open(path, encoding="utf-8") as fh:
        doc = json.load(fh)
    rows = [b for b in doc.get("behaviours", []) if isinstance(b, dict) and b.get("name") == name]
    if not rows:
        raise DeploymentError(f"{path}: no behaviour named {name!r} for --set")
    for b in rows:
        b.update(over)
    try:
        return parse_deployment(doc)
    except DeploymentError as e:
        raise DeploymentError(f"{path} with --set {' '.join(f'{k}={v}' for k, v in over.items())}: {e}") from None


def _one(job):
    path, name, cfg, seed, ep, over, perfect = job
    spec = _spec(path, name, over)
    row = next(b for b in spec.behaviours if b.name == name)
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=name, boxes=cfg.workspace.array())
    pcfg = dataclasses.replace(cfg, probe_behaviour=row.law, probe=PROBE_PRESETS[row.law],
                               deployment=cfg.deployment._replace(goal_x_m=row.goal_m[0], goal_y_m=row.goal_m[1],
                                                                  goal_z_m=row.goal_m[2]))
    run = EpisodeRunner(pcfg, cam.default_stereo(cfg.cameras), law, np.random.default_rng([seed, ep]), episode=ep,
                        perfect_sensing=perfect)
    segs = list(run.segments())
    res = run.result()
    tr, md, pk, im = (concat(segs, k) for k in ("truth", "modes", "pokes", "truth_impacts"))
    ran = md["t_s"][md["mode"] != HOLD]
    if not len(ran):
        return None
    t0 = float(ran[0])
    t, p, v, c, q = tr["t_s"], tr["pos_m"], tr["vel_mps"], tr["contact"], tr["q_rad"]
    x0 = np.array([np.interp(t0, t, col) for col in np.hstack((p, v)).T])
    f = _features(x0[None, :3], x0[None, 3:], np.asarray(row.goal_m), cfg.physics.gravity_mps2)[0]
    pokes = [float(x) for x in pk["t_s"]]
    out = {"outcome": res.outcome, "f": f, "inbox": bool(row.domain.contains(*f)),
           "poked": sum(x >= t0 for x in pokes), "where": None}
    if res.outcome in ("dropped", "out_of_reach"):
        ic = np.where(c)[0]
        t_last = max(float(t[ic[-1]]) if len(ic) else -1.0, float(im["t_s"][-1]) if len(im) else -1.0)
        if t_last < 0.0:
            out["where"] = ("never touched", False, None)
        else:
            r, F = cfg.physics.ball_radius_m, np.zeros((3, 3))
            s_, lat, h = np.empty(len(t)), np.empty(len(t)), np.empty(len(t))
            for i in range(len(t)):
                blade_frame_into(*q[i], F)
                s_[i], lat[i], h[i] = F[0] @ p[i], F[1] @ p[i], F[2] @ p[i] - r
            w, hmax = where_off(t, s_, lat, h, t_last, cfg.robot)
            before = [x for x in pokes if x <= t_last + 0.02]
            since = t_last - before[-1] if before and before[-1] >= t0 else None
            out["where"] = (w, hmax > FLIGHT_M, since)
    return out


def _since(d):
    if d is None:
        return "no poke since t0"
    return "poke < 0.5 s before" if d < 0.5 else ("0.5-1 s" if d < 1.0 else "> 1 s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--deployment", required=True)
    ap.add_argument("--config", help="simulator TOML (frames are off here)")
    ap.add_argument("--behaviour", default="palm")
    ap.add_argument("--probes", type=int, default=400)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--near", type=float, nargs=2, default=(0.06, 0.2), metavar=("PHI", "KAPPA"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--perfect", action="store_true", help="the true state in the controller (module docstring)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the behaviour's row (JSON value), repeatable")
    args = ap.parse_args(argv)
    import json
    over = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        if not k or not v:
            ap.error(f"--set expects KEY=VALUE, got {kv!r}")
        try:
            over[k] = json.loads(v)
        except ValueError:
            ap.error(f"--set {k}: expected a JSON value, got {v!r}")
    try:
        _spec(args.deployment, args.behaviour, over)  # (bad input is told here, not by a worker's traceback)
    except (DppError, OSError, ValueError) as e:
        print(f"palm_causes: {e}", file=sys.stderr)
        return 2
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    jobs = [(args.deployment, args.behaviour, cfg, args.seed, ep, over, args.perfect) for ep in range(args.probes)]
    with ProcessPoolExecutor(max(1, args.workers)) as ex:
        res = list(ex.map(_one, jobs, chunksize=4))
    inv = [r for r in res if r is not None]
    print(f"{args.behaviour} in {args.config} ({args.deployment}{', ' + ' '.join(args.set) if args.set else ''}"
          f"{', perfect sensing' if args.perfect else ''}), {args.probes} probes of seed {args.seed}: "
          f"{len(res) - len(inv)} lost in the lock-on, {len(inv)} invoked")
    groups = (("all invoked", inv), ("its own domain", [r for r in inv if r["inbox"]]),
              (f"phi < {args.near[0]:g}, kappa < {args.near[1]:g}",
               [r for r in inv if r["f"][1] < args.near[0] and r["f"][2] < args.near[1]]))
    outs = ("success", "timeout", "dropped", "out_of_reach")
    print(f"{'':28s}{'n':>5s}" + "".join(f"{o + ' (unpoked / poked)':>34s}" for o in outs))
    for label, g in groups:
        cnt = Counter((r["outcome"], r["poked"] > 0) for r in g)
        n0 = sum(r["poked"] == 0 for r in g)
        print(f"{label:28s}{len(g):5d}" + "".join(f"{f'{cnt[(o, False)]} / {cnt[(o, True)]}':>34s}" for o in outs)
              + f"   (unpoked {n0}, poked {len(g) - n0})")
    by = Counter(min(r["poked"], 3) for r in inv)
    ok = Counter(min(r["poked"], 3) for r in inv if r["outcome"] == "success")
    print("success by pokes after t0 (0 / 1 / 2 / 3+): " + ", ".join(f"{ok[k]}/{by[k]}" for k in range(4)))
    lost = [r for r in inv if r["where"] is not None]
    print(f"where the {len(lost)} drops and outs of reach left the blade:")
    for (w, fl, since), n in sorted(Counter((r["where"][0], r["where"][1], _since(r["where"][2]))
                                            if r["where"][0] != "never touched" else ("never touched", False, "-")
                                            for r in lost).items(), key=lambda kv: -kv[1]):
        print(f"  {n:4d}  {w}{', in flight' if fl else ''}; {since}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
