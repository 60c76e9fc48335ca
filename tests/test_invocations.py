"""Invocation labelling on simulated episodes (truth as the state table)."""

import numpy as np
import pandas as pd
import pytest

from ingest.stages.simulate import hot_pixels
from pipeline import camera as cam
from pipeline.errors import ConfigError
from pipeline.features import CATCH, HOLD
from pipeline.invocations import (COLUMNS, LOCKON, LOSS_OUTCOMES, InvocationError, LabelConfig, evidence,
                                  label_invocations, lockon_losses)
from pipeline.params import SimConfig, Thresholds, with_probe
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner


def simulate_tables(cfg, episodes, seed):
    th = Thresholds()
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, seed)
    M, S, E = [], [], []
    for ep in range(episodes):
        run = EpisodeRunner(cfg, calib, th, np.random.default_rng([seed, ep]), episode=ep, hot_pixels=hot)
        segs = list(run.segments())
        md = concat(segs, "modes")
        tr = concat(segs, "truth")
        M.append(pd.DataFrame({"run_id": "r", "episode": ep, "t_ns": np.round(md["t_s"] * 1e9).astype(np.int64),
                               "mode": md["mode"]}))
        state = np.hstack((tr["pos_m"], tr["vel_mps"]))
        S.append(pd.DataFrame({"run_id": "r", "episode": ep, "t_ns": np.round(tr["t_s"] * 1e9).astype(np.int64),
                               **{c: state[:, i] for i, c in enumerate(("x_m", "y_m", "z_m", "vx_mps", "vy_mps",
                                                                         "vz_mps"))}}))
        res = run.result()
        E.append({"run_id": "r", "episode": ep, "start_t_ns": 0, "end_t_ns": int(round(res.duration_s * 1e9)),
                  "outcome": res.outcome, "time_to_rest_s": res.time_to_rest_s})
    return pd.concat(M), pd.concat(S), pd.DataFrame(E)


@pytest.fixture(scope="module")
def ordinary():
    return simulate_tables(SimConfig(frames=False), 12, 21)


def test_ordinary_runs_label_the_chain(ordinary):
    modes, states, episodes = ordinary
    inv = label_invocations(modes, states, episodes, Thresholds())
    assert list(inv.columns) == list(COLUMNS) and len(inv) > 0
    for ep, row in episodes.set_index("episode").iterrows():
        mine = inv[inv.episode == ep].sort_values("start_t_ns")
        last = mine.iloc[-1]
        if row.outcome == "success":
            # the last invocation is the palm that brought the ball to rest, and it succeeded
            assert last.behaviour == "palm" and last.success
        else:
            assert not last.success
        # exactly the last row of a lost ball ends in the loss
        assert list(mine.ends_in_loss) == [False] * (len(mine) - 1) + [row.outcome in LOSS_OUTCOMES]
    # the online observer hands juggle over to catch when ITS estimate enters the catch box;
    # by the truth most handovers are supported, and the unsupported ones sit on the box's
    # edge, within the observer's error (~1 cm, ~3 cm/s), not far outside it
    th = Thresholds()
    handed = inv[(inv.behaviour == "juggle") & (inv.end_reason == "switch to catch")]
    assert len(handed) > 0 and handed.success.mean() >= 0.5
    for _, h in handed[~handed.success].iterrows():
        st = states[(states.episode == h.episode) & (states.t_ns >= h.end_t_ns)].iloc[0]
        phi = np.hypot(st.x_m - 0.6, st.y_m)
        kappa = np.hypot(st.vx_mps, st.vy_mps)
        assert phi < th.k2_m + 0.03 and kappa < th.k3_mps + 0.1
    # start features lie in the behaviour's own cell for palm (eta below K1 within noise)
    palm = inv[inv.behaviour == "palm"]
    assert (palm.eta_jpkg < Thresholds().k1_jpkg + 0.5).mean() > 0.8
    # intervals tile the episode without overlap
    for _, g in inv.groupby("episode"):
        g = g.sort_values("start_t_ns")
        assert np.all(g.start_t_ns.to_numpy()[1:] >= g.end_t_ns.to_numpy()[:-1])


def test_probe_catch_invocations_are_whole_episodes():
    modes, states, episodes = simulate_tables(with_probe(SimConfig(frames=False), "catch"), 8, 5)
    inv = label_invocations(modes, states, episodes, Thresholds())
    assert set(inv.behaviour) <= {"catch", LOCKON}
    # one row per episode: its one catch invocation (holds pause the behaviour, they do not
    # split it), or the ball lost during the lock-on
    assert inv.groupby("episode").size().max() == 1 and set(inv.episode) == set(episodes.episode)
    first_t = modes[modes["mode"] != 3].groupby("episode").t_ns.min()
    for _, row in inv[inv.behaviour == "catch"].iterrows():
        assert row.start_t_ns == first_t[row.episode]
    for _, row in lockon_losses(inv).iterrows():
        assert row.episode not in first_t.index  # no behaviour ever ran
        assert episodes.set_index("episode").outcome[row.episode] in LOSS_OUTCOMES
    ev = evidence(inv, "catch")
    assert set(ev.columns()) == {"eta_jpkg", "phi_m", "kappa_mps", "success"}
    assert ev.invocations == (inv.behaviour == "catch").sum()
    assert len(ev.success) == ev.invocations - ev.starts_in_target - ev.no_state


def _tables(mode_rows, state_rows, outcome, end_s, rest_s=float("nan")):
    ns = 1_000_000_000
    modes = pd.DataFrame([{"run_id": "r", "episode": 0, "t_ns": int(t * ns), "mode": m} for t, m in mode_rows])
    states = pd.DataFrame([{"run_id": "r", "episode": 0, "t_ns": int(t * ns), "x_m": 0.6 + phi, "y_m": 0.0,
                            "z_m": eta / 9.81, "vx_mps": kap, "vy_mps": 0.0, "vz_mps": 0.0}
                           for t, eta, phi, kap in state_rows])
    eps = pd.DataFrame([{"run_id": "r", "episode": 0, "start_t_ns": 0, "end_t_ns": int(end_s * ns),
                         "outcome": outcome, "time_to_rest_s": rest_s}])
    return modes, states, eps


def test_a_ball_lost_during_the_lock_on_is_its_own_row():
    modes, states, eps = _tables([(0.0, HOLD), (0.05, HOLD)], [(0.03, 5.0, 0.02, 0.1)], "dropped", 0.3)
    inv = label_invocations(modes, states, eps, Thresholds())
    assert list(inv.behaviour) == [LOCKON] and not inv.success.any() and inv.ends_in_loss.all()
    assert "lock-on" in inv.end_reason.iloc[0]
    assert evidence(inv, "palm").invocations == 0 and len(lockon_losses(inv)) == 1
    # lost after a timeout-free lock-on that ends otherwise: no row at all
    modes, states, eps = _tables([(0.0, HOLD)], [(0.03, 5.0, 0.02, 0.1)], "timeout", 0.3)
    assert len(label_invocations(modes, states, eps, Thresholds())) == 0


def test_short_invocations_count_and_a_loss_is_a_failure():
    th = Thresholds(k1_jpkg=3.0, k2_m=0.1, k3_mps=0.5, k4_jpkg=12.0)
    # catch runs for 4 ms after the lock-on, between two state samples, and the ball is lost:
    # it still counts (state from the sample 10 ms before its start), as a failure
    modes, states, eps = _tables([(0.0, HOLD), (0.100, CATCH), (0.104, CATCH)],
                                 [(0.09, 6.0, 0.02, 0.1), (0.12, 5.0, 0.02, 0.1)], "dropped", 0.104)
    inv = label_invocations(modes, states, eps, th)
    assert list(inv.behaviour) == ["catch"]
    row = inv.iloc[0]
    assert row.duration_s == pytest.approx(0.004) and row.ends_in_loss and not row.success
    assert row.start_dt_s == pytest.approx(-0.01) and row.eta_jpkg == pytest.approx(6.0)
    # catch reaches the palm domain near the goal, then the ball is lost: a failure
    modes, states, eps = _tables([(0.1, CATCH), (0.5, CATCH)],
                                 [(0.1, 6.0, 0.02, 0.1), (0.3, 2.0, 0.02, 0.1), (0.5, 2.0, 0.2, 0.1)],
                                 "out_of_reach", 0.6)
    row = label_invocations(modes, states, eps, th).iloc[0]
    assert row.ends_in_loss and not row.success
    # ... and without the loss it succeeds
    modes, states, eps = _tables([(0.1, CATCH), (0.5, CATCH)],
                                 [(0.1, 6.0, 0.02, 0.1), (0.3, 2.0, 0.02, 0.1), (0.5, 2.0, 0.2, 0.1)],
                                 "timeout", 0.6)
    row = label_invocations(modes, states, eps, th).iloc[0]
    assert not row.ends_in_loss and row.success and not row.starts_in_target
    # no state within max_start_gap_s of the start: NaN features, not evidence, still a row
    modes, states, eps = _tables([(0.5, CATCH)], [(0.1, 6.0, 0.02, 0.1)], "dropped", 0.6)
    inv = label_invocations(modes, states, eps, th)
    assert len(inv) == 1 and np.isnan(inv.eta_jpkg.iloc[0]) and not inv.success.iloc[0]
    assert evidence(inv, "catch").no_state == 1 and len(evidence(inv, "catch").success) == 0


def test_invocations_that_start_inside_their_target_are_set_apart():
    th = Thresholds(k1_jpkg=3.0, k2_m=0.1, k3_mps=0.5, k4_jpkg=12.0)
    modes, states, eps = _tables([(0.1, CATCH), (0.5, CATCH)], [(0.1, 2.0, 0.02, 0.1), (0.5, 2.0, 0.02, 0.1)],
                                 "timeout", 0.6)
    inv = label_invocations(modes, states, eps, th)
    assert inv.starts_in_target.all() and inv.success.all()
    ev = evidence(inv, "catch")
    assert ev.starts_in_target == 1 and len(ev.success) == 0


def test_label_config_is_validated():
    for bad in (-1.0, 0.0, float("nan"), 2.0):
        with pytest.raises(ConfigError, match="near_goal_m"):
            LabelConfig(near_goal_m=bad)


def test_missing_columns_are_named(ordinary):
    modes, states, episodes = ordinary
    with pytest.raises(InvocationError, match="states: missing column.*vz_mps"):
        label_invocations(modes, states.drop(columns=["vz_mps"]), episodes, Thresholds())
