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
covariances and ``law_floor_mps`` (the blade's velocity from interpolated joints; one
blade point under the ball on both sides, so its error enters as (1 + e)^2) give it.
The episode's estimate combines them with a prior: the configured ``restitution`` of
standard deviation ``restitution_sigma`` in a run's first episode, else the run's estimate
pooled over its earlier episodes (``RunRestitution``: the episodes of a run share the ball
and the blade). It is a Tukey-weighted mean (``tukey_c``) on the samples' deviations over
their sigma and a scatter ``RESTITUTION_SCATTER`` (the rig's restitution varies from
impact to impact), iterated from the samples' weighted median and from the prior, the
start of the lower objective kept, so that double hits merged into one impact and
mistimed events lose their weight, with one or two samples too (review16d 4); its sigma
from the information of the kept samples and the prior, widened by their scatter when
it exceeds what their sigmas explain. The impact time's own error is not in a sample's
sigma (small beside the scatter). Samples slower than ``RESTITUTION_MIN_SPEED_MPS``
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
        # the blade point's velocity u is the same on both sides: its error moves vn_b + e vn_a by (1 + e) times
        # it (one blade point, not two independent ones: review16d 5)
        var = (var_b + e * e * var_a + (1.0 + e) ** 2 * p.law_floor_mps ** 2) / (vn_a * vn_a)
        out.append((float(b.mic), e, math.sqrt(max(var, 0.0))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _tukey_cost(u: np.ndarray) -> float:
    """Tukey's biweight loss of the scaled residuals u = r / c, in units of c^2 (its
    derivative gives the weights (1 - u^2)^2 of ``combine``'s iteration); 1/6 beyond |u| 1."""
    a = np.minimum(u * u, 1.0)
    return float(np.sum((1.0 - (1.0 - a) ** 3) / 6.0))


def _irls(e, s, iw, prior: float, ip: float, c: float, mu: float) -> tuple[float, float]:
    """The Tukey-weighted mean with the prior, iterated from ``mu``; returns (mean, its
    objective: the prior's (mu - prior)^2 ip / 2 plus the samples' biweight loss)."""
    for _ in range(50):
        u = (e - mu) / (c * s)
        w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        mu_new = float((ip * prior + np.sum(w * iw * e)) / (ip + np.sum(w * iw)))
        done = abs(mu_new - mu) < 1e-7
        mu = mu_new
        if done:
            break
    return mu, 0.5 * ip * (mu - prior) ** 2 + c * c * _tukey_cost((e - mu) / (c * s))


def combine(samples: np.ndarray, prior: float, prior_sigma: float, c: float) -> Restitution:
    """The robust estimate (module docstring) from ``impact_samples``' rows: the
    Tukey-weighted mean with the prior, iterated from the samples' weighted median and from
    the prior; of the two, the one of the lower objective (``_irls``), so that with one or
    two samples a wrong one does not win over the prior and a right one beside it (review16d
    4: the median alone is one of them)."""
    if not len(samples):
        return Restitution(prior, prior_sigma, prior, prior_sigma, np.zeros((0, 4)), 0)
    e = samples[:, 1]
    s = np.sqrt(samples[:, 2] ** 2 + RESTITUTION_SCATTER ** 2)
    iw = 1.0 / (s * s)
    order = np.argsort(e, kind="stable")
    cum = np.cumsum(iw[order])
    med = float(e[order][np.searchsorted(cum, 0.5 * cum[-1])])  # weighted median
    ip = 1.0 / (prior_sigma * prior_sigma)
    mu, cost = _irls(e, s, iw, prior, ip, c, med)
    mu_p, cost_p = _irls(e, s, iw, prior, ip, c, prior)
    if cost_p < cost - 1e-12:
        mu = mu_p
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


def estimate_restitution(tr: Track, epochs, bnds, prior: tuple[float, float] | None = None) -> Restitution:
    """The episode's restitution for the impact law (module docstring); ``prior`` (value,
    sigma): the run's pooled estimate of its earlier episodes (``RunRestitution``), default
    the configured ``restitution`` and ``restitution_sigma``."""
    p = tr.p
    pv, ps = prior if prior is not None else (p.restitution, p.restitution_sigma)
    return combine(impact_samples(tr, epochs, bnds), pv, ps, p.tukey_c)


POOL_MIN = 1e-3  # the least pooled value handed on (physics.restitution's range is open at 0)


class RunRestitution:
    """The restitution pooled over the episodes of one run (they share the ball and the
    blade): the samples of every episode added so far, combined (``combine``) with the
    configured prior; ``prior()`` is the next episode's prior (value, sigma), so that an
    episode without a measurable impact, and the segmentation's uses of the restitution
    (``hops``, ``kicks``, ``leadflight``), take the run's estimate, not the configured
    value. The episodes are taken in the order they are added (one pass over the run)."""

    def __init__(self, restitution: float, restitution_sigma: float, tukey_c: float):
        self.configured = (float(restitution), float(restitution_sigma))
        self.c = float(tukey_c)
        self._samples: list[np.ndarray] = []
        self._pooled: Restitution | None = None

    @classmethod
    def from_params(cls, p) -> "RunRestitution":
        return cls(p.restitution, p.restitution_sigma, p.tukey_c)

    def add(self, rest: Restitution | None) -> None:
        """Add an episode's samples (its ``Restitution``; None: an episode that could not
        be re-estimated)."""
        if rest is not None and len(rest.samples):
            self._samples.append(np.asarray(rest.samples[:, :3], dtype=np.float64))
            self._pooled = None

    def pooled(self) -> Restitution:
        """The run's estimate from every sample added so far."""
        if self._pooled is None:
            smp = np.concatenate(self._samples) if self._samples else np.zeros((0, 3))
            self._pooled = combine(smp, *self.configured, self.c)
        return self._pooled

    def prior(self) -> tuple[float, float]:
        """The next episode's prior (value, sigma): the pooled estimate, its value kept inside
        (0, 1], the range ``physics.restitution`` is validated to (a pool above 1 would make
        every later episode's law refuse; review17c)."""
        r = self.pooled()
        return min(max(r.value, POOL_MIN), 1.0), r.sigma


__all__ = ["POOL_MIN", "RESTITUTION_MIN_SPEED_MPS", "RESTITUTION_SCATTER", "Restitution", "RunRestitution", "combine",
           "estimate_restitution", "impact_samples"]
