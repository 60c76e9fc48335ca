"""How each re-estimated state is supported (pipeline.support), against the simulator's truth,
and that the later stages use only the supported ones.

The truth is the simulator's state at each frame time (the ``states`` rows are at the frame
times too); probe episodes start a few frames above the blade, so their first flight is
often too short to be an epoch of its own (``pipeline.leadflight``). Blob-channel runs
(no frames) keep the batch affordable; fresh seeds (not those of test_reestimate).
The heavy version of these figures is benchmarks/bench_estimate.py.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pandas as pd
import pytest

import test_reestimate as TR
from pipeline import reestimate as rx
from pipeline import support as sup
from pipeline.params import with_probe

SEED = 57
BLOBS = dataclasses.replace(TR.CFG, frames=False)
COLS = ["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]


def test_classify_marks_measured_bridged_and_extrapolated_rows():
    """Two epochs meeting at an event at 0.5 s: rows among the used measurements are
    measured, rows between the last measurement and the event bridged, rows before the
    first measurement of the episode (nothing on the far side) or too far from any
    extrapolated, rows outside every epoch none."""
    t = np.arange(0.0, 1.2, 0.05)
    epoch = np.where(t < 0.5, 0, 1)
    epoch[-1] = -1
    used = [t[[3, 4, 5, 6, 7]], t[[12, 13, 14, 18]]]  # 0.15..0.35 s and 0.6, 0.65, 0.7, 0.9 s
    s, gap = sup.classify(t, epoch, used, 0.025, 0.12)
    by_t = dict(zip(np.round(t, 2), s))
    assert by_t[0.0] == by_t[0.05] == by_t[0.1] == sup.EXTRAPOLATED   # before the first measurement
    assert by_t[0.2] == by_t[0.35] == sup.MEASURED
    assert by_t[0.4] == by_t[0.45] == sup.BRIDGED                      # before the event at 0.5 s
    assert by_t[0.5] == by_t[0.55] == sup.BRIDGED                      # after it, before 0.6
    assert by_t[0.8] == sup.BRIDGED                                    # a gap of 0.1 s inside the epoch
    assert by_t[0.95] == by_t[1.0] == sup.EXTRAPOLATED                # after the last measurement
    assert by_t[1.15] == sup.NONE
    assert np.isclose(gap[np.round(t, 2) == 0.05][0], 0.1) and np.isclose(gap[np.round(t, 2) == 0.45][0], 0.1)
    assert np.isclose(gap[np.round(t, 2) == 0.55][0], 0.05)
    assert np.isinf(gap[-1])


@functools.lru_cache(maxsize=None)
def _episode(kind: str, e: int):
    cfg = BLOBS if kind == "ordinary" else with_probe(BLOBS, kind)
    ep = TR.simulate(e, cfg, seed=SEED)
    try:
        est = rx.reestimate_episode(**TR.estimate_inputs(ep, use_blobs=True))
    except rx.EstimateError:
        est = None
    return ep, est


BATCH = [("palm", e) for e in range(14)] + [("catch", e) for e in range(14)] + [("ordinary", e) for e in range(6)]


def test_supported_states_are_within_5_cm_of_the_truth():
    """14 palm + 14 catch probes and 6 ordinary throws (blob channel): no measured or
    bridged state more than 5 cm from the truth at its time; the rows whose fits run
    beyond the measurements are marked extrapolated (measured: the worst supported row
    ~3 cm, almost every error above 5 cm among the extrapolated rows; they are < 1 %
    of the rows)."""
    worst, n_rows, n_sup, n_skipped = 0.0, 0, 0, 0
    for kind, e in BATCH:
        ep, est = _episode(kind, e)
        if est is None:
            n_skipped += 1  # a ball lost after a handful of frames: no state at all
            continue
        st = est.states
        assert set(st["support"]) <= set(sup.SUPPORT_KINDS)
        err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth[:, 1:4], axis=1)
        ok = sup.supported_mask(st)
        assert np.all(np.isfinite(err[ok]))
        worst = max(worst, float(err[ok].max()) if ok.any() else 0.0)
        n_rows += len(st)
        n_sup += int(ok.sum())
        # the gap is the time to a measurement: small where measured
        assert (st.loc[st["support"] == sup.MEASURED, "support_gap_s"] <= 1.5 / 60 + 1e-9).all()
        assert ((st["support"] == sup.NONE) == (st["epoch"] < 0)).all()
    assert worst <= 0.05, worst
    assert n_sup >= 0.98 * n_rows, (n_sup, n_rows)
    assert n_skipped <= 2


def test_first_impacts_of_short_first_flights_are_found():
    """The first true impact of each probe episode is found (a re-estimated event within
    10 ms), also when it comes less than 150 ms after the start; its microphone event is
    then confirmed, not rejected (measured on this batch: see the assertion's figures)."""
    found = {True: [], False: []}
    for kind, e in BATCH:
        if kind == "ordinary":
            continue
        ep, est = _episode(kind, e)
        imp = ep.truth_impacts[ep.truth_impacts[:, 5] == 0]
        if not len(imp):
            continue
        t1 = imp[0, 0]
        ok = False
        if est is not None:
            ev = est.impacts[~est.impacts["rejected"]]
            ok = bool(len(ev)) and float(np.min(np.abs(ev["t_ns"].to_numpy() * 1e-9 - t1))) < 0.01
        found[t1 < 0.15].append(ok)
    short, long_ = np.array(found[True]), np.array(found[False])
    assert len(short) >= 6 and len(long_) >= 6
    assert short.mean() >= 0.75 and long_.mean() >= 0.9, (short.mean(), len(short), long_.mean(), len(long_))


def test_relabel_uses_only_supported_states():
    """States marked extrapolated (here: moved 1 m off) never reach the relabelled
    features: those samples have no estimate; with ``extrapolated=True`` they do."""
    import test_relabel as R

    from pipeline import relabel as rl

    ep, est = _episode("ordinary", 0)
    modes = R.modes_table(ep)
    st = est.states.copy()
    t = st["t_ns"].to_numpy()
    cut = t[len(t) // 3]
    far = (t <= cut) & (st["epoch"] >= 0).to_numpy()
    st.loc[far, "support"] = sup.EXTRAPOLATED
    st.loc[far, "z_m"] += 1.0
    r = rl.relabel_episode(modes, st, est.impacts)
    m = modes["t_ns"].to_numpy() < cut - 20_000_000
    assert m.sum() > 10
    assert (r.table.loc[m, "relabel_mode"] == -1).all() and (r.table.loc[m, "cause"] == "no_estimate").all()
    later = modes["t_ns"].to_numpy() > cut + 50_000_000
    assert (r.table.loc[later, "relabel_mode"] >= 0).mean() > 0.95
    r2 = rl.relabel_episode(modes, st, est.impacts, params=rl.RelabelParams(extrapolated=True))
    assert (r2.table.loc[m, "relabel_mode"] >= 0).mean() > 0.95


def test_fit_stage_reads_only_supported_states():
    """ingest.fitstage takes the re-estimated states that are measured or bridged."""
    from ingest import fitstage

    ep, est = _episode("ordinary", 1)
    st = est.states.copy()
    st.insert(0, "episode", 1)
    st.insert(0, "run_id", "r")
    st.loc[st.index[:5], "support"] = sup.EXTRAPOLATED

    class _Ds:
        def derived_tables(self):
            return ["states"]

        def load(self, name):
            assert name == "states"
            return st

    got, source = fitstage._states(_Ds())
    assert source == "states" and len(got) == int(st["support"].isin(sup.SUPPORTED).sum())
    assert set(got["t_ns"]).isdisjoint(set(st["t_ns"].iloc[:5]))
    with pytest.raises(sup.SupportError, match="dpp estimate again"):
        sup.supported_states(st.drop(columns=["support"]))


def test_report_errors_compare_the_same_samples():
    """The report's error table: both estimators on the samples where both have a usable
    row (observer valid, re-estimate measured or bridged), with each one's own count, and
    a breakdown by kind of run and epoch kind."""
    from reports import tables as T

    t = np.arange(120) * 16_666_667
    truth = pd.DataFrame({"run_id": "r", "episode": 0, "t_ns": t, "x_m": 0.6, "y_m": 0.0, "z_m": 0.5,
                          "vx_mps": 0.0, "vy_mps": 0.0, "vz_mps": 0.0})
    obs = truth.copy()
    obs["valid"] = np.arange(120) >= 20          # the observer locks on after 20 frames
    obs["z_m"] += 0.01
    st = truth.copy()
    st["z_m"] += 0.002
    st["support"] = np.where(np.arange(120) < 10, sup.EXTRAPOLATED, sup.MEASURED)
    st.loc[st.index[:10], "z_m"] += 1.0           # extrapolated: far off, and left out
    st["epoch_kind"] = np.where(np.arange(120) < 60, "flight", "contact")
    es = T.estimate_errors(truth, {"online observer": obs, "re-estimated": st}, None, run_kinds={"r": "probe palm"})
    s = es.summary.set_index("estimator")
    assert (s["samples"] == 100).all()
    assert s.loc["online observer", "own_samples"] == 100 and s.loc["re-estimated", "own_samples"] == 110
    assert np.isclose(s.loc["re-estimated", "pos_rmse_m"], 0.002) and np.isclose(s.loc["online observer",
                                                                                        "pos_rmse_m"], 0.01)
    b = es.breakdown
    assert set(b["by"]) == {"run kind", "epoch kind"}
    assert set(b.loc[b["by"] == "epoch kind", "group"]) == {"flight", "contact"}
    fl = b[(b["by"] == "epoch kind") & (b["group"] == "flight")]
    assert (fl["samples"] == 40).all()
    assert (b.loc[b["by"] == "run kind", "group"] == "probe palm").all()
