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
3. **in its outer shell and in each face of the shell** (the outer 1 - ``shell`` slab of
   one bound) the edge test of ``edge`` (EDGE_RULES). "beats" (the default: sessions 10-13,
   and again after review14b): the containing behaviour beats the chain there as over the
   box. "not worse" (tried in session 14; NOT a certified rule): the chain does not beat it
   there (not: at least ``min_shell`` such pairs and the chain's share's lower bound >=
   1/2). A bound past the starts (holding paths only) is judged at the starts' extent: its
   slab is the outer slab of the starts.

(a pair's "containing behaviour won" also needs its path inside). So the box grows as far
as the bat is significantly better than what would run instead, and no further than the
data (past the largest value of a feature there is no evidence); the whole box meets the
target. A containing behaviour the chain does as well as, at every edge, gets no box
(FitError): it is not needed there.

Why "not worse" was tried, and why it is not the default (README, "The edge test"). "beats"
asks for significant superiority in each of four slabs, and a slab at the data's extent of a
long-tailed feature (kappa; the paths reach past the starts, so the box must hold them)
holds few probes: on the containing bat's probes (development seed 6608) every box holding
the paths had 0-1 discordant pairs in a face, under the 10 required, so it refused a bat
whose whole-box win was 80 to 6. "not worse" passes such a face, and with it any face too
sparse to show the chain better: review14b gave the chain every probe in the top 5 % of a
long-tailed kappa (bat 0 %, chain 100 % there), and "not worse" took 96-150 of those 150
probes into a certified box (its faces holding just under ``min_shell`` pairs, which the
search then aims for), where "beats" took 0-27. A face without power passes by absence of
evidence, so "beats" is the default and "not worse" only a comparison
(tests/test_containfit.py). A sound edge test for sparse faces (faces by a share of the
box's probes, a non-inferiority margin fixed in advance, the edges checked on the held-out
half too) is not built.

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
#: chain does not beat it there
EDGE_RULES = ("beats", "not worse")


#: the share of the paired probes held out for the certification (fit_contain_box)
CERTIFY_SHARE = 0.5
#: the stream of the fixed split when no generator is given (certify_split); no other code
#: draws from default_rng(2**32 - 2)
CERTIFY_STREAM = 2**32 - 2


#: the regions of a box where the containing behaviour is paired against the chain, in the
#: order of ``Candidate.tests``: the whole box, its outer shell, each face of the shell
REGIONS = ("box", "shell") + tuple(f"face {k}" for k in FEATURES)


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

    def describe(self) -> str:
        verdict = "passes" if self.passed else f"FAILS ({self.why})"
        if self.region.endswith("target"):  # wins / losses: the successes / failures inside
            return (f"{self.region}: {self.n} probes, successes / failures {self.wins}/{self.losses}, "
                    f"lower bound {self.lcb:.3f}, {verdict}")
        return (f"{self.region}: {self.n} probes, only the bat / only the chain won {self.wins}/{self.losses}, "
                f"share lower bound {self.lcb:.3f}, {verdict}")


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

    def describe(self) -> str:
        """The figures in words, one clause per candidate and per test."""
        head = f"[{self.stage}] search part {self.search_probes} probes, {self.certify_probes} held out"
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
    edge: str = "beats"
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


def _beats(w: np.ndarray, lo: np.ndarray, cfg: FitConfig, z: float) -> np.ndarray:
    """The containing behaviour beats the chain on a region whose pairs it alone won w times
    and lost lo times: at least ``min_shell`` such pairs, its share's lower bound >= 1/2."""
    return (w + lo >= cfg.min_shell) & _passes(w, w + lo, HALF, z)


def _not_beaten(w: np.ndarray, lo: np.ndarray, cfg: FitConfig, z: float) -> np.ndarray:
    """The chain does not beat the containing behaviour on a region: not (at least
    ``min_shell`` pairs only one arm won and the chain's share's lower bound >= 1/2)."""
    return ~((w + lo >= cfg.min_shell) & _passes(lo, w + lo, HALF, z))


def _edge_test(edge: str):
    """The paired test at the edges (shell and faces) of rule ``edge`` (EDGE_RULES)."""
    if edge not in EDGE_RULES:
        raise FitError(f"containfit: no edge rule {edge!r}; expected one of {EDGE_RULES}")
    return _beats if edge == "beats" else _not_beaten


def _beats_why(w: int, lo: int, cfg: FitConfig, z: float, test=None) -> str:
    """Why the region's test (``_beats``, or ``_not_beaten``) fails ("" when it passes)."""
    if test is _not_beaten:
        if bool(_not_beaten(np.array(w), np.array(lo), cfg, z)):
            return ""
        return f"the chain's share lower bound >= {HALF}"
    if w + lo < cfg.min_shell:
        return f"{w + lo} pairs only one arm won, {cfg.min_shell} needed"
    if not bool(_passes(np.array(w), np.array(w + lo), HALF, z)):
        return f"share lower bound < {HALF}"
    return ""


def _paired(region: str, n: int, w: int, lo: int, cfg: FitConfig, z: float, test=None) -> PairedTest:
    w, lo = int(round(float(w))), int(round(float(lo)))
    why = _beats_why(w, lo, cfg, z, test)
    return PairedTest(region, int(n), int(w), int(lo), float(wilson_lower(w, w + lo, cfg.confidence)), not why, why)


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
    # rule's edge test (EDGE_RULES)
    tests = [_beats] + [_edge_test(edge)] * 4
    tests_ok = [t(w, lo, cfg, z) for t, w, lo in zip(tests, W, L)]
    ok = inside_ok & np.logical_and.reduce(tests_ok)
    above = ((grids[0] > min_bounds[0])[:, None, None] & (grids[1] > min_bounds[1])[None, :, None]
             & (grids[2] > min_bounds[2])[None, None, :])
    vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]

    def candidate(i, why: str) -> Candidate:
        box = [float(g[j]) for g, j in zip(grids, i)]
        inside = np.all(f < np.array(box)[None, :], axis=1)
        return Candidate(why, dict(zip(FEATURES, box)), int(C[i]), int(K[i]),
                         float(wilson_lower(K[i], C[i], cfg.confidence)), bool(inside_ok[i]), int(c[inside].sum()),
                         tuple(_paired(r, N[j][i], W[j][i], L[j][i], cfg, z, tests[j])
                               for j, r in enumerate(REGIONS)))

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
        stage = ("evidence" if int(C.max() if C.size else 0) < cfg.min_evidence else "target" if not inside_ok.any()
                 else "chain" if not ok.any() else "bounds")
        refusal = Refusal(stage, int(above.sum()), int(reach.sum()),
                          tuple((r, int((reach & ~t).sum())) for r, t in zip(REGIONS, tests_ok)),
                          int((ok & above).sum()), tuple(candidate(i, w) for i, w in zip(shown, whys)),
                          len(s), n_certify)
        raise NoContainBox(_why_not(name, inside_ok, ok, above, C, K, cfg, of), refusal)
    i = np.unravel_index(int(np.argmax(np.where(ok & above, vol, -1.0))), vol.shape)
    shares = [(W[2 + ax][i] / max(W[2 + ax][i] + L[2 + ax][i], 1), ax) for ax in range(3)]
    worst = min(shares)[1]
    box = [float(g[j]) for g, j in zip(grids, i)]
    inside = np.all(f < np.array(box)[None, :], axis=1)
    return dict(box=box, n=int(C[i]), k=int(K[i]), n_sh=int(n_r[2][i]), k_sh=int(n_r[3][i]),
                chain=int(c[inside].sum()), w_sh=int(W[1][i]), l_sh=int(L[1][i]), worst=FEATURES[worst],
                w_face=int(W[2 + worst][i]), l_face=int(L[2 + worst][i]), tests=candidate(i, "the chosen box").tests)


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
                    edge: str = "beats") -> ContainFit:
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
    fit = ContainFit(dict(zip(FEATURES, got["box"])), n, k, lcb, got["n_sh"], got["k_sh"],
                     float(wilson_lower(got["k_sh"], got["n_sh"], cfg.confidence)), int((c[b] & inside).sum()),
                     got["w_sh"], got["l_sh"], got["worst"], got["w_face"], got["l_face"],
                     got["n"], got["k"], float(wilson_lower(got["k"], got["n"], cfg.confidence)), got["chain"],
                     wins, losses, len(a), len(b), target_ok and chain_ok, edge, got["tests"], held)
    if not fit.certified:
        bounds = ", ".join(f"{key} < {v:.4g}" for key, v in fit.bounds.items())
        why = []
        if not target_ok:
            why.append(f"{k}/{n} inside, lower bound {lcb:.3f} < target {cfg.target}" if n >= cfg.min_evidence else
                       f"only {n} held-out probes inside, {cfg.min_evidence} needed")
        if not chain_ok:
            why.append(f"it does not beat the chain there ({wins} pairs only it won, {losses} only the chain; "
                       f"share lower bound < {HALF} or fewer than {cfg.min_shell} such pairs)")
        chosen = Candidate("the box the search chose", dict(fit.bounds), fit.search_n, fit.search_successes,
                           fit.search_lcb, True, fit.search_chain_successes, fit.search_tests)
        refusal = Refusal("certification", 0, 0, (), 0, (chosen,), len(a), len(b), held)
        raise UncertifiedFit(
            f"the {name} box the search chose ({bounds}; its own lower bound {fit.search_lcb:.3f} on "
            f"{fit.search_successes}/{fit.search_n} of the {len(a)} search probes) fails its certification on the "
            f"{len(b)} held-out probes: {'; '.join(why)}", fit, refusal)
    return fit


def _why_not(name: str, inside_ok, ok, above, C, K, cfg: FitConfig, of: str = "") -> str:
    """The FitError's words: too little evidence, the target missed inside every box, the
    chain not beaten at the edges, or no valid box above the required bounds (``of``: which
    probes were searched, in brackets)."""
    of = f" ({of})" if of else ""
    n_max = int(C.max()) if C.size else 0
    if n_max < cfg.min_evidence:
        return (f"too little evidence for the {name} domain: {n_max} paired probes, at least {cfg.min_evidence} "
                f"needed{of}")
    if not inside_ok.any():
        best = float(np.max(np.where(C >= cfg.min_evidence, wilson_lower(K, C, cfg.confidence), 0.0)))
        return (f"no {name} box reaches the target: best lower bound {best:.3f} < target {cfg.target} "
                f"(confidence {cfg.confidence}, >= {cfg.min_evidence} probes{'; ' + of[2:-1] if of else ''})")
    if not ok.any():
        return (f"the {name} boxes that reach the target do not beat the chain over the box, or fail the edge test "
                f"in their outer shell or in one face of it (the paired tests named below){of}")
    return f"no valid {name} box lies above the bounds the chain requires{of}"
