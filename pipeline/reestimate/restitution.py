"""The rig's restitution estimated from an episode's own impacts (``pipeline.reestimate``):
the joint fits' impact law (``chains``) uses this estimate, not the configured value alone.

A rig's restitution is never known exactly (ball wear, temperature, the blade's surface),
and a law told a wrong one makes the velocities after impacts worse than no law at all
(review15d: told 0.6 or 0.8 against a true 0.7). Each heard impact between two flights
whose own frames resolve them (both at least ``min_flight_frames`` frames, neither a hop)
measures it: with the blade point's velocity u under the ball, the flights' velocities
v- and v+ at the impact's time (from the joint fits without any impact law, which
``episode`` runs on copies of the epochs first, so that the law cannot feed its own
value back) and the blade normal n, e = -n.(v+ - u) / n.(v- - u)
(SCIENCE.md "Ball flight and impacts"), with the variance the two fits' velocity
covariances and ``law_floor_mps`` (the blade's velocity from interpolated joints) give it.
The episode's estimate combines them with the configured ``restitution`` as a prior of
standard deviation ``restitution_sigma``: a Tukey-weighted mean (``tukey_c``, started
from the weighted median) on the samples' deviations over their sigma and a scatter
``RESTITUTION_SCATTER`` (the rig's restitution varies from impact to impact), so that
double hits merged into one impact and mistimed events lose their weight, from three
samples on (with one or two the median is one of them and the prior is not in the start,
so a wrong sample keeps its weight: review16d 4, README); its sigma
from the information of the kept samples and the prior, widened by their scatter when
it exceeds what their sigmas explain. Samples slower than ``RESTITUTION_MIN_SPEED_MPS``
along the normal, or not approaching and leaving the blade, are not used (the rest
regime and wrong events)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .params import EPOCH_FLIGHT, KIND_IMPACT
from .segmentation import relative_normal_speed
from .track import Track

RESTITUTION_SCATTER = 0.03        # impact-to-impact variation of a rig's restitution (speed, impact point)
RESTITUTION_MIN_SPEED_MPS = 0.5   # the slowest normal approach a sample is taken from [m/s]


@dataclasses.dataclass(frozen=True)
class Restitution:
    """The episode's restitution as the impact law uses it: value and sigma; the
    configured prior (prior, prior_sigma); samples (k, 4): per measured impact its
    microphone index, the measured restitution, its sigma and its robust weight (0: an
    outlier); n_used the samples with weight >= 0.5."""

    value: float
    sigma: float
    prior: float
    prior_sigma: float
    samples: np.ndarray
    n_used: int

    def sample_of(self, mic: int) -> tuple[float, float, float]:
        """(restitution, sigma, weight) measured at the impact heard as microphone event
        ``mic``; NaNs when it gave no sample."""
        if mic >= 0 and len(self.samples):
            k = np.flatnonzero(self.samples[:, 0] == mic)
            if len(k):
                s = self.samples[k[0]]
                return float(s[1]), float(s[2]), float(s[3])
        return math.nan, math.nan, math.nan


def impact_samples(tr: Track, epochs, bnds) -> np.ndarray:
    """The restitution measured at each heard impact between two resolved flights of
    ``epochs`` (fitted without the law; module docstring): (k, 3) rows of microphone index,
    restitution, sigma."""
    p = tr.p
    out = []
    for b in bnds:
        if b.kind != KIND_IMPACT or b.mic < 0 or b.before < 0 or b.after < 0 or b.before == b.after:
            continue
        ea, eb = epochs[b.before], epochs[b.after]
        if not all(e.kind == EPOCH_FLIGHT and not e.hop and e.fit is not None and e.ok
                   and len(e.members) >= p.min_flight_frames for e in (ea, eb)):
            continue
        t = float(b.t_s)
        vn_a, n = relative_normal_speed(tr, ea.fit, t)
        vn_b, _n = relative_normal_speed(tr, eb.fit, t)
        if vn_a > -RESTITUTION_MIN_SPEED_MPS or vn_b <= 0.0:
            continue
        e = -vn_b / vn_a
        var_a = float(n @ np.asarray(ea.fit.cov)[3:, 3:] @ n)
        var_b = float(n @ np.asarray(eb.fit.cov)[3:, 3:] @ n)
        var = (var_b + e * e * var_a + (1.0 + e * e) * p.law_floor_mps ** 2) / (vn_a * vn_a)
        out.append((float(b.mic), e, math.sqrt(max(var, 0.0))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def combine(samples: np.ndarray, prior: float, prior_sigma: float, c: float) -> Restitution:
    """The robust estimate (module docstring) from ``impact_samples``' rows."""
    if not len(samples):
        return Restitution(prior, prior_sigma, prior, prior_sigma, np.zeros((0, 4)), 0)
    e = samples[:, 1]
    s = np.sqrt(samples[:, 2] ** 2 + RESTITUTION_SCATTER ** 2)
    iw = 1.0 / (s * s)
    order = np.argsort(e, kind="stable")
    cum = np.cumsum(iw[order])
    mu = float(e[order][np.searchsorted(cum, 0.5 * cum[-1])])  # weighted median
    ip = 1.0 / (prior_sigma * prior_sigma)
    w = np.ones(len(e))
    for _ in range(50):
        u = (e - mu) / (c * s)
        w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        mu_new = float((ip * prior + np.sum(w * iw * e)) / (ip + np.sum(w * iw)))
        done = abs(mu_new - mu) < 1e-7
        mu = mu_new
        if done:
            break
    u = (e - mu) / (c * s)
    w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
    info = ip + float(np.sum(w * iw))
    sigma = 1.0 / math.sqrt(info)
    kept = w >= 0.5
    if kept.sum() >= 2:
        chi2 = float(np.sum(((e[kept] - mu) / s[kept]) ** 2)) / (int(kept.sum()) - 1)
        sigma *= math.sqrt(max(chi2, 1.0))
    sigma = min(sigma, prior_sigma)
    return Restitution(mu, sigma, prior, prior_sigma, np.column_stack([samples, w]), int(kept.sum()))


def estimate_restitution(tr: Track, epochs, bnds) -> Restitution:
    """The episode's restitution for the impact law (module docstring)."""
    p = tr.p
    return combine(impact_samples(tr, epochs, bnds), p.restitution, p.restitution_sigma, p.tukey_c)


__all__ = ["RESTITUTION_MIN_SPEED_MPS", "RESTITUTION_SCATTER", "Restitution", "combine", "estimate_restitution",
           "impact_samples"]
