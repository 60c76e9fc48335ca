"""The paper's Figure 1 scenarios in the simulated rig (SCIENCE.md "What the paper showed").

Default noisy sensing (cameras without frames, microphone, observer), the default deployment
and the hand-tuned thresholds through composition.default_behaviours + backchain +
priority_table, fixed seeds. Mode ids: 0 juggle, 1 catch, 2 palm, 3 hold (no usable estimate).
Where a scenario is not deterministic across seeds the assertion is a success count, and
the docstring says so.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.camera import default_stereo
from pipeline.features import CATCH, HOLD, JUGGLE, PALM
from pipeline.controller import control_law
from pipeline.params import SimConfig, Thresholds, config_from_dict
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
        i = int(np.searchsorted(self.modes[:, 0], t, side="right")) - 1
        return int(self.modes[max(i, 0), 1])

    def first_time(self, mode: int, after: float = -math.inf) -> float:
        m = (self.modes[:, 1] == mode) & (self.modes[:, 0] > after)
        return float(self.modes[m, 0][0]) if m.any() else math.inf


def run(initial, seed: int, pokes=None, cfg: SimConfig = CFG, control=Thresholds(),
        perfect: bool = False) -> Run:
    runner = EpisodeRunner(cfg, CALIB, control, np.random.default_rng(seed),
                           initial=np.asarray(initial, float), perfect_sensing=perfect,
                           poke_schedule=None if pokes is None else np.asarray(pokes, float))
    segs = list(runner.segments())
    cat = lambda name: np.concatenate([getattr(s, name) for s in segs])  # noqa: E731
    return Run(runner.result(), cat("truth"), cat("modes"), cat("truth_impacts"), cat("pokes"))


def first_occurrence_order(modes: np.ndarray) -> list[int]:
    """Behaviours (HOLD excluded) in the order they first appear in the mode log."""
    seen: list[int] = []
    for m in modes[:, 1].astype(int):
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
    after = r.modes[r.modes[:, 0] >= t_rest, 1]
    assert len(after) > 10 and np.all(after == PALM)
    # the handover to catch is the juggle's first hit draining the excess energy (the estimate
    # may cross the impact plane a millisecond before the true ball does)
    hits = r.impacts[r.impacts[:, 5] == 0, 0]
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
        assert len(r.pokes) == 1 and tuple(r.pokes[0, 1:]) == POKE_DV
        assert r.mode_at(t_poke - 0.01) == PALM
        lifted = r.truth[(r.truth[:, 0] > t_poke) & (r.truth[:, 0] < t_poke + 0.4), 3]
        assert lifted.max() > 0.15, seed                       # knocked off the paddle
        lower = min(r.first_time(JUGGLE, after=t_poke), r.first_time(CATCH, after=t_poke))
        assert lower < t_poke + 0.4, (seed, lower - t_poke)
        if (r.result.outcome == "success" and r.result.time_to_rest_s > t_poke
                and int(r.modes[-1, 1]) == PALM):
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
    np.testing.assert_allclose(r.truth[-1, 4:6], dv[:2], atol=1e-12)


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
        hits = r.impacts[r.impacts[:, 5] == 0, 0]
        juggled = [t for t in hits if t < t_catch and r.mode_at(t) == JUGGLE]
        assert len(juggled) >= 2, (seed, len(juggled), r.result)
        if r.result.outcome == "success" and int(r.modes[-1, 1]) == PALM and math.isfinite(t_catch):
            ok.append(seed)
    assert len(ok) >= 4, ok
