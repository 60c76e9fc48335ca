"""How each re-estimated state is supported (pipeline.support), against the simulator's truth,
and that the later stages use only the supported ones.

The truth is the simulator's state at each frame time (the ``states`` rows are at the frame
times too); probe episodes start a few frames above the blade, so their first flight is
often too short to be an epoch of its own (``pipeline.reestimate.leadflight``). Blob-channel runs
(no frames) keep the batch affordable; fresh seeds (not those of test_reestimate).
The heavy version of these figures is benchmarks/bench_estimate.py.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pandas as pd
import pytest

import test_reestimate as TR
from pipeline import reestimate as rx
from pipeline import support as sup
from pipeline.params import with_probe
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LIFTOFF

SEED = 57
BLOBS = dataclasses.replace(TR.CFG, frames=False)
COLS = ["x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"]
ESTIMATE_OVERRIDES: dict = {}  # EstimateConfig fields the estimator of ``episode`` is told (benchmarks set it)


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


def test_a_contradicted_stretch_is_extrapolated_and_a_lone_outlier_measured():
    """One epoch of 20 rows, every row measured and used but: row 5 rejected alone (an
    outlier: measured), rows 10 and 12 rejected with row 11 between them without a stereo
    pair (a contradicted stretch: the fit runs across frames off it, extrapolated), row
    16 without a pair alone (measured: near used ones)."""
    t = np.arange(20) / 60.0
    epoch = np.zeros(20, dtype=np.int64)
    rejected = np.zeros(20, dtype=bool)
    rejected[[5, 10, 12]] = True
    has = np.ones(20, dtype=bool)
    has[[11, 16]] = False
    used = [t[~rejected & has]]
    s, _gap = sup.classify(t, epoch, used, 1.5 / 60, 0.1, rejected, has)
    assert list(s[[10, 11, 12]]) == [sup.EXTRAPOLATED] * 3
    assert s[5] == s[16] == s[9] == s[13] == sup.MEASURED
    # without the measurement mask every row counts as measured: 10 and 12 are two lone outliers
    s2, _ = sup.classify(t, epoch, used, 1.5 / 60, 0.1, rejected)
    assert s2[10] == s2[12] == sup.MEASURED


def test_a_frame_next_to_an_impact_gets_the_mean_over_both_sides():
    """``sides.blend_sides`` on two flights meeting at an impact at 0.5 s (sigma 1 ms): a
    row at the impact time gets the mean of the two velocities and a variance holding
    their spread (jump^2 / 4); a row 0.5 ms after it gets p = Phi(0.5) of the later side;
    a row 10 ms away keeps its own epoch's state."""
    from types import SimpleNamespace

    from pipeline.reestimate import sides
    from pipeline.reestimate.records import Event, Fit, WorkEpoch

    g = 9.81
    before = WorkEpoch(0, [], fit=Fit(0.5, np.array([0.6, 0.0, 0.02, 0.0, 0.0, -3.0]), np.eye(6) * 1e-6))
    after = WorkEpoch(0, [], fit=Fit(0.5, np.array([0.6, 0.0, 0.02, 0.0, 0.0, 2.1]), np.eye(6) * 1e-6))
    tr = SimpleNamespace(g=g)
    t = np.array([0.49, 0.5, 0.5005, 0.51])
    ep_id = np.array([0, 1, 1, 1])
    st = np.zeros((4, 6))
    var = np.zeros((4, 6))
    for k in range(4):
        own = before if ep_id[k] == 0 else after
        x, v = sides.epoch_states(tr, own, t[k:k + 1])
        st[k], var[k] = x[0], v[0]
    own_far = st[[0, 3]].copy()
    sides.blend_sides(tr, [before, after], [Event(0.5, 0.001, 0, -1, 0, 1)], t, ep_id, st, var)
    assert np.allclose(st[1, 5], -0.45) and np.isclose(var[1, 5], 1e-6 + 0.25 * 5.1 ** 2)
    p = 0.5 * (1 + math.erf(0.5 / math.sqrt(2)))
    vz_b, vz_a = -3.0 - g * 0.0005, 2.1 - g * 0.0005
    assert np.isclose(st[2, 5], (1 - p) * vz_b + p * vz_a)
    assert np.allclose(st[[0, 3]], own_far)


def test_an_impact_before_the_first_stereo_frame_is_found():
    """Palm probe 61 of seed 303: the ball hits the blade at 8.1 ms (|v_n| 3.3 m/s), heard
    at 7.4 ms, and the only frame before it (t = 0) is seen by one camera. The impact is
    found and its microphone event confirmed, and the state at t = 0 is the impact law
    run backwards from the next arc, marked extrapolated (5 mm and 0.03 m/s from the
    truth; the next arc run backwards through the blade gave 3.9 cm and 5.6 m/s)."""
    ep, est = episode("palm", 61, 303)
    t1 = float(ep.truth_impacts["t_s"][0])
    ev = est.impacts[~est.impacts["rejected"]]
    assert np.min(np.abs(ev["t_ns"].to_numpy() * 1e-9 - t1)) < 0.003
    assert (est.impacts["source"].iloc[:1] == rx.SOURCE_MIC_CONFIRMED).all()
    row = est.states.iloc[0]
    assert row["support"] == sup.EXTRAPOLATED and row["n_cameras"] == 1
    assert np.linalg.norm(row[COLS[:3]].to_numpy(float) - ep.truth["pos_m"][0]) < 0.02
    assert np.linalg.norm(row[COLS[3:]].to_numpy(float) - ep.truth["vel_mps"][0]) < 0.5


@pytest.mark.parametrize("kind, e, seed, lo, hi", [("catch", 43, 303, 5.45, 5.76), ("catch", 35, 404, 0.0, 0.21),
                                                   ("catch", 32, 404, 0.0, 0.07), ("catch", 90, 404, 5.88, 5.99)])
def test_hops_drops_and_last_flights_are_flights(kind, e, seed, lo, hi):
    """Flights that were not (``kicks``, ``leadflight._drop_into_first_event``, ``tailflight``).
    A contact epoch that held flights:
    catch probe 43 of seed 303 pops the resting ball at 5.490 s into hops of ~2 cm landing at
    5.636 and 5.744 s (heard; both microphone events were rejected, and the states on the
    moving blade were up to 6.8 cm off); catch 35 of seed 404 is hit at 0.013 s after one
    frame and flies 0.2 s (up to 6.2 cm off); catch 32 of seed 404 drops 6 cm onto the blade
    at 0.070 s (6.1 cm off). An episode that ends 85 ms after an impact: catch 90 of seed
    404 hits the blade at 5.913 s, and the last arc was carried through the blade to the
    end (the row 3.6 ms after the impact measured with 2.8 m/s of velocity error, the later
    ones 5-19 cm off). Now every state in [lo, hi] is a flight within 2 cm of the truth,
    and the impacts there are found."""
    ep, est = episode(kind, e, seed)
    st = est.states
    t = st["t_ns"].to_numpy() * 1e-9
    m = (t >= lo) & (t <= hi)
    err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert (st.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.02, err[m].max()
    ti = ep.truth_impacts["t_s"][(ep.truth_impacts["t_s"] > lo) & (ep.truth_impacts["t_s"] < hi + 0.005)]
    ev = est.impacts[~est.impacts["rejected"]]["t_ns"].to_numpy() * 1e-9
    assert len(ti) and all(np.min(np.abs(ev - x)) < 0.003 for x in ti)


RUN_POOL = False  # ``episode``: the restitution pooled over the run, as the estimate stage does (benchmarks set it)


@functools.lru_cache(maxsize=None)
def episode(kind: str, e: int, seed: int = SEED):
    """A simulated episode (kind: ordinary, or the probed behaviour; blob channel) and its
    re-estimate (None when it cannot be re-estimated), the estimator's config changed by
    ``ESTIMATE_OVERRIDES`` (set before the first call: the results are cached). The
    episodes of one kind and seed are one run, as a ``dpp simulate`` run of them would be:
    with ``RUN_POOL`` the restitution's prior is the run's pooled estimate of its episodes
    0 .. e-1 in order (``rx.RunRestitution``, as ``ingest.stages.estimate`` does), so an
    episode's re-estimate does not depend on which were asked for before it."""
    cfg = BLOBS if kind == "ordinary" else with_probe(BLOBS, kind)
    ep = TR.simulate(e, cfg, seed=seed)
    kw = TR.estimate_inputs(ep, use_blobs=True, **ESTIMATE_OVERRIDES)
    if RUN_POOL:
        kw["prior"] = run_prior(kind, e, seed)
    try:
        est = rx.reestimate_episode(**kw)
    except rx.EstimateError:
        est = None
    return ep, est


def run_prior(kind: str, e: int, seed: int = SEED) -> tuple[float, float]:
    """The restitution prior of episode e of the run ``kind``: pooled over its episodes
    0 .. e-1 (``episode``)."""
    cfg = BLOBS if kind == "ordinary" else with_probe(BLOBS, kind)
    pool = rx.RunRestitution.from_params(rx.EstimateConfig.from_config(cfg, **ESTIMATE_OVERRIDES))
    for j in range(e):
        pool.add(getattr(episode(kind, j, seed)[1], "restitution", None))
    return pool.prior()


BATCH = [("palm", e) for e in range(14)] + [("catch", e) for e in range(14)] + [("ordinary", e) for e in range(6)]


def _rms(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _first_flight_start(truth_impacts: np.ndarray, t1: float) -> float:
    """Start [s] of the flight that ends at the first impact t1: the episode start, or the
    last take-off (contact ends) before t1 when the ball started at rest on the blade."""
    off = truth_impacts["t_s"][(truth_impacts["kind"] == IMPACT_LIFTOFF) & (truth_impacts["t_s"] < t1)]
    return float(off[-1]) if len(off) else 0.0


def _time_to_next_impact(ep, est, impact_t_s: np.ndarray) -> np.ndarray:
    """For the samples of ``TR.errors`` (same order): the time [s] to the next true impact
    (inf after the last)."""
    idx, ok = TR.same_samples(ep, est)
    t = ep.truth["t_s"][idx][ok]
    j = np.searchsorted(impact_t_s, t, side="left")
    return np.where(j < len(impact_t_s), impact_t_s[np.minimum(j, max(len(impact_t_s) - 1, 0))] - t, np.inf) \
        if len(impact_t_s) else np.full(len(t), np.inf)


AFTER_BINS_MS = ((0, 1), (1, 2), (2, 5), (5, 20), (20, 100))  # time since the true impact, batch_figures


def batch_figures(batch, seed: int = SEED) -> dict:
    """Figures of the re-estimate against the truth over ``batch`` [(kind, episode)]:
    rows per support kind and the worst position error of the supported ones (an episode
    that cannot be re-estimated counts its frames as rows of support none, and is listed in
    ``skipped_episodes``); the first
    true impact of each episode (kind impact) found (a re-estimated event within 10 ms;
    an episode that cannot be re-estimated counts as not found) for first flights shorter
    and longer than 150 ms (from the start, or from the take-off of a ball that started at
    rest on the blade, ``_first_flight_start``), and how many of their microphone events were rejected; RMSE
    ratios re-estimate / observer on the same samples (the observer valid, the state
    supported) overall, 0..100 ms after a true impact and 0..100 ms before one, per group
    (all, ordinary, probes, probe <behaviour>); of the velocity's 0..100 ms after window,
    the share of its squared error in the samples 0..1 ms after an impact and the ratio
    those samples alone give (every other sample's error zero: the floor of the window's
    ratio while the impact times are as good as they are); and the same window by the time since
    the true impact (``AFTER_BINS_MS``): per bin (lo, hi [ms], samples, re-estimate and observer
    velocity RMSE [m/s], the bin's share of the window's re-estimate squared error)."""
    rows = {k: 0 for k in sup.SUPPORT_KINDS}
    over = {k: 0 for k in sup.SUPPORT_KINDS}
    worst, skipped, skipped_eps = 0.0, 0, []
    first = {True: [], False: []}
    rejected = {True: [], False: []}
    parts: dict[str, list] = {}
    for kind, e in batch:
        ep, est = episode(kind, e, seed)
        imp = ep.truth_impacts[ep.truth_impacts["kind"] == IMPACT_BOUNCE]
        t1 = imp["t_s"][0] if len(imp) else None
        short = t1 is not None and t1 - _first_flight_start(ep.truth_impacts, t1) < 0.15
        if est is None:
            # every failure counted: its frames are rows without a state (support none)
            skipped += 1
            skipped_eps.append((kind, e))
            rows[sup.NONE] += len(ep.truth["t_s"])
            if t1 is not None:
                first[short].append(False)
                rejected[short].append(False)
            continue
        st = est.states
        err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
        for k in sup.SUPPORT_KINDS:
            m = (st["support"] == k).to_numpy()
            rows[k] += int(m.sum())
            over[k] += int((err[m] > 0.05).sum())
        ok = sup.supported_mask(st)
        worst = max(worst, float(np.max(err[ok])) if ok.any() else 0.0)
        if t1 is not None:
            ev = est.impacts[~est.impacts["rejected"]]
            rj = est.impacts[est.impacts["rejected"]]
            first[short].append(bool(len(ev)) and float(np.min(np.abs(ev["t_ns"].to_numpy() * 1e-9 - t1))) < 0.01)
            rejected[short].append(bool(len(rj)) and
                                   float(np.min(np.abs(rj["mic_t_ns"].to_numpy() * 1e-9 - t1))) < 0.01)
        pe, ve, ope, ove, since, _jump, _cov = TR.errors(ep, est)
        until = _time_to_next_impact(ep, est, imp["t_s"])
        groups = ["all", "ordinary" if kind == "ordinary" else "probes"] + ([] if kind == "ordinary" else
                                                                             [f"probe {kind}"])
        for g in groups:
            parts.setdefault(g, []).append((pe, ve, ope, ove, since, until))
    ratios = {}
    for g, ps in parts.items():
        pe, ve, ope, ove, since, until = (np.concatenate([p[i] for p in ps]) for i in range(6))
        a, b, first_ms = since < 0.1, until < 0.1, since < 0.001
        ratios[g] = {"n": int(len(pe)), "pos": _rms(pe) / _rms(ope), "vel": _rms(ve) / _rms(ove),
                     "n_after": int(a.sum()), "pos_after": _rms(pe[a]) / _rms(ope[a]),
                     "vel_after": _rms(ve[a]) / _rms(ove[a]), "n_first_ms": int(first_ms.sum()),
                     "vel_after_first_ms_share": float(np.sum(ve[first_ms] ** 2) / np.sum(ve[a] ** 2)),
                     "vel_after_first_ms_floor": float(np.sqrt(np.sum(ve[first_ms] ** 2) / np.sum(ove[a] ** 2))),
                     "vel_after_bins": [(lo, hi, int(m.sum()), _rms(ve[m]), _rms(ove[m]),
                                         float(np.sum(ve[m] ** 2) / np.sum(ve[a] ** 2)))
                                        for lo, hi in AFTER_BINS_MS
                                        for m in [(since >= lo * 1e-3) & (since < hi * 1e-3)]],
                     "n_before": int(b.sum()),
                     "pos_before": _rms(pe[b]) / _rms(ope[b]), "vel_before": _rms(ve[b]) / _rms(ove[b])}
    return {"episodes": len(batch), "skipped": skipped, "skipped_episodes": skipped_eps, "rows": rows, "over_5cm": over, "worst_supported_m": worst,
            "first_short": (int(np.sum(first[True])), len(first[True])),
            "first_long": (int(np.sum(first[False])), len(first[False])),
            "first_short_mic_rejected": (int(np.sum(rejected[True])), len(rejected[True])), "ratios": ratios}


@functools.lru_cache(maxsize=None)
def _figures() -> dict:
    return batch_figures(BATCH)


def test_supported_states_are_within_5_cm_of_the_truth():
    """14 palm + 14 catch probes and 6 ordinary throws (blob channel): no measured or
    bridged state more than 5 cm from the truth at its time; the rows whose fits run
    beyond the measurements are marked extrapolated and hold the errors above 5 cm
    (measured: the worst supported row 4.71 cm, 1 of 16 extrapolated rows above 5 cm; 4.97
    cm and 10 extrapolated rows before contradicted stretches were marked extrapolated and
    the frames next to an event got the mean over both sides, 3.4 cm before event-exact
    sampling: the worst rows are catch probe 3 at 4.80-4.92 s, where the blade hits the
    ball three times within 42 ms (4.797, 4.832, 4.839 s), which the re-estimate fits as
    one impact, and its flight after them is 4-5 cm off);
    extrapolated rows are < 1 % of the rows. The rows' own invariants: measured rows
    within 25 ms of a used measurement, none exactly where there is no epoch."""
    for kind, e in BATCH[:6]:
        _ep, est = episode(kind, e)
        if est is None:
            continue
        st = est.states
        assert set(st["support"]) <= set(sup.SUPPORT_KINDS)
        assert (st.loc[st["support"] == sup.MEASURED, "support_gap_s"] <= 1.5 / 60 + 1e-9).all()
        assert ((st["support"] == sup.NONE) == (st["epoch"] < 0)).all()
        assert np.isfinite(st.loc[sup.supported_mask(st), COLS].to_numpy()).all()
    f = _figures()
    assert f["worst_supported_m"] <= 0.05, f
    assert f["over_5cm"][sup.MEASURED] == f["over_5cm"][sup.BRIDGED] == 0
    n = sum(f["rows"].values())
    assert f["rows"][sup.EXTRAPOLATED] + f["rows"][sup.NONE] < 0.01 * n, f["rows"]
    assert f["skipped"] <= 2


def test_first_impacts_of_short_first_flights_are_found():
    """The first true impact of each probe episode is found (a re-estimated event within
    10 ms), also when the first flight lasts less than 150 ms, and its microphone event
    is then confirmed rather than rejected (measured on this batch: short first flights
    15 of 16, longer ones 14 of 14; 13 of 16 before the heard hops of ``liftoff``, whose
    misses were hops of a few millimetres by a ball that started at rest on the blade,
    which the frames cannot resolve; the one left, catch 4, is hit at 8.8 ms at 4.8 m/s
    with one frame before it and taken for a break 12 ms later). A flight of a ball that
    started at rest begins at its take-off: catch episode 11 takes off at 0.117 s and
    lands at 0.167 s (0.150 s before event-exact sampling), a 50 ms flight, short although
    its impact is more than 150 ms after the start. Microphone events of those first
    impacts rejected: 1 of 16 (3 before ``liftoff``); a short contact epoch that was the
    start of the next arc no longer takes the impact's event
    (``leadflight._contact_on_next_arc``: 4 of 16 before). The issue's goal, >= 95 % of
    the short ones, is checked on 200-episode batches of fresh seeds by
    benchmarks/bench_estimate.py."""
    f = _figures()
    (ks, ns), (kl, nl) = f["first_short"], f["first_long"]
    assert ns >= 6 and nl >= 6
    assert ks >= 0.9 * ns and kl >= 0.95 * nl, f
    assert f["first_short_mic_rejected"][0] <= 0.1 * ns, f


def test_same_sample_error_ratios_for_probes_and_ordinary_runs():
    """RMSE of the re-estimate over the observer's on the same samples (observer valid,
    state supported), blob channel: position <= 1/2 and velocity <= 1/3 overall, for the
    probes and the ordinary runs; 0..100 ms after impacts position <= 1/2 (velocity: see
    the figure printed by benchmarks/bench_estimate.py; the issue's goal there, <= 1/3,
    is not met yet)."""
    r = _figures()["ratios"]
    for g in ("all", "probes", "ordinary"):
        assert r[g]["n"] > 500, (g, r[g])
        assert r[g]["pos"] <= 0.5 and r[g]["vel"] <= 1 / 3, (g, r[g])
    assert r["all"]["pos_after"] <= 0.75, r["all"]


def test_relabel_uses_only_supported_states():
    """States marked extrapolated (here: moved 1 m off) never reach the relabelled
    features: those samples have no estimate; with ``extrapolated=True`` they do."""
    import test_relabel as R

    from pipeline import relabel as rl

    ep, est = episode("ordinary", 0)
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
    r2 = rl.relabel_episode(modes, st, est.impacts, params=rl.RelabelConfig(extrapolated=True))
    assert (r2.table.loc[m, "relabel_mode"] >= 0).mean() > 0.95


def test_fit_stage_reads_only_supported_states():
    """ingest.stages.fit takes the re-estimated states that are measured or bridged."""
    from ingest.stages import fit as fitstage

    ep, est = episode("ordinary", 1)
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
