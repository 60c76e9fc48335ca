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
import math

import numpy as np
import pandas as pd

from . import camera as cam
from .columns import STATE_COLUMNS
from .features import HOLD
from .invocations import LabelConfig, label_invocations
from .outcomes import LOSS_OUTCOMES
from .params import Deployment, Physics, Probe, SimConfig, Thresholds, with_probe
from .simulator import EpisodeRunner, hot_pixels, sim_control_law

def run_tables(cfg: SimConfig, episodes: range, seed: int, th: Thresholds = Thresholds(), run_id: str = "mem"):
    """(modes, states from truth, episodes) DataFrames of in-memory simulated episodes."""
    law = sim_control_law(th, cfg)
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, seed)
    M, S, E = [], [], []
    for ep in episodes:
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep, hot_pixels=hot)
        md, tr = [], []
        for seg in run.segments():
            md.append(seg.modes)
            tr.append(seg.truth)
        md, tr = np.concatenate(md), np.concatenate(tr)
        state = np.hstack((tr["pos_m"], tr["vel_mps"]))
        M.append(pd.DataFrame({"run_id": run_id, "episode": ep, "t_ns": np.round(md["t_s"] * 1e9).astype(np.int64),
                               "mode": md["mode"]}))
        S.append(pd.DataFrame({"run_id": run_id, "episode": ep, "t_ns": np.round(tr["t_s"] * 1e9).astype(np.int64),
                               **{c: state[:, i] for i, c in enumerate(STATE_COLUMNS)}}))
        r = run.result()
        E.append({"run_id": run_id, "episode": ep, "start_t_ns": 0, "end_t_ns": int(round(r.duration_s * 1e9)),
                  "outcome": r.outcome, "time_to_rest_s": r.time_to_rest_s})
    return pd.concat(M, ignore_index=True), pd.concat(S, ignore_index=True), pd.DataFrame(E)


def probe_tables(behaviour: str, n: int, seed: int, base: SimConfig | None = None, probe: Probe | None = None,
                 first: int = 0):
    """(modes, truth states, episodes) of ``n`` in-memory probe episodes of ``behaviour``
    (run_id "probe-<behaviour>-<seed>"); ``probe`` overrides the preset start distribution."""
    cfg = with_probe(base or SimConfig(frames=False), behaviour)
    if probe is not None:
        cfg = dataclasses.replace(cfg, probe=probe)
    return run_tables(cfg, range(first, first + n), seed, Thresholds(), run_id=f"probe-{behaviour}-{seed}")


def probe_invocations(behaviour: str, n: int, seed: int, th: Thresholds, base: SimConfig | None = None,
                      probe: Probe | None = None, first: int = 0) -> pd.DataFrame:
    """Invocations of ``n`` in-memory probe episodes of ``behaviour``, labelled by truth with
    thresholds ``th`` (for catch, K1 decides what "reached the palm domain" means)."""
    cfg = base or SimConfig(frames=False)
    modes, states, episodes = probe_tables(behaviour, n, seed, cfg, probe, first)
    inv = label_invocations(modes, states, episodes, th, cfg.deployment, cfg.physics, LabelConfig())
    return inv[inv.behaviour == behaviour].reset_index(drop=True)


@dataclasses.dataclass(frozen=True)
class TruthCheck:
    """True success of one behaviour's probe episodes whose TRUE state, when the behaviour
    first runs (after the observer's lock-on), lies inside a domain: ``n`` such episodes,
    ``successes`` of them; ``lockon_losses`` episodes lost before the behaviour ever ran,
    ``outside`` episodes that started outside the domain, ``in_target`` (catch) episodes that
    started inside the domain and already in catch's target (set apart, as the fit does),
    ``never_ran`` episodes whose behaviour never ran and whose ball was not lost."""

    behaviour: str
    n: int
    successes: int
    lockon_losses: int
    outside: int
    in_target: int = 0
    never_ran: int = 0

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else float("nan")


def truth_check(behaviour: str, modes: pd.DataFrame, truth: pd.DataFrame, episodes: pd.DataFrame,
                th: Thresholds, dep: Deployment = Deployment(), phys: Physics = Physics(),
                near_goal_m: float = LabelConfig().near_goal_m) -> TruthCheck:
    """Score probe episodes of ``behaviour`` (which runs alone) from the truth tables, with
    code of its own (not pipeline.invocations): the start is the first mode sample that is
    not a hold, the truth is interpolated there; inside means eta < K1 for palm and the box
    (K2, K3, K4) for catch. Palm succeeds when the episode ends in success; catch when the
    truth after the start reaches eta < K1 and phi < near_goal_m and the ball is not lost."""
    g = phys.gravity_mps2
    ok_n = succ = lock = outside = in_target = never = 0
    ends = episodes.set_index(["run_id", "episode"])["outcome"].to_dict()
    tr_groups = dict(iter(truth.groupby(["run_id", "episode"], sort=False)))
    for key, m in modes.groupby(["run_id", "episode"], sort=False):
        outcome = ends.get(key)
        if outcome is None:
            continue
        lost = outcome in LOSS_OUTCOMES
        run = m["t_ns"].to_numpy()[m["mode"].to_numpy() != HOLD]
        if len(run) == 0:
            lock += int(lost)
            never += int(not lost)
            continue
        t0 = int(run.min())
        tr = tr_groups[key].sort_values("t_ns")
        t = tr["t_ns"].to_numpy(np.int64)
        cols = [tr[c].to_numpy(float) for c in STATE_COLUMNS]
        x, y, z, vx, vy, vz = (float(np.interp(t0, t, c)) for c in cols)
        eta = g * (z - dep.goal_z_m) + 0.5 * vz * vz
        phi = math.hypot(x - dep.goal_x_m, y - dep.goal_y_m)
        kappa = math.hypot(vx, vy)
        inside = eta < th.k1_jpkg if behaviour == "palm" else (
            phi < th.k2_m and kappa < th.k3_mps and eta < th.k4_jpkg)
        if not inside:
            outside += 1
            continue
        if behaviour == "catch" and eta < th.k1_jpkg and phi < near_goal_m:
            in_target += 1  # already where catch must bring it: no evidence of catching
            continue
        ok_n += 1
        if behaviour == "palm":
            succ += int(outcome == "success")
        else:
            after = t >= t0
            e = g * (cols[2][after] - dep.goal_z_m) + 0.5 * cols[5][after] ** 2
            p = np.hypot(cols[0][after] - dep.goal_x_m, cols[1][after] - dep.goal_y_m)
            succ += int(bool(np.any((e < th.k1_jpkg) & (p < near_goal_m))) and not lost)
    return TruthCheck(behaviour, ok_n, succ, lock, outside, in_target, never)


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
