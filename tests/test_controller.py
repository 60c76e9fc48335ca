"""Live controller: thresholds file, the control step (mode choice vs the offline rule, hold
rule, follow-through, clipping), Controller as a wrapper of it."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ingest.thresholds import read_thresholds
from pipeline.composition import CompositionError
from pipeline.controller import (ControlOutput, Controller, clip_reference, control_law, control_step,
                                 dump_thresholds, load_thresholds)
from pipeline.errors import DppError, StateError, ThresholdsError
from pipeline.features import CATCH, HOLD, JUGGLE, MODE_NAMES, PALM, features
from pipeline.mirror import mirror_reference
from pipeline.params import Deployment, Physics, Robot, Thresholds
from test_composition import literal_rule

FIXTURE = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "thresholds_hand_tuned.json"
GOOD = {"format": "dpp.thresholds", "version": 1,
        "thresholds": {"k1_jpkg": 1.5, "k2_m": 0.06, "k3_mps": 0.25, "k4_jpkg": 9.0}}



def doc(**changes) -> str:
    d = json.loads(json.dumps(GOOD))
    for k, v in changes.items():
        if k.startswith("th_"):
            key = k[3:]
            if v is _DROP:
                del d["thresholds"][key]
            else:
                d["thresholds"][key] = v
        elif v is _DROP:
            del d[k]
        else:
            d[k] = v
    return json.dumps(d)


_DROP = object()


# ---------------------------------------------------------------- thresholds file

def test_fixture_equals_defaults():
    doc_ = read_thresholds(FIXTURE)
    th, version, sha = doc_.thresholds, doc_.version, doc_.sha256
    assert th == Thresholds() and version == "1" and len(sha) == 64
    assert load_thresholds(doc_.text) == (th, version, sha) and doc_.path == str(FIXTURE)


def test_pipeline_reads_no_file():
    with pytest.raises(ThresholdsError, match="ingest.thresholds.read_thresholds"):
        load_thresholds(FIXTURE)


def test_dump_is_stable_and_round_trips():
    th = Thresholds(1.2, 0.05, 0.3, 8.5)
    extra = {"note": "fit", "intervals": {"k1_jpkg": [1.1, 1.3]}, "dataset_sha256": "ab" * 32,
             "dpp_version": "0.1.0", "evidence": {"episodes": 12}}
    text = dump_thresholds(th, extra)
    assert text == dump_thresholds(th, dict(reversed(list(extra.items()))))
    assert load_thresholds(text)[0] == th
    assert list(json.loads(text)) == sorted(json.loads(text))
    with pytest.raises(ThresholdsError, match="'bogus'"):
        dump_thresholds(th, {"bogus": 1})


@pytest.mark.parametrize("text, key, expect", [
    (doc(th_k3_mps=_DROP), "thresholds.k3_mps", "missing"),
    (doc(th_k5_jpkg=1.0), "thresholds.k5_jpkg", "unknown"),
    (doc(colour="red"), "colour", "unknown"),
    (doc(th_k1_jpkg="1.5"), "thresholds.k1_jpkg", "'1.5'"),
    (doc(th_k2_m=True), "thresholds.k2_m", "True"),
    (doc(th_k4_jpkg=None), "thresholds.k4_jpkg", "None"),
    (doc(th_k2_m=-0.06), "thresholds.k2_m", "-0.06"),
    (doc(th_k3_mps=0), "thresholds.k3_mps", "got 0"),
    (doc(version=2), "version", "got 2"),
    (doc(version="1"), "version", "got '1'"),
    (doc(version=True), "version", "got True"),
    (doc(version=_DROP), "version", "missing"),
    (doc(format="dpp.thresh"), "format", "'dpp.thresh'"),
    (doc(format=_DROP), "format", "missing"),
    (doc(thresholds=[1, 2, 3, 4]), "thresholds", "array"),
    (doc(note=3), "note", "3"),
    (doc(dataset_sha256="xyz"), "dataset_sha256", "'xyz'"),
    (doc(th_k1_jpkg=1.0).replace("1.0", "NaN"), "thresholds.k1_jpkg", "NaN"),
    (doc(th_k1_jpkg=1.0).replace("1.0", "Infinity"), "thresholds.k1_jpkg", "Infinity"),
    (doc(th_k4_jpkg=1.0).replace("1.0", "-Infinity"), "thresholds.k4_jpkg", "-Infinity"),
    (doc(th_k4_jpkg=1.0).replace("1.0", "1e999"), "thresholds.k4_jpkg", "inf"),
    (doc(evidence={"x": 1.0}).replace("1.0", "NaN"), "evidence.x", "NaN"),
    (doc(intervals={"k1_jpkg": [1.0, 2.0]}).replace("2.0", "1e999"), "intervals.k1_jpkg[1]", "inf"),
    ('{"format": "dpp.thresholds", "format": "dpp.thresholds"}', "format", "twice"),
    ('{"format": "dpp.thresholds", "version": 1,', "JSON", "line 1 column"),
    ("", "JSON", "char 0"),
    ("[1.5, 0.06]", "top level", "array"),
])
def test_thresholds_errors_name_the_key(text, key, expect):
    with pytest.raises(ThresholdsError) as exc:
        load_thresholds(text)
    msg = str(exc.value)
    assert key in msg and expect in msg, msg
    assert isinstance(exc.value, DppError)


def test_file_errors_name_the_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(doc(th_k2_m="x"))
    with pytest.raises(ThresholdsError, match=r"bad\.json: key 'thresholds\.k2_m'"):
        read_thresholds(p)
    with pytest.raises(ThresholdsError, match="missing.json"):
        read_thresholds(tmp_path / "missing.json")
    p.write_bytes(b"\xff\xfe{}")
    with pytest.raises(ThresholdsError, match="bad.json: not UTF-8"):
        read_thresholds(p)


def test_sha256_is_of_the_file_bytes(tmp_path):
    import hashlib
    p = tmp_path / "t.json"
    p.write_bytes(doc().encode().replace(b", ", b",\r\n"))
    assert read_thresholds(p).sha256 == hashlib.sha256(p.read_bytes()).hexdigest()


# ---------------------------------------------------------------- controller

CTRL = Controller(Thresholds())
coord = st.floats(-2.0, 2.0, allow_nan=False)
speed = st.floats(-5.0, 5.0, allow_nan=False)
state = st.tuples(coord, coord, st.floats(-0.5, 2.5), speed, speed, speed).map(lambda t: np.array(t))
near_goal = st.tuples(st.floats(0.5, 0.7), st.floats(-0.1, 0.1), st.floats(0.0, 1.2), st.floats(-0.4, 0.4),
                      st.floats(-0.4, 0.4), st.floats(-4.0, 4.0)).map(lambda t: np.array(t))
states = st.one_of(state, near_goal)
HOME = np.array([0.0, 0.0, 0.0])  # atan2(goal y 0, goal x 0.6)


def flight(b0: np.ndarray, t: float, g: float = 9.81) -> np.ndarray:
    b = b0.copy()
    b[:3] += b0[3:] * t
    b[2] -= 0.5 * g * t * t
    b[5] -= g * t
    return b


def test_output_type_first_step_starts_from_home():
    c = Controller(Thresholds())
    b = np.array([0.62, 0.01, 0.5, 0.05, 0.0, -1.0])
    out = c.step(1.0, 0.99, b)
    assert isinstance(out, ControlOutput) and out.mode == CATCH and out.mode_name == "catch" and not out.hold
    eta, phi, kappa = features(b, 0.6, 0.0, 0.0, 9.81)
    assert (out.eta_jpkg, out.phi_m, out.kappa_mps) == (eta, phi, kappa)
    # the follow-through generator starts from the last commanded reference (home): no jump
    np.testing.assert_array_equal(out.q_ref_rad, HOME)
    q, qd = mirror_reference(CATCH, b, Deployment(), Physics())
    np.testing.assert_array_equal(out.qd_ref_radps, qd - np.clip((HOME - q) / Robot().follow_through_tau_s, -3, 3))
    assert not out.q_ref_rad.flags.writeable
    with pytest.raises(Exception):
        out.mode = 0


def test_follow_through_converges_to_the_mirror_law():
    """At 1 kHz on a ballistic estimate the reference fades onto the mirror reference."""
    c = Controller(Thresholds())
    b0 = np.array([0.62, 0.01, 1.0, 0.05, 0.0, 0.5])
    prev = None
    for k in range(400):
        t = k * 0.001
        b = flight(b0, t)
        out = c.step(t, max(t - 0.02, 0.0), b)
        assert out.mode == JUGGLE
        if prev is not None:  # continuous: at most rate limit x dt per step (+ the mirror's own motion)
            assert np.all(np.abs(out.q_ref_rad - prev) < 0.02)
        prev = out.q_ref_rad
    q, qd = mirror_reference(JUGGLE, b, Deployment(), Physics())
    np.testing.assert_allclose(out.q_ref_rad, q, atol=1e-4)
    np.testing.assert_allclose(out.qd_ref_radps, qd, atol=1e-2)


def test_a_long_step_fades_the_offset_without_overshoot():
    c = Controller(Thresholds())
    b = np.array([0.62, 0.01, 0.5, 0.05, 0.0, -1.0])
    c.step(0.0, 0.0, b)
    out = c.step(1.0, 1.0, b)  # 1 s later: the offset (<= 3 rad/s x 1 s) is gone, not reversed
    q, _qd = mirror_reference(CATCH, b, Deployment(), Physics())
    assert np.all(np.abs(out.q_ref_rad - q) <= np.abs(HOME - q) + 1e-12)


@settings(max_examples=400, deadline=None)
@given(b=states, th=st.builds(Thresholds, *[st.floats(1e-3, 15.0)] * 4))
def test_controller_mode_equals_offline_rule(b, th):
    c = Controller(th) if th != Thresholds() else CTRL
    out = c.step(0.0, 0.0, b)
    eta, phi, kappa = features(b, 0.6, 0.0, 0.0, 9.81)
    assert out.mode == literal_rule(eta, phi, kappa, th)
    assert out.mode_name == MODE_NAMES[out.mode]


@settings(max_examples=200, deadline=None)
@given(history=st.lists(states, min_size=1, max_size=20))
def test_reference_within_limits(history):
    r = Robot()
    lim = np.array([r.phi_max_rad, r.theta_max_rad, r.psi_max_rad])
    c = Controller(Thresholds())
    for k, b in enumerate(history):
        out = c.step(k * 0.01, k * 0.01, b)
        q, qd = out.q_ref_rad, out.qd_ref_radps
        assert np.all(np.abs(q) <= lim) and np.all(np.abs(qd) <= r.joint_speed_max_radps)
        # the one clipping rule: at a limit the rate does not push further out
        assert not np.any((q == lim) & (qd > 0)) and not np.any((q == -lim) & (qd < 0))


def test_clip_reference_zeroes_outward_rate_at_limit():
    q, qd = np.array([2.0, -1.0, 0.1]), np.array([3.0, 20.0, -20.0])
    clip_reference(q, qd, np.array([1.5, 0.5, 0.5, 10.0]))
    np.testing.assert_array_equal(q, [1.5, -0.5, 0.1])
    np.testing.assert_array_equal(qd, [0.0, 10.0, -10.0])


@settings(max_examples=150, deadline=None)
@given(history=st.lists(st.tuples(states, st.floats(0.0, 0.2), st.booleans()), max_size=12), b=states)
def test_mode_is_memoryless_and_reset_forgets(history, b):
    """The mode, features and hold flag depend on the current input only; after reset() the
    whole output equals a fresh controller's."""
    used = Controller(Thresholds())
    t = 0.0
    for s_, age, valid in history:
        t += 0.01
        used.step(t, t - age, s_, valid)
    fresh = Controller(Thresholds())
    a, f = used.step(5.0, 4.99, b), fresh.step(5.0, 4.99, b)
    assert (a.mode, a.mode_name, a.hold) == (f.mode, f.mode_name, f.hold)
    assert (a.eta_jpkg, a.phi_m, a.kappa_mps) == (f.eta_jpkg, f.phi_m, f.kappa_mps)
    used.reset()
    fresh.reset()
    a, f = used.step(6.0, 5.99, b), fresh.step(6.0, 5.99, b)
    np.testing.assert_array_equal(a.q_ref_rad, f.q_ref_rad)
    np.testing.assert_array_equal(a.qd_ref_radps, f.qd_ref_radps)


def test_wrapper_equals_the_compiled_step():
    """Controller.step is control_step on a state it owns: same law, same inputs, same bits."""
    rng = np.random.default_rng(3)
    law = control_law(Thresholds(), Deployment(), Physics(), Robot())
    st_ = law.new_state()
    c = Controller.of(law)
    t_ns = 0
    for k in range(300):
        t_ns += int(rng.integers(500_000, 1_500_000))
        est_ns = t_ns - int(rng.integers(0, 130_000_000))
        b = np.array([0.6, 0.0, 0.3, 0.0, 0.0, 0.0]) + rng.normal(0, [0.05, 0.05, 0.3, 0.2, 0.2, 2.0])
        valid = bool(rng.random() > 0.05)
        out = c.step_ns(t_ns, max(est_ns, 0), b, valid)
        assert control_step(st_, t_ns, max(est_ns, 0), b, valid, law.deployment, law.physics, law.robot,
                            *law.kernel_args()) == 0
        s0 = st_[0]
        assert out.mode == s0["mode"] and out.hold == bool(s0["hold"])
        np.testing.assert_array_equal(out.q_ref_rad, s0["qr"])
        np.testing.assert_array_equal(out.qd_ref_radps, s0["qdr"])
    assert c.step(t_ns / 1e9 + 0.001, t_ns / 1e9, b).mode == c.step_ns(t_ns + 1_000_000, t_ns, b).mode


@pytest.mark.parametrize("i, name", list(enumerate(["x", "y", "z", "xdot", "ydot", "zdot"])))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_state_names_component(i, name, bad):
    b = np.array([0.6, 0.0, 0.4, 0.0, 0.0, -1.0])
    b[i] = bad
    before = CTRL.state.copy()
    with pytest.raises(StateError, match=rf"component {name} is not finite: {bad!r}"):
        CTRL.step(0.0, 0.0, b)
    with pytest.raises(StateError, match=name):
        CTRL.step(1.0, 0.0, b)  # also when the estimate is stale
    assert CTRL.state.tobytes() == before.tobytes()  # a refused input changes nothing
    assert CTRL.step(2.0, 2.0, b, valid=False).hold  # an invalid estimate is not looked at


def test_state_shape_and_list_input():
    with pytest.raises(StateError, match=r"shape \(6,\)"):
        CTRL.step(0.0, 0.0, np.zeros(5))
    b = [0.6, 0.0, 0.4, 0.0, 0.0, -1.0]
    assert CTRL.step(0.0, 0.0, b).mode == CTRL.step(0.0, 0.0, np.array(b)).mode


def test_stale_or_invalid_estimate_holds_last_reference():
    c = Controller(Thresholds(), max_age_s=0.0625)
    b = np.array([0.65, 0.02, 0.6, 0.1, 0.0, -1.0])
    # no commanded reference yet on a fresh controller -> the home reference
    h0 = Controller(Thresholds()).step(1.0, 0.0, b)
    assert h0.hold and h0.mode == HOLD and h0.mode_name == "hold"
    np.testing.assert_array_equal(h0.q_ref_rad, HOME)
    np.testing.assert_array_equal(h0.qd_ref_radps, 0.0)
    for k in range(50):
        live = c.step(0.9 + k * 0.002, 0.89 + k * 0.002, b)
    assert not live.hold and live.mode != HOLD
    h = c.step(1.2, 0.96, b)
    assert h.hold and h.mode == HOLD and math.isfinite(h.eta_jpkg)  # stale: features of the estimate
    np.testing.assert_array_equal(h.q_ref_rad, live.q_ref_rad)
    np.testing.assert_array_equal(h.qd_ref_radps, 0.0)
    assert not np.array_equal(HOME, live.q_ref_rad)
    inv = c.step(1.3, 1.3, b, valid=False)
    assert inv.hold and math.isnan(inv.eta_jpkg)  # invalid: nothing evaluated
    np.testing.assert_array_equal(inv.q_ref_rad, live.q_ref_rad)
    assert c.step(1.5625, 1.5, b).mode == live.mode  # exactly max_age_s old (exact in ns) is not stale
    assert c.step(1.5625, 1.499999999, b).hold     # one ns more is
    c.reset()
    np.testing.assert_array_equal(c.step(3.0, 0.0, b).q_ref_rad, HOME)


def test_default_max_age_is_the_deployments():
    assert Controller(Thresholds()).max_age_s == Deployment().max_estimate_age_s
    dep = Deployment()._replace(max_estimate_age_s=0.2)
    assert Controller(Thresholds(), dep).max_age_s == 0.2
    b = np.array([0.65, 0.02, 0.6, 0.1, 0.0, -1.0])
    assert not Controller(Thresholds(), dep).step(1.0, 0.85, b).hold
    assert Controller(Thresholds()).step(1.0, 0.85, b).hold


def test_future_or_nonfinite_times_rejected():
    b = np.array([0.6, 0.0, 0.4, 0.0, 0.0, -1.0])
    with pytest.raises(StateError, match="future"):
        CTRL.step(1.0, 1.001, b)
    with pytest.raises(StateError, match="finite"):
        CTRL.step(math.nan, 1.0, b)


def test_constructor_validation_and_broken_chain():
    with pytest.raises(ThresholdsError, match="k4_jpkg"):
        Controller(Thresholds(k4_jpkg=math.inf))
    with pytest.raises(ValueError, match="max_age_s"):
        Controller(Thresholds(), max_age_s=-1.0)
    assert Controller(Thresholds()).chain_problems == []
    broken = Controller(Thresholds(k4_jpkg=7.0))
    assert len(broken.chain_problems) == 1 and "K4=7.0" in broken.chain_problems[0]
    assert [b.name for b in broken.order] == ["palm", "catch", "juggle"]
    with pytest.raises(CompositionError, match="juggle does not prepare catch"):
        Controller(Thresholds(k4_jpkg=7.0), require_chain=True)
