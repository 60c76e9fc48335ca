"""The domain of a containing behaviour (issue 14 items 3 and 4): where it is needed, fitted
from paired probes with the honest fit's evidence rules.

Why not the shell rule of the other behaviours (pipeline.catchbox, pipeline.fitbase). That
rule fits the largest box about a behaviour's goal whose invocations reach the target
inside, in its outer shell and in each face of the shell. Its shell test places the edge
where the behaviour stops being good enough, which is right for a backchained behaviour:
outside its domain the behaviour before it in the chain (the juggle, for the catch) takes
the ball and is good there. A containing behaviour runs first, on the balls whose next
impact is out of reach or becoming so (pipeline.reach.escaping); outside its box such a
ball goes to the chain, which was not built for it. An absolute test at the edge moves
the escaping balls the bat rescues 80 % of the time, and the chain 10 %, away from the bat.
The escaping balls the bat exists for are far or fast, so the shell rule cuts them off:
the bat's shell-fitted box (eta < 11.96 J/kg, phi < 0.185 m, kappa < 0.324 m/s) passed its
truth check (96.8 %) and contained nothing (151 out of reach against the plain chain's
142, README).

A containing behaviour is also left by its own flights. The composite decides afresh at
every step, on the estimate, so a bound that the ball crosses while the bat brings it back
(its strike's return flight is fast: the successful paths of the probes reach kappa
1.8 m/s from starts whose 97th percentile is 0.8 m/s) hands the ball to the chain in
mid-rescue. A box fitted on the starts alone (eta < 12.46 J/kg, phi < 0.409 m, kappa <
0.835 m/s, on seed 1) met its target and doubled the out-of-reach count in the rig against
the hand-set box (53 against 26 of 300 throws, development seed 8; README). So a probe's
success counts for a box only when its path, from the start to the first true state in the
handover's domain, stayed inside the box (``path_upper``): the success the composite with
that box would owe to the containing behaviour.

The rule (``fit_contain_box``). The evidence is paired: probe episode i hands the ball to
the containing behaviour where the composite first runs it (pipeline.domainfit.hand_over),
and the same episode, run again from the same generator, hands the same state to the chain
(the deployment without its containing behaviours, ``chain_success``). Both arms are scored
by the same test from the same start: the true ball reaches the domain of the behaviour the
containing one hands over to (pipeline.domainfit). The fitted domain is the largest box
{eta < K_eta, phi < K_phi, kappa < K_kappa} (volume; bounds on geometric grids over the
data whose top holds all of it, ``_top_grid``; at most the box it was probed in, above
``min_bounds``) such that

1. **inside**, at least ``min_evidence`` invocations started there and the one-sided Wilson
   lower bound of the containing behaviour's success, its path inside the box, at least
   ``target`` (the rule of every fitted domain: the goal's "true success >= target");
2. **over the box** the containing behaviour **beats the chain**: at least ``min_shell``
   pairs where exactly one arm succeeded, and the containing behaviour's share of them has a
   one-sided Wilson lower bound of at least 1/2 (McNemar's paired question asked at the
   fit's confidence): the behaviour is needed there;
3. **at its edges** the edge test of ``edge`` (EDGE_RULES; a pair's "containing behaviour
   won" also needs its path inside the box):
   - "beats" (the default in sessions 10-13 and 14-15, after review14b): in its
     outer shell and in each face of the shell (the outer 1 - ``shell`` slab of one bound)
     the containing behaviour beats the chain as over the box. A bound past the starts
     (holding paths only) is judged at the starts' extent: its slab is the outer slab of
     the starts. So the box grows only as far as the bat is significantly better at its
     edges, and a sparse edge (fewer than ``min_shell`` discordant pairs) stops it.
   - "not worse" (tried in session 14; NOT sound, kept for comparison): in the same slabs
     the chain is not shown better (not: at least ``min_shell`` discordant pairs and the
     chain's share's lower bound >= 1/2). A face with fewer pairs passes whatever they
     say, and the search aims for such faces (review14b).
   - "non-inferior" (session 15; the default, DEFAULT_EDGE, since session 16): each
     face's slab is grown inward from the face, in grid steps, until it holds at least
     max(``edge_share`` x the box's probes, ``edge_min``) probes (``_slabs``; the whole
     box when it holds fewer), so a face never passes for
     want of probes: a face at the data's extent of a long-tailed feature, or past it
     (paths only), takes the outermost starts inside the box. On that slab the paired
     score test of non-inferiority (Tango 1998, ``noninferiority_z``) must reject
     "the containing behaviour's success is ``edge_margin`` or more below the chain's" at the
     fit's one-sided z, and the three face tests are run again on the held-out half at
     the certification (the slabs grown the same way on the held-out probes, on the
     search's grids). No shell test: the face slabs are the edge. Its price is the margin:
     a deficit under ``edge_margin`` on a slab is accepted (the session-13 known answer,
     the chain 3 points better past phi 0.7 m, is certified to phi's extent), and a slab
     mixes what lies in it (a sharp tail the chain wins is diluted by the states inward
     of it, up to about a third of the slab in review14b's case).

So the box grows as far as its edge test allows, and no further than the data (past the
largest value of a feature there is no evidence); the whole box meets the target, and over
the whole box the bat beats the chain: a containing behaviour the chain does as well as
gets no box (FitError): it is not needed there.

Why "not worse" was tried, and why it is not the default (README, "The edge test"). "beats"
asks for significant superiority in each of four slabs, and a slab at the data's extent of a
long-tailed feature (kappa; the paths reach past the starts, so the box must hold them)
holds few probes: on the containing bat's probes (development seed 6608) every box holding
the paths had 0-1 discordant pairs in a face, under the 10 required, against 80 to 6 over
the whole box (those 1000 episodes were refused at [target] first, under every rule; the
count is what refuses at 3000 probes, README). "not worse" passes such a face, and with it any face too
sparse to show the chain better: review14b gave the chain every probe in the top 5 % of a
long-tailed kappa (bat 0 %, chain 100 % there), and "not worse" took 96-150 of those 150
probes into a certified box (its faces holding just under ``min_shell`` pairs, which the
search then aims for), where "beats" took 0-27. A face without power passes by absence of
evidence, so "not worse" is only a comparison (tests/test_containfit.py). A sound edge
test for sparse faces (faces by a share of the box's probes, a non-inferiority margin fixed
in advance, the edges checked on the held-out half too) is "non-inferior" (session 15,
above). It is the default since session 16: on the containment rig "beats" gave no box at
3000 probes with either palm (in every box reaching the target a face at the data's extent
held fewer discordant pairs than it needs), "non-inferior"
certified a box with either palm whose fresh-probe truth met the target, and the
containment goal was met with it (README, "The edge test" and "The bat's refit on the
deployed file"). "beats" stays for a user who wants superiority shown at every edge.

**Certified on probes the search never saw.** The bound of 1. holds at its confidence for
one box fixed in advance, not for the largest of the ~grid^3 boxes that pass it on the same
probes: on synthetic evidence whose true success is a flat 0.88 the search alone returned a
box "lower bound >= 0.9" on 29 of 100 evidence sets (review-pipe F3.2; README). So the
paired probes are split first (``certify_split``: a permutation from the caller's
Generator, ``certify`` = 1/2 held out): the grids and the search above see only the search
part; the chosen box is then certified on the held-out part, whose probes started inside
it must number at least ``min_evidence``, reach the target with the one-sided Wilson bound
(the box's reported ``n``, ``successes``, ``lcb``) and show the containing behaviour
beating the chain over the box (the paired test above, once, on the held-out pairs). A box
that fails raises UncertifiedFit (a FitError holding it, so a caller that only catches
FitError deploys nothing); the search's own figures are kept as ``search_*`` and are
optimistic. One box, fixed before the held-out probes are looked at, so its held-out bound
is at the stated level: flat 0.88, 1500 probes, 200 evidence sets -> a certified box on 0
(the search alone on every probe: 58; tests/test_containfit.py, benchmarks/fit_falsepass.py).

Pure computation.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist

import numpy as np

from .catchbox import _passes
from .deployment import DOMAIN_KEYS as FEATURES
from .fitbase import DomainFit, FitConfig, FitError, check_inputs, wilson_lower

HALF = 0.5  # the containing behaviour's share of the discordant pairs that means "beats the chain"
#: the paired tests at a box's edges (its shell and each face; the whole box is always
#: "beats"): "beats", the containing behaviour beats the chain there; "not worse", the
#: chain does not beat it there (not sound: a sparse face passes); "non-inferior", on a slab
#: grown inward until it holds a fixed share of the box's probes, the containing
#: behaviour's success is at most a margin below the chain's (module docstring)
EDGE_RULES = ("beats", "not worse", "non-inferior")
#: the edge rule of a fit that names none (fit_contain_box, domainfit.fit_behaviour)
DEFAULT_EDGE = "non-inferior"


#: the share of the paired probes held out for the certification (fit_contain_box)
CERTIFY_SHARE = 0.5
#: the stream of the fixed split when no generator is given (certify_split); no other code
#: draws from default_rng(2**32 - 2)
CERTIFY_STREAM = 2**32 - 2


#: the regions of a box where the containing behaviour is paired against the chain, in the
#: order of ``Candidate.tests``: the whole box, its outer shell, each face of the shell
REGIONS = ("box", "shell") + tuple(f"face {k}" for k in FEATURES)


def rule_regions(edge: str) -> tuple[int, ...]:
    """The indices into REGIONS that rule ``edge`` tests: every region, or for "non-inferior"
    the whole box and the three faces (its face slabs are the edge; no shell)."""
    return (0, 2, 3, 4) if edge == "non-inferior" else (0, 1, 2, 3, 4)


@dataclasses.dataclass(frozen=True)
class PairedTest:
    """One paired test of a box against the chain on one region (``REGIONS``, or
    "held-out box" for the certification): ``n`` probes started there, ``wins`` pairs only
    the containing behaviour won (its path inside the box), ``losses`` pairs only the chain
    won, ``lcb`` the one-sided Wilson lower bound of wins / (wins + losses) at the fit's
    confidence (0 with no such pair), ``passed`` the rule's verdict and ``why`` its reason
    when it fails ("" when it passes)."""

    region: str
    n: int
    wins: int
    losses: int
    lcb: float
    passed: bool
    why: str = ""
    #: the figure the rule decided on when it is not ``lcb`` ("not worse": the chain's share
    #: lower bound; "non-inferior": the lower bound of the bat's success minus the chain's
    #: on the slab), ``bound_what`` its words ("" : the rule used ``lcb``)
    bound: float | None = None
    bound_what: str = ""
    #: "non-inferior": where the region's slab starts (e.g. "kappa_mps >= 1.21")
    slab: str = ""
    #: the edge rule of the test ("" for the whole box and the held-out target)
    rule: str = ""

    def describe(self) -> str:
        verdict = "passes" if self.passed else f"FAILS ({self.why})"
        if self.region.endswith("target"):  # wins / losses: the successes / failures inside
            return (f"{self.region}: {self.n} probes, successes / failures {self.wins}/{self.losses}, "
                    f"lower bound {self.lcb:.3f}, {verdict}")
        where = f" (slab {self.slab})" if self.slab else ""
        extra = f", {self.bound_what} {self.bound:+.3f}" if self.bound is not None else ""
        return (f"{self.region}{where}: {self.n} probes, only the bat / only the chain won {self.wins}/{self.losses}, "
                f"the bat's share lower bound {self.lcb:.3f}{extra}, {verdict}")


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A box of the search and its evidence there: ``why`` it is shown (the largest box
    reaching the target, the one failing fewest paired tests, the best lower bound), its
    ``bounds``, ``n`` probes started inside, ``successes`` (path inside), their one-sided
    lower bound ``lcb`` against ``target_ok``, the chain's successes inside, and its paired
    ``tests`` (one per region of ``REGIONS``)."""

    why: str
    bounds: dict[str, float]
    n: int
    successes: int
    lcb: float
    target_ok: bool
    chain_successes: int
    tests: tuple[PairedTest, ...]

    @property
    def failed(self) -> tuple[str, ...]:
        """The regions whose paired test fails."""
        return tuple(t.region for t in self.tests if not t.passed)

    def describe(self) -> str:
        bounds = ", ".join(f"{k} < {v:.4g}" for k, v in self.bounds.items())
        return (f"{self.why} ({bounds}): inside {self.successes}/{self.n}, lower bound {self.lcb:.3f}, the chain "
                f"{self.chain_successes}; " + "; ".join(t.describe() for t in self.tests))


@dataclasses.dataclass(frozen=True)
class Refusal:
    """Why a containing behaviour got no certified box, with the figures. ``stage``: the
    test that refuses ("evidence": too few probes in every box; "target": no box reaches
    the target; "chain": every box reaching the target fails a paired test against the
    chain; "bounds": the passing boxes lie below ``min_bounds``; "certification": the held-out
    probes refuse the search's box). ``boxes`` the candidate boxes above ``min_bounds``,
    ``reach_target`` how many of them reach the target on the search part, ``failing``
    (region, count) how many of those fail each paired test, ``passing`` how many pass
    every test; ``candidates`` the boxes shown (Candidate); ``certification`` the held-out
    figures of the chosen box (a "held-out target" test whose wins / losses are the
    successes / failures inside, and the "held-out box" paired test), empty before it.
    ``search_probes`` / ``certify_probes``: the two parts' sizes."""

    stage: str
    boxes: int
    reach_target: int
    failing: tuple[tuple[str, int], ...]
    passing: int
    candidates: tuple[Candidate, ...]
    search_probes: int
    certify_probes: int
    certification: tuple[PairedTest, ...] = ()
    #: the edge rule of the fit (EDGE_RULES)
    edge: str = DEFAULT_EDGE

    def describe(self) -> str:
        """The figures in words, one clause per candidate and per test."""
        head = (f"[{self.stage}] edge rule \"{self.edge}\"; search part {self.search_probes} probes, "
                f"{self.certify_probes} held out")
        if self.stage != "certification":
            head += (f"; {self.boxes} candidate boxes, {self.reach_target} reach the target, {self.passing} pass "
                     f"every paired test")
        if self.reach_target:
            head += "; of those reaching the target, failing " + ", ".join(f"{r} {c}" for r, c in self.failing)
        parts = [head] + [c.describe() for c in self.candidates]
        if self.certification:
            parts.append("held out: " + "; ".join(t.describe() for t in self.certification))
        return " | ".join(parts)


class NoContainBox(FitError):
    """No box passes the search; ``refusal`` holds the figures (Refusal), ``reason`` the
    refusal's first sentence (the message is it followed by ``refusal.describe()``)."""

    def __init__(self, reason: str, refusal: Refusal):
        super().__init__(f"{reason}. {refusal.describe()}")
        self.reason = reason
        self.refusal = refusal


class UncertifiedFit(FitError):
    """The search chose a box, and the held-out probes do not certify it; ``fit`` is that
    box with its evidence (``ContainFit.certified`` False): reported, never deployed;
    ``refusal`` the figures (Refusal, stage "certification")."""

    def __init__(self, reason: str, fit: "ContainFit", refusal: Refusal | None = None):
        super().__init__(reason if refusal is None else f"{reason}. {refusal.describe()}")
        self.reason = reason
        self.fit = fit
        self.refusal = refusal


@dataclasses.dataclass(frozen=True)
class ContainFit(DomainFit):
    """A containing behaviour's fitted box (bounds ``eta_jpkg``, ``phi_m``, ``kappa_mps``)
    and its evidence. ``n``, ``successes``, ``lcb`` (DomainFit) and ``chain_successes``,
    ``wins``, ``losses`` are the certification's: the held-out probes started inside the box,
    the containing behaviour's successes (path inside), their one-sided lower bound, the
    chain's successes there and the pairs only the containing behaviour / only the chain won.
    The shell and face figures and ``search_*`` are the search part's, on the probes that
    chose the box: ``search_lcb`` is optimistic (the largest of many boxes that pass is
    kept), never the box's claim. ``certified``: the held-out bound >= target with at least
    min_evidence probes inside, and the containing behaviour beats the chain there."""

    chain_successes: int
    wins_shell: int
    losses_shell: int
    weakest_face: str
    wins_face: int
    losses_face: int
    search_n: int = 0
    search_successes: int = 0
    search_lcb: float = 0.0
    search_chain_successes: int = 0
    wins: int = 0
    losses: int = 0
    n_search_probes: int = 0
    n_certify_probes: int = 0
    certified: bool = False
    #: the edge rule the box was fitted by (EDGE_RULES)
    edge: str = DEFAULT_EDGE
    #: the chosen box's paired tests on the search part (one per region of REGIONS) and
    #: its held-out figures (Refusal.certification's form)
    search_tests: tuple[PairedTest, ...] = ()
    certify_tests: tuple[PairedTest, ...] = ()


def _top_grid(x: np.ndarray, size: int, shell: float) -> tuple[np.ndarray, int]:
    """Increasing candidate bounds of one feature, geometric with the shell factor exactly m
    steps (returns (grid, m)), from the data's 1 % quantile (of its positive values) up to
    just above its largest value: the top candidate holds all the data (pipeline.catchbox's
    grid is anchored at the bottom and stops up to one step short of it)."""
    pos = x[x > 0]
    hi = float(np.max(x)) * (1 + 1e-9) + 1e-12
    lo = min(max(float(np.quantile(pos, 0.01)) if pos.size else hi / 100, hi / 1e4), hi / 2)
    m = max(1, int(round(math.log(1.0 / shell) / math.log((hi / lo) ** (1.0 / (size - 1))))))
    rho = (1.0 / shell) ** (1.0 / m)
    return hi * rho ** -np.arange(int(math.ceil(math.log(hi / lo) / math.log(rho))), -1, -1), m


def _counts(idx: np.ndarray, weights: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """For every box (bound indices (a, b, c) on the grids), the weighted count of the points
    whose grid indices idx (n, 3) are <= (a, b, c): a 3-D cumulative histogram."""
    cl = np.minimum(idx, np.array(shape) - 1)
    flat = np.ravel_multi_index(tuple(cl.T), shape)
    h = np.bincount(flat, weights=weights.astype(float), minlength=int(np.prod(shape))).reshape(shape)
    for ax in range(3):
        h = np.cumsum(h, axis=ax)
    return h[:-1, :-1, :-1]


def _regions(si: np.ndarray, pi: np.ndarray, start_w: np.ndarray, path_w: np.ndarray, m: list[int],
             shape: tuple[int, ...]) -> list[np.ndarray]:
    """For every box: the weight of the probes started inside (weights ``start_w``; start
    indices si) and of those whose path stayed inside too (weights ``path_w``; path indices
    pi), over the box, its outer shell and each face of it: [start inside, path inside, start shell, path shell, start face j, path face
    j for j = 0, 1, 2]. A probe is in the shell (face j) of a box when it started inside it
    and not inside the box shrunk on every axis (on axis j) by m grid steps, i.e. when its
    start index plus m (on that axis) is not <= the box's, a box past the starts' extent
    on an axis shrunk from that extent; its path inside the box implies its start inside
    (the path holds the start)."""
    mm = np.array(m)
    top = np.minimum(si.max(axis=0), np.array(shape) - 2)  # the box index holding every start
    out = [_counts(si, start_w, shape), _counts(pi, path_w, shape)]
    shifts = [mm] + [np.where(np.arange(3) == j, mm, 0) for j in range(3)]
    for sh in shifts:
        # shrunk below the starts' extent: a box past it (holding paths only) has the shell
        # of the box at it, so its edge evidence is of starts, never an empty slab
        inner = np.where((sh > 0) & (si + sh > top), np.array(shape) - 1, si + sh)
        out.append(out[0] - _counts(inner, start_w, shape))
        out.append(out[1] - _counts(np.maximum(inner, pi), path_w, shape))
    return out


def _beats(w: np.ndarray, lo: np.ndarray, cfg: FitConfig, z: float, n=None) -> np.ndarray:
    """The containing behaviour beats the chain on a region whose pairs it alone won w times
    and lost lo times: at least ``min_shell`` such pairs, its share's lower bound >= 1/2."""
    return (w + lo >= cfg.min_shell) & _passes(w, w + lo, HALF, z)


def _not_beaten(w: np.ndarray, lo: np.ndarray, cfg: FitConfig, z: float, n=None) -> np.ndarray:
    """The chain does not beat the containing behaviour on a region: not (at least
    ``min_shell`` pairs only one arm won and the chain's share's lower bound >= 1/2)."""
    return ~((w + lo >= cfg.min_shell) & _passes(lo, w + lo, HALF, z))


def noninferiority_z(n, w, lo, margin: float) -> np.ndarray:
    """The score statistic of the paired non-inferiority test (Tango 1998) of H0: p_w - p_l
    <= -margin against p_w - p_l > -margin, from n pairs of which w only the containing
    behaviour won and lo only the chain (p_w, p_l their probabilities: the bat's success
    minus the chain's is p_w - p_l): (w - lo + n margin) / sqrt(n (2 q - margin - margin^2)),
    q the maximum-likelihood p_l under p_w = p_l - margin (the positive root of
    2n q^2 + (margin (2n - w + lo) - (w + lo)) q - lo margin (1 + margin) = 0 written with
    the signs of H0's boundary). Reject H0 (non-inferior) when it is >= z. Vectorised."""
    n = np.asarray(n, dtype=float)
    w = np.asarray(w, dtype=float)
    lo = np.asarray(lo, dtype=float)
    d = float(margin)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = 2.0 * n
        b = -(w + lo) - d * (2.0 * n - w + lo)
        c = lo * d * (1.0 + d)
        q = (-b + np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))) / (2.0 * a)
        var = n * (2.0 * q - d - d * d)
        out = (w - lo + n * d) / np.sqrt(np.maximum(var, 1e-300))
    return np.where(n > 0, out, -np.inf)


def noninferiority_lower(n: int, w: int, lo: int, confidence: float) -> float:
    """The one-sided lower confidence bound of the bat's success minus the chain's on n pairs
    (w only the bat won, lo only the chain) by inverting noninferiority_z: the smallest
    margin the test at ``confidence`` passes, negated (-1 when none in (0, 1) passes, and
    the bound may be positive: the bat shown better). For the printout; the rule tests its
    fixed margin directly."""
    z = NormalDist().inv_cdf(confidence)
    if n <= 0:
        return -1.0
    # the statistic grows with the margin d (the tested difference -d falls): bisect on
    # d in (-1, 1) for noninferiority_z(d) = z; d < 0 would mean a bound above 0
    lo_d, hi_d = -0.999999, 0.999999
    if float(noninferiority_z(n, w, lo, hi_d)) < z:
        return -1.0
    if float(noninferiority_z(n, w, lo, lo_d)) >= z:
        return 1.0
    for _ in range(60):
        mid = 0.5 * (lo_d + hi_d)
        if float(noninferiority_z(n, w, lo, mid)) >= z:
            hi_d = mid
        else:
            lo_d = mid
    return -hi_d


def _noninferior(w: np.ndarray, lo: np.ndarray, cfg: FitConfig, z: float, n=None) -> np.ndarray:
    """The containing behaviour is non-inferior to the chain on a slab of n probes whose
    pairs it alone won w times and lost lo times: at least ``edge_min`` probes and the paired
    score test (noninferiority_z) of its success minus the chain's > -``edge_margin``
    rejects at the fit's z."""
    return (np.asarray(n) >= cfg.edge_min) & (noninferiority_z(n, w, lo, cfg.edge_margin) >= z)


def _edge_test(edge: str):
    """The paired test at the edges (shell and faces) of rule ``edge`` (EDGE_RULES)."""
    if edge not in EDGE_RULES:
        raise FitError(f"containfit: no edge rule {edge!r}; expected one of {EDGE_RULES}")
    return {"beats": _beats, "not worse": _not_beaten, "non-inferior": _noninferior}[edge]


def _beats_why(w: int, lo: int, cfg: FitConfig, z: float, test=None, n: int = 0) -> str:
    """Why the region's test (``_beats``, ``_not_beaten`` or ``_noninferior``) fails (""
    when it passes)."""
    if test is _not_beaten:
        if bool(_not_beaten(np.array(w), np.array(lo), cfg, z)):
            return ""
        return f"the chain's share lower bound >= {HALF}"
    if test is _noninferior:
        if n < cfg.edge_min:
            return f"{n} probes in the slab, {cfg.edge_min} needed"
        if not bool(_noninferior(np.array(w), np.array(lo), cfg, z, n)):
            return f"not shown within {cfg.edge_margin} of the chain (score {float(noninferiority_z(n, w, lo, cfg.edge_margin)):.2f} < {z:.3f})"
        return ""
    if w + lo < cfg.min_shell:
        return f"{w + lo} pairs only one arm won, {cfg.min_shell} needed"
    if not bool(_passes(np.array(w), np.array(w + lo), HALF, z)):
        return f"share lower bound < {HALF}"
    return ""


def _paired(region: str, n: int, w: int, lo: int, cfg: FitConfig, z: float, test=None, slab: str = "",
            rule: str = "") -> PairedTest:
    w, lo, n = int(round(float(w))), int(round(float(lo))), int(round(float(n)))
    why = _beats_why(w, lo, cfg, z, test, n)
    bound, what = None, ""
    if test is _not_beaten:
        bound = float(wilson_lower(lo, w + lo, cfg.confidence))
        what = (f"the chain's share lower bound (it beats the bat with >= {HALF} and >= {cfg.min_shell} pairs; "
                f"{w + lo} pairs{'' if w + lo >= cfg.min_shell else ': passes by the count'})")
    elif test is _noninferior:
        bound = noninferiority_lower(n, w, lo, cfg.confidence)
        what = f"the bat's success minus the chain's, lower bound (>= -{cfg.edge_margin} needed)"
    return PairedTest(region, n, w, lo, float(wilson_lower(w, w + lo, cfg.confidence)), not why, why, bound, what,
                      slab, rule)


def _slabs(si: np.ndarray, pi: np.ndarray, s: np.ndarray, c: np.ndarray, shape: tuple[int, ...],
           cfg: FitConfig, where: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """The face slabs of rule "non-inferior" for every box: for face j, the smallest number t
    of grid steps such that the probes started inside the box and not inside it shrunk by t
    steps on axis j number at least max(edge_share x the box's probes, edge_min) (the whole
    box when it holds fewer; t 0). Returns per face (n, w, lo, t): the probes started in the
    slab, the pairs only the containing behaviour won (its path inside the box), only the
    chain won, and t. A probe is in the slab when its start index on axis j plus t is not <=
    the box's (pipeline.containfit._regions' convention), so a box past the starts' extent
    grows its slab through the empty cells down to the starts: a slab always holds probes,
    never the absence of them. ``where``: the boxes to compute (the others' figures are
    meaningless); None every box."""
    if len(s) >= 2**15:
        raise FitError(f"containfit: {len(s)} paired probes, the non-inferior edge rule counts at most {2**15 - 1}")
    one = np.ones(len(s), dtype=bool)
    n_box = _counts(si, one, shape)
    c_box = _counts(si, c, shape)
    w_box = _counts(pi, s & ~c, shape)
    b_box = _counts(pi, s & c, shape)
    need = np.maximum(np.ceil(cfg.edge_share * n_box - 1e-9), cfg.edge_min)
    if where is None:
        where = np.ones(n_box.shape, dtype=bool)
    out = []
    for j in range(3):
        nb = n_box.shape[j]

        def shifted(h: np.ndarray, t: int) -> np.ndarray:
            """h at the box shrunk by t steps on axis j (0 below the grid)."""
            res = np.zeros_like(h)
            if t < nb:
                src = [slice(None)] * 3
                dst = [slice(None)] * 3
                src[j], dst[j] = slice(0, nb - t), slice(t, nb)
                res[tuple(dst)] = h[tuple(src)]
            return res

        T = np.zeros(n_box.shape, dtype=int)
        found = (n_box < need) | ~where  # too few probes for any slab: the whole box (t 0)
        for t in range(1, nb + 1):
            hit = ~found & (n_box - shifted(n_box, t) >= need)
            T[hit] = t
            found |= hit
            if found.all():
                break
        # the pairs whose path lies inside the box and whose start lies inside it shrunk by T
        # steps on axis j: for each slab depth t in use, the points max(path, start + t e_j)
        # (both weights, bat only and both won, in one int32 count: both x 2^16 + bat only)
        T = np.where(where, T, 0)
        packed = (s & ~c).astype(np.int64) + (s & c).astype(np.int64) * 65536
        got = np.zeros(n_box.shape, dtype=np.int64)
        for t in np.unique(T[T > 0]):
            deep = np.maximum(pi, si + np.eye(3, dtype=int)[j] * int(t))
            h = _counts(deep, packed, shape).astype(np.int64)
            sel = T == t
            got[sel] = h[sel]
        w_in, b_in = got % 65536, got // 65536
        idx = np.indices(n_box.shape)
        u = idx[j] - T
        valid = (T > 0) & (u >= 0)
        uu = np.clip(u, 0, None)
        n_in = np.where(valid, _take(n_box, j, uu), 0.0)
        c_in = np.where(valid, _take(c_box, j, uu), 0.0)
        w_in, b_in = np.where(valid, w_in, 0), np.where(valid, b_in, 0)
        out.append((n_box - n_in, w_box - w_in, (c_box - c_in) - (b_box - b_in), T))
    return out


def _take(h: np.ndarray, j: int, u: np.ndarray) -> np.ndarray:
    """h with index j of every box replaced by u (same shape as h)."""
    return np.take_along_axis(h, u, axis=j)


def _slab_words(grids: list[np.ndarray], i: tuple[int, ...], region: int, t: int) -> str:
    """Where region ``region`` (1 the shell, 2 + j face j) of box index i starts, t steps in."""
    if t <= 0:
        return "the whole box"
    axes = range(3) if region == 1 else (region - 2,)
    parts = []
    for j in axes:
        k = i[j] - t
        parts.append(f"{FEATURES[j]} >= {float(grids[j][k]):.4g}" if k >= 0 else f"{FEATURES[j]} >= 0")
    return " or ".join(parts)


def _search(f: np.ndarray, s: np.ndarray, c: np.ndarray, up: np.ndarray, cfg: FitConfig,
            min_bounds: tuple[float, float, float], max_bounds: tuple[float, float, float], name: str, of: str,
            n_certify: int = 0, edge: str = "beats"):
    """The box search of the rule on one set of paired probes (the search part): the chosen
    box's bounds and its evidence there (``tests``: its paired tests, one per region);
    NoContainBox (a FitError holding a Refusal; ``of``: the part's words, ``n_certify`` the
    held-out part's size) when none passes."""
    grids, m = [], []
    for j, cap in enumerate(max_bounds):
        g, mm = _top_grid(np.concatenate((f[:, j], up[:, j])), cfg.grid, cfg.shell)
        g = g[g <= cap]
        if g.size == 0:
            raise FitError(f"{name}: no candidate bound of {FEATURES[j]} is at most {cap:.4g}")
        grids.append(g)
        m.append(mm)
    shape = tuple(len(g) + 1 for g in grids)
    si = np.column_stack([np.searchsorted(g, f[:, j], side="right") for j, g in enumerate(grids)])
    pi = np.column_stack([np.searchsorted(g, up[:, j], side="right") for j, g in enumerate(grids)])
    one = np.ones(len(s), dtype=bool)
    # per region: probes started inside (n), successes with the path inside (k), pairs only
    # the containing behaviour won (its success, the chain's failure) and only the chain won
    # (the chain's success less the pairs both won)
    n_r = _regions(si, pi, one, s, m, shape)
    w_r = _regions(si, pi, c, s & ~c, m, shape)
    both = _regions(si, pi, c, s & c, m, shape)
    C, K = n_r[0], n_r[1]
    N = [n_r[2 * r] for r in range(5)]
    W = [w_r[2 * r + 1] for r in range(5)]
    L = [both[2 * r] - both[2 * r + 1] for r in range(5)]
    z = NormalDist().inv_cdf(cfg.confidence)
    inside_ok = (C >= cfg.min_evidence) & _passes(K, C, cfg.target, z)
    # over the box the containing behaviour beats the chain; at its shell and each face the
    # rule's edge test (EDGE_RULES); "non-inferior" on slabs of a share of the box's probes
    # (and no shell: its faces' slabs are the edge, ``use`` the regions of the rule)
    tests = [_beats] + [_edge_test(edge)] * 4
    T = [np.zeros(C.shape, dtype=int)] * 5
    use = rule_regions(edge)
    above = ((grids[0] > min_bounds[0])[:, None, None] & (grids[1] > min_bounds[1])[None, :, None]
             & (grids[2] > min_bounds[2])[None, None, :])
    if edge == "non-inferior":  # the slabs of the boxes that can pass (the others fail inside)
        for r, (n_s, w_s, l_s, t_s) in enumerate(_slabs(si, pi, s, c, shape, cfg, inside_ok & above), start=2):
            N[r], W[r], L[r], T[r] = n_s, w_s, l_s, t_s
    tests_ok = [tests[r](W[r], L[r], cfg, z, N[r]) for r in use]
    ok = inside_ok & np.logical_and.reduce(tests_ok)
    vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]

    def candidate(i, why: str) -> Candidate:
        box = [float(g[j]) for g, j in zip(grids, i)]
        inside = np.all(f < np.array(box)[None, :], axis=1)
        n_, w_, l_, t_ = ([x[i] for x in N], [x[i] for x in W], [x[i] for x in L], [int(x[i]) for x in T])
        if edge == "non-inferior":  # this box's own slabs (the search computed those of the boxes that can pass)
            only = np.zeros(C.shape, dtype=bool)
            only[i] = True
            for r, (n_s, w_s, l_s, t_s) in enumerate(_slabs(si, pi, s, c, shape, cfg, only), start=2):
                n_[r], w_[r], l_[r], t_[r] = n_s[i], w_s[i], l_s[i], int(t_s[i])
        return Candidate(why, dict(zip(FEATURES, box)), int(C[i]), int(K[i]),
                         float(wilson_lower(K[i], C[i], cfg.confidence)), bool(inside_ok[i]), int(c[inside].sum()),
                         tuple(_paired(REGIONS[j], n_[j], w_[j], l_[j], cfg, z, tests[j],
                                       _slab_words(grids, i, j, t_[j]) if edge == "non-inferior" and j
                                       else "", edge if j else "")
                               for j in use))

    if not (ok & above).any():
        reach = inside_ok & above
        fails = np.sum([~t for t in tests_ok], axis=0)
        shown = []
        if reach.any():
            shown.append(np.unravel_index(int(np.argmax(np.where(reach, vol, -1.0))), vol.shape))
            # fewest failing tests, then the largest
            key = np.where(reach, -fails * (vol.max() * 2 + 1) + vol, -np.inf)
            near = np.unravel_index(int(np.argmax(key)), vol.shape)
            whys = ["the largest box reaching the target"]
            if near != shown[0]:
                shown.append(near)
                whys.append(f"the box reaching the target with the fewest failing paired tests ({int(fails[near])})")
        elif (above & (C >= cfg.min_evidence)).any():
            lcb = np.where(above & (C >= cfg.min_evidence), wilson_lower(K, C, cfg.confidence), -1.0)
            shown.append(np.unravel_index(int(np.argmax(lcb)), vol.shape))
            whys = ["the box with the best lower bound"]
        else:
            whys = []
        # the stage among the boxes above min_bounds (review14b 8): "bounds" when boxes pass, or
        # reach the target, only below it
        stage = ("evidence" if int(C.max() if C.size else 0) < cfg.min_evidence else
                 "bounds" if ok.any() or (inside_ok.any() and not reach.any()) else
                 "target" if not reach.any() else "chain")
        refusal = Refusal(stage, int(above.sum()), int(reach.sum()),
                          tuple((REGIONS[r], int((reach & ~t).sum())) for r, t in zip(use, tests_ok)),
                          int((ok & above).sum()), tuple(candidate(i, w) for i, w in zip(shown, whys)),
                          len(s), n_certify, edge=edge)
        raise NoContainBox(_why_not(name, stage, C, K, cfg, of), refusal)
    i = np.unravel_index(int(np.argmax(np.where(ok & above, vol, -1.0))), vol.shape)
    shares = [(W[2 + ax][i] / max(W[2 + ax][i] + L[2 + ax][i], 1), ax) for ax in range(3)]
    worst = min(shares)[1]
    box = [float(g[j]) for g, j in zip(grids, i)]
    inside = np.all(f < np.array(box)[None, :], axis=1)
    return dict(box=box, n=int(C[i]), k=int(K[i]), n_sh=int(n_r[2][i]), k_sh=int(n_r[3][i]),
                chain=int(c[inside].sum()), w_sh=int(W[1][i]), l_sh=int(L[1][i]), worst=FEATURES[worst],
                w_face=int(W[2 + worst][i]), l_face=int(L[2 + worst][i]), tests=candidate(i, "the chosen box").tests,
                grids=grids, index=i)


def certify_split(n: int, certify: float, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
    """(search indices, certification indices) of n paired probes: a permutation from ``rng``
    (None: default_rng(CERTIFY_STREAM), a fixed split), its first round(certify n) held out
    for the certification, each part in increasing order. The split depends on n and the
    generator only, never on the probes' values."""
    gen = np.random.default_rng(CERTIFY_STREAM) if rng is None else rng
    perm = gen.permutation(n)
    n_c = int(round(certify * n))
    return np.sort(perm[n_c:]), np.sort(perm[:n_c])


def fit_contain_box(features: np.ndarray, success: np.ndarray, chain_success: np.ndarray,
                    cfg: FitConfig = FitConfig(), min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    max_bounds: tuple[float, float, float] = (math.inf, math.inf, math.inf),
                    name: str = "contain", path_upper: np.ndarray | None = None,
                    certify: float = CERTIFY_SHARE, rng: np.random.Generator | None = None,
                    edge: str = DEFAULT_EDGE) -> ContainFit:
    """The fitted and certified box of a containing behaviour (module docstring) from
    ``features`` (n, 3) eta [J/kg], phi [m], kappa [m/s] of the true states it was handed, its
    ``success`` (n,), the chain's ``chain_success`` (n,) from the same states and
    ``path_upper`` (n, 3) the largest features along each path (None: the start's, a path
    that never leaves it); bounds above ``min_bounds`` and at most ``max_bounds`` (eta, phi,
    kappa). The probes are split (``certify_split``: the share ``certify`` held out, by
    ``rng``; None a fixed split): the box is searched on the rest and certified on the
    held-out part, which the search never sees. FitError, naming what fails, when no box
    passes the search; UncertifiedFit (a FitError holding the search's box) when the chosen
    box fails its certification."""
    f = np.asarray(features, dtype=float).reshape(-1, 3)
    s = np.asarray(success, dtype=bool)
    c = np.asarray(chain_success, dtype=bool)
    up = f if path_upper is None else np.maximum(np.asarray(path_upper, dtype=float).reshape(-1, 3), f)
    if not (len(s) == len(c) == len(f) == len(up)):
        raise FitError(f"{name}: {len(f)} feature rows, {len(s)} successes, {len(c)} chain successes and {len(up)} "
                       "paths; expected one of each per paired probe")
    if not 0.0 < certify < 1.0:
        raise FitError(f"{name}: the held-out share certify must lie in (0, 1), got {certify!r}")
    check_inputs(name, {k: f[:, j] for j, k in enumerate(FEATURES)}, s)
    check_inputs(name, {f"path {k}": up[:, j] for j, k in enumerate(FEATURES)}, s)
    a, b = certify_split(len(s), certify, rng)
    of = f"search part: {len(a)} of the {len(s)} paired probes, {len(b)} held out"
    _edge_test(edge)
    got = _search(f[a], s[a], c[a], up[a], cfg, min_bounds, max_bounds, name, of, len(b), edge)
    box = np.array(got["box"])
    # the certification: the chosen box on the held-out probes
    inside = np.all(f[b] < box[None, :], axis=1)
    path_in = np.all(up[b] < box[None, :], axis=1)
    won = s[b] & path_in
    n, k = int(inside.sum()), int((won & inside).sum())
    wins, losses = int((won & ~c[b] & inside).sum()), int((c[b] & ~won & inside).sum())
    z = NormalDist().inv_cdf(cfg.confidence)
    lcb = float(wilson_lower(k, n, cfg.confidence))
    target_ok = bool(n >= cfg.min_evidence and _passes(k, n, cfg.target, z))
    chain_ok = bool(_beats(np.array(wins), np.array(losses), cfg, z))
    held = (PairedTest("held-out target", n, k, n - k, lcb, target_ok,
                       "" if target_ok else (f"lower bound < target {cfg.target}" if n >= cfg.min_evidence else
                                             f"{n} probes inside, {cfg.min_evidence} needed")),
            _paired("held-out box", n, wins, losses, cfg, z))
    edges_ok = True
    if edge == "non-inferior":  # the edge tests again, on the held-out probes (the search's grids)
        grids, i = got["grids"], got["index"]
        shape = tuple(len(g) + 1 for g in grids)
        hs = np.column_stack([np.searchsorted(g, f[b][:, j], side="right") for j, g in enumerate(grids)])
        hp = np.column_stack([np.searchsorted(g, up[b][:, j], side="right") for j, g in enumerate(grids)])
        only = np.zeros(tuple(len(g) for g in grids), dtype=bool)
        only[i] = True
        edge_tests = tuple(
            _paired(f"held-out {REGIONS[r]}", n_s[i], w_s[i], l_s[i], cfg, z, _noninferior,
                    _slab_words(grids, i, r, int(t_s[i])), edge)
            for r, (n_s, w_s, l_s, t_s) in enumerate(_slabs(hs, hp, s[b], c[b], shape, cfg, only), start=2))
        held = held + edge_tests
        edges_ok = all(t.passed for t in edge_tests)
    fit = ContainFit(dict(zip(FEATURES, got["box"])), n, k, lcb, got["n_sh"], got["k_sh"],
                     float(wilson_lower(got["k_sh"], got["n_sh"], cfg.confidence)), int((c[b] & inside).sum()),
                     got["w_sh"], got["l_sh"], got["worst"], got["w_face"], got["l_face"],
                     got["n"], got["k"], float(wilson_lower(got["k"], got["n"], cfg.confidence)), got["chain"],
                     wins, losses, len(a), len(b), target_ok and chain_ok and edges_ok, edge, got["tests"], held)
    if not fit.certified:
        bounds = ", ".join(f"{key} < {v:.4g}" for key, v in fit.bounds.items())
        why = []
        if not target_ok:
            why.append(f"{k}/{n} inside, lower bound {lcb:.3f} < target {cfg.target}" if n >= cfg.min_evidence else
                       f"only {n} held-out probes inside, {cfg.min_evidence} needed")
        if not chain_ok:
            why.append(f"it does not beat the chain there ({wins} pairs only it won, {losses} only the chain; "
                       f"share lower bound < {HALF} or fewer than {cfg.min_shell} such pairs)")
        if not edges_ok:
            why.append("it is not shown non-inferior to the chain at an edge (" + "; ".join(
                f"{t.region}: {t.why}" for t in held[2:] if not t.passed) + ")")
        chosen = Candidate("the box the search chose", dict(fit.bounds), fit.search_n, fit.search_successes,
                           fit.search_lcb, True, fit.search_chain_successes, fit.search_tests)
        refusal = Refusal("certification", 0, 0, (), 0, (chosen,), len(a), len(b), held, edge=edge)
        raise UncertifiedFit(
            f"the {name} box the search chose ({bounds}; its own lower bound {fit.search_lcb:.3f} on "
            f"{fit.search_successes}/{fit.search_n} of the {len(a)} search probes) fails its certification on the "
            f"{len(b)} held-out probes: {'; '.join(why)}", fit, refusal)
    return fit


def _why_not(name: str, stage: str, C, K, cfg: FitConfig, of: str = "") -> str:
    """The FitError's words for the refusal's ``stage``: too little evidence, the target missed
    inside every box, the chain not beaten at the edges, or no valid box above the required
    bounds (``of``: which probes were searched, in brackets)."""
    of = f" ({of})" if of else ""
    n_max = int(C.max()) if C.size else 0
    if stage == "evidence":
        return (f"too little evidence for the {name} domain: {n_max} paired probes, at least {cfg.min_evidence} "
                f"needed{of}")
    if stage == "target":
        best = float(np.max(np.where(C >= cfg.min_evidence, wilson_lower(K, C, cfg.confidence), 0.0)))
        return (f"no {name} box reaches the target: best lower bound {best:.3f} < target {cfg.target} "
                f"(confidence {cfg.confidence}, >= {cfg.min_evidence} probes{'; ' + of[2:-1] if of else ''})")
    if stage == "chain":
        return (f"the {name} boxes that reach the target do not beat the chain over the box, or fail the edge test "
                f"in their outer shell or in one face of it (the paired tests named below){of}")
    return f"no valid {name} box lies above the bounds the chain requires{of}"
