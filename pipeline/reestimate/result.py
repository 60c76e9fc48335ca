"""The output of ``reestimate_episode`` (``pipeline.reestimate``): the states table (one
row per frame time), the impacts_reestimated table and the frozen epochs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from .. import support as sup
from ..columns import STATE_COLUMNS, VARIANCE_COLUMNS
from .blade import frame_at
from .flights import ballistic, state_cov
from .sides import blend_sides
from .params import (EPOCH_CONTACT, EPOCH_FLIGHT, EPOCH_NONE, KIND_IMPACT, KIND_NAMES, SOURCE_MIC_CONFIRMED,
                     SOURCE_MIC_REJECTED, SOURCE_TRACK_FOUND)
from .restitution import Restitution
from .track import Track


STATES_COLUMNS = ("t_ns", *STATE_COLUMNS, *VARIANCE_COLUMNS,
                  "epoch", "epoch_kind", "support", "support_gap_s", "residual_m", "outlier", "found_left",
                  "found_right", "n_cameras")
IMPACTS_COLUMNS = ("t_ns", "sigma_s", "source", "kind", "rejected", "mic_t_ns", "epoch_before", "epoch_after",
                   "x_m", "y_m", "z_m", "vx_before_mps", "vy_before_mps", "vz_before_mps",
                   "vx_after_mps", "vy_after_mps", "vz_after_mps", "vn_before_mps", "vn_after_mps",
                   "restitution", "restitution_sigma", "restitution_sample", "restitution_sample_sigma",
                   "restitution_sample_weight", "restitution_prior", "restitution_prior_sigma")


@dataclasses.dataclass(frozen=True, eq=False)
class Epoch:
    """One epoch of the track.

    kind: EPOCH_FLIGHT or EPOCH_CONTACT. t_start_s, t_end_s: its span [s since the first
    frame] (the boundaries are impact / take-off times). members (m,) int64: indices of
    the frames whose measurements it uses; weights (m,) their final robust weights.
    Flight: theta (6,) = position [m] and velocity [m/s] at t_ref_s, cov (6, 6).
    Contact: theta and cov are empty."""

    kind: int
    t_start_s: float
    t_end_s: float
    members: np.ndarray
    weights: np.ndarray
    t_ref_s: float = math.nan
    theta: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    cov: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeEstimate:
    """Result of ``reestimate_episode``.

    states: DataFrame with STATES_COLUMNS, one row per frame time; impacts: DataFrame
    with IMPACTS_COLUMNS; epochs: the fitted epochs (times in s since t0_ns); t0_ns: the
    time origin (the first frame time); restitution: the ``Restitution`` the impact law
    used (its samples: ``RunRestitution.add``)."""

    states: pd.DataFrame
    impacts: pd.DataFrame
    epochs: tuple[Epoch, ...]
    t0_ns: int
    restitution: Restitution | None = None


def _state_at(tr: Track, e, tq):
    """State (6,) of the epoch e at time tq [s]."""
    if e.kind == EPOCH_FLIGHT:
        pp, vv = ballistic(e.fit.theta, e.fit.t_ref, tq, tr.g)
        return np.concatenate([pp, vv])
    out, _v = e.smoother.states(np.array([tq]))
    return out[0]


def episode_tables(tr: Track, epochs, bnds, spans, used, t_ns, t0, rest: Restitution) -> EpisodeEstimate:
    n = len(t_ns)
    t = tr.t
    st = np.full((n, 6), np.nan)
    var = np.full((n, 6), np.nan)
    ep_id = np.full(n, -1, dtype=np.int64)
    kind = np.full(n, EPOCH_NONE, dtype=np.int64)
    outlier = np.zeros(n, dtype=bool)
    frozen = []
    for i, e in enumerate(epochs):
        a, b = spans[i]
        last = i == len(epochs) - 1
        sel = np.flatnonzero((t >= a) & ((t < b) | (last & (t <= b))))
        if e.kind == EPOCH_FLIGHT:
            t_ref, theta, cov = e.fit
            for k in sel:
                pp, vv = ballistic(theta, t_ref, t[k], tr.g)
                st[k, :3], st[k, 3:] = pp, vv
                var[k] = state_cov(cov, t_ref, t[k])
            mem = np.asarray(e.members, dtype=np.int64)
            wts = np.asarray(e.weights, dtype=np.float64)
            frozen.append(Epoch(EPOCH_FLIGHT, float(a), float(b), mem, wts, float(t_ref), theta.copy(), cov.copy()))
        else:
            sm = e.smoother
            if len(sel):
                st[sel], var[sel] = sm.states(t[sel])
            mem, wts = sm.mem, sm.rob
            frozen.append(Epoch(EPOCH_CONTACT, float(a), float(b), mem, wts))
        ep_id[sel] = i
        kind[sel] = e.kind
        w_of = dict(zip(mem.tolist(), wts.tolist()))
        for k in sel:
            if tr.m.ok[k] and w_of.get(int(k), 0.0) < 0.5:
                outlier[k] = True
    blend_sides(tr, epochs, bnds, t, ep_id, st, var)
    used_t = [t[f.members[f.weights >= sup.USED_WEIGHT]] for f in frozen]
    support, gap = sup.classify(t, ep_id, used_t, tr.p.support_measured_s, tr.p.support_bridge_s, outlier,
                                tr.m.ok)
    resid = np.linalg.norm(tr.X - st[:, :3], axis=1)
    resid[~tr.m.ok] = np.nan
    found = tr.m.found
    names = np.array(["flight", "contact", "none"])
    states = pd.DataFrame({
        "t_ns": t_ns, **{c: st[:, i] for i, c in enumerate(STATE_COLUMNS)},
        **{c: var[:, i] for i, c in enumerate(VARIANCE_COLUMNS)},
        "epoch": ep_id, "epoch_kind": names[np.where(kind == EPOCH_NONE, 2, kind)],
        "support": support, "support_gap_s": gap, "residual_m": resid, "outlier": outlier,
        "found_left": found[:, 0], "found_right": found[:, 1],
        "n_cameras": found.sum(axis=1).astype(np.int64),
    })
    impacts = _impacts_table(tr, epochs, bnds, used, t0, rest)
    return EpisodeEstimate(states, impacts, tuple(frozen), t0, rest)


def _impacts_table(tr: Track, epochs, bnds, used, t0, rest: Restitution) -> pd.DataFrame:
    rows = []
    mic = tr.t_mic
    for ev in bnds:
        th, sg, kind, im, ia, ib = ev.t_s, ev.sigma_s, ev.kind, ev.mic, ev.before, ev.after
        sa = _state_at(tr, epochs[ia], th)
        sb = _state_at(tr, epochs[ib], th)
        _a, _l, n, om = frame_at(tr.tj, tr.q, tr.qd, th)
        pos = sa[:3] if np.all(np.isfinite(sa[:3])) else sb[:3]
        u = np.cross(om, pos - tr.r * n)
        rows.append({
            "t_ns": t0 + int(round(th * 1e9)), "sigma_s": sg,
            "source": SOURCE_MIC_CONFIRMED if im >= 0 else SOURCE_TRACK_FOUND,
            "kind": KIND_NAMES[kind], "rejected": False,
            "mic_t_ns": t0 + int(round(mic[im] * 1e9)) if im >= 0 else -1,
            "epoch_before": ia, "epoch_after": ib,
            "x_m": pos[0], "y_m": pos[1], "z_m": pos[2],
            "vx_before_mps": sa[3], "vy_before_mps": sa[4], "vz_before_mps": sa[5],
            "vx_after_mps": sb[3], "vy_after_mps": sb[4], "vz_after_mps": sb[5],
            "vn_before_mps": float((sa[3:] - u) @ n), "vn_after_mps": float((sb[3:] - u) @ n),
            "restitution": rest.value, "restitution_sigma": rest.sigma,
            **dict(zip(("restitution_sample", "restitution_sample_sigma", "restitution_sample_weight"),
                       rest.sample_of(im) if kind == KIND_IMPACT else (math.nan,) * 3)),
            "restitution_prior": rest.prior, "restitution_prior_sigma": rest.prior_sigma,
        })
    for im in np.flatnonzero(~used):
        tm = t0 + int(round(float(mic[im]) * 1e9))
        rows.append({"t_ns": tm, "sigma_s": math.nan, "source": SOURCE_MIC_REJECTED, "kind": "none",
                     "rejected": True, "mic_t_ns": tm, "epoch_before": -1, "epoch_after": -1,
                     **{c: math.nan for c in IMPACTS_COLUMNS[8:]}})
    df = pd.DataFrame(rows, columns=list(IMPACTS_COLUMNS))
    if len(df):
        df = df.sort_values(["t_ns", "source"], kind="stable").reset_index(drop=True)
    return df.astype({"t_ns": np.int64, "mic_t_ns": np.int64, "epoch_before": np.int64, "epoch_after": np.int64,
                      "rejected": bool, "sigma_s": np.float64})

