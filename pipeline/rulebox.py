"""The modes a switching rule gives over boxes of features, the support of relabelling
(``pipeline.relabel``): exact on box domains (the rule is constant between thresholds,
so the corners of a box and each threshold crossing inside it are enough). Modes are
bits of an int64 mask (bit m for mode m); priority tables come from
``pipeline.composition.switching_rule`` per thresholds, cached."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .composition import switching_rule
from .features import choose_mode, choose_modes
from .params import Deployment, Physics, Thresholds


@njit(cache=True)
def support_mask(lo, hi, bounds, modes):
    """Bit mask (bit m for mode m) of the modes choose_mode gives inside the boxes
    [lo, hi] (n, 3) of features; 0 where a box has NaN."""
    n = lo.shape[0]
    out = np.zeros(n, dtype=np.int64)
    cand = np.empty((3, 2 + 2 * bounds.shape[0]))
    cnt = np.zeros(3, dtype=np.int64)
    for i in range(n):
        bad = False
        for a in range(3):
            if not (math.isfinite(lo[i, a]) and math.isfinite(hi[i, a])):
                bad = True
        if bad:
            continue
        for a in range(3):
            c = 0
            cand[a, c] = lo[i, a]
            c += 1
            cand[a, c] = hi[i, a]
            c += 1
            for b in range(bounds.shape[0]):
                k = bounds[b, a]
                if math.isfinite(k) and lo[i, a] <= k <= hi[i, a]:
                    cand[a, c] = k
                    c += 1
                    below = np.nextafter(k, -np.inf)
                    if below >= lo[i, a]:
                        cand[a, c] = below
                        c += 1
            cnt[a] = c
        mask = 0
        for x in range(cnt[0]):
            for y in range(cnt[1]):
                for z in range(cnt[2]):
                    m = choose_mode(cand[0, x], cand[1, y], cand[2, z], bounds, modes)
                    mask |= 1 << m
        out[i] = mask
    return out


class RuleTables:
    """Priority tables per thresholds (cached), or one fixed table."""

    def __init__(self, dep: Deployment, phys: Physics, rule=None):
        self.dep, self.phys = dep, phys
        self.rule = rule
        self.cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def get(self, k: tuple[float, float, float, float]):
        if self.rule is not None:
            return self.rule
        if k not in self.cache:
            th = Thresholds(*[float(x) for x in k])
            rule = switching_rule(th, self.dep, self.phys)
            self.cache[k] = (rule.bounds, rule.modes)
        return self.cache[k]


def key_groups(keys: np.ndarray) -> list[tuple[tuple[float, ...], np.ndarray]]:
    """The distinct thresholds rows of ``keys`` (n, 4) and the samples of each."""
    if len(keys) == 0:
        return []
    if np.all(keys == keys[0]):  # the usual case: one thresholds file for the whole episode
        return [(tuple(float(x) for x in keys[0]), np.arange(len(keys)))]
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return [(tuple(float(x) for x in u), np.flatnonzero(inv == i)) for i, u in enumerate(uniq)]


def support_masks(F_lo, F_hi, keys: np.ndarray, tables: RuleTables):
    out = np.zeros(len(F_lo), dtype=np.int64)
    for k, sel in key_groups(keys):
        b, m = tables.get(k)
        out[sel] = support_mask(np.ascontiguousarray(F_lo[sel]), np.ascontiguousarray(F_hi[sel]), b, m)
    return out


def rule_modes(F, keys: np.ndarray, tables: RuleTables):
    out = np.full(len(F), -1, dtype=np.int64)
    ok = np.all(np.isfinite(F), axis=1)
    for k, sel in key_groups(keys):
        sel = sel[ok[sel]]
        if len(sel):
            b, m = tables.get(k)
            out[sel] = choose_modes(np.ascontiguousarray(F[sel]), b, m)
    return out


def window_bits(mask: np.ndarray, lo_i: np.ndarray, hi_i: np.ndarray) -> np.ndarray:
    """The OR of ``mask`` over the samples lo_i[i] .. hi_i[i] - 1 of each sample i (one
    cumulative count per bit)."""
    out = np.zeros(len(mask), dtype=np.int64)
    top = int(mask.max()).bit_length() if len(mask) else 0
    for b in range(top):
        c = np.concatenate([[0], np.cumsum((mask >> b) & 1)])
        out |= ((c[hi_i] - c[lo_i]) > 0).astype(np.int64) << b
    return out


def popcount(mask: np.ndarray) -> np.ndarray:
    top = int(mask.max()).bit_length() if len(mask) else 0
    return sum(((mask >> b) & 1) for b in range(top)) if top else np.zeros(len(mask), dtype=np.int64)


__all__ = ["RuleTables", "key_groups", "popcount", "rule_modes", "support_mask", "support_masks", "window_bits"]
