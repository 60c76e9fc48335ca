"""Two deployments' palm on the same probes, paired: the hand-set box's success of each and an
exact McNemar test of the probes only one of them won (issue 14; README "Palm near rest").

    python benchmarks/palm_pair.py --a fixtures/deployment_contain.json \
        --b fixtures/deployment_contain_pd.json --config fixtures/sim_contain_nogate.toml --seed 9809

``--config-b`` runs B in another rig (default: ``--config``): the same file in two rigs, paired
on the same draws (README "Palm's recovery after a poke").

The probes are ``pipeline.domainfit.probe_behaviour``'s for the behaviour (default palm) of
each file, ``--probes`` draws from ``--seed`` (bench_domainfit's fresh probes of a headline
seed S are seed S + 1000), frames off. Every draw is run under both files; a draw is paired
when both keep it as evidence (a draw lost in the lock-on under one file only is counted and
left out) and inside the box when its start features under file A lie inside ``--box`` (eta
[J/kg], phi [m], kappa [m/s] strict upper bounds; default the behaviour's own domain in file
A). The start features of a draw may differ a little between the files (the first
invocation's truth after each file's own steps); draws differing by more than 0.01 are
counted. The evidence rows are paired in draw order: a draw is lost in the lock-on before
either file's law runs, so both keep the same draws (the script refuses when the counts
differ).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from ingest.deployment import read_deployment  # noqa: E402
from pipeline.domainfit import probe_behaviour  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.stats import mcnemar_exact, wilson_interval  # noqa: E402


def _probe(job):
    path, name, cfg, n, seed = job
    return probe_behaviour(read_deployment(path).spec, name, cfg, n, seed, None, None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="deployment file A")
    p.add_argument("--b", required=True, help="deployment file B")
    p.add_argument("--config", help="simulator TOML (frames are off here)")
    p.add_argument("--config-b", help="B's simulator TOML (default: --config)")
    p.add_argument("--behaviour", default="palm")
    p.add_argument("--probes", type=int, default=1000)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--box", type=float, nargs=3, metavar=("ETA", "PHI", "KAPPA"),
                   help="strict upper bounds (inf for none); default the behaviour's domain in A")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    cfg, cfg_b = (dataclasses.replace(config_from_toml(open(c, encoding="utf-8").read(), c) if c else SimConfig(),
                                      frames=False) for c in (args.config, args.config_b or args.config))
    row = next((b for b in read_deployment(args.a).spec.behaviours if b.name == args.behaviour), None)
    if row is None:
        print(f"--behaviour: no {args.behaviour!r} in {args.a}", file=sys.stderr)
        return 2
    box = np.array(args.box if args.box else row.domain.upper(), dtype=float)
    jobs = [(path, args.behaviour, c, args.probes, args.seed) for path, c in ((args.a, cfg), (args.b, cfg_b))]
    with ProcessPoolExecutor(max(1, min(2, args.workers))) as ex:
        a, b = ex.map(_probe, jobs)
    rigs = f" (A in {args.config}, B in {args.config_b})" if args.config_b else ""
    print(f"{args.behaviour}, {args.probes} probes of seed {args.seed}{rigs}: A {args.a}: {len(a.success)} evidence, "
          f"{a.n_lockon_lost} lost in the lock-on; B {args.b}: {len(b.success)} evidence, {b.n_lockon_lost} lost")
    if a.features.shape != b.features.shape:
        print("the two files kept different draws as evidence: not paired here (a draw's index is not recorded)")
        return 1
    diff = np.abs(a.features - b.features).max(axis=1)
    print(f"start features differing by more than 0.01: {int((diff > 0.01).sum())} of {len(diff)} "
          f"(largest difference {diff.max():.3g})")
    ins = np.all(a.features < box, axis=1)
    sa, sb = a.success[ins], b.success[ins]
    n = int(ins.sum())
    for label, s in (("A", sa), ("B", sb)):
        k = int(s.sum())
        lo, hi = wilson_interval(k, n)
        print(f"{label}: inside the box {k}/{n} = {100 * k / max(n, 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
    only_a, only_b = int((sa & ~sb).sum()), int((sb & ~sa).sum())
    print(f"paired inside the box: only A won {only_a}, only B won {only_b}, exact McNemar p = "
          f"{mcnemar_exact(only_a, only_b):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
