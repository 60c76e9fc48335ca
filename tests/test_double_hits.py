"""Flights the re-estimate used to hide in an arc or on the blade, found on the fresh seeds
909, 1010 and 1111 (the batches of benchmarks/bench_estimate.py --only 2b, where they were
the supported rows more than 5 cm from the truth), and episodes it could not re-estimate at
all; against the simulator's truth (blob channel).

* a double hit (``doublehits``): a low hop of a millimetre or two after an impact, then the
  rising blade hits the ball hard 30-40 ms later; the second hit was heard and its
  microphone event rejected, the arc after it fitted through the hop's frames;
* a hop whose landing the microphone missed (``hops._unheard_hop``): folded into the
  contact epoch after the first landing;
* a hop cut by the episode's end (the same, the last epoch): the ball flew up from its
  landing with no later event, and was put on the blade;
* a ball falling past the blade, seen by both cameras only at the start and the end
  (``segmentation._lone_arc``): no epoch was found, so the episode had no estimate.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pipeline import support as sup
from pipeline.segments import IMPACT_BOUNCE
from test_support import COLS, episode


def _window(ep, est, lo: float, hi: float):
    """Rows in [lo, hi] [s]: (mask, position errors [m] of all rows)."""
    st = est.states
    t = st["t_ns"].to_numpy() * 1e-9
    err = np.linalg.norm(st[COLS[:3]].to_numpy() - ep.truth["pos_m"], axis=1)
    return (t >= lo) & (t <= hi), err


def _impacts_found(ep, est, lo: float, hi: float, tol_s: float = 0.003) -> list:
    """Each true impact in [lo, hi]: a re-estimated (not rejected) event within tol_s."""
    ti = ep.truth_impacts["t_s"][(ep.truth_impacts["kind"] == IMPACT_BOUNCE) & (ep.truth_impacts["t_s"] >= lo)
                                 & (ep.truth_impacts["t_s"] <= hi)]
    ev = est.impacts[~est.impacts["rejected"]]["t_ns"].to_numpy() * 1e-9
    return [bool(len(ev)) and float(np.min(np.abs(ev - x))) < tol_s for x in ti]


@pytest.mark.parametrize("e, lo, hi, hits", [(40, 3.46, 3.62, (3.4669, 3.5086)), (34, 3.46, 3.60, (3.4729, 3.5061))])
def test_a_double_hit_is_a_hop_and_a_new_arc(e, lo, hi, hits):
    """Catch probes 40 and 34 of seed 909: impacts at 3.4669 / 3.4729 s (|v_n| 0.62 / 0.48
    m/s, the ball leaves at 0.27 / 0.15 m/s: a hop of 1-4 mm) and 42 / 33 ms later at
    3.5086 / 3.5061 s (1.19 m/s: the blade throws it at 1.9 m/s), both heard. The second
    microphone event was rejected and the arc after the hit fitted through the hop's two
    frames: rows up to 6.3 / 5.4 cm off, measured (the worst supported rows of the batch).
    Now both hits are impacts with their microphone events confirmed and every row of the
    window is a flight within 2 cm of the truth (0.2-0.3 cm measured)."""
    ep, est = episode("catch", e, 909)
    m, err = _window(ep, est, lo, hi)
    assert (est.states.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.02, err[m].max()
    assert all(_impacts_found(ep, est, hits[0] - 0.001, hits[1] + 0.001))
    heard = est.impacts[est.impacts["source"] == "mic_confirmed"]["t_ns"].to_numpy() * 1e-9
    assert all(np.min(np.abs(heard - h)) < 0.003 for h in hits)


def test_a_hop_whose_landing_was_not_heard_is_a_flight():
    """Catch probe 28 of seed 1010 lands at 0.524 s (1.82 m/s), hops 4.6 cm high and lands
    again at 0.728 s (0.72 m/s) unheard (the microphone misses 2 % of impacts), then hops at 0.810 s
    (heard). The hop was folded into the contact epoch after the landing (no heard event
    ends it, and one arc to the next heard event does not fit): the state was put on the
    blade, 5.4-6.1 cm below the ball, measured. Now the frames give the hop's landing
    (where the arc from the blade meets it again) and the whole stretch is flights within
    2 cm (0.1-0.4 cm measured); each of the three impacts is found within 3 ms."""
    ep, est = episode("catch", 28, 1010)
    m, err = _window(ep, est, 0.52, 0.86)
    assert (est.states.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.02, err[m].max()
    found = _impacts_found(ep, est, 0.5, 0.86)
    assert len(found) == 3 and all(found), found
    unheard = est.impacts[(est.impacts["source"] == "track_found")]["t_ns"].to_numpy() * 1e-9
    assert np.min(np.abs(unheard - 0.7278)) < 0.005


@pytest.mark.parametrize("e, seed, t_land", [(75, 1010, 5.9028), (73, 1111, 5.8128)])
def test_a_hop_cut_by_the_episodes_end_is_a_flight(e, seed, t_land):
    """Catch probe 75 of seed 1010 (73 of 1111) lands at 5.903 s (5.813 s) and flies up
    again at 0.89 m/s (0.88 m/s); the episode ends at 5.983 s before it comes down. With no
    event after the landing, the rows after it were a contact epoch on the blade, up to
    5.7 cm (5.0 cm) below the ball, measured. Now they are a flight within 2 cm (1.0-1.4
    cm measured), and the landing is found."""
    ep, est = episode("catch", e, seed)
    m, err = _window(ep, est, t_land + 0.005, 10.0)
    assert m.sum() >= 4
    assert (est.states.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.02, err[m].max()
    assert all(_impacts_found(ep, est, t_land - 0.001, t_land + 0.001))


@pytest.mark.parametrize("kind, e, seed", [("palm", 41, 909), ("catch", 85, 909), ("palm", 16, 1010)])
def test_a_ball_falling_past_the_blade_is_one_arc(kind, e, seed):
    """Palm 41 and catch 85 of seed 909, palm 16 of seed 1010: the probe's ball starts 5-7 cm
    above the blade beside its edge and falls past it (no impact), seen by both cameras in
    2-3 frames at the start and 2-5 at the end (4-8 stereo frames in 12-17). No epoch was
    found and the episode could not be re-estimated (``EstimateError``), so its rows were
    missing from every figure. Now one arc holds them: every row is supported and within
    3 cm of the truth (2.8 cm measured), and no impact is made up."""
    ep, est = episode(kind, e, seed)
    assert est is not None
    assert len(ep.truth_impacts["t_s"]) == 0
    st = est.states
    ok = sup.supported_mask(st)
    assert ok.all() and (st["epoch_kind"] == "flight").all()
    _m, err = _window(ep, est, 0.0, 10.0)
    assert err.max() < 0.03, err.max()
    assert not (~est.impacts["rejected"]).any()


def test_a_double_hit_heard_first_is_an_arc_and_a_hop():
    """Catch probe 47 of seed 1515 (found by an independent review, 2026-12-17): the ball
    falls onto the blade at 1.6034 s (|v_n| 1.24 m/s, heard), hops a centimetre and is hit
    again 35 ms later at 1.6388 s (2.80 m/s, not heard). The track found the second hit; the
    first one's microphone event was rejected, and the arc of 0.45 s into the pair, put on
    the blade at the second hit, was bent 0.11 m/s off and ran 5.1 cm off the truth at its
    last frame (measured: the only supported row over 5 cm in the seed's 240 episodes; 1.8
    cm already at 1.30 s). Now the arc ends at the heard hit, a hop from there to the
    second: both hits found within 3 ms, the first heard, every row from 1.16 s to 1.75 s a
    flight within 1 cm of the truth (0.2 cm measured)."""
    ep, est = episode("catch", 47, 1515)
    m, err = _window(ep, est, 1.16, 1.75)
    assert (est.states.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.01, err[m].max()
    assert all(_impacts_found(ep, est, 1.60, 1.64))
    heard = est.impacts[est.impacts["source"] == "mic_confirmed"]["t_ns"].to_numpy() * 1e-9
    assert np.min(np.abs(heard - 1.6034)) < 0.003


def test_an_unheard_first_hit_before_heard_ones_ends_the_arc_at_its_own_root():
    """Catch probe 34 of seed 1111: the ball falls onto the blade at 3.486 s (|v_n| 1.13 m/s,
    NOT heard: the microphone misses 2 %) and hops on it, hit at 3.5263 (heard), 3.5369
    (heard) and 3.5421 s (heard), four hits in 56 ms; the track found the last. The rule for a
    double hit heard first put the 0.45 s arc into them on the blade at the first heard event
    (3.5246 s), 39 ms after the ball truly met it: the arc ran up to 5.9 cm off, two measured
    rows over 5 cm (the seed's only ones). The arc's own blade root (the robust arc of the
    frames before a cut, meeting the blade: ``doublehits._own_roots``) is now a candidate
    first hit too, taken with more evidence than a heard one: the arc ends at 3.49 s and a
    hop goes from there to the found hit; every row from 3.30 s to 3.56 s within 2.5 cm (0.7-
    0.9 cm on the arc), the first hit found within 6 ms (unheard: the frames' root)."""
    ep, est = episode("catch", 34, 1111)
    m, err = _window(ep, est, 3.30, 3.56)
    assert (est.states.loc[m, "epoch_kind"] == "flight").all()
    assert err[m].max() < 0.025, err[m].max()
    assert all(_impacts_found(ep, est, 3.485, 3.487, tol_s=0.006))


def test_a_hop_the_joint_fit_collapses_is_merged_into_one_impact():
    """The double-hit rules split a flight only at hits ``MIN_DOUBLE_S`` apart, but the
    joint fit retimes the events afterwards and may put the two less than that apart or out
    of time order (palm probe 89 of seed 3131 on branch est10-mirror: its first flight
    ended 0.3 ms after the heard hit that should have followed it, across a hop of negative
    length). ``merge_collapsed_hops`` turns such a hop and its two events into one impact:
    the heard one is kept, the other's microphone event freed, the later epochs' indices
    (events and hop points) moved down; a hop of normal length is left alone."""
    from pipeline.reestimate.doublehits import MIN_DOUBLE_S, merge_collapsed_hops
    from pipeline.reestimate.params import EPOCH_CONTACT, EPOCH_FLIGHT, KIND_HOP, KIND_IMPACT
    from pipeline.reestimate.records import Event, WorkEpoch

    def fl(hop=False):
        return WorkEpoch(EPOCH_FLIGHT, [], hop=hop, ok=True)

    epochs = [fl(), fl(hop=True), fl(), fl(hop=True), fl(), WorkEpoch(EPOCH_CONTACT, [])]
    bnds = [Event(0.08966, 2e-4, KIND_IMPACT, -1, 0, 1), Event(0.08932, 8e-4, KIND_IMPACT, 0, 1, 2),
            Event(0.30, 1e-3, KIND_IMPACT, 1, 2, 3), Event(0.30 + 3 * MIN_DOUBLE_S, 1e-3, KIND_IMPACT, 2, 3, 4),
            Event(0.60, 1e-3, KIND_IMPACT, 3, 4, 5)]
    spans = [(0.0, 0.08966), (0.08966, 0.08932), (0.08932, 0.30), (0.30, 0.306), (0.306, 0.60), (0.60, 1.0)]
    points = [Event(0.8, 1e-3, KIND_HOP, 4, 5, 5)]
    used = np.array([True, True, True, True, True])
    tr = SimpleNamespace(t_mic=np.array([0.0894, 0.2995, 0.3055, 0.5995, 0.0, 0.0, 0.0, 0.2008, 0.2004, 0.4003, 0.4052]))
    assert merge_collapsed_hops(tr, epochs, bnds, spans, points, used)
    assert len(epochs) == 5 and not epochs[1].hop and epochs[2].hop
    assert [(b.t_s, b.mic, b.before, b.after) for b in bnds] == \
        [(0.08932, 0, 0, 1), (0.30, 1, 1, 2), (0.30 + 3 * MIN_DOUBLE_S, 2, 2, 3), (0.60, 3, 3, 4)]
    assert spans == [(0.0, 0.08932), (0.08932, 0.30), (0.30, 0.306), (0.306, 0.60), (0.60, 1.0)]
    assert (points[0].before, points[0].after) == (4, 4)
    assert used.all()
    # two heard events: the better timed one stays, the dropped one frees its sound
    epochs = [fl(), fl(hop=True), fl()]
    bnds = [Event(0.2010, 5e-4, KIND_IMPACT, 7, 0, 1), Event(0.2005, 1e-4, KIND_IMPACT, 8, 1, 2)]
    spans = [(0.0, 0.2010), (0.2010, 0.2005), (0.2005, 0.5)]
    used = np.ones(11, dtype=bool)
    assert merge_collapsed_hops(tr, epochs, bnds, spans, [], used)
    assert [(b.t_s, b.mic) for b in bnds] == [(0.2005, 8)] and not used[7] and used[8]
    assert not merge_collapsed_hops(tr, epochs, bnds, spans, [], used)
    # two heard events the microphone put 4.9 ms apart are two hits, however close the fit puts them
    epochs = [fl(), fl(hop=True), fl()]
    bnds = [Event(0.4012, 5e-4, KIND_IMPACT, 9, 0, 1), Event(0.4031, 1e-4, KIND_IMPACT, 10, 1, 2)]
    spans = [(0.0, 0.4012), (0.4012, 0.4031), (0.4031, 0.7)]
    assert not merge_collapsed_hops(tr, epochs, bnds, spans, [], used)
    assert len(epochs) == 3 and len(bnds) == 2 and used[9] and used[10]


def test_a_double_hit_the_joint_fit_squeezes_stays_two_impacts():
    """Catch probe 51 of seed 4747 (a headline seed of session 14, found by review14a after
    its one run): the ball hits the blade at 0.1269 and 0.1319 s, both heard (4.9 ms
    apart); the joint fit put the two 1.98 ms apart, and ``merge_collapsed_hops`` made them
    one impact, the second heard hit rejected. Both are impacts now, each within 3 ms of
    the truth, with its microphone event confirmed."""
    ep, est = episode("catch", 51, 4747)
    assert all(_impacts_found(ep, est, 0.12, 0.14)), est.impacts
    heard = est.impacts[est.impacts["source"] == "mic_confirmed"]["t_ns"].to_numpy() * 1e-9
    assert all(np.min(np.abs(heard - h)) < 0.003 for h in (0.1269, 0.1319))
