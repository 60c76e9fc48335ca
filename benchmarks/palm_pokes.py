"""Why palm's probes fail under the rig's pokes (issue 14 goal b): palm's time to success
without pokes, its recovery from one poke, and what the two predict under the rig's poke
process, against palm's probes with the pokes on.

    python benchmarks/palm_pokes.py --deployment fixtures/deployment_contain.json \
        --config fixtures/sim_contain_nogate.toml --episodes 200 --seed 8803 --workers 2

Behaviour ``--behaviour`` (default palm) alone, as pipeline.domainfit probes it (its probe
law, the probe preset of its law with the drawn eta at most ``--eta-max`` J/kg, default its
domain's bound), in the config's rig; success is the episode's ``success`` (the ball on
the paddle within the success radius, slower than the success speed, for the hold time).
Four parts, episode i of each from default_rng([seed, i]):

1. *pokes on*: the probes as pipeline.domainfit runs them (the config's pokes, the
   preset's timeout); counted when the behaviour ran (the evidence), the successes;
2. *no pokes*: the same start states, the random pokes off and the timeout at
   ``--long`` s: the time from the episode's start to its success (the settle T);
3. *one poke*: the ball set down 5 mm over the level blade at the goal, the random pokes
   off, one poke of the config's kind (its speed, an elevation uniform in its range, the
   azimuth uniform, from default_rng([seed, i, 7])) at ``--poke-at`` s (before the hold
   can end), timeout ``--long`` s: the time from the poke to the success (the recovery R);
4. *the renewal model*: a probe starts needing T (drawn from part 2); a poke (the config's
   rate, Poisson from t = 0) before it is done restarts it needing R (drawn from part 3);
   it succeeds when done by the preset's timeout; a failure of part 2 or 3 never ends.
   Printed at the measured times and with the part of each time beyond the hold
   scaled by 0.8, 0.6 and 0.5 (how much faster palm would have to be).

Pure reading of the simulator's outcomes; the model is ``renewal_success``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.features import HOLD  # noqa: E402
from pipeline.params import PROBE_PRESETS, SimConfig, config_from_toml  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402
from pipeline.stats import wilson_interval  # noqa: E402


def renewal_success(settle: np.ndarray, recover: np.ndarray, rate_hz: float, horizon_s: float, n: int,
                    rng: np.random.Generator) -> float:
    """The share of ``n`` simulated probes that succeed by ``horizon_s`` [s]: each needs a
    time drawn from ``settle`` [s] (inf: never), each poke (Poisson, ``rate_hz``) before it is
    done restarts it needing a time drawn from ``recover`` [s]."""
    ok = 0
    for _ in range(n):
        t, need = 0.0, float(rng.choice(settle))
        while True:
            dt = rng.exponential(1.0 / rate_hz) if rate_hz > 0 else math.inf
            if dt >= need:
                ok += int(t + need <= horizon_s)
                break
            t += dt
            if t >= horizon_s:
                break
            need = float(rng.choice(recover))
    return ok / n


def _run(job):
    """Episodes ``eps`` of one part: (ran, success, time [s]) each (time: from the start, or
    from the poke in part 3; inf without success)."""
    part, dep_path, cfg, name, eps, seed, eta_max, long_s, poke_at = job
    spec = read_deployment(dep_path).spec
    row = next(b for b in spec.behaviours if b.name == name)
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=name, boxes=cfg.workspace.array())
    calib = cam.default_stereo(cfg.cameras)
    preset = PROBE_PRESETS[row.law]._replace(eta_max_jpkg=eta_max)
    quiet = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=0.0),
                                episode=cfg.episode._replace(timeout_s=long_s))
    out = []
    for ep in eps:
        rng = np.random.default_rng([seed, ep])
        if part == "one poke":
            pk = cfg.pokes
            prng = np.random.default_rng([seed, ep, 7])
            el = math.radians(prng.uniform(pk.elevation_min_deg, pk.elevation_max_deg))
            az = prng.uniform(0.0, 2 * math.pi)
            dv = pk.speed_mps * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            g = row.goal_m
            run = EpisodeRunner(quiet, calib, law, rng, episode=ep,
                                initial=np.array([g[0], g[1], g[2] + cfg.physics.ball_radius_m + 0.005, 0, 0, 0]),
                                poke_schedule=np.array([[poke_at, *dv]]))
            t0 = poke_at
        else:
            base = cfg if part == "pokes on" else dataclasses.replace(quiet, episode=quiet.episode)
            pre = preset if part == "pokes on" else preset._replace(timeout_s=long_s)
            run = EpisodeRunner(dataclasses.replace(base, probe_behaviour=row.law, probe=pre), calib, law, rng,
                                episode=ep)
            t0 = 0.0
        modes = np.concatenate([s.modes for s in run.segments()])
        res = run.result()
        ok = res.outcome == "success"
        out.append((bool(np.any(modes["mode"] != HOLD)), ok, res.duration_s - t0 if ok else math.inf, res.outcome))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--deployment", default="fixtures/deployment_contain.json")
    p.add_argument("--config", default="fixtures/sim_contain.toml")
    p.add_argument("--behaviour", default="palm")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eta-max", type=float, default=None, help="the drawn eta's bound [J/kg] (default: the domain's)")
    p.add_argument("--long", type=float, default=14.0, help="timeout of parts 2 and 3 [s]")
    p.add_argument("--poke-at", type=float, default=0.95, help="the one poke's time in part 3 [s]")
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)
    cfg = config_from_toml(open(a.config, encoding="utf-8").read(), a.config) if a.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    spec = read_deployment(a.deployment).spec
    row = next((b for b in spec.behaviours if b.name == a.behaviour), None)
    if row is None:
        print(f"--behaviour: no behaviour {a.behaviour!r} in {a.deployment}", file=sys.stderr)
        return 2
    eta_max = a.eta_max if a.eta_max is not None else row.domain.upper()[0]
    if not math.isfinite(eta_max):
        eta_max = PROBE_PRESETS[row.law].eta_max_jpkg
    horizon = PROBE_PRESETS[row.law].timeout_s
    w = max(1, a.workers)
    parts = {}
    with ProcessPoolExecutor(w) as ex:
        for part in ("pokes on", "no pokes", "one poke"):
            jobs = [(part, a.deployment, cfg, a.behaviour, list(range(a.episodes))[k::w], a.seed, eta_max, a.long,
                     a.poke_at) for k in range(w)]
            parts[part] = [r for rs in ex.map(_run, jobs) for r in rs]
    print(f"{a.behaviour} in {a.config} ({a.deployment}), starts drawn with eta < {eta_max:g} J/kg, seed {a.seed}, "
          f"pokes {cfg.pokes.rate_hz:g}/s, timeout {horizon:g} s")
    ran = [r for r in parts["pokes on"] if r[0]]
    k = sum(r[1] for r in ran)
    lo, hi = wilson_interval(k, len(ran)) if ran else (math.nan, math.nan)
    fails = {}
    for r in ran:
        if not r[1]:
            fails[r[3]] = fails.get(r[3], 0) + 1
    print(f"1. pokes on: {k}/{len(ran)} = {100 * k / max(len(ran), 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
          f"succeed ({len(parts['pokes on']) - len(ran)} never ran); failures {fails}")
    times = {}
    for part, what in (("no pokes", "settle T (from the start)"), ("one poke", "recovery R (from the poke)")):
        rs = [r for r in parts[part] if r[0]]
        t = np.array([r[2] for r in rs])
        fin = t[np.isfinite(t)]
        q = np.percentile(fin, [10, 25, 50, 75, 90]) if len(fin) else [math.nan] * 5
        print(f"{'2' if part == 'no pokes' else '3'}. {part}: {len(fin)}/{len(rs)} succeed by {a.long:g} s; {what} "
              f"p10 / p25 / median / p75 / p90 = {' / '.join(f'{x:.2f}' for x in q)} s")
        times[part] = t
    hold = cfg.episode.success_hold_s
    mrng = np.random.default_rng([a.seed, 99])
    model = renewal_success(times["no pokes"], times["one poke"], cfg.pokes.rate_hz, horizon, 20000, mrng)
    print(f"4. the renewal model: {100 * model:.1f} % succeed; with the time beyond the {hold:g} s hold scaled by",
          ", ".join(f"{s:g}: {100 * renewal_success(hold + s * (times['no pokes'] - hold), hold + s * (times['one poke'] - hold), cfg.pokes.rate_hz, horizon, 20000, mrng):.1f} %"
                    for s in (0.8, 0.6, 0.5)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
