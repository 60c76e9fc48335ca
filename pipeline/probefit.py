"""Ground-truth checks of the threshold fit on the simulator (no files involved).

``probe_invocations`` runs probe episodes in memory and labels their invocations from the
simulator's truth (the ideal states); ``fresh_success`` measures the true success rate of
a domain by fresh probes started uniformly inside it; ``brute_force_box`` finds the
largest catch box whose empirical success rate over a large probe sample reaches the
target. The benchmark and the tests of the fit use them; ``dpp fit`` itself works on a
dataset of recordings. Pure computation: no file is read or written.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from . import camera as cam
from .invocations import LabelConfig, label_invocations
from .params import Probe, SimConfig, Thresholds, with_probe
from .simulator import EpisodeRunner, hot_pixels, sim_control_law

STATE_COLS = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")


def run_tables(cfg: SimConfig, episodes: range, seed: int, th: Thresholds = Thresholds()):
    """(modes, states from truth, episodes) DataFrames of in-memory simulated episodes."""
    law = sim_control_law(th, cfg)
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, seed)
    M, S, E = [], [], []
    for ep in episodes:
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep, hot_pixels=hot)
        md, tr = [], []
        for seg in run.segments():
            md.append(seg.modes[:, :2])
            tr.append(seg.truth[:, :7])
        md, tr = np.concatenate(md), np.concatenate(tr)
        M.append(pd.DataFrame({"run_id": "mem", "episode": ep, "t_ns": np.round(md[:, 0] * 1e9).astype(np.int64),
                               "mode": md[:, 1].astype(np.int64)}))
        S.append(pd.DataFrame({"run_id": "mem", "episode": ep, "t_ns": np.round(tr[:, 0] * 1e9).astype(np.int64),
                               **{c: tr[:, i + 1] for i, c in enumerate(STATE_COLS)}}))
        r = run.result()
        E.append({"run_id": "mem", "episode": ep, "start_t_ns": 0, "end_t_ns": int(round(r.duration_s * 1e9)),
                  "outcome": r.outcome, "time_to_rest_s": r.time_to_rest_s})
    return pd.concat(M, ignore_index=True), pd.concat(S, ignore_index=True), pd.DataFrame(E)


def probe_invocations(behaviour: str, n: int, seed: int, th: Thresholds, base: SimConfig | None = None,
                      probe: Probe | None = None, first: int = 0) -> pd.DataFrame:
    """Invocations of ``n`` in-memory probe episodes of ``behaviour``, labelled by truth with
    thresholds ``th`` (for catch, K1 decides what "reached the palm domain" means)."""
    cfg = with_probe(base or SimConfig(frames=False), behaviour)
    if probe is not None:
        cfg = dataclasses.replace(cfg, probe=probe)
    modes, states, episodes = run_tables(cfg, range(first, first + n), seed, th)
    inv = label_invocations(modes, states, episodes, th, cfg.deployment, cfg.physics, LabelConfig())
    return inv[inv.behaviour == behaviour].reset_index(drop=True)


def first_invocations(inv: pd.DataFrame) -> pd.DataFrame:
    """The first invocation of each probe episode: the one started from the drawn state."""
    return inv.sort_values(["episode", "start_t_ns"]).groupby("episode", as_index=False).first()


def in_box(inv: pd.DataFrame, k2: float, k3: float, k4: float) -> np.ndarray:
    return ((inv.phi_m < k2) & (inv.kappa_mps < k3) & (inv.eta_jpkg < k4)).to_numpy()


def brute_force_box(inv: pd.DataFrame, target: float, grid: int = 16, min_n: int = 40, shell: float | None = None,
                    min_shell: int = 10):
    """Largest-volume box (K2, K3, K4) over a quantile grid whose empirical success rate
    among the invocations started inside it reaches ``target`` (min_n of them at least);
    with ``shell`` also in its outer shell (the box minus the box scaled by ``shell``) and
    in each face of it (min_shell invocations at least) — the fit's own validity rule,
    measured on a large sample instead of bounded below."""
    qs = np.linspace(0.1, 1.0, grid)
    best, best_vol = None, -1.0
    g2 = np.quantile(inv.phi_m, qs) * 1.0001
    g3 = np.quantile(inv.kappa_mps, qs) * 1.0001
    g4 = np.quantile(inv.eta_jpkg, qs) * 1.0001
    phi, kap, eta, ok = (inv[c].to_numpy() for c in ("phi_m", "kappa_mps", "eta_jpkg", "success"))
    for k2 in g2:
        m2 = phi < k2
        for k3 in g3:
            m23 = m2 & (kap < k3)
            for k4 in g4:
                m = m23 & (eta < k4)
                n = int(m.sum())
                if n < min_n or ok[m].mean() < target or k2 * k3 * k4 <= best_vol:
                    continue
                if shell is not None:
                    sh = m & ~((phi < shell * k2) & (kap < shell * k3) & (eta < shell * k4))
                    faces = (m & (phi >= shell * k2), m & (kap >= shell * k3), m & (eta >= shell * k4))
                    if any(int(f.sum()) < min_shell or ok[f].mean() < target for f in (sh, *faces)):
                        continue
                best, best_vol = (float(k2), float(k3), float(k4)), k2 * k3 * k4
    return best
