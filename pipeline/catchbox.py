"""The catch box (K2, K3, K4) of pipeline.fit: the largest box {phi < K2, kappa < K3,
eta < K4} whose catch invocations pass the target over the box, its outer shell and each
of the shell's three faces, searched on geometric grids counted from one cumulative
histogram (a coarse grid, then finer grids around the best box).

Pure computation; the rules are in pipeline.fit's docstring.
"""


from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from .fitbase import DomainFit, FitConfig, FitError, check_inputs, why_not, wilson_lower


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
    top = _top_boxes(ev, grids, min_bounds, 1, 0)
    return top[0] if top else None


def _top_boxes(ev: dict[str, np.ndarray], grids: list[np.ndarray], min_bounds, count: int,
               apart: int) -> list[tuple[int, int, int]]:
    """Indices of up to ``count`` valid grid boxes above ``min_bounds``, largest volume first,
    each more than ``apart`` grid steps (in some feature) from every box taken before it:
    the starts of the fine search, in distinct corners of the valid region (its validity is
    not monotone, so the largest coarse box need not lie near the largest fine one)."""
    above = ((grids[0] > min_bounds[0])[:, None, None] & (grids[1] > min_bounds[1])[None, :, None]
             & (grids[2] > min_bounds[2])[None, None, :])
    ok = ev["ok"] & above
    if not ok.any():
        return []
    vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]
    cand = np.flatnonzero(ok.ravel())
    cand = cand[np.argsort(-vol.ravel()[cand], kind="stable")]
    taken: list[tuple[int, int, int]] = []
    for flat in cand:
        box = tuple(int(v) for v in np.unravel_index(int(flat), vol.shape))
        if all(max(abs(a - b) for a, b in zip(box, t)) > apart for t in taken):
            taken.append(box)
            if len(taken) == count:
                break
    return taken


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
                  cfg: FitConfig = FitConfig(), min_bounds: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  name: str = "catch",
                  max_bounds: tuple[float, float, float] = (math.inf, math.inf, math.inf)) -> DomainFit:
    """Largest-volume catch box (K2 [m], K3 [m/s], K4 [J/kg]) passing the target inside, in
    its shell and in each face of the shell. ``min_bounds``: the box must exceed these (K2,
    K3, K4), e.g. K4 above the energy of juggle's goal so that juggle keeps preparing catch.

    The search is coarse to fine: every box of a geometric grid over the data (``cfg.grid``
    bounds per feature), then, from each of the ``cfg.refine_starts`` largest valid coarse
    boxes that lie more than a shell factor apart, every box of a finer grid around the
    best box so far (``cfg.refine_steps`` steps per shell factor, bounds from 0.75 to 1.35
    times the best), repeated while it grows (at most ``cfg.refine_rounds`` times); the
    largest box found from any start is the fit. ``name``: the behaviour in the messages
    (a deployment's behaviour fitted by pipeline.domainfit); ``max_bounds``: no bound of the
    box exceeds these (K2, K3, K4; the box the behaviour was probed in)."""
    cols = {"phi_m": np.asarray(phi, float), "kappa_mps": np.asarray(kappa, float),
            "eta_jpkg": np.asarray(eta, float)}
    success = np.asarray(success, dtype=bool)
    check_inputs(name, cols, success)
    x = list(cols.values())
    grids, m = [], []
    for v, cap in zip(x, max_bounds):
        g, mm = _geometric_grid(v, cfg.grid, cfg.shell)
        grids.append(g[g <= cap])
        m.append(mm)
    ev = _grid_boxes(x, success, grids, m, cfg, local=False)
    starts = _top_boxes(ev, grids, min_bounds, cfg.refine_starts, max(m))
    if not starts:
        if not ev["ok"].any():
            if ev["shell_ok"].any():
                vol = grids[0][:, None, None] * grids[1][None, :, None] * grids[2][None, None, :]
                cand = np.unravel_index(int(np.argmax(np.where(ev["shell_ok"], vol, -1.0))), vol.shape)
                raise FitError(f"the {name} boxes that reach the target inside and in their shell as a whole fail in "
                               f"one face of it (the outer {1 - cfg.shell:.0%} slab of phi, kappa or eta: fewer than "
                               f"{cfg.min_shell} invocations there or a lower bound below {cfg.target}); the largest "
                               f"of them: {_box_counts(x, success, [g[i] for g, i in zip(grids, cand)], cfg)}. "
                               "Probe more states near the edge, or lower --target")
            raise FitError(why_not(name, ev["C"].ravel(), wilson_lower(ev["K"], ev["C"], cfg.confidence).ravel(),
                                    ev["n_sh"].ravel(), wilson_lower(ev["k_sh"], ev["n_sh"], cfg.confidence).ravel(),
                                    cfg))
        raise FitError(f"no valid {name} box exceeds the required bounds K2 > {min_bounds[0]:.4g} m, "
                       f"K3 > {min_bounds[1]:.4g} m/s, K4 > {min_bounds[2]:.4g} J/kg")
    his = [min(float(np.max(v)) * (1 + 1e-9) + 1e-12, cap) for v, cap in zip(x, max_bounds)]
    bounds, stats = max((_refine(x, success, [float(g[i]) for g, i in zip(grids, st)],
                                 {k: ev[k][st] for k in ("C", "K", "n_sh", "k_sh")}, his, cfg, min_bounds)
                         for st in starts), key=lambda r: float(np.prod(r[0])))
    n, k, n_sh, k_sh = (int(stats[c]) for c in ("C", "K", "n_sh", "k_sh"))
    return DomainFit({"k2_m": bounds[0], "k3_mps": bounds[1], "k4_jpkg": bounds[2]}, n, k,
                     float(wilson_lower(k, n, cfg.confidence)), n_sh, k_sh, float(wilson_lower(k_sh, n_sh, cfg.confidence)))


def _refine(x: list[np.ndarray], success: np.ndarray, bounds: list[float], stats: dict, his: list[float],
            cfg: FitConfig, min_bounds) -> tuple[list[float], dict]:
    """The fine search from one coarse box: every box of a finer grid around the best so far
    (``cfg.refine_steps`` steps per shell factor, bounds from 0.75 to 1.35 times it), while
    it grows (at most ``cfg.refine_rounds`` times). Returns (bounds, counts) of the best."""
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
    return bounds, stats
