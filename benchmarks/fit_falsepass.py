"""How often a domain fit claims the target where the truth is below it: the fits on
synthetic evidence whose true success is known (review-pipe F3.2's experiment, by code of
its own).

    python benchmarks/fit_falsepass.py --rule contain --cases 200 --seed 7 [--edge non-inferior]

Evidence set j (of ``--cases``) is drawn from default_rng([seed, j]): ``--probes`` probes
with features eta ~ U(0, 14) J/kg, phi = 0.5 sqrt(U) m, kappa ~ Gamma(2, 0.2) m/s (about the
containing bat's probes), each a success with the law's probability; for ``contain`` the
chain's arm succeeds 65 %, independently. The laws: flat 0.88, 0.89, 0.90, one falling
with kappa (0.97 - 0.25 kappa, clipped to [0.5, 1]) and one falling with eta (0.97 - 0.02
eta: a domain eta < K1 truly meets 0.9 for K1 <= 7 J/kg). Each fit at ``--target`` (0.9), the
fit's other settings its defaults. A returned box's TRUE success is the law's mean over the
box on 400,000 fresh draws of the same features (default_rng([seed, j, 1])); a **false
pass** is a returned box whose true success is below the target. Rules:

- ``contain``: pipeline.containfit.fit_contain_box as it is, with the edge rule ``--edge``
  (default "beats"; the search on half of the probes, certified on the other half; a box
  that fails its certification counts as none),
  and, for comparison, the search alone on every probe (the rule before the certification;
  ``containfit._search``);
- ``palm``: pipeline.fitbase.fit_palm on eta alone (the largest K1 whose domain and shell
  pass);
- ``catch``: pipeline.catchbox.fit_catch_box (the largest box passing inside, in its shell
  and each face).

Pure numbers, no simulation.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from pipeline.catchbox import fit_catch_box  # noqa: E402
from pipeline.containfit import EDGE_RULES, _search, fit_contain_box  # noqa: E402
from pipeline.fitbase import FitConfig, FitError, fit_palm  # noqa: E402

LAWS = {
    "flat 0.88": lambda f: np.full(len(f), 0.88),
    "flat 0.89": lambda f: np.full(len(f), 0.89),
    "flat 0.90": lambda f: np.full(len(f), 0.90),
    "0.97 - 0.25 kappa": lambda f: np.clip(0.97 - 0.25 * f[:, 2], 0.5, 1.0),
    "0.97 - 0.02 eta": lambda f: 0.97 - 0.02 * f[:, 0],
}


def draw(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) eta [J/kg], phi [m], kappa [m/s]."""
    return np.column_stack([rng.uniform(0, 14, n), 0.5 * np.sqrt(rng.uniform(0, 1, n)), rng.gamma(2.0, 0.2, n)])


def one(rule: str, law, seed: int, j: int, n: int, cfg: FitConfig, edge: str = "beats") -> dict[str, float | None]:
    """{variant: the returned box's true success (None: no box)} for evidence set j."""
    rng = np.random.default_rng([seed, j])
    f = draw(rng, n)
    s = rng.uniform(size=n) < law(f)
    c = rng.uniform(size=n) < 0.65
    fresh = draw(np.random.default_rng([seed, j, 1]), 400_000)
    p = law(fresh)

    def truth(upper) -> float:
        inside = np.all(fresh < np.asarray(upper)[None, :], axis=1)
        return float(p[inside].mean())

    out: dict[str, float | None] = {}
    if rule == "contain":
        try:
            fit = fit_contain_box(f, s, c, cfg, edge=edge)
            out["certified"] = truth([fit.bounds[k] for k in ("eta_jpkg", "phi_m", "kappa_mps")])
        except FitError:
            out["certified"] = None
        inf = (np.inf,) * 3
        try:
            got = _search(f, s, c, f, cfg, (0.0, 0.0, 0.0), inf, "contain", "", edge=edge)
            out["search alone (before)"] = truth(got["box"])
        except FitError:
            out["search alone (before)"] = None
    elif rule == "palm":
        try:
            fit = fit_palm(f[:, 0], s, cfg)
            out["fit_palm"] = truth([fit.bounds["k1_jpkg"], np.inf, np.inf])
        except FitError:
            out["fit_palm"] = None
    else:
        try:
            fit = fit_catch_box(f[:, 1], f[:, 2], f[:, 0], s, cfg)
            out["fit_catch_box"] = truth([fit.bounds["k4_jpkg"], fit.bounds["k2_m"], fit.bounds["k3_mps"]])
        except FitError:
            out["fit_catch_box"] = None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rule", choices=("contain", "palm", "catch"), default="contain")
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--probes", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=list(LAWS))
    ap.add_argument("--edge", choices=EDGE_RULES, default="beats", help="the contain rule's edge test "
                    "(pipeline.containfit.EDGE_RULES)")
    args = ap.parse_args(argv)
    cfg = FitConfig(target=args.target)
    print(f"rule {args.rule}" + (f" (edge rule {args.edge!r})" if args.rule == "contain" else "")
          + f", {args.cases} evidence sets of {args.probes} probes, seed {args.seed}, target {args.target}")
    print("| true success | variant | box returned | false pass (true success of the box < target) "
          "| true success of the returned boxes (min / median) |")
    print("|---|---|---|---|---|")
    for name in args.laws:
        rows: dict[str, list] = {}
        for j in range(args.cases):
            for variant, t in one(args.rule, LAWS[name], args.seed, j, args.probes, cfg, args.edge).items():
                rows.setdefault(variant, []).append(t)
        for variant, ts in rows.items():
            got = [t for t in ts if t is not None]
            bad = sum(t < args.target for t in got)
            span = f"{min(got):.3f} / {float(np.median(got)):.3f}" if got else "-"
            print(f"| {name} | {variant} | {len(got)}/{args.cases} | {bad}/{args.cases} = "
                  f"{100 * bad / args.cases:.1f} % | {span} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
