"""Fitting the domain thresholds K1-K4 from labelled invocations (SCIENCE.md "Domains").

An invocation is one maximal interval in one behaviour, described by the features of the
state it started from (eta [J/kg], phi [m], kappa [m/s]) and whether it succeeded. The
fit follows scikit-learn's split of configuration (``FitConfig``) from fitted state
(``ThresholdFit``):

* K1 is the largest palm threshold such that palm invocations started with eta < K1
  succeed with a one-sided lower confidence bound (Wilson) at or above ``target`` — over
  the whole domain AND over its outer shell ``shell * K1 <= eta < K1``, so that no bad
  edge hides behind a good centre.
* (K2, K3, K4) is the catch box {phi < K2, kappa < K3, eta < K4} of largest volume whose
  catch invocations pass the same two tests; the shell is the box minus the box shrunk by
  ``shell`` in every feature, and each of its three faces (the outer slab of one feature)
  must pass on its own too. Candidate bounds lie on geometric grids, so the shrunken box
  is again a grid box and every box is counted from one 3-D cumulative histogram.
* With too little evidence (fewer than ``min_evidence`` invocations in a domain or
  ``min_shell`` in its shell) no threshold is returned: ``FitError`` says what is missing.
* Intervals of the K's come from refitting on bootstrap resamples (explicit Generator).
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist

import numpy as np

from .errors import DppError


class FitError(DppError):
    """The evidence does not support a threshold (too little of it, or none passes)."""


@dataclasses.dataclass(frozen=True)
class FitConfig:
    target: float = 0.95          # required success rate (lower confidence bound)
    confidence: float = 0.95      # one-sided confidence of that bound
    shell: float = 0.8            # outer shell = domain minus domain scaled by this
    min_evidence: int = 30        # invocations required inside a domain
    min_shell: int = 10           # ... and inside its shell
    grid: int = 48                # candidate bounds per feature (catch box)
    bootstrap: int = 100          # resamples for the K intervals (0: none)

    def __post_init__(self) -> None:
        for name, lo, hi in (("target", 0.0, 1.0), ("confidence", 0.5, 1.0), ("shell", 0.0, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo < v < hi):
                raise FitError(f"fit {name}: expected a number in ({lo}, {hi}), got {v!r}")
        for name in ("min_evidence", "min_shell", "grid"):
            if int(getattr(self, name)) < 1:
                raise FitError(f"fit {name}: expected a positive integer, got {getattr(self, name)!r}")


@dataclasses.dataclass(frozen=True)
class DomainFit:
    """One fitted domain: its bounds and the evidence behind them."""

    bounds: dict[str, float]
    n: int
    successes: int
    lcb: float
    n_shell: int
    successes_shell: int
    lcb_shell: float


@dataclasses.dataclass(frozen=True)
class ThresholdFit:
    k1_jpkg: float
    k2_m: float
    k3_mps: float
    k4_jpkg: float
    palm: DomainFit
    catch: DomainFit
    intervals: dict[str, list[float]]
    config: FitConfig

    def thresholds(self):
        from .params import Thresholds

        return Thresholds(self.k1_jpkg, self.k2_m, self.k3_mps, self.k4_jpkg)


def wilson_lower(k: np.ndarray, n: np.ndarray, confidence: float) -> np.ndarray:
    """One-sided Wilson lower bound of a binomial proportion (vectorised); 0 where n == 0."""
    z = NormalDist().inv_cdf(confidence)
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        den = 1.0 + z * z / n
        centre = (p + z * z / (2 * n)) / den
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
        out = centre - half
    return np.where(n > 0, np.clip(out, 0.0, 1.0), 0.0)


def _check_inputs(name: str, cols: dict[str, np.ndarray], success: np.ndarray) -> None:
    for key, v in cols.items():
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FitError(f"{name} invocations: feature {key} is not finite in {int(bad.sum())} row(s), "
                           f"first at row {i} (value {v[i]!r}); drop or fix them before fitting")
    if len(success) == 0:
        raise FitError(f"no {name} invocations: run probe experiments (dpp simulate --probe {name})")
    if not success.any():
        raise FitError(f"every one of the {len(success)} {name} invocations failed: no domain can be fitted")


def fit_palm(eta: np.ndarray, success: np.ndarray, cfg: FitConfig = FitConfig()) -> DomainFit:
    """Largest K1 [J/kg] whose palm domain {eta < K1} and its shell pass the target."""
    eta = np.asarray(eta, dtype=float)
    success = np.asarray(success, dtype=bool)
    _check_inputs("palm", {"eta_jpkg": eta}, success)
    order = np.argsort(eta, kind="stable")
    e, s = eta[order], success[order]
    cs = np.concatenate(([0], np.cumsum(s)))
    # candidate K just above each observed eta: the domain holds the first i+1 samples
    cand = np.nextafter(e, np.inf)
    n = np.arange(1, len(e) + 1)
    k = cs[1:]
    inner = np.searchsorted(e, cfg.shell * cand, side="left")
    n_sh = n - inner
    k_sh = k - cs[inner]
    lcb = wilson_lower(k, n, cfg.confidence)
    lcb_sh = wilson_lower(k_sh, n_sh, cfg.confidence)
    ok = (n >= cfg.min_evidence) & (n_sh >= cfg.min_shell) & (lcb >= cfg.target) & (lcb_sh >= cfg.target)
    if not ok.any():
        raise FitError(_why_not("palm", n, lcb, n_sh, lcb_sh, cfg))
    i = int(np.flatnonzero(ok)[-1])
    return DomainFit({"k1_jpkg": float(cand[i])}, int(n[i]), int(k[i]), float(lcb[i]), int(n_sh[i]),
                     int(k_sh[i]), float(lcb_sh[i]))


def _why_not(name, n, lcb, n_sh, lcb_sh, cfg) -> str:
    n, lcb, n_sh, lcb_sh = (np.asarray(v) for v in (n, lcb, n_sh, lcb_sh))
    n_max = int(np.max(n)) if n.size else 0
    if n_max < cfg.min_evidence:
        return (f"too little evidence for the {name} domain: {n_max} invocations, at least "
                f"{cfg.min_evidence} needed")
    enough = n >= cfg.min_evidence
    inner_ok = enough & (lcb >= cfg.target)
    if not inner_ok.any():
        best = float(np.max(np.where(enough, lcb, 0.0)))
        return (f"no {name} domain reaches the target: best lower bound {best:.3f} < target {cfg.target} "
                f"(confidence {cfg.confidence}, >= {cfg.min_evidence} invocations)")
    shell_n = int(np.max(np.where(inner_ok, n_sh, 0)))
    shell_best = float(np.max(np.where(inner_ok & (n_sh >= cfg.min_shell), lcb_sh, 0.0)))
    return (f"the {name} domains that reach the target fail in their outer shell: best shell lower bound "
            f"{shell_best:.3f} < {cfg.target} (shell = outside {cfg.shell} of the bounds; at most {shell_n} "
            f"invocations there, {cfg.min_shell} needed): probe more states near the edge")


def _geometric_grid(x: np.ndarray, size: int, shell: float) -> tuple[np.ndarray, int]:
    """Increasing candidate bounds covering the data, with ratio rho such that the shell
    factor is rho**m for an integer m; returns (grid, m)."""
    pos = x[x > 0]
    hi = float(np.max(x)) * (1 + 1e-9) + 1e-12
    lo = float(np.quantile(pos, 0.01)) if pos.size else hi / 100
    lo = min(max(lo, hi / 1e4), hi / 2)
    rho = (hi / lo) ** (1.0 / (size - 1))
    m = max(1, int(round(math.log(1.0 / shell) / math.log(rho))))
    rho = (1.0 / shell) ** (1.0 / m)  # make the shell exactly m steps
    n = int(math.ceil(math.log(hi / lo) / math.log(rho))) + 1
    grid = lo * rho ** np.arange(n)
    # never bound beyond the data: past its largest value a feature has no evidence
    return grid[grid <= hi], m


def fit_catch_box(phi: np.ndarray, kappa: np.ndarray, eta: np.ndarray, success: np.ndarray,
                  cfg: FitConfig = FitConfig(), min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0)
                  ) -> DomainFit:
    """Largest-volume catch box (K2 [m], K3 [m/s], K4 [J/kg]) passing the target inside and
    in its shell. ``min_bounds``: the box must exceed these (K2, K3, K4), e.g. K4 above the
    energy of juggle's goal so that juggle keeps preparing catch."""
    cols = {"phi_m": np.asarray(phi, float), "kappa_mps": np.asarray(kappa, float),
            "eta_jpkg": np.asarray(eta, float)}
    success = np.asarray(success, dtype=bool)
    _check_inputs("catch", cols, success)
    grids, idx, m = [], [], []
    for key in ("phi_m", "kappa_mps", "eta_jpkg"):
        g, mm = _geometric_grid(cols[key], cfg.grid, cfg.shell)
        grids.append(g)
        m.append(mm)
        # bin b: the point is inside every box whose bound index i >= b  (x < g[i])
        idx.append(np.searchsorted(g, cols[key], side="right"))
    shape = tuple(len(g) + 1 for g in grids)
    flat = np.ravel_multi_index(tuple(np.minimum(b, s - 1) for b, s in zip(idx, shape)), shape)
    H = np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape)
    S = np.bincount(flat, weights=success.astype(float), minlength=int(np.prod(shape))).reshape(shape)
    C, K = H, S
    for ax in range(3):
        C = np.cumsum(C, axis=ax)
        K = np.cumsum(K, axis=ax)
    # box with bound indices (i, j, k) contains the points of bins <= (i, j, k)
    C, K = C[:-1, :-1, :-1], K[:-1, :-1, :-1]
    m0, m1, m2 = m
    inner_c = np.zeros_like(C)
    inner_k = np.zeros_like(K)
    inner_c[m0:, m1:, m2:] = C[:-m0, :-m1, :-m2]
    inner_k[m0:, m1:, m2:] = K[:-m0, :-m1, :-m2]
    n_sh, k_sh = C - inner_c, K - inner_k
    lcb = wilson_lower(K, C, cfg.confidence)
    lcb_sh = wilson_lower(k_sh, n_sh, cfg.confidence)
    ok = (C >= cfg.min_evidence) & (n_sh >= cfg.min_shell) & (lcb >= cfg.target) & (lcb_sh >= cfg.target)
    shell_ok = ok.copy()
    # ... and each face of the shell on its own (the outer slab of one feature), so that a
    # bound pushed into a thinly sampled tail of one feature cannot ride on the others
    for ax, mm in enumerate(m):
        sl_c = np.zeros_like(C)
        sl_k = np.zeros_like(K)
        src = [slice(None)] * 3
        dst = [slice(None)] * 3
        src[ax], dst[ax] = slice(None, -mm), slice(mm, None)
        sl_c[tuple(dst)] = C[tuple(src)]
        sl_k[tuple(dst)] = K[tuple(src)]
        n_face, k_face = C - sl_c, K - sl_k
        ok &= (n_face >= cfg.min_shell) & (wilson_lower(k_face, n_face, cfg.confidence) >= cfg.target)
    if not ok.any():
        if shell_ok.any():
            raise FitError("the catch boxes that reach the target inside and in their shell as a whole fail in "
                           f"one face of it (the outer {1 - cfg.shell:.0%} slab of phi, kappa or eta: fewer than "
                           f"{cfg.min_shell} invocations there or a lower bound below {cfg.target}): probe more "
                           "states near the edge, or lower --target")
        raise FitError(_why_not("catch", C.ravel(), lcb.ravel(), n_sh.ravel(), lcb_sh.ravel(), cfg))
    above = ((grids[0] > min_bounds[0])[:, None, None] & (grids[1] > min_bounds[1])[None, :, None]
             & (grids[2] > min_bounds[2])[None, None, :])
    if not (ok & above).any():
        raise FitError(f"no valid catch box exceeds the required bounds K2 > {min_bounds[0]:.4g} m, "
                       f"K3 > {min_bounds[1]:.4g} m/s, K4 > {min_bounds[2]:.4g} J/kg")
    ok = ok & above
    vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]
    best = np.unravel_index(int(np.argmax(np.where(ok, vol, -1.0))), vol.shape)
    i, j, k = (int(v) for v in best)
    return DomainFit({"k2_m": float(grids[0][i]), "k3_mps": float(grids[1][j]), "k4_jpkg": float(grids[2][k])},
                     int(C[best]), int(K[best]), float(lcb[best]), int(n_sh[best]), int(k_sh[best]),
                     float(lcb_sh[best]))


def fit_thresholds(palm: dict[str, np.ndarray], catch: dict[str, np.ndarray], cfg: FitConfig = FitConfig(),
                   rng: np.random.Generator | None = None) -> ThresholdFit:
    """Fit K1 from palm invocations {eta_jpkg, success} and K2-K4 from catch invocations
    {phi_m, kappa_mps, eta_jpkg, success}; intervals by ``cfg.bootstrap`` resamples."""
    p = fit_palm(palm["eta_jpkg"], palm["success"], cfg)
    c = fit_catch_box(catch["phi_m"], catch["kappa_mps"], catch["eta_jpkg"], catch["success"], cfg)
    intervals = bootstrap_intervals(palm, catch, cfg, rng if rng is not None else np.random.default_rng(0))
    return ThresholdFit(p.bounds["k1_jpkg"], c.bounds["k2_m"], c.bounds["k3_mps"], c.bounds["k4_jpkg"], p, c,
                        intervals, cfg)


def bootstrap_intervals(palm: dict[str, np.ndarray], catch: dict[str, np.ndarray], cfg: FitConfig,
                        rng: np.random.Generator, min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0)
                        ) -> dict[str, list[float]]:
    """95 % percentile intervals of K1-K4 over ``cfg.bootstrap`` refits on resampled
    invocations (resamples where a fit fails are left out)."""
    samples: dict[str, list[float]] = {k: [] for k in ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")}
    pe, ps = np.asarray(palm["eta_jpkg"]), np.asarray(palm["success"])
    cols = [np.asarray(catch[k]) for k in ("phi_m", "kappa_mps", "eta_jpkg", "success")]
    for _ in range(cfg.bootstrap):
        ip = rng.integers(0, len(pe), len(pe))
        ic = rng.integers(0, len(cols[0]), len(cols[0]))
        try:
            samples["k1_jpkg"].append(fit_palm(pe[ip], ps[ip], cfg).bounds["k1_jpkg"])
        except FitError:
            pass
        try:
            for key, v in fit_catch_box(*(c[ic] for c in cols), cfg, min_bounds).bounds.items():
                samples[key].append(v)
        except FitError:
            pass
    return {k: [float(np.quantile(v, 0.025)), float(np.quantile(v, 0.975))] for k, v in samples.items() if v}
