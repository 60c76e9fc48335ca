"""The paper's Figure 1 scenarios in the simulated rig (SCIENCE.md "What the paper showed").

Default noisy sensing (cameras without frames, microphone, observer), the default deployment
and the hand-tuned thresholds through composition.default_behaviours + backchain +
priority_table, fixed seeds. Mode ids: 0 juggle, 1 catch, 2 palm, 3 hold (no usable estimate).
Where a scenario is not deterministic across seeds the assertion is a success count, and
the docstring says so.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pandas as pd
import pytest

from pipeline import reestimate as rx
from pipeline import relabel as rl
from pipeline.camera import default_stereo
from pipeline.features import CATCH, HOLD, JUGGLE, PALM
from pipeline.controller import control_law
from pipeline.params import SimConfig, Thresholds, config_from_dict
from pipeline.segments import IMPACT_BOUNCE, concat
from pipeline.simulator import EpisodeRunner

CFG = config_from_dict({"frames": False})
CALIB = default_stereo(CFG.cameras)
GX, GY = CFG.deployment.goal_x_m, CFG.deployment.goal_y_m
SEEDS = (0, 1, 2, 3, 4)


@dataclasses.dataclass
class Run:
    result: object
    truth: np.ndarray
    modes: np.ndarray
    impacts: np.ndarray
    pokes: np.ndarray

    def mode_at(self, t: float) -> int:
        """Behaviour in force at time t [s] (the mode log has every switch)."""
        i = int(np.searchsorted(self.modes["t_s"], t, side="right")) - 1
        return int(self.modes["mode"][max(i, 0)])

    def first_time(self, mode: int, after: float = -math.inf) -> float:
        m = (self.modes["mode"] == mode) & (self.modes["t_s"] > after)
        return float(self.modes["t_s"][m][0]) if m.any() else math.inf


def run(initial, seed: int, pokes=None, cfg: SimConfig = CFG, control=Thresholds(),
        perfect: bool = False) -> Run:
    runner = EpisodeRunner(cfg, CALIB, control, np.random.default_rng(seed),
                           initial=np.asarray(initial, float), perfect_sensing=perfect,
                           poke_schedule=None if pokes is None else np.asarray(pokes, float))
    segs = list(runner.segments())
    return Run(runner.result(), concat(segs, "truth"), concat(segs, "modes"), concat(segs, "truth_impacts"),
               concat(segs, "pokes"))


def first_occurrence_order(modes: np.ndarray) -> list[int]:
    """Behaviours (HOLD excluded) in the order they first appear in the mode log."""
    seen: list[int] = []
    for m in modes["mode"]:
        if m != HOLD and m not in seen:
            seen.append(m)
    return seen


# ------------------------------------------------------------------ 1. dropped above the goal

DROP = (GX, GY, 1.2, 0.0, 0.0, 0.0)   # eta ~ 11.8 J/kg > K4 = 9: starts outside the catch domain


@pytest.mark.parametrize("seed", SEEDS)
def test_ball_dropped_above_goal_goes_juggle_catch_palm_and_stays(seed):
    """Dropped 1.2 m above the goal (from 0.8 m, eta = 7.8 J/kg < K4, the trace would start in
    catch): juggle -> catch -> palm by first occurrence, success, and from the moment the ball
    is at rest on the paddle (time_to_rest) to the end the behaviour is palm only."""
    r = run(DROP, seed)
    assert r.result.outcome == "success", r.result
    assert first_occurrence_order(r.modes) == [JUGGLE, CATCH, PALM]
    t_rest = r.result.time_to_rest_s
    assert math.isfinite(t_rest)
    after = r.modes["mode"][r.modes["t_s"] >= t_rest]
    assert len(after) > 10 and np.all(after == PALM)
    # the handover to catch is the juggle's first hit draining the excess energy (the estimate
    # may cross the impact plane a millisecond before the true ball does)
    hits = r.impacts["t_s"][r.impacts["kind"] == IMPACT_BOUNCE]
    assert abs(r.first_time(CATCH) - hits[0]) < 0.02


# ------------------------------------------------------------------ 2. poke during palming

POKE_DV = (0.3, 0.0, 2.0)   # lifts the ball ~0.2 m (eta ~ 2.2 > K1) and kappa = 0.3 > K3: juggle domain


def settled_time(seed: int) -> float:
    r = run((GX, GY, 1.0, 0.0, 0.0, 0.0), seed)
    assert r.result.outcome == "success"
    return r.result.time_to_rest_s


def test_poke_during_palming_sends_back_and_recovers():
    """Deterministic replay: the same seed without a poke gives the time the ball came to rest;
    the poke comes 0.5 s later (inside the 1 s success hold; half a tick off the servo grid).
    Every seed: the ball is knocked off and the behaviour drops to juggle or catch within
    0.4 s (the automaton re-decides from the sensed state; hold may appear while the track is
    re-acquired). Recovery (success, ending in palm) is a count: at least 16 of 20 seeds
    (observed 18 of 20: seeds 3 and 4 lose the ball when the estimate goes invalid (hold)
    just before an impact and the juggle resumes with a large follow-through offset)."""
    recovered = []
    for seed in range(20):
        t_poke = round(settled_time(seed) + 0.5, 3) + 0.0005
        r = run((GX, GY, 1.0, 0.0, 0.0, 0.0), seed, pokes=[[t_poke, *POKE_DV]])
        assert len(r.pokes) == 1 and tuple(r.pokes["dv_mps"][0]) == POKE_DV
        assert r.mode_at(t_poke - 0.01) == PALM
        lifted = r.truth["pos_m"][(r.truth["t_s"] > t_poke) & (r.truth["t_s"] < t_poke + 0.4), 2]
        assert lifted.max() > 0.15, seed                       # knocked off the paddle
        lower = min(r.first_time(JUGGLE, after=t_poke), r.first_time(CATCH, after=t_poke))
        assert lower < t_poke + 0.4, (seed, lower - t_poke)
        if (r.result.outcome == "success" and r.result.time_to_rest_s > t_poke
                and int(r.modes["mode"][-1]) == PALM):
            recovered.append(seed)
    assert len(recovered) >= 16, recovered


@pytest.mark.parametrize("t_poke", [1.647, 2.368, 4.647, 7.0005])
def test_scheduled_poke_is_applied_exactly_once(t_poke):
    """A scheduled poke changes the ball velocity by dv once, whatever its time's rounding
    against the 1 ms tick grid (ball thrown 40 m/s up, far above the blade: nothing else acts horizontally)."""
    cfg = config_from_dict({"frames": False, "episode": {"timeout_s": t_poke + 0.05}})
    dv = (0.1, -0.05, 0.0)
    r = run((GX, GY, 1.0, 0.0, 0.0, 40.0), 0, pokes=[[t_poke, *dv]], cfg=cfg,
            control=control_law(Thresholds(), CFG.deployment, CFG.physics, CFG.robot, probe="juggle"), perfect=True)
    assert len(r.pokes) == 1, r.pokes
    np.testing.assert_allclose(r.truth["vel_mps"][-1, :2], dv[:2], atol=1e-12)


# ------------------------------------------------------------------ 3. badly thrown ball

BAD_THROWS = {
    "lateral": (GX, GY + 0.12, 0.8, 0.0, 0.25, 0.0),
    "radial": (GX + 0.12, GY, 0.8, 0.25, 0.0, 0.0),
}


@pytest.mark.parametrize("throw", sorted(BAD_THROWS))
def test_badly_thrown_ball_is_juggled_before_it_is_caught(throw):
    """0.12 m off the goal and moving away at 0.25 m/s (phi > K2, kappa ~ K3): outside the
    catch domain, so in every seed juggle hits it at least twice before the first catch.
    Success (ending in palm) is a count, at least 4 of 5 seeds (observed 60 of 60 over
    both throws and 30 seeds; 59 of 60 with an earlier observer)."""
    ok = []
    for seed in SEEDS:
        r = run(BAD_THROWS[throw], seed)
        t_catch = r.first_time(CATCH)
        hits = r.impacts["t_s"][r.impacts["kind"] == IMPACT_BOUNCE]
        juggled = [t for t in hits if t < t_catch and r.mode_at(t) == JUGGLE]
        assert len(juggled) >= 2, (seed, len(juggled), r.result)
        if r.result.outcome == "success" and int(r.modes["mode"][-1]) == PALM and math.isfinite(t_catch):
            ok.append(seed)
    assert len(ok) >= 4, ok


# ------------------------------------------------------------------ 4. Figure 1 traces with their causes
# Episodes found from seeded batches by their mode sequences (HOLD left out); each switch is
# explained by relabel (pipeline.relabel) on the offline re-estimate of the same episode
# (blob channel): ``agree`` (the re-estimated state supports the new mode), ``spurious``
# and ``cause`` (observer_error, latency, threshold_edge, ...).

K = Thresholds()
DROP_HIGH = (GX, GY, 1.6, 0.0, 0.0, 0.0)   # eta ~ 15.7 J/kg


@functools.lru_cache(maxsize=None)
def run_relabelled(initial: tuple, seed: int) -> tuple[Run, pd.DataFrame]:
    """A run as ``run`` and the relabel table of its online modes (hand-tuned thresholds)."""
    runner = EpisodeRunner(CFG, CALIB, Thresholds(), np.random.default_rng(seed), initial=np.asarray(initial, float))
    segs = list(runner.segments())
    r = Run(runner.result(), concat(segs, "truth"), concat(segs, "modes"), concat(segs, "truth_impacts"),
            concat(segs, "pokes"))
    b0, b1 = (concat(segs, "blobs", c) for c in (0, 1))
    joints, mic = concat(segs, "joints"), concat(segs, "mic")
    ns = lambda t: np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731
    est = rx.reestimate_episode(t_ns=ns(r.truth["t_s"]), found=np.stack([b0["found"], b1["found"]], axis=1),
                                uv=np.stack([b0["uv_px"], b1["uv_px"]], axis=1), calib=CALIB,
                                joints_t_ns=ns(joints["t_s"]), q_rad=joints["q_rad"], qd_radps=joints["qd_radps"],
                                mic_t_ns=ns(mic["t_s"]), params=rx.EstimateConfig.from_config(CFG))
    m = r.modes
    modes = pd.DataFrame({"t_ns": ns(m["t_s"]), "mode": m["mode"], "eta_jpkg": m["eta_jpkg"],
                          "phi_m": m["phi_m"], "kappa_mps": m["kappa_mps"], "switched": m["switched"],
                          "k1_jpkg": K.k1_jpkg, "k2_m": K.k2_m, "k3_mps": K.k3_mps, "k4_jpkg": K.k4_jpkg})
    return r, rl.relabel_episode(modes, est.states, est.impacts, CFG.deployment, CFG.physics).table


def switches(table: pd.DataFrame) -> pd.DataFrame:
    """The behaviour switches (HOLD left out: a switch into or out of hold joins the
    behaviours on both sides) as relabel rows with a ``from_mode`` column, in time order."""
    on = table["online_mode"].to_numpy()
    keep = np.flatnonzero(on != HOLD)
    rows, prev = [], None
    for i in keep:
        if prev is not None and on[i] != prev:
            rows.append(i)
        prev = on[i]
    out = table.iloc[rows].copy()
    out["from_mode"] = [int(on[keep[np.searchsorted(keep, i) - 1]]) for i in rows]
    out["t_s"] = out["t_ns"] * 1e-9
    return out


def ends_in_palm_at_rest(r: Run) -> bool:
    t_rest = r.result.time_to_rest_s
    after = r.modes["mode"][r.modes["t_s"] >= t_rest]
    return r.result.outcome == "success" and math.isfinite(t_rest) and len(after) > 10 and bool(np.all(after == PALM))


MISPREDICTED_DROPS = (44, 49, 57, 68, 89)


def test_figure1a_a_mispredicted_bounce_sends_catch_back_to_juggle():
    """Figure 1(a): dropped 1.6 m above the goal; juggle's first hit drains the energy and
    catch takes over; then, in the flight after that hit, the observer's estimate of the
    bounce goes wrong (horizontal speed 0.33-0.88 m/s where the re-estimate has < 0.02 m/s:
    kappa above K3), and catch falls back to juggle. Relabel marks that switch spurious,
    cause observer_error; within 50 ms the estimate recovers and catch (or palm) resumes,
    and the ball still ends in palm at rest. The seeds are those of seeds 40..99 of this
    drop whose modes go catch -> juggle (the 1.2 m drop above does not show it in seeds
    0..99): every one of them shows the trace (measured 5 of 5; at least 4 required)."""
    traces = 0
    for seed in MISPREDICTED_DROPS:
        r, table = run_relabelled(DROP_HIGH, seed)
        assert ends_in_palm_at_rest(r), (seed, r.result)
        sw = switches(table)
        back = sw[(sw["from_mode"] == CATCH) & (sw["online_mode"] == JUGGLE)]
        if not len(back):
            continue
        s = back.iloc[0]
        t = float(s["t_s"])
        hits = r.impacts["t_s"][r.impacts["kind"] == IMPACT_BOUNCE]
        before = hits[hits <= t]
        assert len(before) >= 1 and r.mode_at(before[0] - 0.005) == JUGGLE, seed  # juggle's hit first
        assert t - before[-1] > 0.05, seed  # in the flight after a hit (measured 149-367 ms), not at an impact
        assert bool(s["spurious"]) and s["cause"] == "observer_error", (seed, s.to_dict())
        assert s["kappa_online_mps"] > K.k3_mps > s["kappa_mps"], (seed, s.to_dict())
        nxt = sw[sw["t_s"] > t]
        assert len(nxt) and float(nxt["t_s"].iloc[0]) - t < 0.05 and int(nxt["online_mode"].iloc[0]) in (CATCH, PALM)
        traces += 1
    assert traces >= 4, traces


POOR_THROWS = (0, 22)


def test_figure1b_a_poorly_introduced_throw_switches_several_times():
    """Figure 1(b): the lateral bad throw (0.12 m off the goal, 0.25 m/s away), seeds 0 and
    22 of 30 (the two whose mode sequences have a switch to palm right after the first hit):
    at least 8 behaviour switches before the ball rests (measured 8 and 9). Their causes:
    the first hit is mispredicted (online eta 0.25-0.30 J/kg where the re-estimate has
    8.1-8.2: the observer put the bounce at rest), juggle -> palm is spurious with cause
    observer_error, and juggle resumes within 60 ms; the later catch <-> juggle switches
    come with the ball's re-estimated distance from the goal within 5 mm of K2 (the catch
    domain's edge, where the re-estimate supports both modes); every switch that relabel
    does not support has a cause other than unexplained."""
    for seed in POOR_THROWS:
        r, table = run_relabelled(BAD_THROWS["lateral"], seed)
        assert ends_in_palm_at_rest(r), (seed, r.result)
        sw = switches(table)
        assert len(sw) >= 8, (seed, len(sw))
        first = sw.iloc[0]
        assert (first["from_mode"], first["online_mode"]) == (JUGGLE, PALM), seed
        assert bool(first["spurious"]) and first["cause"] == "observer_error", (seed, first.to_dict())
        assert first["eta_online_jpkg"] < K.k1_jpkg < first["eta_jpkg"], (seed, first.to_dict())
        second = sw.iloc[1]
        assert int(second["online_mode"]) == JUGGLE and float(second["t_s"]) - float(first["t_s"]) < 0.06
        cj = sw[(sw["from_mode"] == CATCH) & (sw["online_mode"] == JUGGLE)]
        assert len(cj) >= 1 and (np.abs(cj["phi_m"] - K.k2_m) < 0.005).all(), (seed, cj["phi_m"].tolist())
        assert (sw.loc[~sw["agree"], "cause"] != "unexplained").all() and (sw.loc[~sw["agree"], "cause"] != "").all()


FAILED_CATCHES = (17, 18)


def test_figure1c_three_catch_attempts_fail_before_success():
    """Figure 1(c): the lateral bad throw, seeds 17 and 18 of 30 (the two whose mode
    sequences go catch -> juggle three times before palm): three catch attempts end back in
    juggle, then the ball is caught and ends in palm at rest. Their cause, from relabel:
    each failed attempt ends where the ball's re-estimated distance from the goal crosses
    K2 (within 5 mm of it), and relabel supports the switch (agree): the ball really is on
    the catch domain's edge, the attempts fail on the ball's state, not on an estimation
    error. (These attempts are catch stretches in flight, 3-80 ms long; a catch that
    bounces the ball and loses it is rare here: 4 of 150 default throws have one, none two.)"""
    for seed in FAILED_CATCHES:
        r, table = run_relabelled(BAD_THROWS["lateral"], seed)
        assert ends_in_palm_at_rest(r), (seed, r.result)
        sw = switches(table)
        t_palm = float(sw.loc[sw["online_mode"] == PALM, "t_s"].iloc[0])
        failed = sw[(sw["from_mode"] == CATCH) & (sw["online_mode"] == JUGGLE) & (sw["t_s"] < t_palm)]
        assert len(failed) >= 3, (seed, len(failed))
        assert failed["agree"].all(), (seed, failed[["t_s", "cause"]].to_dict("list"))
        assert (np.abs(failed["phi_m"] - K.k2_m) < 0.005).all(), (seed, failed["phi_m"].tolist())
