"""Recording contract: wire encoding, MCAP recorder, reader, salvage, viewers.

A synthetic session with every channel (four episodes, bulk and single-sample calls,
a thresholds change, frames on both cameras) is written, read back with our reader and
with nothing but the schemas embedded in the file, converted by the `rerun` CLI, and
compared value by value with what was written.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from ingest.recording import channels as ch
from ingest.recording import wire, wirespec
from ingest.recording.proto import dpp_pb2
from ingest.recording.reader import format_info, info_dict, iter_decoded, read_info
from ingest.recording.recorder import Recorder, RunMetadata
from pipeline.errors import RecordingError

ROOT = pathlib.Path(__file__).resolve().parent.parent
BIN = pathlib.Path(sys.executable).parent
W, H = 64, 48  # frame size, px
MS = 1_000_000  # ns
OBS_DT = 16_666_667  # 60 Hz, ns
JOINT_DT = 5 * MS  # 200 Hz
PADDLE_DT = 100 * MS  # 10 Hz
FRAME_EVERY = 4  # frames at 15 Hz (every 4th observer sample)
EPISODES = [  # episode, start (ns), duration (ns), outcome, time to rest (s)
    (0, 0, 1_300 * MS, "success", 1.1),
    (1, 1_500 * MS, 1_700 * MS, "dropped", math.nan),
    (2, 3_400 * MS, 1_200 * MS, "out_of_reach", math.nan),
    (3, 4_800 * MS, 1_100 * MS, "timeout", math.nan),
]
BATCH_SCALARS = {
    ch.BALL_STATE_BATCH: ("episode",),
    ch.MODE_BATCH: ("episode", "thresholds_version", "k1_jpkg", "k2_m", "k3_mps", "k4_jpkg"),
    ch.BLOB_BATCH: ("episode", "camera"),
    ch.JOINT_BATCH: ("episode",),
    ch.CONTROL_INPUT_BATCH: ("episode",),
}


def calibration(camera: str) -> dict:
    tx = 0.0 if camera == "left" else -12.0
    return {
        "width": W,
        "height": H,
        "distortion_model": "plumb_bob",
        "D": [0.01, -0.02, 0.0, 0.0, 0.001],
        "K": [80.0, 0.0, 32.0, 0.0, 80.0, 24.0, 0.0, 0.0, 1.0],
        "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        "P": [80.0, 0.0, 32.0, tx, 0.0, 80.0, 24.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


METADATA = RunMetadata(
    source="sim",
    software_version="0.1.0",
    seed="42",
    config_json=json.dumps({"physics": {"restitution": 0.7}}),
    thresholds_json=json.dumps({"version": 1, "K1_jpkg": 1.0}),
    created_by="tests/test_recording.py",
    deployment_json=json.dumps({"format": "dpp.deployment"}),  # what the recorder stores, not parsed here
    behaviour_names=json.dumps(["palm", "juggle", "juggle_far", "hold"]),
)


# ---------------------------------------------------------------------------------------
# synthetic session


class Expected:
    """What was written: per batch topic the per-sample columns (plus batch scalars
    expanded per sample), per event topic the list of scalars, frames, poses."""

    def __init__(self) -> None:
        self.batch: dict[str, dict[str, list]] = {}
        self.events: dict[str, list[dict]] = {}
        self.frames: dict[str, list[tuple[int, np.ndarray]]] = {"left": [], "right": []}
        self.paddle: list[tuple[int, np.ndarray]] = []
        self.calibration = {c: calibration(c) for c in ch.CAMERAS}
        # static world -> camera poses: translation (m), unit quaternion (x, y, z, w)
        self.camera_poses = {"left": ([1.5, -0.5, 1.2], [0.5, -0.5, 0.5, -0.5]),
                             "right": ([1.5, 0.5, 1.25], [0.0, 0.6, 0.0, 0.8])}

    def add_batch(self, topic: str, scalars: dict, cols: dict) -> None:
        n = len(cols["t_ns"])
        store = self.batch.setdefault(topic, {})
        for k, v in cols.items():
            store.setdefault(k, []).append(np.asarray(v))
        for k, v in scalars.items():
            store.setdefault(k, []).append(np.array([v] * n))

    def add_event(self, topic: str, msg_name: str, values: dict) -> None:
        full = {f.name: f.default for f in wirespec.message_spec(msg_name).scalars}
        full.update(values)
        self.events.setdefault(topic, []).append(full)

    def columns(self, topic: str) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) for k, v in self.batch[topic].items()}

    def sample_counts(self) -> dict[str, int]:
        out = {t: len(np.concatenate(v["t_ns"])) for t, v in self.batch.items()}
        out.update({t: len(v) for t, v in self.events.items()})
        for c in ch.CAMERAS:
            out[ch.image_topic(c)] = len(self.frames[c])
            out[ch.calibration_topic(c)] = 1
            out[ch.transform_topic(c)] = 1
        out[ch.ROBOT_PADDLE] = len(self.paddle)
        return out


def unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def write_session(path, frame_encoding: str = "raw", seed: int = 0, **open_options) -> Expected:
    """Write the synthetic session; returns what was written."""
    rng = np.random.default_rng(seed)
    exp = Expected()
    with Recorder.open(path, METADATA, exp.calibration, camera_poses=exp.camera_poses, frame_encoding=frame_encoding,
                       **open_options) as rec:
        for episode, start, duration, outcome, ttr in EPISODES:
            end = start + duration
            pos0, vel0 = rng.normal(size=3), rng.normal(size=3)
            rec.episode_start(episode, start, seed=1000 + episode, pos_m=pos0, vel_mps=vel0)
            exp.add_event(ch.EPISODE, ch.EPISODE_MARKER, dict(
                episode=episode, t_ns=start, kind=0, outcome=0, time_to_rest_s=math.nan, seed=1000 + episode,
                x_m=pos0[0], y_m=pos0[1], z_m=pos0[2], vx_mps=vel0[0], vy_mps=vel0[1], vz_mps=vel0[2]))
            t_obs_all = np.arange(start, end, OBS_DT, dtype=np.int64)
            t_joint_all = np.arange(start, end, JOINT_DT, dtype=np.int64)
            t_paddle_all = np.arange(start, end, PADDLE_DT, dtype=np.int64)
            last_mode = last_beh = None
            for a in range(start, end, 250 * MS):  # 250 ms slabs, as a simulator loop would
                b = min(a + 250 * MS, end)
                t = t_obs_all[(t_obs_all >= a) & (t_obs_all < b)]
                n = t.size
                # observer: bulk
                pos, vel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
                var = rng.random((n, 6)).astype(np.float32)
                valid, contact = rng.random(n) < 0.9, rng.random(n) < 0.2
                rec.add_ball_states(ch.OBSERVER_STATE, episode, t, pos, vel, var, valid, contact)
                exp.add_batch(ch.OBSERVER_STATE, {"episode": episode}, dict(
                    t_ns=t, x_m=pos[:, 0], y_m=pos[:, 1], z_m=pos[:, 2], vx_mps=vel[:, 0], vy_mps=vel[:, 1],
                    vz_mps=vel[:, 2], var_diag=var, valid=valid, contact=contact))
                # truth: one sample at a time
                tpos, tvel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
                tcontact = rng.random(n) < 0.3
                for i in range(n):
                    rec.ball_state(ch.TRUTH_STATE, episode, int(t[i]), tpos[i], tvel[i], np.zeros(6), True, bool(tcontact[i]))
                exp.add_batch(ch.TRUTH_STATE, {"episode": episode}, dict(
                    t_ns=t, x_m=tpos[:, 0], y_m=tpos[:, 1], z_m=tpos[:, 2], vx_mps=tvel[:, 0], vy_mps=tvel[:, 1],
                    vz_mps=tvel[:, 2], var_diag=np.zeros((n, 6), np.float32), valid=np.ones(n, bool),
                    contact=tcontact))
                # modes: bulk; thresholds change in the middle of episode 1
                mode = rng.integers(0, len(ch.MODE_NAMES), n)
                feats = rng.normal(size=(3, n))
                version = "v2" if (episode == 1 and a >= start + 750 * MS) else "v1"
                ks = (1.5, 0.25, 0.5, 0.1) if version == "v1" else (1.7, 0.3, 0.45, 0.12)
                kw = dict(thresholds_version=version, k1_jpkg=ks[0], k2_m=ks[1], k3_mps=ks[2], k4_jpkg=ks[3])
                if episode % 2 == 0:
                    prev = np.concatenate([[mode[0] if last_mode is None else last_mode], mode[:-1]])
                    switched = mode != prev
                    rec.add_modes(episode, t, mode, feats[0], feats[1], feats[2], **kw)  # switched computed
                else:
                    switched = rng.random(n) < 0.1
                    rec.add_modes(episode, t, mode, feats[0], feats[1], feats[2], switched, **kw)
                last_mode = int(mode[-1]) if n else last_mode
                # behaviours (a deployment's run): switched computed against the episode's previous sample
                beh = rng.integers(0, 4, n)
                bfeats = rng.normal(size=(3, n))
                rec.add_behaviours(episode, t, beh, bfeats[0], bfeats[1], bfeats[2])
                bprev = np.concatenate([[beh[0] if last_beh is None else last_beh], beh[:-1]])
                last_beh = int(beh[-1]) if n else last_beh
                exp.add_batch(ch.CONTROLLER_BEHAVIOUR, {"episode": episode, "thresholds_version":
                                                        METADATA.deployment_sha256[:12], "k1_jpkg": 0.0, "k2_m": 0.0,
                                                        "k3_mps": 0.0, "k4_jpkg": 0.0}, dict(
                    t_ns=t, mode=beh.astype(np.uint32), eta_jpkg=bfeats[0], phi_m=bfeats[1], kappa_mps=bfeats[2],
                    switched=beh != bprev))
                exp.add_batch(ch.CONTROLLER_MODE, {"episode": episode, **kw}, dict(
                    t_ns=t, mode=mode.astype(np.uint32), eta_jpkg=feats[0], phi_m=feats[1], kappa_mps=feats[2],
                    switched=switched))
                # blobs: both cameras, bulk (right camera one by one in episode 2)
                for camera in ch.CAMERAS:
                    uv = (rng.random((n, 2)) * [W, H]).astype(np.float32)
                    mass = rng.random(n).astype(np.float32) * 500
                    found = rng.random(n) < 0.8
                    wuv = (uv + 1.5).astype(np.float32)
                    half = np.full(n, 8.0, np.float32)
                    if camera == "right" and episode == 2:
                        for i in range(n):
                            rec.blob(camera, episode, int(t[i]), uv[i], float(mass[i]), bool(found[i]), wuv[i], float(half[i]))
                    else:
                        rec.add_blobs(camera, episode, t, uv, mass, found, wuv, half)
                    exp.add_batch(ch.blobs_topic(camera), {"episode": episode, "camera": camera}, dict(
                        t_ns=t, u_px=uv[:, 0], v_px=uv[:, 1], mass=mass, found=found,
                        window_u_px=wuv[:, 0], window_v_px=wuv[:, 1], window_half_px=half))
                # joints: bulk (one by one in episode 3)
                tj = t_joint_all[(t_joint_all >= a) & (t_joint_all < b)]
                q = rng.normal(size=(4, tj.size, 3))
                if episode == 3:
                    for i in range(tj.size):
                        rec.joint_state(episode, int(tj[i]), q[0, i], q[1, i], q[2, i], q[3, i])
                else:
                    rec.add_joints(episode, tj, q[0], q[1], q[2], q[3])
                cols = {"t_ns": tj}
                for k, suffix in enumerate(("_ref_rad", "_rad", "_ref_radps", "_radps")):
                    for j, joint in enumerate(("phi", "theta", "psi")):
                        cols[joint + suffix] = q[k, :, j]
                exp.add_batch(ch.ROBOT_JOINTS, {"episode": episode}, cols)
                # control-step inputs (at the joint times here), bulk
                est_t = np.maximum(tj - 20 * MS, 0)
                b6 = rng.normal(size=(tj.size, 6))
                cvalid = rng.random(tj.size) < 0.95
                rec.add_control_inputs(episode, tj, est_t, b6, cvalid)
                exp.add_batch(ch.CONTROL_INPUT, {"episode": episode}, dict(
                    t_ns=tj, estimate_t_ns=est_t, x_m=b6[:, 0], y_m=b6[:, 1], z_m=b6[:, 2], vx_mps=b6[:, 3],
                    vy_mps=b6[:, 4], vz_mps=b6[:, 5], valid=cvalid))
                # frames at 15 Hz, both cameras
                for i in range(n):
                    if (t[i] - start) // OBS_DT % FRAME_EVERY:
                        continue
                    for camera in ch.CAMERAS:
                        image = rng.integers(0, 256, (H, W), dtype=np.uint8)
                        image[10:20, 20:30] = 255  # a ball, so JPEG has structure
                        rec.write_frame(camera, int(t[i]), image)
                        exp.frames[camera].append((int(t[i]), image))
                # paddle poses, 10 Hz (in bulk in odd slabs)
                tp = t_paddle_all[(t_paddle_all >= a) & (t_paddle_all < b)]
                quats = unit_quaternions(rng, tp.size)
                if (a // (250 * MS)) % 2:
                    rec.add_paddle_poses(tp, quats)
                else:
                    for i in range(tp.size):
                        rec.paddle_pose(int(tp[i]), quats[i])
                exp.paddle.extend(zip(tp.tolist(), quats))
                # impacts: one microphone event and one truth event per slab
                ti = int(a + 100 * MS)
                if ti < end:
                    amp = float(rng.random())
                    rec.impact(ch.MIC_IMPACTS, episode, ti, amp)
                    exp.add_event(ch.MIC_IMPACTS, ch.IMPACT, dict(episode=episode, t_ns=ti, amplitude=amp))
                    p, vn, kind = rng.normal(size=3), float(rng.normal()), int(rng.integers(0, 3))
                    rec.impact(ch.TRUTH_IMPACTS, episode, ti - MS, 2.0 * abs(vn), pos_m=p, vn_rel_mps=vn, kind=kind)
                    exp.add_event(ch.TRUTH_IMPACTS, ch.IMPACT, dict(
                        episode=episode, t_ns=ti - MS, amplitude=2.0 * abs(vn), x_m=p[0], y_m=p[1], z_m=p[2],
                        vn_rel_mps=vn, kind=kind))
            tk = start + duration // 2 + 3 * MS
            dv = rng.normal(size=3)
            rec.poke(episode, tk, dv)
            exp.add_event(ch.TRUTH_POKES, ch.POKE, dict(episode=episode, t_ns=tk, dvx_mps=dv[0], dvy_mps=dv[1], dvz_mps=dv[2]))
            rec.episode_end(episode, end, outcome, ttr)
            exp.add_event(ch.EPISODE, ch.EPISODE_MARKER, dict(
                episode=episode, t_ns=end, kind=1, outcome=ch.OUTCOME_NAMES.index(outcome), time_to_rest_s=ttr))
    # events are compared in log-time order per topic
    for topic in exp.events:
        exp.events[topic].sort(key=lambda e: e["t_ns"])
    return exp


# ---------------------------------------------------------------------------------------
# comparison helpers


def same(a, b) -> bool:
    """Exact equality of two arrays; NaN equals NaN, and the sign of zeros matters."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        a, b = a.astype(np.float64), b.astype(np.float64)
        nan = np.isnan(a)
        return bool(np.array_equal(nan, np.isnan(b)) and np.array_equal(a[~nan], b[~nan])
                    and np.array_equal(np.signbit(a[~nan]), np.signbit(b[~nan])))
    return bool(np.array_equal(a, b))


def same_scalar(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return same(np.array([float(a)]), np.array([float(b)]))
    return a == b


def message_to_columns(msg) -> tuple[dict, dict]:
    """(scalars, columns) of any protobuf message, from its own descriptor."""
    scalars, cols = {}, {}
    for fd in msg.DESCRIPTOR.fields:
        value = getattr(msg, fd.name)
        if fd.is_repeated:
            cols[fd.name] = np.array(list(value))
        else:
            scalars[fd.name] = value
    return scalars, cols


def gather(items, path) -> dict:
    """Group decoded messages (topic, log_time, scalars, columns-or-message) by kind."""
    got = {"batch": {}, "events": {}, "foxglove": {}, "log_times": {}}
    for topic, log_time, scalars, data in items:
        got["log_times"].setdefault(topic, []).append(log_time)
        kind = ch.CHANNELS[topic].kind
        if kind == ch.KIND_BATCH:
            cols = dict(data)
            n = len(cols["t_ns"])
            if "var_diag" in cols:
                cols["var_diag"] = np.asarray(cols["var_diag"]).reshape(n, 6)
            store = got["batch"].setdefault(topic, {})
            for k, v in cols.items():
                store.setdefault(k, []).append(np.asarray(v))
            for k in BATCH_SCALARS[ch.CHANNELS[topic].schema_name]:
                store.setdefault(k, []).append(np.array([scalars[k]] * n))
            store.setdefault("_batch_sizes", []).append(np.array([n]))
        elif kind == ch.KIND_EVENT:
            got["events"].setdefault(topic, []).append(scalars)
        else:
            got["foxglove"].setdefault(topic, []).append((log_time, data))
    for topic, store in got["batch"].items():
        got["batch"][topic] = {k: np.concatenate(v) for k, v in store.items()}
    return got


def check_same(exp: Expected, got: dict, frame_encoding: str = "raw") -> None:
    assert set(got["batch"]) == set(exp.batch)
    for topic in exp.batch:
        want = exp.columns(topic)
        have = got["batch"][topic]
        for k, v in want.items():
            assert k in have, (topic, k)
            if k in ("var_diag", "u_px", "v_px", "mass", "window_u_px", "window_v_px", "window_half_px"):
                v = v.astype(np.float32)
            assert same(v, have[k]), f"{topic}.{k} differs"
        assert set(have) - {"_batch_sizes"} == set(want), topic
    assert set(got["events"]) == set(exp.events)
    for topic, events in exp.events.items():
        have = sorted(got["events"][topic], key=lambda e: e["t_ns"])
        assert len(have) == len(events), topic
        for e, h in zip(events, have):
            assert set(h) == set(e), topic
            for k in e:
                assert same_scalar(e[k], h[k]), f"{topic}.{k}: {e[k]!r} != {h[k]!r}"
    for camera in ch.CAMERAS:
        frames = got["foxglove"][ch.image_topic(camera)]
        assert len(frames) == len(exp.frames[camera])
        for (t, image), (log_time, msg) in zip(exp.frames[camera], frames):
            assert log_time == t
            assert msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos == t
            assert msg.frame_id == f"camera_{camera}"
            if frame_encoding == "raw":
                assert (msg.width, msg.height, msg.step, msg.encoding) == (W, H, W, "mono8")
                assert msg.data == image.tobytes()
            else:
                import cv2

                assert msg.format == frame_encoding
                decoded = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
                assert decoded.shape == image.shape
                err = np.abs(decoded.astype(int) - image.astype(int))
                if frame_encoding == "png":
                    assert err.max() == 0
                else:
                    assert err.mean() < 20 and decoded[10:20, 20:30].mean() > 200
        (log_time, cal), = got["foxglove"][ch.calibration_topic(camera)]
        assert log_time == 0  # written at the first data time
        want = exp.calibration[camera]
        assert (cal.width, cal.height, cal.distortion_model, cal.frame_id) == (W, H, "plumb_bob", f"camera_{camera}")
        for key in ("D", "K", "R", "P"):
            assert same(list(getattr(cal, key)), want[key]), key
        (log_time, tf), = got["foxglove"][ch.transform_topic(camera)]
        assert log_time == 0  # with the calibrations
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", f"camera_{camera}")
        trans, quat = exp.camera_poses[camera]
        assert [tf.translation.x, tf.translation.y, tf.translation.z] == trans
        assert [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w] == quat
    poses = got["foxglove"][ch.ROBOT_PADDLE]
    assert len(poses) == len(exp.paddle)
    for (t, q), (log_time, msg) in zip(exp.paddle, poses):
        assert log_time == t
        assert (msg.parent_frame_id, msg.child_frame_id) == ("world", "paddle")
        assert (msg.translation.x, msg.translation.y, msg.translation.z) == (0.0, 0.0, 0.0)
        assert same([msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w], q)


# ---------------------------------------------------------------------------------------
# wire format


def _elements(ftype: int):
    T = wirespec.T
    if ftype == T.TYPE_DOUBLE:
        return st.one_of(st.floats(allow_nan=False), st.just(math.nan)), np.float64
    if ftype == T.TYPE_FLOAT:
        return st.one_of(st.floats(width=32, allow_nan=False), st.just(math.nan)), np.float32
    if ftype == T.TYPE_FIXED64:
        return st.integers(0, 2**63 - 1), np.int64
    if ftype == T.TYPE_UINT32:
        return st.integers(0, 2**32 - 1), np.uint32
    if ftype == T.TYPE_BOOL:
        return st.booleans(), np.bool_
    raise AssertionError(ftype)


def _scalar_strategy(ftype: int):
    T = wirespec.T
    return {
        T.TYPE_DOUBLE: st.one_of(st.floats(allow_nan=False), st.just(math.nan)),
        T.TYPE_FLOAT: st.floats(width=32, allow_nan=False),
        T.TYPE_FIXED64: st.integers(0, 2**64 - 1),
        T.TYPE_UINT64: st.integers(0, 2**64 - 1),
        T.TYPE_UINT32: st.integers(0, 2**32 - 1),
        T.TYPE_BOOL: st.booleans(),
        T.TYPE_STRING: st.text(max_size=20),
    }[ftype]


@st.composite
def dpp_messages(draw, msg_name: str):
    spec = wirespec.message_spec(msg_name)
    n = draw(st.integers(0, 40))
    scalars = {f.name: draw(_scalar_strategy(f.ftype)) for f in spec.scalars if draw(st.booleans())}
    columns = {}
    for f in spec.columns:
        elements, dtype = _elements(f.ftype)
        size = 6 * n if f.name == "var_diag" else n
        columns[f.name] = draw(hnp.arrays(dtype, size, elements=elements))
    return scalars, columns


def _check_against_protobuf(msg_name: str, scalars: dict, columns: dict) -> None:
    cls = wire.message_class(msg_name)
    data = wire.encode_batch(msg_name, scalars, columns)
    parsed = cls.FromString(data)
    p_scalars, p_cols = message_to_columns(parsed)
    for f in wirespec.message_spec(msg_name).scalars:
        assert same_scalar(p_scalars[f.name], scalars.get(f.name, f.default)), f.name
    for name, arr in columns.items():
        assert same(p_cols[name].astype(arr.dtype) if arr.size else p_cols[name], arr) or arr.size == 0, name
        assert len(p_cols[name]) == arr.size
    # protobuf's own serialization decodes to the same values, and is the same bytes
    reference = cls()
    for k, v in scalars.items():
        setattr(reference, k, v)
    for k, v in columns.items():
        getattr(reference, k).extend(v.tolist())
    serialized = reference.SerializeToString()
    d_scalars, d_cols = wire.decode_batch(msg_name, serialized)
    for f in wirespec.message_spec(msg_name).scalars:
        assert same_scalar(d_scalars[f.name], scalars.get(f.name, f.default)), f.name
    for name, arr in columns.items():
        assert same(d_cols[name], arr), name
    assert data == serialized


@pytest.mark.parametrize("msg_name", ["BallStateBatch", "ModeBatch", "BlobBatch", "JointBatch"])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_wire_roundtrip_against_protobuf(msg_name, data):
    scalars, columns = data.draw(dpp_messages(msg_name))
    _check_against_protobuf(msg_name, scalars, columns)


@pytest.mark.parametrize("msg_name", ["Impact", "Poke", "EpisodeMarker"])
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_wire_events_against_protobuf(msg_name, data):
    scalars, _ = data.draw(dpp_messages(msg_name))
    _check_against_protobuf(msg_name, scalars, {})


def _key(number: int, wire_type: int) -> bytes:
    return wirespec.varint(number << 3 | wire_type)


def test_wire_decodes_unpacked_out_of_order_and_unknown_fields():
    # A valid JointBatch from "another writer": fields reversed, t_ns unpacked, phi_rad in
    # two packed runs, an unknown varint and length-delimited field, repeated scalar.
    t = [5, 7, 2**40]
    phi = np.array([0.5, -1.25, 3.0])
    parts = [
        _key(99, 0) + wirespec.varint(12345),
        _key(6, 2) + wirespec.varint(8) + phi[:1].tobytes(),
        _key(1, 0) + wirespec.varint(3),
        *[_key(2, 1) + np.array([v], "<u8").tobytes() for v in t],
        _key(6, 2) + wirespec.varint(16) + phi[1:].tobytes(),
        _key(100, 2) + wirespec.varint(3) + b"abc",
        _key(1, 0) + wirespec.varint(2**32 + 9),  # last one wins, truncated to uint32
    ]
    data = b"".join(parts)
    reference = dpp_pb2.JointBatch.FromString(data)
    scalars, cols = wire.decode_batch("dpp.JointBatch", data)
    assert scalars["episode"] == reference.episode == 9
    assert list(cols["t_ns"]) == list(reference.t_ns) == t
    assert same(cols["phi_rad"], list(reference.phi_rad)) and same(cols["phi_rad"], phi)
    assert cols["theta_rad"].size == 0 and cols["theta_rad"].dtype == np.float64

    # ModeBatch with a non-packed uint32 and bool and multi-byte varints, mixed packed
    mode = [1, 300, 2]
    mparts = [
        _key(3, 0) + wirespec.varint(mode[0]),
        _key(3, 2) + wirespec.varint(len(wirespec.varint(300) + wirespec.varint(2))) + wirespec.varint(300) + wirespec.varint(2),
        _key(7, 0) + b"\x01",
        _key(7, 0) + b"\x00",
        _key(7, 2) + b"\x01\x01",
        _key(8, 2) + wirespec.varint(2) + b"v9",
    ]
    mdata = b"".join(mparts)
    ref = dpp_pb2.ModeBatch.FromString(mdata)
    s, c = wire.decode_batch("ModeBatch", mdata)
    assert list(c["mode"]) == list(ref.mode) == mode and c["mode"].dtype == np.uint32
    assert list(c["switched"]) == list(ref.switched) == [True, False, True]
    assert s["thresholds_version"] == ref.thresholds_version == "v9"


def test_wire_errors_name_message_and_field():
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch.*unknown column.*'phi_deg'"):
        wire.encode_batch("JointBatch", {}, {"phi_deg": np.zeros(2)})
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch\.t_ns.*non-negative.*-5"):
        wire.encode_batch("JointBatch", {}, {"t_ns": np.array([-5, 3])})
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch\.t_ns.*integer array.*float64"):
        wire.encode_batch("JointBatch", {}, {"t_ns": np.array([1.5])})
    with pytest.raises(RecordingError, match=r"dpp\.ModeBatch\.mode.*\[0, 4294967295\].*-1"):
        wire.encode_batch("ModeBatch", {}, {"mode": np.array([-1, 2])})
    with pytest.raises(RecordingError, match=r"dpp\.ModeBatch\.thresholds_version.*str"):
        wire.encode_batch("ModeBatch", {"thresholds_version": 3}, {})
    with pytest.raises(RecordingError, match=r"unknown dpp message 'Nope'"):
        wire.encode_batch("Nope", {}, {})
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch\.phi_rad.*multiple of 8"):
        wire.decode_batch("JointBatch", _key(6, 2) + b"\x03abc")
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch\.episode.*wire type 1"):
        wire.decode_batch("JointBatch", _key(1, 1) + b"\0" * 8)
    with pytest.raises(RecordingError, match=r"dpp\.JointBatch\.t_ns.*runs past the end"):
        wire.decode_batch("JointBatch", _key(2, 2) + b"\x10" + b"\0" * 8)


def test_paddle_transform_bytes_match_protobuf():
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    from ingest.recording.recorder import frame_transform_bytes

    rng = np.random.default_rng(3)
    cases = [(0, 0.0, 0.0, 0.0, 1.0), (1_000_000_000, -0.0, 0.0, 1.0, 0.0), (7, 0.5, 0.5, 0.5, 0.5)]
    cases += [(int(rng.integers(0, 2**62)), *unit_quaternions(rng, 1)[0]) for _ in range(200)]
    for t, x, y, z, w in cases:
        msg = FrameTransform(parent_frame_id="world", child_frame_id="paddle")
        msg.timestamp.seconds, msg.timestamp.nanos = divmod(t, 1_000_000_000)
        msg.translation.x = 0.0
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = x, y, z, w
        assert frame_transform_bytes(t, x, y, z, w) == msg.SerializeToString(), (t, x, y, z, w)


def test_generated_code_is_up_to_date():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_protos.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ---------------------------------------------------------------------------------------
# recorder + reader


@pytest.fixture(scope="module")
def raw_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("raw") / "session.mcap"
    exp = write_session(path, "raw")
    return path, exp


@pytest.fixture(scope="module")
def png_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("png") / "session_png.mcap"
    exp = write_session(path, "png", seed=1, compression="lz4")
    return path, exp


@pytest.fixture(scope="module")
def jpeg_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("jpeg") / "session_jpeg.mcap"
    exp = write_session(path, "jpeg", seed=2)
    return path, exp


def test_iter_decoded_round_trip_every_channel(raw_session):
    path, exp = raw_session
    got = gather(iter_decoded(path), path)
    assert set(got["log_times"]) == set(ch.CHANNELS)  # every channel of the contract
    check_same(exp, got, "raw")
    # streaming (file order) gives the same content
    check_same(exp, gather(iter_decoded(path, log_time_order=False), path), "raw")
    # topic filter
    only = gather(iter_decoded(path, [ch.OBSERVER_STATE, ch.EPISODE]), path)
    assert set(only["log_times"]) == {ch.OBSERVER_STATE, ch.EPISODE}


def embedded_schema_messages(path):
    """(schema, channel, message, decoded) of every message of a recording decoded with
    mcap_protobuf's DecoderFactory, i.e. with nothing but the FileDescriptorSets in the
    file; each checked to be decoded from those, not by dpp's generated classes."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            assert schema.name == decoded.DESCRIPTOR.full_name
            assert type(decoded) is not getattr(dpp_pb2, schema.name.removeprefix("dpp."), None)
            yield schema, channel, message, decoded


def test_embedded_schemas_alone_decode_every_channel(raw_session):
    """Decode with mcap_protobuf's DecoderFactory: only the FileDescriptorSets in the file."""
    path, exp = raw_session
    items = []
    for schema, channel, message, decoded in embedded_schema_messages(path):
        if schema.name.startswith("dpp."):
            scalars, cols = message_to_columns(decoded)
            items.append((channel.topic, message.log_time, scalars, cols))
        else:
            items.append((channel.topic, message.log_time, None, decoded))
    got = gather(items, path)
    assert set(got["log_times"]) == set(ch.CHANNELS)
    check_same(exp, got, "raw")


@pytest.mark.parametrize("fixture", ["png_session", "jpeg_session"])
def test_compressed_frames(fixture, request):
    path, exp = request.getfixturevalue(fixture)
    encoding = "png" if fixture == "png_session" else "jpeg"
    check_same(exp, gather(iter_decoded(path), path), encoding)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name for c in reader.get_summary().channels.values()}
        assert schemas[ch.LEFT_IMAGE] == schemas[ch.RIGHT_IMAGE] == "foxglove.CompressedImage"
        items = [(c.topic, m.log_time, None, d) for s, c, m, d in reader.iter_decoded_messages(topics=[ch.LEFT_IMAGE, ch.RIGHT_IMAGE, ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION, ch.ROBOT_PADDLE])]
    sub = gather(items, path)
    for camera in ch.CAMERAS:
        assert len(sub["foxglove"][ch.image_topic(camera)]) == len(exp.frames[camera])
    assert read_info(path).metadata["dpp.run"]["frame_encoding"] == encoding


def _rerun_images(rrd: pathlib.Path) -> dict[str, list[bytes]]:
    """Entity path -> image payloads (raw buffer or encoded blob) found in an .rrd."""
    import rerun.chunk as rc

    out: dict[str, list[bytes]] = {}
    for chunk in rc.RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        for field in batch.schema:
            if field.name in ("Image:buffer", "EncodedImage:blob"):
                for row in batch.column(field.name).to_pylist():
                    if row:
                        out.setdefault(chunk.entity_path, []).append(bytes(row[0]))
    return out


@pytest.mark.parametrize("fixture", ["raw_session", "png_session"])
def test_rerun_mcap_convert_shows_both_cameras(fixture, request, tmp_path):
    path, exp = request.getfixturevalue(fixture)
    rrd = tmp_path / "out.rrd"
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "cfg"), XDG_DATA_HOME=str(tmp_path / "data"))
    r = subprocess.run([str(BIN / "rerun"), "mcap", "convert", str(path), "-o", str(rrd)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert rrd.stat().st_size > 0
    images = _rerun_images(rrd)
    for camera in ch.CAMERAS:
        payloads = images.get(ch.image_topic(camera), [])
        assert len(payloads) == len(exp.frames[camera]), (camera, sorted(images))
        if fixture == "raw_session":
            assert payloads[0] == exp.frames[camera][0][1].tobytes()
        else:
            assert payloads[0].startswith(b"\x89PNG")


def test_identical_calls_give_identical_bytes(tmp_path, raw_session):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_session(a, "raw")
    write_session(b, "raw")
    assert a.read_bytes() == b.read_bytes() == raw_session[0].read_bytes()
    c, d = tmp_path / "c.mcap", tmp_path / "d.mcap"
    write_session(c, "jpeg", seed=3)
    write_session(d, "jpeg", seed=3)
    assert c.read_bytes() == d.read_bytes()
    e = tmp_path / "e.mcap"
    write_session(e, "raw", seed=4)
    assert e.read_bytes() != a.read_bytes()


def test_refuses_existing_path(tmp_path):
    path = tmp_path / "exists.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(RecordingError, match="exists.mcap.*refusing to overwrite"):
        Recorder.open(path, METADATA)
    assert path.read_bytes() == b"keep me"


def test_read_info_counts_and_episodes(raw_session):
    path, exp = raw_session
    info = read_info(path)
    assert info.complete and info.size_bytes == path.stat().st_size
    want = exp.sample_counts()
    assert {c.topic: c.sample_count for c in info.channels} == want
    assert {k: int(v) for k, v in info.metadata["dpp.counts"].items()} == want
    # message counts: one message per event/frame; batches hold many samples each
    msgs = {c.topic: c.message_count for c in info.channels}
    for topic in (ch.MIC_IMPACTS, ch.EPISODE, ch.LEFT_IMAGE, ch.ROBOT_PADDLE):
        assert msgs[topic] == want[topic]
    got = gather(iter_decoded(path), path)
    for topic in exp.batch:
        assert msgs[topic] == len(got["log_times"][topic]) < want[topic] / 10
    assert {c.topic: c.schema_name for c in info.channels} == {t: s.schema_name for t, s in ch.CHANNELS.items()}
    assert info.start_time_ns == 0
    assert info.end_time_ns == EPISODES[-1][1] + EPISODES[-1][2]
    assert info.duration_s == pytest.approx(info.end_time_ns / 1e9)
    assert [(e.episode, e.start_t_ns, e.end_t_ns, e.outcome) for e in info.episodes] == [
        (e, s, s + d, o) for e, s, d, o, _ in EPISODES]
    assert info.episodes[0].time_to_rest_s == 1.1 and math.isnan(info.episodes[1].time_to_rest_s)
    run = RunMetadata.from_dict(info.metadata["dpp.run"])
    assert run == RunMetadata(**{**METADATA.to_dict(), "frame_encoding": "raw"})
    import hashlib

    assert run.thresholds_sha256 == hashlib.sha256(METADATA.thresholds_json.encode()).hexdigest()
    d = info_dict(info)
    assert json.loads(json.dumps(d, allow_nan=False))["episodes"][1]["time_to_rest_s"] is None
    text = format_info(info)
    for topic in ch.CHANNELS:
        assert topic in text
    assert "out_of_reach" in text and "timeout" in text and "complete" in text


def test_batches_follow_windows_episodes_and_thresholds(raw_session):
    path, exp = raw_session
    per_topic: dict[str, list] = {}
    for topic, log_time, scalars, cols in iter_decoded(path):
        if ch.CHANNELS[topic].kind == ch.KIND_BATCH:
            per_topic.setdefault(topic, []).append((log_time, scalars, cols))
    for topic, batches in per_topic.items():
        for log_time, scalars, cols in batches:
            t = cols["t_ns"]
            assert log_time == t[-1], topic  # log time = last sample
            assert t[0] // 1_000_000_000 == t[-1] // 1_000_000_000, topic  # one 1-s window
        for (_, s1, c1), (_, s2, c2) in zip(batches, batches[1:]):
            assert c1["t_ns"][-1] < c2["t_ns"][0]
    # a new batch starts where the thresholds changed (episode 1, 750 ms in)
    modes = [(s["thresholds_version"], s["episode"], c["t_ns"][0]) for _, s, c in per_topic[ch.CONTROLLER_MODE]]
    change = EPISODES[1][1] + 750 * MS
    assert any(v == "v2" and e == 1 and t0 >= change for v, e, t0 in modes)
    for _, s, c in per_topic[ch.CONTROLLER_MODE]:
        if s["episode"] == 1:
            assert (s["thresholds_version"] == "v2") == bool(c["t_ns"][0] >= change)
    # single-sample truth states were batched too: at most ~2 batches per episode-second
    assert len(per_topic[ch.TRUTH_STATE]) <= 2 * len(EPISODES) + 8


def _slab_writer(rec: Recorder, t0: int, t1: int, rng) -> None:
    t = np.arange(t0, t1, OBS_DT, dtype=np.int64)
    n = t.size
    rec.add_ball_states(ch.OBSERVER_STATE, 0, t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                        np.zeros((n, 6)), np.ones(n, bool), np.zeros(n, bool))
    tj = np.arange(t0 - t0 % JOINT_DT + (JOINT_DT if t0 % JOINT_DT else 0), t1, JOINT_DT, dtype=np.int64)
    q = rng.normal(size=(tj.size, 3))
    rec.add_joints(0, tj, q, q, q, q)


def test_crash_leaves_a_salvageable_file(tmp_path):
    path = tmp_path / "crash.mcap"
    rng = np.random.default_rng(5)
    rec = Recorder.open(path, METADATA, {c: calibration(c) for c in ch.CAMERAS})
    rec.episode_start(0, 0, seed=1, pos_m=[0, 0, 1], vel_mps=[0, 0, 0])
    for a in range(0, 5_000 * MS, 100 * MS):  # 5 s of samples in 100 ms slabs
        _slab_writer(rec, a, a + 100 * MS, rng)
        rec.paddle_pose(a, [0, 0, 0, 1])
    last_written = int(np.arange(0, 5_000 * MS, OBS_DT)[-1])
    crashed = tmp_path / "crashed.mcap"
    shutil.copyfile(path, crashed)  # the process "dies" here: no close()
    rec.close()

    # the seeking reader cannot use it: no footer, no summary
    with open(crashed, "rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())
    with pytest.raises(RecordingError, match="crashed.mcap.*salvage=True"):
        list(iter_decoded(crashed))

    # mcap's streaming reader salvages every complete chunk
    salvaged = []
    with open(crashed, "rb") as f:
        try:
            for schema, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                if channel.topic == ch.OBSERVER_STATE:
                    salvaged.append(wire.decode_batch(schema.name, message.data)[1]["t_ns"])
        except EndOfFile:
            pass
    t_salvaged = np.concatenate(salvaged)
    full = np.concatenate([c["t_ns"] for _, _, _, c in iter_decoded(path, [ch.OBSERVER_STATE])])
    assert np.array_equal(t_salvaged, full[: t_salvaged.size])  # an exact prefix
    assert last_written - t_salvaged[-1] <= 1_000 * MS + OBS_DT, (last_written, t_salvaged[-1])
    assert t_salvaged[-1] >= 3_900 * MS

    # our reader does the same on request, and read_info reports the salvage
    ours = np.concatenate([c["t_ns"] for _, _, _, c in iter_decoded(crashed, [ch.OBSERVER_STATE], salvage=True)])
    assert np.array_equal(ours, t_salvaged)
    info = read_info(crashed)
    assert not info.complete and "INCOMPLETE" in format_info(info)
    assert info.channel(ch.OBSERVER_STATE).sample_count == t_salvaged.size
    assert info.metadata["dpp.run"]["seed"] == METADATA.seed  # written at open
    assert info.episodes[0].start_t_ns == 0 and info.episodes[0].outcome is None
    full_info = read_info(path)
    assert full_info.complete and full_info.channel(ch.OBSERVER_STATE).sample_count == full.size
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.chunk_count >= 5  # flushed every second


def test_recorder_rejects_bad_input_with_named_fields(tmp_path):
    rec = Recorder.open(tmp_path / "bad.mcap", METADATA)
    t = np.array([0, 10, 20])
    ok = dict(pos_m=np.zeros((3, 3)), vel_mps=np.zeros((3, 3)), var_diag=np.zeros((3, 6)),
              valid=np.ones(3, bool), contact=np.zeros(3, bool))
    with pytest.raises(RecordingError, match=r"/observer/state.*pos_m.*\(3, 3\).*\(3, 2\)"):
        rec.add_ball_states(ch.OBSERVER_STATE, 0, t, **{**ok, "pos_m": np.zeros((3, 2))})
    with pytest.raises(RecordingError, match=r"/observer/state.*non-decreasing.*t_ns\[2\]=5"):
        rec.add_ball_states(ch.OBSERVER_STATE, 0, np.array([0, 10, 5]), **ok)
    with pytest.raises(RecordingError, match=r"/observer/state.*integer nanoseconds.*float"):
        rec.add_ball_states(ch.OBSERVER_STATE, 0, t * 1.0, **ok)
    rec.add_ball_states(ch.OBSERVER_STATE, 0, t + 100, **ok)
    with pytest.raises(RecordingError, match=r"/observer/state.*time order.*t_ns=0 after t_ns=120"):
        rec.add_ball_states(ch.OBSERVER_STATE, 0, t, **ok)
    with pytest.raises(RecordingError, match=r"add_ball_states.*topic.*'/truth/impacts'"):
        rec.add_ball_states(ch.TRUTH_IMPACTS, 0, t, **ok)
    with pytest.raises(RecordingError, match=r"unknown camera 'middle'"):
        rec.write_frame("middle", 0, np.zeros((4, 4), np.uint8))
    with pytest.raises(RecordingError, match=r"/camera/left/image.*uint8.*float64"):
        rec.write_frame("left", 0, np.zeros((4, 4)))
    bad_mode = len(ch.MODE_NAMES)
    with pytest.raises(RecordingError, match=rf"/controller/mode.*mode in 0\.\.{bad_mode - 1}.*\[0, {bad_mode}\]"):
        rec.add_modes(0, t, np.array([0, 1, bad_mode]), np.zeros(3), np.zeros(3), np.zeros(3),
                      thresholds_version="v", k1_jpkg=1, k2_m=1, k3_mps=1, k4_jpkg=1)
    # mode and estimate_t_ns share one integer-array check (shape and dtype in the message)
    with pytest.raises(RecordingError, match=r"/controller/mode: expected mode as \(n,\)=3 integers, got shape "
                                             r"\(3,\) dtype float64"):
        rec.add_modes(0, t, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                      thresholds_version="v", k1_jpkg=1, k2_m=1, k3_mps=1, k4_jpkg=1)
    with pytest.raises(RecordingError, match=r"/controller/input: expected estimate_t_ns as \(n,\)=3 integer ns, "
                                             r"got shape \(2,\) dtype int64"):
        rec.add_control_inputs(0, t, np.array([0, 1]), np.zeros((3, 6)), np.ones(3, bool))
    with pytest.raises(RecordingError, match=r"/controller/input: expected estimate_t_ns >= 0, got -1"):
        rec.add_control_inputs(0, t, np.array([0, -1, 2]), np.zeros((3, 6)), np.ones(3, bool))
    with pytest.raises(RecordingError, match=r"/episode: cannot end episode 4: it never started"):
        rec.episode_end(4, 10, "success")
    rec.episode_start(4, 10, seed=1, pos_m=[0, 0, 0], vel_mps=[0, 0, 0])
    with pytest.raises(RecordingError, match=r"/episode.*outcome.*'won'"):
        rec.episode_end(4, 20, "won")
    with pytest.raises(RecordingError, match=r"/robot/paddle.*unit quaternion"):
        rec.paddle_pose(30, [0, 0, 0, 2])
    with pytest.raises(RecordingError, match=r"/truth/impacts.*pos_m and vn_rel_mps"):
        rec.impact(ch.TRUTH_IMPACTS, 4, 40, 1.0)
    with pytest.raises(RecordingError, match=r"/camera/left/transform: expected a unit quaternion"):
        rec.write_camera_transform("left", 45, [1, 0, 1], [0, 0, 0, 2])
    with pytest.raises(RecordingError, match=r"/camera/right/transform: expected translation_m of 3 numbers"):
        rec.write_camera_transform("right", 45, [1, 0], [0, 0, 0, 1])
    with pytest.raises(RecordingError, match=r"calibration of camera 'left'.*missing.*'P'"):
        rec.write_calibration("left", 50, {"width": 4, "height": 4, "K": [1] * 9})
    with pytest.raises(RecordingError, match=r"RunMetadata.source.*'robot'"):
        RunMetadata(source="robot")
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecordingError, match="closed"):
        rec.impact(ch.MIC_IMPACTS, 0, 60, 1.0)
    info = read_info(tmp_path / "bad.mcap")
    assert info.complete and info.channel(ch.OBSERVER_STATE).sample_count == 3


def test_exception_in_context_still_finishes_the_file(tmp_path):
    path = tmp_path / "aborted.mcap"
    with pytest.raises(ZeroDivisionError):
        with Recorder.open(path, METADATA) as rec:
            rec.ball_state(ch.OBSERVER_STATE, 0, 5, [0, 0, 0], [0, 0, 0], np.zeros(6), True, False)
            1 / 0
    info = read_info(path)
    assert info.complete
    assert info.metadata["dpp.aborted"]["exception"].startswith("ZeroDivisionError")
    assert info.channel(ch.OBSERVER_STATE).sample_count == 1
