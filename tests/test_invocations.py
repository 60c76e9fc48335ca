"""Invocation labelling on simulated episodes (truth as the state table)."""

import numpy as np
import pandas as pd
import pytest

from ingest.simulate import hot_pixels
from pipeline import camera as cam
from pipeline.invocations import COLUMNS, InvocationError, evidence, label_invocations
from pipeline.params import SimConfig, Thresholds, with_probe
from pipeline.simulator import EpisodeRunner


def simulate_tables(cfg, episodes, seed):
    th = Thresholds()
    calib = cam.default_stereo(cfg.cameras)
    hot = hot_pixels(cfg, seed)
    M, S, E = [], [], []
    for ep in range(episodes):
        run = EpisodeRunner(cfg, calib, th, np.random.default_rng([seed, ep]), episode=ep, hot_pixels=hot)
        segs = list(run.segments())
        md = np.concatenate([s.modes for s in segs])
        tr = np.concatenate([s.truth for s in segs])
        M.append(pd.DataFrame({"run_id": "r", "episode": ep, "t_ns": np.round(md[:, 0] * 1e9).astype(np.int64),
                               "mode": md[:, 1].astype(np.int64)}))
        S.append(pd.DataFrame({"run_id": "r", "episode": ep, "t_ns": np.round(tr[:, 0] * 1e9).astype(np.int64),
                               **{c: tr[:, i + 1] for i, c in enumerate(("x_m", "y_m", "z_m", "vx_mps", "vy_mps",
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
    assert set(inv.behaviour) == {"catch"}
    # one invocation per episode: holds pause the behaviour, they do not split it
    assert inv.groupby("episode").size().max() == 1
    first_t = modes[modes["mode"] != 3].groupby("episode").t_ns.min()
    for _, row in inv.iterrows():
        assert row.start_t_ns == first_t[row.episode]
    ev = evidence(inv, "catch")
    assert set(ev) == {"eta_jpkg", "phi_m", "kappa_mps", "success"} and len(ev["success"]) == len(inv)


def test_missing_columns_are_named(ordinary):
    modes, states, episodes = ordinary
    with pytest.raises(InvocationError, match="states: missing column.*vz_mps"):
        label_invocations(modes, states.drop(columns=["vz_mps"]), episodes, Thresholds())
