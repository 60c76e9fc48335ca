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
from typing import Callable, Mapping

import numpy as np
import pandas as pd

from .chain import ChainReport, chain_report
from .composition import switching_rule
from .invocations import LabelConfig, evidence, label_invocations, lockon_losses
from .params import Deployment, Physics, Thresholds
from .fitbase import DomainFit, FitConfig, FitError, fit_palm, wilson_lower  # noqa: F401  (the fit's API)
from .catchbox import fit_catch_box  # noqa: F401  (the fit's API)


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
