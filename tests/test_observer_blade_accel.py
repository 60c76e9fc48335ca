"""The blade's own motion in the observer's estimate of a ball in contact (``[observer]
contact_blade_accel``, pipeline.observer_impacts.blade_constraint): the key's validation and
default, the model against the simulator's rolling ball (pipeline.physics.contact_step) on a
yawing blade, and its effect on the in-contact velocity error in the containment rig, measured
against the truth (benchmarks/contact_velocity.py's own code)."""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
import pytest

from pipeline import observer as obs
from pipeline.errors import ConfigError
from pipeline.params import Observer, SimConfig, config_from_toml
from pipeline.physics import contact_step

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import contact_velocity  # noqa: E402

G, R, ALPHA, C_ROLL = 9.81, 0.02, 0.7, 5.0 / 7.0
SMIN, SMAX, HW = 0.35, 1.0, 0.1
DT = 0.001


def test_the_key_is_validated_off_by_default_and_left_out_of_the_recorded_config_when_off():
    assert Observer().contact_blade_accel == 0.0
    assert "contact_blade_accel" not in SimConfig().to_dict()["observer"]
    on = config_from_toml("[observer]\ncontact_blade_accel = 1\n")
    assert on.observer.contact_blade_accel == 1.0 and on.to_dict()["observer"]["contact_blade_accel"] == 1.0
    for bad in ("1.5", "-0.1", "\"yes\""):
        with pytest.raises(ConfigError, match="contact_blade_accel"):
            config_from_toml(f"[observer]\ncontact_blade_accel = {bad}\n")


def _yawing(blade_accel: float, alpha: float = 2.0, seconds: float = 0.3):
    """A ball resting 0.6 m out on the level blade while the yaw (joint 0) accelerates at alpha
    [rad/s^2] from rest: the simulator's rolling ball (contact_step) and the observer's estimate held
    in contact by the blade constraint each tick with the measured joints (no camera measurement).
    Returns (truth velocity, estimate velocity) at the end [m/s]."""
    p = np.array([0.6, 0.0, R])
    v = np.zeros(3)
    arr = obs.new_observer().view(np.recarray)
    ob = arr[0]
    ob.x[:3], ob.x[3:] = p, v
    ob.P[:, :] = 1e-4 * np.eye(6)
    ob.t_f = ob.t_P = 0.0
    ob.tracking, ob.contact, ob.n_updates, ob.contact_t = 1, 1, 5, 0.0
    W, Wo = np.zeros((11, 3)), np.zeros((8, 3))
    for k in range(int(round(seconds / DT))):
        t0, t1 = k * DT, (k + 1) * DT
        q0, qd0 = np.array([0.5 * alpha * t0 * t0, 0.0, 0.0]), np.array([alpha * t0, 0.0, 0.0])
        q1, qd1 = np.array([0.5 * alpha * t1 * t1, 0.0, 0.0]), np.array([alpha * t1, 0.0, 0.0])
        assert not contact_step(p, v, q0, qd0, q1, qd1, DT, G, R, C_ROLL, W)
        obs.blade_constraint(ob, t1, q1, qd1, G, R, ALPHA, 0.3, 0.03, SMIN, SMAX, HW, C_ROLL, Wo, blade_accel)
        assert ob.contact == 1
    return v, ob.x[3:].copy()


def test_with_the_key_the_estimate_rolls_as_the_simulated_ball_on_an_accelerating_blade():
    """The yaw's angular acceleration drags the ball sideways by (1 - 5/7) of the blade point's
    acceleration (0.6 m x 2 rad/s^2 x 2/7 = 0.34 m/s^2): after 0.3 s the truth moves at ~0.1 m/s
    sideways. Without the key the estimate (gravity only: a level blade, no acceleration) stays at
    rest; with it, it follows the truth to within 1 mm/s."""
    vt, off = _yawing(0.0)
    assert abs(vt[1]) > 0.08
    np.testing.assert_allclose(off, 0.0, atol=1e-12)
    vt2, on = _yawing(1.0)
    np.testing.assert_allclose(vt2, vt, rtol=0, atol=0)
    np.testing.assert_allclose(on, vt, rtol=0, atol=1e-3)
    _vt, half = _yawing(0.5)
    assert half[1] == pytest.approx(0.5 * on[1], rel=0.02)   # the share


def test_no_acceleration_is_taken_from_an_angular_velocity_of_before_the_contact():
    """A blade turning at a steady yaw rate: the first step of a contact has no previous angular
    velocity of that contact (one kept from an earlier contact is not differenced), so the estimate
    gets no tangential kick from the rate itself; only the centripetal term acts."""
    arr = obs.new_observer().view(np.recarray)
    ob = arr[0]
    ob.x[:3] = (0.6, 0.0, R)
    ob.P[:, :] = 1e-4 * np.eye(6)
    ob.t_f = ob.t_P = 1.0
    ob.tracking, ob.contact, ob.n_updates, ob.contact_t = 1, 1, 5, 1.0
    ob.bw[:] = 0.0
    ob.bw_t = 0.9995   # kept before this contact began (and within the gap limit of a tick)
    q, qd = np.array([0.0, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    ob.x[3:] = np.cross([0.0, 0.0, 0.5], ob.x[:3] - [0.0, 0.0, R])   # moving with the blade
    v0 = ob.x[3:].copy()
    obs.blade_constraint(ob, 1.001, q, qd, G, R, ALPHA, 0.3, 0.03, SMIN, SMAX, HW, C_ROLL, np.zeros((8, 3)), 1.0)
    assert abs(ob.x[4] - v0[1]) < 1e-9            # no sideways kick from (0.5 - 0) / 1.5 ms
    assert ob.bw_t == 1.001 and ob.bw[2] == 0.5   # kept for the next step


def test_in_the_containment_rig_the_key_lowers_the_in_contact_velocity_error():
    """Palm's probes in the containment rig (the draws of benchmarks/palm_causes.py, seed 8820,
    episodes 0-7), the estimate the control step acted on against the truth interpolated at the
    same ticks (benchmarks/contact_velocity.py): with the blade's motion in the contact model the
    in-contact RMS velocity error, settled (more than 1 s after a poke), is lower than without."""
    base = config_from_toml(open(os.path.join(ROOT, "fixtures", "sim_contain.toml"), encoding="utf-8").read())
    base = dataclasses.replace(base, frames=False)
    dep = os.path.join(ROOT, "fixtures", "deployment_contain.json")
    out = {}
    for key in (0.0, 1.0):
        cfg = dataclasses.replace(base, observer=base.observer._replace(contact_blade_accel=key))
        rs = [r for r in (contact_velocity._one((dep, "palm", cfg, 8820, ep)) for ep in range(8)) if r is not None]
        e2 = np.concatenate([r["e2"][r["since"] >= 1.0] for r in rs])
        assert len(e2) > 5000
        out[key] = float(np.sqrt(e2.mean()))
    assert out[1.0] < 0.8 * out[0.0], out
