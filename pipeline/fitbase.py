"""The basics of the domain fits (pipeline.fit): the fit's configuration, its error, one
fitted domain with its evidence, the one-sided Wilson bound and K1, the palm threshold.

Pure computation; the rules are in pipeline.fit's docstring.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist
from typing import ClassVar

import numpy as np

from .errors import DppError
from .configcheck import Range, at_least, check


class FitError(DppError):
    """The evidence does not support a threshold (too little of it, or none passes)."""


@dataclasses.dataclass(frozen=True)
class FitConfig:
    target: float = 0.95          # required success rate (lower confidence bound)
    confidence: float = 0.95      # one-sided confidence of that bound
    shell: float = 0.8            # outer shell = domain minus domain scaled by this
    min_evidence: int = 30        # invocations required inside a domain
    min_shell: int = 10           # ... and inside its shell
    grid: int = 48                # candidate bounds per feature (catch box, coarse search)
    refine_steps: int = 8         # fine search: steps per shell factor around the best coarse box
    refine_rounds: int = 3        # fine search: at most this many re-centred rounds (0: none)
    refine_starts: int = 8        # fine search: from this many distinct large coarse boxes
    bootstrap: int = 100          # resamples for the K intervals (0: none)
    # the containing behaviour's edge rule "non-inferior" (pipeline.containfit): each edge
    # slab is grown inward until it holds at least max(edge_share x the box's probes,
    # edge_min) probes, and there the bat's success may be at most edge_margin below the
    # chain's (a one-sided paired non-inferiority test at ``confidence``)
    edge_share: float = 0.02      # a slab's share of the box's probes
    edge_min: int = 40            # ... and at least this many probes
    edge_margin: float = 0.1      # the non-inferiority margin delta (success, bat minus chain)

    RANGES: ClassVar[dict[str, Range]] = {
        "target": Range(0.0, 1.0, open_lo=True, open_hi=True), "confidence": Range(0.5, 1.0, True, True),
        "shell": Range(0.0, 1.0, True, True), "min_evidence": at_least(1), "min_shell": at_least(1),
        "grid": at_least(4), "refine_steps": at_least(1), "refine_rounds": at_least(0), "refine_starts": at_least(1),
        "bootstrap": at_least(0),
        "edge_share": Range(0.0, 1.0, open_lo=True, open_hi=True), "edge_min": at_least(1),
        "edge_margin": Range(0.0, 1.0, open_lo=True, open_hi=True)}

    def __post_init__(self) -> None:
        check(self, "fit", FitError)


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


def check_inputs(name: str, cols: dict[str, np.ndarray], success: np.ndarray) -> None:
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


def fit_palm(eta: np.ndarray, success: np.ndarray, cfg: FitConfig = FitConfig(),
             max_bound: float = math.inf, name: str = "palm") -> DomainFit:
    """Largest K1 [J/kg] <= ``max_bound`` whose palm domain {eta < K1} and its shell pass
    the target; ``name``: the behaviour in the messages."""
    eta = np.asarray(eta, dtype=float)
    success = np.asarray(success, dtype=bool)
    check_inputs(name, {"eta_jpkg": eta}, success)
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
        raise FitError(why_not(name, n, lcb, n_sh, lcb_sh, cfg))
    if not (ok & (cand <= max_bound)).any():
        raise FitError(f"no valid {name} domain has K1 <= {max_bound:.4g} J/kg (the smallest valid K1 is "
                       f"{float(cand[np.flatnonzero(ok)[0]]):.4g} J/kg)")
    ok &= cand <= max_bound
    i = int(np.flatnonzero(ok)[-1])
    return DomainFit({"k1_jpkg": float(cand[i])}, int(n[i]), int(k[i]), float(lcb[i]), int(n_sh[i]),
                     int(k_sh[i]), float(lcb_sh[i]))


def why_not(name, n, lcb, n_sh, lcb_sh, cfg) -> str:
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
