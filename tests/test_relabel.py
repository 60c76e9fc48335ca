"""Relabelling (pipeline.relabel) on simulated episodes re-estimated by pipeline.reestimate.

Episodes come from the helpers of tests/test_reestimate.py (EpisodeRunner segments,
JPEG q90 frames, fixed seeds). With a perfect observer (``perfect_sensing=True``: the
controller decides on the true state) the relabel must agree everywhere; with the default
noisy observer every disagreement must carry a cause; relabelling twice changes nothing.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline import relabel as rl
from pipeline import rulebox as rb
from pipeline.composition import composite_order, default_behaviours, priority_table
from pipeline.features import choose_mode
from pipeline.params import Thresholds

from test_reestimate import CFG, estimate, ns, simulate

EPISODES = tuple(range(12))


def modes_table(ep, th: Thresholds = Thresholds()) -> pd.DataFrame:
    """The episode's online modes as the dataset's ``modes`` table (thresholds in force)."""
    m = ep.modes
    return pd.DataFrame({"t_ns": ns(m["t_s"]), "mode": m["mode"], "eta_jpkg": m["eta_jpkg"],
                         "phi_m": m["phi_m"], "kappa_mps": m["kappa_mps"], "switched": m["switched"],
                         "k1_jpkg": th.k1_jpkg, "k2_m": th.k2_m, "k3_mps": th.k3_mps, "k4_jpkg": th.k4_jpkg})


def relabel(episode: int, perfect: bool = False, thresholds: Thresholds | None = None) -> rl.EpisodeRelabel:
    ep = simulate(episode, CFG, perfect)
    est = estimate(episode, CFG, perfect)
    return rl.relabel_episode(modes_table(ep), est.states, est.impacts, CFG.deployment, CFG.physics, thresholds)


def test_perfect_observer_agrees_everywhere():
    """12 episodes where the controller decided on the true state: every sample agrees
    (the online mode is in the re-estimate's support), no spurious switch, every online
    switch matched by a relabelled one; the strict point-estimate mode differs only on
    ambiguous samples (a feature within its uncertainty of a threshold, or a sample
    within the impact-time uncertainty of an impact)."""
    n = n_exact = 0
    for e in EPISODES:
        r = relabel(e, perfect=True)
        t = r.table
        assert t["agree"].all(), t[~t["agree"]]
        assert (t["cause"] == "").all()
        assert r.summary["spurious_switches"] == 0
        assert (t.loc[~t["exact"], "ambiguous"]).all()
        assert r.summary["online_switches"] > 0
        n += len(t)
        n_exact += int(t["exact"].sum())
    assert n > 2000 and n_exact / n > 0.98


def test_noisy_observer_every_disagreement_has_a_cause():
    """Default noisy observer: disagreements exist, each has one of the defined causes
    (never "unexplained"), the hold samples are observer_invalid, and the counts add up."""
    total = {}
    for e in EPISODES:
        r = relabel(e)
        t = r.table
        dis = t[~t["agree"]]
        assert (t.loc[t["agree"], "cause"] == "").all()
        assert dis["cause"].isin(["no_estimate", "observer_invalid", "latency", "observer_error",
                                  "threshold_edge"]).all(), dis["cause"].value_counts()
        assert (dis.loc[dis["online_mode"] == 3, "cause"].isin(["observer_invalid", "no_estimate"])).all()
        s = r.summary
        assert sum(s[f"cause_{c}"] for c in rl.CAUSES[1:]) == s["samples"] - s["agree"]
        assert s["spurious_switches"] == int(t["spurious"].sum()) <= s["online_switches"]
        for k, v in s.items():
            total[k] = total.get(k, 0) + v
    assert total["samples"] > total["agree"] > 0.9 * total["samples"]
    assert total["cause_observer_invalid"] > 0
    assert total["cause_latency"] + total["cause_observer_error"] + total["cause_threshold_edge"] > 0


def test_cause_definitions_hold_on_every_row():
    """The causes follow their definitions: observer_error rows have online features off
    the re-estimated ones by more than the edge box in some feature, threshold_edge rows
    within it; latency rows have the online mode in the support within the latency
    window; observer_invalid rows are hold."""
    p = rl.RelabelConfig()
    edge = np.array([p.edge_eta_jpkg, p.edge_phi_m, p.edge_kappa_mps])
    for e in EPISODES[:6]:
        t = relabel(e).table
        on = t[["eta_online_jpkg", "phi_online_m", "kappa_online_mps"]].to_numpy()
        re = t[["eta_jpkg", "phi_m", "kappa_mps"]].to_numpy()
        far = np.any(np.abs(on - re) > edge, axis=1)
        c = t["cause"].to_numpy()
        assert far[c == "observer_error"].all()
        assert not far[c == "threshold_edge"].any()
        assert (t.loc[c == "observer_invalid", "online_mode"] == 3).all()
        tt = t["t_ns"].to_numpy()
        L = int(round(p.latency_s * 1e9))
        for i in np.flatnonzero(c == "latency"):
            near = np.abs(tt - tt[i]) <= L
            bits = int(np.bitwise_or.reduce(t["support"].to_numpy()[near]))
            assert (bits >> int(t["online_mode"].iloc[i])) & 1


def test_relabelling_twice_changes_nothing():
    for e in (0, 5):
        a, b = relabel(e), relabel(e)
        pd.testing.assert_frame_equal(a.table, b.table)
        assert a.summary == b.summary


def test_given_thresholds():
    """Replaying with the recorded thresholds given explicitly is the same as without;
    with other thresholds the samples decided differently are thresholds_differ (or
    agree where the re-estimate supports the online mode anyway)."""
    a = relabel(4)
    b = relabel(4, thresholds=Thresholds())
    pd.testing.assert_frame_equal(a.table, b.table)
    c = relabel(4, thresholds=Thresholds(k1_jpkg=0.5, k2_m=0.02, k3_mps=0.1, k4_jpkg=8.0))
    assert (c.table["k1_jpkg"] == 0.5).all()
    assert c.summary["cause_thresholds_differ"] > 0
    assert not (c.table["cause"] == "unexplained").any()


def test_thresholds_that_change_within_an_episode():
    """The recorded thresholds change within an episode (a redeployment): each
    sample is replayed with the thresholds in force at it, the same as replaying each part
    with its own thresholds (the change comes a quarter in, while the ball is juggled)."""
    ep, est = simulate(4, CFG), estimate(4, CFG)
    other = Thresholds(k1_jpkg=0.5, k2_m=0.02, k3_mps=0.1, k4_jpkg=8.0)
    modes = modes_table(ep)
    half = len(modes) // 4
    for k, v in zip(("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"), other):
        modes.loc[modes.index[half:], k] = v
    mixed = rl.relabel_episode(modes, est.states, est.impacts, CFG.deployment, CFG.physics).table
    assert set(mixed["k1_jpkg"]) == {Thresholds().k1_jpkg, 0.5}
    alone = {}
    for th, rows in ((Thresholds(), slice(0, half)), (other, slice(half, None))):
        alone[th] = rl.relabel_episode(modes_table(ep, th), est.states, est.impacts, CFG.deployment,
                                       CFG.physics).table
        for c in ("relabel_mode", "support", "agree"):
            assert (mixed[c].to_numpy()[rows] == alone[th][c].to_numpy()[rows]).all(), c
    # not vacuous: the two sets of thresholds choose differently in the second half
    late = slice(half, None)
    assert (alone[Thresholds()]["relabel_mode"].to_numpy()[late] != mixed["relabel_mode"].to_numpy()[late]).any()


def test_spurious_switch_of_an_observer_misprediction():
    """A scripted misprediction: the online mode jumps to juggle for 100 ms in the middle
    of a palm stretch that the re-estimate supports: one spurious switch (to juggle), the
    switch back to palm is supported, the juggle samples disagree with cause
    observer_error."""
    ep = simulate(0, CFG, True)
    est = estimate(0, CFG, True)
    m = modes_table(ep)
    palm = np.flatnonzero(m["mode"].to_numpy() == 2)
    assert len(palm) > 40
    i0 = palm[len(palm) // 2]
    t0 = m["t_ns"].iloc[i0]
    sel = (m["t_ns"] >= t0) & (m["t_ns"] < t0 + 100_000_000)
    m.loc[sel, "mode"] = 0
    m.loc[sel, "eta_jpkg"] = 12.0
    m.loc[sel.idxmax(), "switched"] = True
    back = int(np.flatnonzero(sel.to_numpy())[-1]) + 1
    m.loc[back, "switched"] = True
    r = rl.relabel_episode(m, est.states, est.impacts, CFG.deployment, CFG.physics)
    t = r.table
    assert r.summary["spurious_switches"] == 1
    assert bool(t["spurious"].iloc[int(sel.idxmax())])
    assert not bool(t["spurious"].iloc[back])
    assert (t.loc[sel, "cause"] == "observer_error").all()


@settings(max_examples=150, deadline=None)
@given(st.tuples(*[st.floats(-2, 15) for _ in range(2)]), st.tuples(*[st.floats(0, 0.2) for _ in range(2)]),
       st.tuples(*[st.floats(0, 0.6) for _ in range(2)]))
def test_support_mask_is_exact(eta, phi, kappa):
    """The support of a feature box equals the set of modes found on a fine grid over it
    plus its threshold crossings (brute force)."""
    bounds, modes = priority_table(composite_order(default_behaviours(Thresholds(), CFG.deployment, CFG.physics)))
    lo = np.array([[min(eta), min(phi), min(kappa)]])
    hi = np.array([[max(eta), max(phi), max(kappa)]])
    mask = int(rb.support_mask(lo, hi, bounds, modes)[0])
    axes = []
    for a in range(3):
        vals = list(np.linspace(lo[0, a], hi[0, a], 7))
        for k in bounds[:, a]:
            if math.isfinite(k) and lo[0, a] <= k <= hi[0, a]:
                vals += [k, np.nextafter(k, -np.inf)]
        axes.append([v for v in vals if lo[0, a] <= v <= hi[0, a]])
    brute = 0
    for x, y, z in itertools.product(*axes):
        brute |= 1 << choose_mode(x, y, z, bounds, modes)
    assert mask == brute


def test_bad_tables_raise():
    ep, est = simulate(0), estimate(0)
    m = modes_table(ep)
    with pytest.raises(rl.RelabelError, match="k1_jpkg"):
        rl.relabel_episode(m.drop(columns=["k1_jpkg"]), est.states, est.impacts)
    with pytest.raises(rl.RelabelError, match="no samples"):
        rl.relabel_episode(m.iloc[:0], est.states, est.impacts)
    with pytest.raises(rl.RelabelError, match="states"):
        rl.relabel_episode(m, est.states.drop(columns=["epoch"]), est.impacts)
    from pipeline.errors import ThresholdsError
    with pytest.raises(ThresholdsError):
        rl.relabel_episode(m, est.states, est.impacts, thresholds=Thresholds(k1_jpkg=-1.0))


def test_a_whole_run_in_one_pass_equals_each_episode_alone(monkeypatch):
    """relabel_run (the packed pass of dpp relabel) over several episodes gives, row for
    row and count for count, what relabel_arrays gives for each episode alone. The
    episodes all start at t = 0 here, so their times overlap completely: nothing may
    reach from one episode into another (epoch spans, nearest states, latency windows,
    the other side of an impact, the first sample's switch). One episode's states are
    all unsupported, so it has no estimate; one has mode samples only in the second half
    of its states. Runs too long for one packed time line are relabelled in halves, with
    the same result."""
    from pipeline import reestimate as rx
    from pipeline.support import supported_mask

    parts, alone = [], []
    for k, e in enumerate((0, 3, 5, 7)):
        ep, est = simulate(e, CFG), estimate(e, CFG)
        m, s, i = modes_table(ep), est.states.copy(), est.impacts
        if k == 1:
            s["support"] = "extrapolated"
        if k == 2:
            m = m.iloc[len(m) // 2:]
        parts.append((e, m, s, i))
        cols, summary = rl.relabel_arrays(rl.ModeSamples.of(m), rx.StateArrays.of(s), supported_mask(s),
                                          rx.EventArrays.of(i), CFG.deployment, CFG.physics)
        alone.append((e, pd.DataFrame(cols), summary))
    cat = [pd.concat([x[j].assign(episode=np.int64(x[0])) for x in parts], ignore_index=True) for j in (1, 2, 3)]
    M, S, E = cat
    args = (rl.ModeSamples.of(M), M["episode"].to_numpy(), rx.StateArrays.of(S), S["episode"].to_numpy(),
            supported_mask(S), rx.EventArrays.of(E), E["episode"].to_numpy(), CFG.deployment, CFG.physics)
    cols, counts = rl.relabel_run(*args)
    got = pd.DataFrame(cols)
    import pipeline.relabelstates as rs
    monkeypatch.setattr(rs, "_EXACT_NS", 2 * 80_000_000_000)  # two episodes of < 20 s per packing
    cols2, counts2 = rl.relabel_run(*args)
    pd.testing.assert_frame_equal(pd.DataFrame(cols2), got)
    assert all((counts2[k] == counts[k]).all() for k in counts)
    want = pd.concat([t.assign(episode=np.int64(e)) for e, t, _ in alone], ignore_index=True)[list(got.columns)]
    pd.testing.assert_frame_equal(got, want)
    assert list(counts["episode"]) == [e for e, _, _ in alone]
    for j, (_e, _t, summary) in enumerate(alone):
        assert {k: int(v[j]) for k, v in counts.items() if k != "episode"} == summary
    # not vacuous: episodes with estimates, switches and disagreements, and one without any
    assert (got.loc[got["episode"] == 3, "cause"] == "no_estimate").all()
    assert (got["relabel_mode"] >= 0).mean() > 0.5 and sum(s["online_switches"] for *_, s in alone) > 4
