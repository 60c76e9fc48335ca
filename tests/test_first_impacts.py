"""First impacts that the frames cannot resolve (``pipeline.reestimate``: ``liftoff``,
``kicks``, ``leadflight``), against the
simulator's truth (blob channel, fresh seeds: the episodes of test_support's batches).
The batch figures (first impacts found, short first flights apart) are printed by
benchmarks/bench_estimate.py."""

from __future__ import annotations

import numpy as np
import pytest

import test_reestimate as TR
from test_support import COLS, episode
from pipeline import reestimate as rx
from pipeline.reestimate.liftoff import bounced_in, heard_landing, heard_run, landing_time, liftoff_time
from pipeline.reestimate.records import Fit
from pipeline.reestimate.measurements import triangulate_detections
from pipeline.reestimate.track import Track
from pipeline.segments import IMPACT_BOUNCE, IMPACT_LIFTOFF


def _track(ep) -> Track:
    a = TR.estimate_inputs(ep, use_blobs=True)
    t0 = int(a["t_ns"][0])
    meas = triangulate_detections((a["t_ns"] - t0) * 1e-9, a["found"], a["uv"], a["calib"], a["params"])
    return Track(meas, (a["joints_t_ns"] - t0) * 1e-9, a["q_rad"], a["qd_radps"],
                 np.sort((a["mic_t_ns"] - t0) * 1e-9), a["params"])


def _found(est, t_s: float, tol_s: float = 0.003) -> bool:
    ev = est.impacts[~est.impacts["rejected"]]
    return bool(len(ev)) and float(np.min(np.abs(ev["t_ns"].to_numpy() * 1e-9 - t_s))) < tol_s


def test_a_lift_off_by_the_blade_predicts_the_heard_landing():
    """Palm probe 20 of seed 404: the ball rests on the blade until the blade decelerates
    away from it at 0.150 s, flies 16 ms (a fraction of a millimetre above the blade, far
    inside the frames' noise) and lands at 0.166 s, heard at 0.165 s. The measured joints
    show the lift-off (``liftoff_time`` within 2 ms of it) and predict the landing within
    3 ms (``landing_time``); the heard impact is found (a hop inside the contact epoch,
    rejected before), and the states stay within 1 cm of the truth. Before it the blade
    holds the ball: no lift-off in the first 0.1 s."""
    ep, est = episode("palm", 20, 404)
    tr = _track(ep)
    ti = ep.truth_impacts
    t_off = float(ti["t_s"][ti["kind"] == IMPACT_LIFTOFF][0])
    t1 = float(ti["t_s"][ti["kind"] == IMPACT_BOUNCE][0])
    rest = [k for k in tr.V if tr.t[k] < 0.12]
    s, w = float(np.median(tr.bs[rest])), float(np.median(tr.bw[rest]))
    got = liftoff_time(tr, s, w, 0.1, 0.2)
    assert abs(got - t_off) < 0.002, (got, t_off)
    assert abs(landing_time(tr, s, w, got) - t1) < 0.003
    assert heard_landing(tr, s, w, 0.0, 0.1) < 0.0
    assert _found(est, t1)
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    near = np.abs(ep.truth["t_s"] - t1) < 0.05
    assert err[near].max() < 0.01


def test_a_run_of_heard_impacts_at_the_start_is_a_bouncing_ball():
    """Palm probe 55 of seed 404 starts 1 cm above the blade, lands at 18 ms after two
    frames and hops 103, 88, 62 ms (1.3 cm and less): every microphone event was rejected
    and the whole episode one contact epoch. The run of heard impacts (``heard_run``) is the
    evidence: the first impact is found, and so are the hops after it."""
    ep, est = episode("palm", 55, 404)
    tr = _track(ep)
    assert heard_run(tr.t_mic, 0)
    bounces = ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE]
    assert all(_found(est, float(x)) for x in bounces[:4]), est.impacts.head(8)


def test_an_impact_heard_just_before_the_first_frame_is_found():
    """Palm probe 51 of seed 505: the ball hits the blade 0.7 ms after the first frame,
    heard 0.4 ms before it. The impact is found at the microphone's time (its flight
    before holds no row) and its event confirmed; the states after it are within 2 cm."""
    ep, est = episode("palm", 51, 505)
    t1 = float(ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE][0])
    assert t1 < 0.001 and _found(est, t1)
    first = est.impacts.iloc[0]
    assert first["source"] == rx.SOURCE_MIC_CONFIRMED and first["t_ns"] < est.t0_ns
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[:10].max() < 0.02


def test_a_ball_that_leaves_the_blade_bouncing_came_in_flying():
    """Catch probe 77 of seed 505 starts 4.9 cm above the blade, falling, and hits it at
    53.8 ms (|v_n| 1.18 m/s) after four frames whose blob points lie 0.8-2.4 cm above the
    blade (depth errors of up to 4.8 cm): they fit the blade as well as an arc, so the
    first epoch was a rest on the blade, kicked at the heard impact, and the row at t = 0
    was 5.8 cm from the truth (the one supported row over 5 cm in seed 505's batch). The
    arc after the impact leaves the blade at 0.82 m/s relative to it, with no lift-off by
    the blade before: a resting ball cannot (``liftoff.bounced_in``). The four frames are
    now the flight into the impact (within 4.5 cm; 4.2 cm measured), the impact is found.
    (A ball lifted off by the blade is no bounce: ``test_a_lift_off_by_the_blade_...``.)"""
    ep, est = episode("catch", 77, 505)
    tr = _track(ep)
    t1 = float(ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE][0])
    assert _found(est, t1)
    after = est.epochs[1]
    assert after.kind == rx.EPOCH_FLIGHT and abs(after.t_start_s - t1) < 0.003
    assert bounced_in(tr, Fit(after.t_ref_s, after.theta, after.cov), after.t_start_s, 0.0)
    st = est.states
    early = st["t_ns"].to_numpy() * 1e-9 < t1
    assert early.sum() == 4 and (st.loc[early, "epoch_kind"] == "flight").all()
    err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[early].max() < 0.045, err[early]


def test_the_first_epoch_takes_no_frame_of_the_fall_before_it():
    """Palm probe 77 of seed 3333 falls freely from 0.25 m for 0.10 s, five stereo frames,
    into its first impact (0.1012 s, heard at 0.1026): too few frames for a flight epoch,
    so the first epoch is the arc after the impact. Its span reaches ``edge_extrapolate_s``
    before its first frame, and each refit took the usable frames in that reach: it crept
    back 50 ms per refit over the whole fall, whose frames dragged the robust fit off the
    arc's own frames, and ``lead_flight`` then found a phantom impact at 0.020 s in that
    fit (``track_found``), the true impact taken as a second hit, the fall's frames
    rejected: a bridged row 17.6 cm off (the seed's worst; a session-12 headline seed,
    diagnosed after its run). A frame beyond the members at the episode's ends now joins
    only as a flight grows, while the fit predicts it (``segmentation._edge_members``):
    the fall is the flight into the heard impact, every row before it within 1.5 cm."""
    ep, est = episode("palm", 77, 3333)
    t1 = float(ep.truth_impacts["t_s"][0])
    assert abs(t1 - 0.1012) < 1e-3
    assert _found(est, t1)
    ev = est.impacts[~est.impacts["rejected"]]
    assert (ev["t_ns"].to_numpy() * 1e-9 > t1 - 0.003).all(), ev
    st = est.states
    t = st["t_ns"].to_numpy() * 1e-9
    err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    m = t < t1
    assert m.sum() >= 6 and err[m].max() < 0.015, err[m]
    assert (st.loc[m, "support"] == "measured").all()


@pytest.mark.parametrize("kind, e, seed, t_imp, before_cm", [("palm", 66, 1717, 0.0312, 5.1), ("palm", 64, 505, 0.0023, 4.7),
                                                              ("catch", 64, 505, 0.0030, 4.9), ("palm", 77, 505, 0.0428, 4.6),
                                                              ("palm", 89, 3131, 0.0890, 6.6)])
def test_a_short_first_flight_takes_its_velocity_from_the_impact_law(kind, e, seed, t_imp, before_cm):
    """The short flight before an episode's first impact, fitted to its one to three frames
    and the impact point, followed their depth noise: palm probe 66 of seed 1717 (two frames
    before an impact at 31 ms, 3.5 m/s: 1.7 m/s off, the first row 5.1 cm, measured: the
    seed's only supported row over 5 cm), palm 64 and catch 64 of seed 505 (one frame 2-3 ms
    before the impact, an exactly determined fit: 16-20 m/s off, 4.7 / 4.9 cm), palm 77 of
    505 (three frames with a common depth error: 1.1 m/s off, 4.6 cm; the flight into a kick,
    ``kicks``). The joint fit now gives such a flight the velocity the impact law, run
    backwards from the arc after the impact, says it had (``chains._law_prior``): every
    row before the impact within 1.5 cm of the truth, the impact found within 3 ms. Only
    from a neighbour its own frames resolve: palm probe 89 of seed 3131 (a headline seed of
    session 12, after its one run) has a short first flight whose impact lies 0.3 ms from the
    next event, the neighbour a hop without frames; the law from that hop put its first row
    6.6 cm off (0.9 cm with the free fit, now again)."""
    ep, est = episode(kind, e, seed)
    st = est.states
    t = st["t_ns"].to_numpy() * 1e-9
    err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    m = t < t_imp
    assert m.any()
    assert err[m].max() < 0.015, (err[m].max(), before_cm)
    assert _found(est, t_imp)


def _first_bounce(ep) -> float:
    return float(ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE][0])


def test_a_run_of_heard_impacts_counts_the_impacts_the_track_found():
    """Catch probe 34 of seed 8282 (a development seed of issue 10) hits the blade at 9.7 ms
    after one frame, heard at 9.8 ms, and hops: heard at 101.6 and 120.5 ms, the last the
    impact that ends the first contact epoch (matched to it by the track). The run of heard
    impacts (``heard_run``) counted only unmatched events, so it had none and the first
    impact was rejected; a matched event was heard all the same: the run holds, the first
    impact is found, and the states before it stay within 1 cm."""
    ep, est = episode("catch", 34, 8282)
    tr = _track(ep)
    t1 = _first_bounce(ep)
    assert _found(est, t1), est.impacts.head(4)
    j = int(np.argmin(np.abs(tr.t_mic - t1)))
    assert abs(tr.t_mic[j] - t1) < 0.002 and heard_run(tr.t_mic, j)
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[ep.truth["t_s"] < 0.1].max() < 0.01


def test_three_frames_before_a_heard_run_need_not_show_a_rest():
    """Palm probe 25 of seed 8282 starts 1.6 cm above the blade and lands at 46.6 ms (heard
    at 47.4) after three frames, then hops 8 mm and less, each heard: the whole episode is
    one contact epoch. Three frames were taken to show the ball resting, so the run of heard
    impacts at the start did not count, and the first two were rejected. The frames fit the
    arc into the heard event (chi^2 0.7) about as well as the blade (3.9): they do not show a
    rest (``kicks._rest_shown``), the first impact and the hop after it are found, and the
    states of the first 0.2 s stay within 1 cm (1.8 cm before)."""
    ep, est = episode("palm", 25, 8282)
    tr = _track(ep)
    t1 = _first_bounce(ep)
    bounces = ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE]
    assert all(_found(est, float(x)) for x in bounces[:2]), est.impacts.head(6)
    from pipeline.reestimate.contact import ContactSmoother
    from pipeline.reestimate.hops import fit_with_knots
    from pipeline.reestimate.kicks import _rest_shown

    t_m = float(tr.t_mic[0])
    lead = [int(k) for k in tr.V if tr.t[k] < t_m]
    region = [int(k) for k in tr.V if tr.t[k] >= t_m and tr.on[k]]
    assert len(lead) == 3 and abs(t_m - t1) < 0.002
    assert not _rest_shown(tr, lead, ContactSmoother(tr, region, t_m, float(tr.t[-1])), t_m, fit_with_knots)
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[ep.truth["t_s"] < 0.2].max() < 0.01


def test_a_long_rest_shows_the_ball_resting():
    """The other side of ``kicks._rest_shown``: a ball resting on the blade for 0.5 s before a
    heard event refuses every arc from its first frame onto the blade at the event (it
    would rise about 30 cm), so those frames show the rest. Catch probe 51 of seed 8282,
    whose ball lies within a centimetre of the blade throughout (hops of 8 mm and less),
    frames 0..0.5 s and a pretended event at 0.5 s."""
    from pipeline.reestimate.contact import ContactSmoother
    from pipeline.reestimate.hops import fit_with_knots
    from pipeline.reestimate.kicks import _rest_shown

    ep, _est = episode("catch", 51, 8282)
    tr = _track(ep)
    lead = [int(k) for k in tr.V if tr.t[k] < 0.5]
    region = [int(k) for k in tr.V if tr.t[k] >= 0.5 and tr.on[k]]
    assert len(lead) >= 25
    assert _rest_shown(tr, lead, ContactSmoother(tr, region, 0.5, float(tr.t[-1])), 0.5, fit_with_knots)


@pytest.mark.parametrize("kind, e", [("catch", 42), ("palm", 42)])
def test_an_unheard_impact_just_after_the_first_frame_is_found(kind, e):
    """Seed 8282: catch probe 42 hits the blade at 2.4 ms, palm probe 42 at 2.0 ms, both
    unheard, and the one frame before it lies within its noise on the arc after it (a frame
    2 ms before an impact is 5 mm from that arc). That arc, run backwards, meets the blade
    a few ms before the first frame, within two sigmas of its root
    (``leadflight.impact_before_first_frame``; palm 42's arc is the low hop that ``kicks``
    takes out of a first contact epoch): the ball left the blade there, at an impact the
    frames cannot place on either side of the first frame. It is found (``track_found``,
    within 10 ms: the figure's test), and the rows stay within 1.1 cm."""
    ep, est = episode(kind, e, 8282)
    t1 = _first_bounce(ep)
    assert t1 < 0.003
    assert _found(est, t1, 0.01), est.impacts.head(3)
    first = est.impacts.iloc[0]
    assert first["source"] == rx.SOURCE_TRACK_FOUND and not first["rejected"]
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[:20].max() < 0.011


@pytest.mark.parametrize("kind, e", [("palm", 22), ("catch", 49)])
def test_a_probe_started_on_a_rising_arc_gets_no_impact_before_it(kind, e):
    """Seed 8282: palm probe 22 and catch probe 49 start on arcs rising from the blade, whose
    roots lie 9 and 16 ms before the first frame, many sigmas of the root (the simulator
    starts a probe as if the ball had just left the blade; no impact in the episode until
    0.65 s and 1.01 s). ``impact_before_first_frame`` leaves them alone: no event before the
    first true impact."""
    ep, est = episode(kind, e, 8282)
    t1 = _first_bounce(ep)
    ev = est.impacts[~est.impacts["rejected"]]["t_ns"].to_numpy() * 1e-9
    assert t1 > 0.5 and ev.min() > t1 - 0.003, ev[:3]


def test_a_false_alarm_the_frames_fly_over_is_no_drop():
    """Palm probe 76 of seed 8181 starts on an arc 4-7 cm above the blade that lands at 198 ms
    (heard at 197.8); a false alarm at 101 ms, and the frames lie within the blade
    tolerance, so the first epoch was contact, and ``_before_contact`` took the false alarm
    for the drop onto the blade: the arc was put on the blade at 101 ms, the measured row
    at 0.1 s 5.5 cm from the truth (the one supported row over 5 cm of seed 8181's batch).
    One arc over 101 ms to 197.8 fits the frames better than the arc into it and a hop
    (``leadflight._flown_over``): the false alarm is rejected, the heard impact at 197.8 is
    the drop, every row of the first 0.2 s within 1 cm."""
    ep, est = episode("palm", 76, 8181)
    t1 = _first_bounce(ep)
    im = est.impacts
    fa = im[np.abs(im["mic_t_ns"].to_numpy() * 1e-9 - 0.101) < 0.001]
    assert len(fa) == 1 and bool(fa["rejected"].iloc[0])
    assert _found(est, t1)
    err = np.linalg.norm(est.states[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    assert err[ep.truth["t_s"] < 0.2].max() < 0.01
