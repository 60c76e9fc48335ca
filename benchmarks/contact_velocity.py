"""The online observer's velocity error for a ball in contact with the blade, against the
simulator's truth, in palm's probes (issue 14; README "Palm's estimate in contact").

    python benchmarks/contact_velocity.py --deployment fixtures/deployment_contain.json \\
        --config fixtures/sim_contain.toml --probes 60 --seed 8820 --workers 2 [--obs KEY=VALUE ...]

The probes are drawn as ``benchmarks/palm_causes.py`` (and ``pipeline.domainfit.probe_behaviour``)
draws them: episode i from default_rng([seed, i]), the behaviour alone, its law's probe preset,
the config's rig, frames off. ``--obs KEY=VALUE`` overrides a key of the config's ``[observer]``
table (validated as the TOML is), to read a variant without writing a file.

The error is measured with code of its own, not the observer's: at every servo tick from palm's
invocation on (t0, the first mode sample not HOLD), the estimate the control step acted on (the
loop's control log: what palm saw) is compared with the truth linearly interpolated at the
tick's time between the two truth frames (60 Hz) around it. A tick counts as *in contact* when
both truth frames are in contact, no poke and no true blade impact lies between them; the error is
the 3-D velocity difference (the estimate's normal velocity is the blade's, so it is in effect
the in-plane error). Groups: *near rest* (true speed below 5 cm/s), *after a poke* (0-0.1, 0.1-0.3,
0.3-1 s after the latest poke; the same after the latest true blade impact, a bounce, landing or
lift-off, for ticks more than 1 s after a poke), and *settled* (more than 1 s after both). Also: the
share of in-contact ticks at which the estimate's speed passes palm's rest test (2 cm/s) while the
truth's does not, and vice versa; and palm's outcome inside its own domain (the hand-set box).
The linear interpolation of the truth's velocity between frames 16.7 ms apart is exact to
a * dt^2 / 8 per m/s^2 of the change of acceleration: negligible in contact.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from palm_causes import _spec  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.domainfit import _features  # noqa: E402
from pipeline.errors import DppError  # noqa: E402
from pipeline.features import HOLD  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig, config_from_toml  # noqa: E402
from pipeline.segments import concat  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402

REST_MPS = 0.05     # "near rest": true speed below this
TEST_MPS = 0.02     # palm's rest test
BINS = ((0.0, 0.1), (0.1, 0.3), (0.3, 1.0))


def _one(job):
    path, name, cfg, seed, ep = job
    spec = _spec(path, name, {})
    row = next(b for b in spec.behaviours if b.name == name)
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=name, boxes=cfg.workspace.array())
    pcfg = dataclasses.replace(cfg, probe_behaviour=row.law, probe=PROBE_PRESETS[row.law],
                               deployment=cfg.deployment._replace(goal_x_m=row.goal_m[0], goal_y_m=row.goal_m[1],
                                                                  goal_z_m=row.goal_m[2]))
    run = EpisodeRunner(pcfg, cam.default_stereo(cfg.cameras), law, np.random.default_rng([seed, ep]), episode=ep)
    segs = list(run.segments())
    res = run.result()
    tr, md, pk, im, ct = (concat(segs, k) for k in ("truth", "modes", "pokes", "truth_impacts", "control"))
    ran = md["t_s"][md["mode"] != HOLD]
    if not len(ran):
        return None
    t0 = float(ran[0])
    tt, p, v, c = tr["t_s"], tr["pos_m"], tr["vel_mps"], tr["contact"]
    x0 = np.array([np.interp(t0, tt, col) for col in np.hstack((p, v)).T])
    f = _features(x0[None, :3], x0[None, 3:], np.asarray(row.goal_m), cfg.physics.gravity_mps2)[0]
    tc = ct["t_ns"] * 1e-9
    keep = (tc >= t0) & (tc > tt[0]) & (tc < tt[-1]) & ct["valid"]
    tc, est = tc[keep], ct["state"][keep]
    k = np.searchsorted(tt, tc, side="right")   # tt[k - 1] <= tc < tt[k]
    a, b = k - 1, k
    w = ((tc - tt[a]) / (tt[b] - tt[a]))[:, None]
    vt = v[a] * (1.0 - w) + v[b] * w
    ok = c[a] & c[b]
    pokes = np.asarray(pk["t_s"], dtype=float)
    for ev in np.concatenate((pokes, np.asarray(im["t_s"], dtype=float))):
        ok &= ~((tt[a] <= ev) & (ev <= tt[b]))
    since, landed = np.full(len(tc), np.inf), np.full(len(tc), np.inf)
    for tp in pokes:
        d = tc - tp
        since = np.where((d >= 0.0) & (d < since), d, since)
    for ti in np.asarray(im["t_s"], dtype=float):
        d = tc - ti
        landed = np.where((d >= 0.0) & (d < landed), d, landed)
    err = est[:, 3:] - vt
    return {"outcome": res.outcome, "inbox": bool(row.domain.contains(*f)),
            "e2": (err[ok] ** 2).sum(axis=1), "speed": np.linalg.norm(vt[ok], axis=1),
            "espeed": np.linalg.norm(est[ok, 3:], axis=1), "since": since[ok],
            "landed": landed[ok]}


def _rms(e2) -> str:
    return f"{100.0 * np.sqrt(e2.mean()):.2f} cm/s (n {len(e2)})" if len(e2) else "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--deployment", required=True)
    ap.add_argument("--config", help="simulator TOML (frames are off here)")
    ap.add_argument("--behaviour", default="palm")
    ap.add_argument("--probes", type=int, default=60)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--obs", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the config's [observer] table, repeatable")
    args = ap.parse_args(argv)
    try:
        _spec(args.deployment, args.behaviour, {})
        text = open(args.config, encoding="utf-8").read() if args.config else ""
        if args.obs:
            over = {}
            for kv in args.obs:
                key, _, val = kv.partition("=")
                if not key or not val:
                    ap.error(f"--obs expects KEY=VALUE, got {kv!r}")
                over[key] = json.loads(val)
            import tomllib
            doc = tomllib.loads(text)
            doc.setdefault("observer", {}).update(over)
            lines = []
            for sec, tab in doc.items():
                lines.append(f"[{sec}]")
                lines += [f"{kk} = {json.dumps(vv)}" for kk, vv in tab.items()]
            text = "\n".join(lines) + "\n"
        cfg = config_from_toml(text, args.config or "defaults") if text else SimConfig()
    except (DppError, OSError, ValueError) as e:
        print(f"contact_velocity: {e}", file=sys.stderr)
        return 2
    cfg = dataclasses.replace(cfg, frames=False)
    jobs = [(args.deployment, args.behaviour, cfg, args.seed, ep) for ep in range(args.probes)]
    with ProcessPoolExecutor(max(1, args.workers)) as ex:
        res = [r for r in ex.map(_one, jobs, chunksize=2) if r is not None]
    e2 = np.concatenate([r["e2"] for r in res])
    sp = np.concatenate([r["speed"] for r in res])
    es = np.concatenate([r["espeed"] for r in res])
    si = np.concatenate([r["since"] for r in res])
    la = np.concatenate([r["landed"] for r in res])
    print(f"{args.behaviour} in {args.config}{' ' + ' '.join(args.obs) if args.obs else ''} ({args.deployment}), "
          f"{args.probes} probes of seed {args.seed}: {len(res)} invoked")
    print(f"  in contact, all:            {_rms(e2)}")
    print(f"  near rest (|v| < {100 * REST_MPS:g} cm/s):    {_rms(e2[sp < REST_MPS])}")
    for lo, hi in BINS:
        print(f"  {lo:g}-{hi:g} s after a poke:      {_rms(e2[(si >= lo) & (si < hi)])}")
    for lo, hi in BINS:
        print(f"  {lo:g}-{hi:g} s after a true blade impact (> 1 s after a poke): "
              f"{_rms(e2[(la >= lo) & (la < hi) & (si >= 1.0)])}")
    settled = (si >= 1.0) & (la >= 1.0)
    print(f"  settled (> 1 s after a poke and an impact): {_rms(e2[settled])}")
    print(f"  settled and near rest:        {_rms(e2[settled & (sp < REST_MPS)])}")
    rest = sp < TEST_MPS
    print(f"  rest test (2 cm/s): truth passes {rest.mean():.3f} of ticks; estimate passes where truth does "
          f"{(es[rest] < TEST_MPS).mean() if rest.any() else float('nan'):.3f}, where truth does not "
          f"{(es[~rest] < TEST_MPS).mean() if (~rest).any() else float('nan'):.3f}")
    ib = [r for r in res if r["inbox"]]
    print(f"  outcome inside its own domain: {sum(r['outcome'] == 'success' for r in ib)}/{len(ib)}; all invoked "
          f"{sum(r['outcome'] == 'success' for r in res)}/{len(res)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
