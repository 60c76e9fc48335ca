"""The containing bat's edge rules on two synthetic cases with a known answer
(pipeline.containfit, session 15's choice of the "non-inferior" parameters; README, "The
edge test "non-inferior"").

    python benchmarks/edge_rules.py --seeds 0 6 [--share 0.02 --min 40 --margin 0.1]

- ``tail``: review14b's case2. 3000 paired probes, eta U(0, 20) J/kg, phi U(0, 1) m, kappa
  exponential (mean 0.2 m/s) from default_rng([4242, seed]); in kappa's top 5 % the chain
  wins every probe (the bat 0 %, the chain 100 %), below it the bat 99 %, the chain 30 %.
  The split of the fit: default_rng([seed, 9]). Printed: each rule's box, and how many of
  the 150 tail probes lie inside it (the fewer the better; the bat is worse there).
- ``as good``: rig-like starts (eta U(0, 14) J/kg, phi 0.5 sqrt(U) m, kappa Gamma(2, 0.2)
  m/s) from default_rng([16, seed]), paths 0.3 m/s past the starts in kappa; above kappa's
  80 % quantile both arms succeed 99 %, below it the bat 97 %, the chain 40 %: the bat is
  needed and as good as the chain up to the data's extent. The fit's fixed split. Printed:
  each rule's verdict (a box should be certified, holding the paths).

Each fit at target 0.9, the other settings FitConfig's but the three "non-inferior"
parameters given here (default: FitConfig's). Pure numbers, no simulation.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from pipeline.containfit import NoContainBox, UncertifiedFit, fit_contain_box  # noqa: E402
from pipeline.fitbase import FitConfig, FitError  # noqa: E402

KEYS = ("eta_jpkg", "phi_m", "kappa_mps")


def tail_case(seed: int):
    """review14b's case2: (features, bat, chain, tail mask)."""
    n = 3000
    rng = np.random.default_rng([4242, seed])
    f = np.column_stack((rng.uniform(0, 20, n), rng.uniform(0, 1.0, n), rng.exponential(0.2, n)))
    tail = f[:, 2] >= np.quantile(f[:, 2], 0.95)
    return f, np.where(tail, False, rng.random(n) < 0.99), np.where(tail, True, rng.random(n) < 0.30), tail


def as_good_case(seed: int):
    """The bat as good as the chain up to the data's extent: (features, bat, chain, paths)."""
    rng = np.random.default_rng([16, seed])
    n = 3000
    f = np.column_stack([rng.uniform(0, 14, n), 0.5 * np.sqrt(rng.uniform(0, 1, n)), rng.gamma(2.0, 0.2, n)])
    hi = f[:, 2] >= np.quantile(f[:, 2], 0.8)
    bat = rng.random(n) < np.where(hi, 0.99, 0.97)
    chain = rng.random(n) < np.where(hi, 0.99, 0.40)
    return f, bat, chain, f + np.array([0.0, 0.0, 0.3])


def verdict(f, bat, chain, cfg: FitConfig, edge: str, tail=None, **kw) -> str:
    """One fit's outcome in words: certified (its box, the tail probes inside), not certified
    (the failing held-out tests), or no box (the stage)."""
    def box_words(bounds) -> str:
        inside = np.all(f < np.array([bounds[k] for k in KEYS])[None, :], axis=1)
        words = ", ".join(f"{k} < {bounds[k]:.4g}" for k in KEYS)
        return words + (f"; tail inside {int((inside & tail).sum())}/{int(tail.sum())}" if tail is not None else "")

    try:
        fit = fit_contain_box(f, bat, chain, cfg, edge=edge, **kw)
        return f"certified ({box_words(fit.bounds)})"
    except UncertifiedFit as exc:
        bad = [t.region for t in exc.refusal.certification if not t.passed] if exc.refusal else []
        return f"NOT certified ({box_words(exc.fit.bounds)}; failing {', '.join(bad)})"
    except NoContainBox as exc:
        return f"no box [{exc.refusal.stage}]"
    except FitError as exc:
        return f"no box ({exc})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(0, 6), help="seeds first .. last + 1")
    d = FitConfig()
    ap.add_argument("--share", type=float, default=d.edge_share, help="FitConfig.edge_share")
    ap.add_argument("--min", type=int, default=d.edge_min, help="FitConfig.edge_min")
    ap.add_argument("--margin", type=float, default=d.edge_margin, help="FitConfig.edge_margin")
    args = ap.parse_args(argv)
    cfg = FitConfig(target=0.9, edge_share=args.share, edge_min=args.min, edge_margin=args.margin)
    print(f"non-inferior: edge_share {args.share}, edge_min {args.min}, edge_margin {args.margin}; target 0.9")
    for seed in range(*args.seeds):
        f, bat, chain, tail = tail_case(seed)
        for edge in ("beats", "non-inferior"):
            print(f"tail seed {seed} {edge}: "
                  f"{verdict(f, bat, chain, cfg, edge, tail, rng=np.random.default_rng([seed, 9]))}", flush=True)
    for seed in range(*args.seeds):
        f, bat, chain, path = as_good_case(seed)
        for edge in ("beats", "non-inferior"):
            print(f"as good seed {seed} {edge}: {verdict(f, bat, chain, cfg, edge, path_upper=path)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
