"""Fitting the domain thresholds K1-K4 from labelled invocations (SCIENCE.md "Domains").

An invocation is one maximal interval in one behaviour, described by the features of the
state it started from (eta [J/kg], phi [m], kappa [m/s]) and whether it succeeded
(pipeline.invocations). Configuration (``FitConfig``) is kept apart from the fitted
deployment (``ThresholdFit``):

* K1 is the largest palm threshold such that palm invocations started with eta < K1
  succeed with a one-sided lower confidence bound (Wilson) at or above ``target`` — over
  the whole domain AND over its outer shell ``shell * K1 <= eta < K1``, so that no bad
  edge hides behind a good centre.
* (K2, K3, K4) is the catch box {phi < K2, kappa < K3, eta < K4} of largest volume whose
  catch invocations pass the same two tests; the shell is the box minus the box shrunk by
  ``shell`` in every feature, and each of its three faces (the outer slab of one feature)
  must pass on its own too. Candidate bounds lie on geometric grids, so the shrunken box
  is again a grid box and every box is counted from one 3-D cumulative histogram; a coarse
  grid over the data, then finer grids around the best box.
* The chain is fitted, not assumed (``fit_from_evidence``): catch succeeds by reaching the
  palm domain, so its labels depend on K1, and K1 decides whether juggle's goal lies in
  the palm domain (juggle then hands the ball to palm and catch is bypassed). A bypass is
  taken only when palm's own evidence around juggle's goal energy passes the target;
  otherwise K1 stays below juggle's goal and the catch box must contain it. The fitted
  composition's edges, handovers, bypassed and unreachable behaviours are reported
  (pipeline.composition.chain_report).
* With too little evidence (fewer than ``min_evidence`` invocations in a domain or
  ``min_shell`` in its shell) no threshold is returned: ``FitError`` says what is missing.
* Intervals of the K's come from refitting on bootstrap resamples (explicit Generator).

``fit_deployment`` runs it all on a dataset's tables; pure computation, no file I/O.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist

from typing import Callable, ClassVar, Mapping

import numpy as np
import pandas as pd

from .chain import ChainReport, chain_report
from .composition import switching_rule
from .errors import DppError
from .configcheck import Range, at_least, check
from .invocations import LabelConfig, evidence, label_invocations, lockon_losses
from .params import Deployment, Physics, Thresholds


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
    bootstrap: int = 100          # resamples for the K intervals (0: none)

    RANGES: ClassVar[dict[str, Range]] = {
        "target": Range(0.0, 1.0, open_lo=True, open_hi=True), "confidence": Range(0.5, 1.0, True, True),
        "shell": Range(0.0, 1.0, True, True), "min_evidence": at_least(1), "min_shell": at_least(1),
        "grid": at_least(4), "refine_steps": at_least(1), "refine_rounds": at_least(0), "bootstrap": at_least(0)}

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


def fit_palm(eta: np.ndarray, success: np.ndarray, cfg: FitConfig = FitConfig(),
             max_bound: float = math.inf) -> DomainFit:
    """Largest K1 [J/kg] <= ``max_bound`` whose palm domain {eta < K1} and its shell pass
    the target."""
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
    if not (ok & (cand <= max_bound)).any():
        raise FitError(f"no valid palm domain has K1 <= {max_bound:.4g} J/kg (the smallest valid K1 is "
                       f"{float(cand[np.flatnonzero(ok)[0]]):.4g} J/kg)")
    ok &= cand <= max_bound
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


def _grid_boxes(cols: list[np.ndarray], success: np.ndarray, grids: list[np.ndarray], m: list[int],
                cfg: FitConfig, local: bool) -> dict[str, np.ndarray]:
    """Counts and tests of every box whose bounds lie on ``grids`` (one increasing grid per
    feature, the shell factor exactly ``m`` steps of each): ``C``/``K`` invocations and
    successes inside, the same in the shell, the lower bounds and the masks ``ok`` (inside,
    shell and each face pass) and ``shell_ok`` (inside and shell pass). A point below a
    grid's first value is inside every box. With ``local`` a box whose shrunken box falls
    below the grid (index < m) is not evaluated (its shell is unknown)."""
    idx = [np.searchsorted(g, x, side="right") for g, x in zip(grids, cols)]
    shape = tuple(len(g) + 1 for g in grids)
    flat = np.ravel_multi_index(tuple(np.minimum(b, s - 1) for b, s in zip(idx, shape)), shape)
    C = np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape)
    K = np.bincount(flat, weights=success.astype(float), minlength=int(np.prod(shape))).reshape(shape)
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
    z = NormalDist().inv_cdf(cfg.confidence)
    ok = ((C >= cfg.min_evidence) & (n_sh >= cfg.min_shell) & _passes(K, C, cfg.target, z)
          & _passes(k_sh, n_sh, cfg.target, z))
    if local:
        ok[:m0] = False
        ok[:, :m1] = False
        ok[:, :, :m2] = False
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
        ok &= (n_face >= cfg.min_shell) & _passes(k_face, n_face, cfg.target, z)
    return {"C": C, "K": K, "n_sh": n_sh, "k_sh": k_sh, "ok": ok, "shell_ok": shell_ok}


def _passes(k: np.ndarray, n: np.ndarray, target: float, z: float) -> np.ndarray:
    """wilson_lower(k, n) >= target without the square root: the Wilson interval inverts the
    score test, so its lower bound is >= t exactly when k >= t n and (k - t n)^2 >= z^2 t (1 - t) n."""
    d = k - target * n
    return (n > 0) & (d >= 0) & (d * d >= z * z * target * (1 - target) * n)


def _best_box(ev: dict[str, np.ndarray], grids: list[np.ndarray], min_bounds) -> tuple[int, int, int] | None:
    """Indices of the valid grid box of largest volume above ``min_bounds``; None if none."""
    above = ((grids[0] > min_bounds[0])[:, None, None] & (grids[1] > min_bounds[1])[None, :, None]
             & (grids[2] > min_bounds[2])[None, None, :])
    ok = ev["ok"] & above
    if not ok.any():
        return None
    vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]
    best = np.unravel_index(int(np.argmax(np.where(ok, vol, -1.0))), vol.shape)
    return tuple(int(v) for v in best)


def _local_grid(bound: float, hi: float, shell: float, steps: int, down: float, up: float) -> np.ndarray:
    """Geometric grid through ``bound`` with the shell factor exactly ``steps`` steps, from
    ``down * shell * bound`` (room for the shrunken boxes) to min(up * bound, hi)."""
    rho = (1.0 / shell) ** (1.0 / steps)
    lo_k = int(math.floor(math.log(down * shell) / math.log(rho)))
    hi_k = int(math.ceil(math.log(up) / math.log(rho)))
    g = bound * rho ** np.arange(lo_k, hi_k + 1)
    return g[(g <= hi) | np.isclose(g, bound)]


def _box_counts(x: list[np.ndarray], success: np.ndarray, bounds, cfg: FitConfig) -> str:
    """The evidence of one box in words: inside, shell and each face (successes/invocations
    and the lower bound), counted directly."""
    inside = (x[0] < bounds[0]) & (x[1] < bounds[1]) & (x[2] < bounds[2])
    shrunk = inside & (x[0] < cfg.shell * bounds[0]) & (x[1] < cfg.shell * bounds[1]) & (x[2] < cfg.shell * bounds[2])
    parts = [("inside", inside), ("shell", inside & ~shrunk)]
    parts += [(f"{name} face", inside & (v >= cfg.shell * b)) for name, v, b in zip(("phi", "kappa", "eta"), x, bounds)]
    words = [f"{name} {int(success[m].sum())}/{int(m.sum())} (lower bound "
             f"{float(wilson_lower(success[m].sum(), m.sum(), cfg.confidence)):.3f})" for name, m in parts]
    return (f"K2 {bounds[0]:.4g} m, K3 {bounds[1]:.4g} m/s, K4 {bounds[2]:.4g} J/kg: " + ", ".join(words))


def fit_catch_box(phi: np.ndarray, kappa: np.ndarray, eta: np.ndarray, success: np.ndarray,
                  cfg: FitConfig = FitConfig(), min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0)
                  ) -> DomainFit:
    """Largest-volume catch box (K2 [m], K3 [m/s], K4 [J/kg]) passing the target inside, in
    its shell and in each face of the shell. ``min_bounds``: the box must exceed these (K2,
    K3, K4), e.g. K4 above the energy of juggle's goal so that juggle keeps preparing catch.

    The search is coarse to fine: every box of a geometric grid over the data (``cfg.grid``
    bounds per feature), then, around the best box so far, every box of a finer grid
    (``cfg.refine_steps`` steps per shell factor, bounds from 0.75 to 1.35 times the best),
    repeated while the best box grows (at most ``cfg.refine_rounds`` times)."""
    cols = {"phi_m": np.asarray(phi, float), "kappa_mps": np.asarray(kappa, float),
            "eta_jpkg": np.asarray(eta, float)}
    success = np.asarray(success, dtype=bool)
    _check_inputs("catch", cols, success)
    x = list(cols.values())
    grids, m = [], []
    for v in x:
        g, mm = _geometric_grid(v, cfg.grid, cfg.shell)
        grids.append(g)
        m.append(mm)
    ev = _grid_boxes(x, success, grids, m, cfg, local=False)
    best = _best_box(ev, grids, min_bounds)
    if best is None:
        if not ev["ok"].any():
            if ev["shell_ok"].any():
                vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]
                cand = np.unravel_index(int(np.argmax(np.where(ev["shell_ok"], vol, -1.0))), vol.shape)
                raise FitError("the catch boxes that reach the target inside and in their shell as a whole fail in "
                               f"one face of it (the outer {1 - cfg.shell:.0%} slab of phi, kappa or eta: fewer than "
                               f"{cfg.min_shell} invocations there or a lower bound below {cfg.target}); the largest "
                               f"of them: {_box_counts(x, success, [g[i] for g, i in zip(grids, cand)], cfg)}. "
                               "Probe more states near the edge, or lower --target")
            raise FitError(_why_not("catch", ev["C"].ravel(), wilson_lower(ev["K"], ev["C"], cfg.confidence).ravel(),
                                    ev["n_sh"].ravel(), wilson_lower(ev["k_sh"], ev["n_sh"], cfg.confidence).ravel(),
                                    cfg))
        raise FitError(f"no valid catch box exceeds the required bounds K2 > {min_bounds[0]:.4g} m, "
                       f"K3 > {min_bounds[1]:.4g} m/s, K4 > {min_bounds[2]:.4g} J/kg")
    bounds = [float(g[i]) for g, i in zip(grids, best)]
    stats = {k: ev[k][best] for k in ("C", "K", "n_sh", "k_sh")}
    his = [float(np.max(v)) * (1 + 1e-9) + 1e-12 for v in x]
    for _ in range(cfg.refine_rounds):
        lg = [_local_grid(b, hi, cfg.shell, cfg.refine_steps, 0.75, 1.35) for b, hi in zip(bounds, his)]
        lev = _grid_boxes(x, success, lg, [cfg.refine_steps] * 3, cfg, local=True)
        lb = _best_box(lev, lg, min_bounds)
        if lb is None:
            break
        new = [float(g[i]) for g, i in zip(lg, lb)]
        if np.prod(new) <= np.prod(bounds) * (1 + 1e-9):
            break
        bounds = new
        stats = {k: lev[k][lb] for k in ("C", "K", "n_sh", "k_sh")}
    n, k, n_sh, k_sh = (int(stats[c]) for c in ("C", "K", "n_sh", "k_sh"))
    return DomainFit({"k2_m": bounds[0], "k3_mps": bounds[1], "k4_jpkg": bounds[2]}, n, k,
                     float(wilson_lower(k, n, cfg.confidence)), n_sh, k_sh, float(wilson_lower(k_sh, n_sh, cfg.confidence)))


@dataclasses.dataclass(frozen=True)
class BypassEvidence:
    """Palm's evidence at juggle's goal: the palm invocations started with eta in
    [eta_from, eta_to) (the shell below K1 around juggle's goal energy), whether they pass
    the target (then juggle may hand the ball to palm directly, bypassing catch)."""

    eta_from_jpkg: float
    eta_to_jpkg: float
    n: int
    successes: int
    lcb: float
    supported: bool


#: Routes of a fitted deployment from juggle to the task goal.
ROUTE_CATCH, ROUTE_BYPASS = "juggle -> catch -> palm", "juggle -> palm"


@dataclasses.dataclass(frozen=True)
class ThresholdFit:
    """A fitted deployment: the thresholds, the evidence of each domain, the bootstrap
    intervals, the route from juggle to the task goal (``ROUTE_CATCH`` or ``ROUTE_BYPASS``),
    palm's evidence at juggle's goal, the chain of the fitted composition
    (composition.ChainReport), whether the catch box keeps juggle's goal inside it, the
    evidence counts per behaviour, the balls lost during the observer's lock-on (per kind
    of run), the labelled invocations (catch labelled with the fitted K1) and plain notes."""

    thresholds: Thresholds
    palm: DomainFit
    catch: DomainFit
    intervals: dict[str, list[float]]
    route: str
    bypass: BypassEvidence | None
    chain: ChainReport
    catch_box_keeps_juggle_goal: bool
    config: FitConfig
    counts: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    lockon_losses: dict[str, int] = dataclasses.field(default_factory=dict)
    invocations: pd.DataFrame | None = None
    notes: tuple[str, ...] = ()

    def evidence_summary(self) -> dict:
        """JSON-able summary of the evidence (what the thresholds file keeps)."""
        def dom(d: DomainFit, counts: dict[str, int]) -> dict:
            return {**counts, "inside": d.n, "successes": d.successes, "lower_bound": d.lcb, "shell": d.n_shell,
                    "shell_successes": d.successes_shell, "shell_lower_bound": d.lcb_shell}
        c = self.config
        return {"palm": dom(self.palm, self.counts.get("palm", {})), "catch": dom(self.catch, self.counts.get("catch", {})),
                "juggle": dict(self.counts.get("juggle", {})),
                "lockon_losses": dict(self.lockon_losses),
                "target": c.target, "confidence": c.confidence, "shell_fraction": c.shell,
                "route": self.route, "bypass_evidence": dataclasses.asdict(self.bypass) if self.bypass else None,
                "catch_box_constrained_by_chain": self.catch_box_keeps_juggle_goal,
                "prepares_edges": [list(e) for e in self.chain.edges], "handovers": dict(self.chain.handovers),
                "bypassed": list(self.chain.bypassed), "unreachable": dict(self.chain.unreachable),
                "prepares_chain_problems": list(self.chain.problems), "chain": self.chain.sentences(),
                "notes": list(self.notes)}


def _bypass_evidence(eta: np.ndarray, success: np.ndarray, goal_eta: float, k1: float,
                     cfg: FitConfig) -> BypassEvidence:
    lo = cfg.shell * goal_eta
    sel = (eta >= lo) & (eta < k1)
    n, k = int(sel.sum()), int(success[sel].sum())
    lcb = float(wilson_lower(k, n, cfg.confidence))
    return BypassEvidence(float(lo), float(k1), n, k, lcb, n >= cfg.min_shell and lcb >= cfg.target)


def fit_from_evidence(palm: Mapping[str, np.ndarray], catch_for: Callable[[float], Mapping[str, np.ndarray]],
                      cfg: FitConfig = FitConfig(), rng: np.random.Generator | None = None,
                      dep: Deployment = Deployment(), phys: Physics = Physics()) -> ThresholdFit:
    """K1 and the catch box chosen together (module docstring): palm evidence {eta_jpkg,
    success}; ``catch_for(k1)`` gives the catch evidence {phi_m, kappa_mps, eta_jpkg, success}
    labelled with that K1 (catch succeeds by reaching the palm domain).

    The largest valid K1 is taken when it keeps juggle's goal outside the palm domain (the
    route goes through catch, whose box must then contain juggle's goal), or when it puts
    that goal inside and palm's evidence at juggle's goal energy passes the target (the
    route bypasses catch: juggle hands the ball to palm directly, said in the notes).
    Otherwise K1 is the largest valid one below juggle's goal. When no valid catch box
    contains juggle's goal, the largest box is returned and the chain report says what is
    broken. ``rng`` draws the bootstrap resamples: required when ``cfg.bootstrap`` > 0
    (there is no silent default seed)."""
    if rng is None and cfg.bootstrap > 0:
        raise FitError(f"fit: {cfg.bootstrap} bootstrap resamples need a numpy Generator (rng), got None; "
                       "pass np.random.default_rng(seed), or FitConfig(bootstrap=0)")
    pe, ps = np.asarray(palm["eta_jpkg"], float), np.asarray(palm["success"], bool)
    behs = {b.name: b for b in switching_rule(Thresholds(), dep, phys).order}
    gj = behs["juggle"].goal
    fp = fit_palm(pe, ps, cfg)
    notes: list[str] = []
    bypass = None
    route = ROUTE_CATCH
    max_k1 = math.inf
    if fp.bounds["k1_jpkg"] > gj.eta_min_jpkg:
        bypass = _bypass_evidence(pe, ps, gj.eta_min_jpkg, fp.bounds["k1_jpkg"], cfg)
        ev = (f"palm invocations started with eta in [{bypass.eta_from_jpkg:.3g}, {bypass.eta_to_jpkg:.3g}) J/kg: "
              f"{bypass.successes}/{bypass.n}, lower bound {bypass.lcb:.3f} (target {cfg.target})")
        if bypass.supported and fp.bounds["k1_jpkg"] >= gj.eta_jpkg:
            route = ROUTE_BYPASS
            notes.append(f"the largest valid K1 ({fp.bounds['k1_jpkg']:.4g} J/kg) puts juggle's goal (eta "
                         f"{gj.eta_min_jpkg:.3g}-{gj.eta_jpkg:.3g} J/kg) inside the palm domain, and palm's evidence "
                         f"there supports it ({ev}): juggle hands the ball to palm directly and catch is bypassed")
        else:
            max_k1 = gj.eta_min_jpkg
            notes.append(f"the largest valid K1 ({fp.bounds['k1_jpkg']:.4g} J/kg) would put juggle's goal inside the "
                         f"palm domain, but palm's evidence there does not support bypassing catch ({ev}): K1 is "
                         f"kept below juggle's goal, {max_k1:.4g} J/kg")
            fp = fit_palm(pe, ps, cfg, max_bound=max_k1)
    k1 = fp.bounds["k1_jpkg"]
    catch = catch_for(k1)
    cols = [np.asarray(catch[k], float) for k in ("phi_m", "kappa_mps", "eta_jpkg")] + [np.asarray(catch["success"], bool)]
    min_bounds = (gj.phi_m, gj.kappa_mps, gj.eta_jpkg) if route == ROUTE_CATCH else (0.0, 0.0, 0.0)
    kept = route == ROUTE_CATCH
    try:
        fc = fit_catch_box(*cols, cfg, min_bounds=min_bounds)
    except FitError as exc:
        if route != ROUTE_CATCH:
            raise
        fc = fit_catch_box(*cols, cfg)
        kept = False
        notes.append(f"no valid catch box contains juggle's goal ({exc}); the largest valid box does not")
    th = Thresholds(k1, fc.bounds["k2_m"], fc.bounds["k3_mps"], fc.bounds["k4_jpkg"])
    intervals = bootstrap_intervals({"eta_jpkg": pe, "success": ps},
                                    dict(zip(("phi_m", "kappa_mps", "eta_jpkg", "success"), cols)), cfg, rng,
                                    min_bounds if kept else (0.0, 0.0, 0.0), max_k1)
    # the chain of the rule the controller will run (composition.switching_rule, the one rule)
    chain = chain_report(switching_rule(th, dep, phys).order)
    return ThresholdFit(th, fp, fc, intervals, route, bypass, chain, kept, cfg, notes=tuple(notes))


def fit_deployment(modes: pd.DataFrame, states: pd.DataFrame, episodes: pd.DataFrame,
                   cfg: FitConfig = FitConfig(), label: LabelConfig = LabelConfig(),
                   dep: Deployment = Deployment(), phys: Physics = Physics(),
                   rng: np.random.Generator | None = None,
                   run_kinds: Mapping[str, str] | None = None) -> ThresholdFit:
    """The whole fit from a dataset's tables (pipeline.invocations.label_invocations for
    their columns): label the invocations, fit K1 and the catch box together
    (``fit_from_evidence``), with the evidence counts and the lock-on losses per kind of run
    (``run_kinds``: run_id -> e.g. "probe palm", "ordinary"; default "all")."""
    base = Thresholds()
    inv0 = label_invocations(modes, states, episodes, base, dep, phys, label)
    pal = evidence(inv0, "palm")
    if pal.invocations == 0:
        raise FitError("no palm invocations: record palm probes (dpp simulate --probe palm) or ordinary runs "
                       "that reach the palm behaviour")
    labelled: dict[float, pd.DataFrame] = {}

    def catch_for(k1: float) -> dict[str, np.ndarray]:
        inv = label_invocations(modes, states, episodes, base._replace(k1_jpkg=k1), dep, phys, label)
        labelled[k1] = inv
        ev = evidence(inv, "catch")
        if ev.invocations == 0:
            raise FitError("no catch invocations: record catch probes (dpp simulate --probe catch)")
        return ev.columns()

    fit = fit_from_evidence(pal.columns(), catch_for, cfg, rng, dep, phys)
    inv = labelled[fit.thresholds.k1_jpkg]
    counts = {b: evidence(inv, b).counts() for b in ("palm", "catch", "juggle")}
    lock = lockon_losses(inv)
    kinds = lock["run_id"].map(dict(run_kinds)).fillna("other") if run_kinds is not None else \
        pd.Series("all", index=lock.index)
    lost = {str(k): int(v) for k, v in kinds.value_counts().sort_index().items()}
    notes = list(fit.notes)
    for b in ("palm", "catch"):
        c = counts[b]
        if c["starts_in_target"] or c["no_state_at_start"]:
            notes.append(f"{b}: {c['starts_in_target']} invocations started inside their target and "
                         f"{c['no_state_at_start']} had no state near their start; neither is evidence")
    if lost:
        notes.append(f"{sum(lost.values())} balls were lost during the observer's lock-on, before any behaviour ran "
                     f"({', '.join(f'{k}: {v}' for k, v in lost.items())}); they are not failures of a behaviour")
    return dataclasses.replace(fit, counts=counts, lockon_losses=lost, invocations=inv, notes=tuple(notes))


def bootstrap_intervals(palm: Mapping[str, np.ndarray], catch: Mapping[str, np.ndarray], cfg: FitConfig,
                        rng: np.random.Generator, min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0),
                        max_k1: float = math.inf) -> dict[str, list[float]]:
    """95 % percentile intervals of K1-K4 over ``cfg.bootstrap`` refits on resampled
    invocations (resamples where a fit fails are left out; the catch labels stay those of
    the fitted K1)."""
    samples: dict[str, list[float]] = {k: [] for k in ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")}
    pe, ps = np.asarray(palm["eta_jpkg"]), np.asarray(palm["success"])
    cols = [np.asarray(catch[k]) for k in ("phi_m", "kappa_mps", "eta_jpkg", "success")]
    for _ in range(cfg.bootstrap):
        ip = rng.integers(0, len(pe), len(pe))
        ic = rng.integers(0, len(cols[0]), len(cols[0]))
        try:
            samples["k1_jpkg"].append(fit_palm(pe[ip], ps[ip], cfg, max_k1).bounds["k1_jpkg"])
        except FitError:
            pass
        try:
            for key, v in fit_catch_box(*(c[ic] for c in cols), cfg, min_bounds).bounds.items():
                samples[key].append(v)
        except FitError:
            pass
    return {k: [float(np.quantile(v, 0.025)), float(np.quantile(v, 0.975))] for k, v in samples.items() if v}
