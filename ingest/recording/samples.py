"""The samples of the batch channels: checked arguments -> wire columns.

Each function takes what a ``Recorder.add_*`` method takes (arrays of n samples in the
units of the argument names), checks it and returns ``Samples``: the topic, the batch
scalars shared by the n samples, the int64 times in ns and the columns by wire field
name (copies: the caller may reuse its arrays). The recorder buffers them
(ingest.recording.batching).
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import numpy as np

from ingest.recording import channels as ch
from ingest.recording.batching import BatchScalars
from ingest.recording.checks import col, episode, int_array, t_array
from pipeline.columns import POSITION_COLUMNS as XYZ_M, VELOCITY_COLUMNS as VXYZ_MPS
from pipeline.errors import RecordingError

JOINTS = ("phi", "theta", "psi")


class Samples(NamedTuple):
    topic: str
    scalars: BatchScalars
    t_ns: np.ndarray  # (n,) int64 ns, non-decreasing
    columns: dict[str, np.ndarray]  # wire field name -> (n,) or (n, k) array


def _start(topic: str, episode_: Any, t_ns: Any) -> tuple[int, np.ndarray, int]:
    """(episode, times, n) of a call adding n samples to ``topic``."""
    e = episode(episode_, topic)
    t = t_array(t_ns, topic)
    return e, t, t.size


def _split(a: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The columns of an (n, k) array under k names."""
    return {name: a[:, j] for j, name in enumerate(names)}


def ball_states(topic: str, episode_: int, t_ns, pos_m, vel_mps, var_diag, valid, contact) -> Samples:
    """Ball states (``Recorder.add_ball_states``) on /observer/state or /truth/state."""
    if topic not in ch.BALL_STATE_TOPICS:
        raise RecordingError(f"add_ball_states: expected topic in {ch.BALL_STATE_TOPICS}, got {topic!r}")
    e, t, n = _start(topic, episode_, t_ns)
    cols = {"t_ns": t,
            **_split(col(pos_m, n, 3, np.float64, topic, "pos_m"), XYZ_M),
            **_split(col(vel_mps, n, 3, np.float64, topic, "vel_mps"), VXYZ_MPS),
            "var_diag": col(var_diag, n, 6, np.float32, topic, "var_diag"),
            "valid": col(valid, n, None, bool, topic, "valid"),
            "contact": col(contact, n, None, bool, topic, "contact")}
    return Samples(topic, (("episode", e),), t, cols)


def switches(mode: np.ndarray, last: int | None) -> np.ndarray:
    """Where ``mode`` changes against the sample before it (the first against ``last``, the
    episode's latest recorded mode; not a switch when there is none)."""
    prev = np.empty(len(mode), dtype=np.int64)
    if len(mode):
        prev[0] = int(mode[0]) if last is None else last
        prev[1:] = mode[:-1]
    return mode != prev


def modes(episode_: int, t_ns, mode, eta_jpkg, phi_m, kappa_mps, switched, last_mode: Mapping[int, int], *,
          thresholds_version: str, k1_jpkg: float, k2_m: float, k3_mps: float, k4_jpkg: float,
          topic: str = ch.CONTROLLER_MODE, names: tuple[str, ...] = ch.MODE_NAMES) -> Samples:
    """Controller modes (``Recorder.add_modes``); ``last_mode``: episode -> the mode of its
    latest sample recorded, against which ``switched=None`` is computed. ``topic`` and
    ``names``: /controller/behaviour and the run's behaviour names (``Recorder.add_behaviours``)."""
    e, t, n = _start(topic, episode_, t_ns)
    m = int_array(mode, n, topic, "mode")
    if n and (m.min() < 0 or m.max() >= len(names)):
        raise RecordingError(f"{topic}: expected mode in 0..{len(names) - 1} {tuple(names)}, "
                             f"got range [{m.min()}, {m.max()}]")
    m = m.astype(np.uint32)
    if switched is None:
        sw = switches(m, last_mode.get(e))
    else:
        sw = col(switched, n, None, bool, topic, "switched")
    if not isinstance(thresholds_version, str):
        raise RecordingError(f"{topic}: expected thresholds_version as a str, got {thresholds_version!r}")
    try:
        k1, k2, k3, k4 = (float(k) for k in (k1_jpkg, k2_m, k3_mps, k4_jpkg))
    except (TypeError, ValueError):
        raise RecordingError(
            f"{topic}: expected numbers for k1_jpkg, k2_m, k3_mps, k4_jpkg, got "
            f"{(k1_jpkg, k2_m, k3_mps, k4_jpkg)!r}"
        ) from None
    cols = {"t_ns": t, "mode": m,
            "eta_jpkg": col(eta_jpkg, n, None, np.float64, topic, "eta_jpkg"),
            "phi_m": col(phi_m, n, None, np.float64, topic, "phi_m"),
            "kappa_mps": col(kappa_mps, n, None, np.float64, topic, "kappa_mps"),
            "switched": sw}
    scalars = (("episode", e), ("thresholds_version", thresholds_version),
               ("k1_jpkg", k1), ("k2_m", k2), ("k3_mps", k3), ("k4_jpkg", k4))
    return Samples(topic, scalars, t, cols)


def blobs(camera: str, episode_: int, t_ns, uv_px, mass, found, window_uv_px, window_half_px) -> Samples:
    """Blob detections of ``camera`` (``Recorder.add_blobs``)."""
    topic = ch.blobs_topic(camera)
    e, t, n = _start(topic, episode_, t_ns)
    uv = col(uv_px, n, 2, np.float32, topic, "uv_px")
    wuv = col(window_uv_px, n, 2, np.float32, topic, "window_uv_px")
    cols = {"t_ns": t, **_split(uv, ("u_px", "v_px")),
            "mass": col(mass, n, None, np.float32, topic, "mass"),
            "found": col(found, n, None, bool, topic, "found"),
            **_split(wuv, ("window_u_px", "window_v_px")),
            "window_half_px": col(window_half_px, n, None, np.float32, topic, "window_half_px")}
    return Samples(topic, (("episode", e), ("camera", camera)), t, cols)


def joints(episode_: int, t_ns, q_ref_rad, q_rad, qd_ref_radps, qd_radps) -> Samples:
    """Joint states (``Recorder.add_joints``), each array (n, 3) in the order ``JOINTS``."""
    topic = ch.ROBOT_JOINTS
    e, t, n = _start(topic, episode_, t_ns)
    cols: dict[str, np.ndarray] = {"t_ns": t}
    for arr, name, suffix in ((q_ref_rad, "q_ref_rad", "_ref_rad"), (q_rad, "q_rad", "_rad"),
                              (qd_ref_radps, "qd_ref_radps", "_ref_radps"), (qd_radps, "qd_radps", "_radps")):
        cols.update(_split(col(arr, n, 3, np.float64, topic, name), tuple(j + suffix for j in JOINTS)))
    return Samples(topic, (("episode", e),), t, cols)


def control_inputs(episode_: int, t_ns, estimate_t_ns, state, valid) -> Samples:
    """Control-step inputs (``Recorder.add_control_inputs``)."""
    topic = ch.CONTROL_INPUT
    e, t, n = _start(topic, episode_, t_ns)
    est_t = int_array(estimate_t_ns, n, topic, "estimate_t_ns", "integer ns").astype(np.int64)
    if n and est_t.min() < 0:
        raise RecordingError(f"{topic}: expected estimate_t_ns >= 0, got {est_t.min()}")
    cols = {"t_ns": t, "estimate_t_ns": est_t,
            **_split(col(state, n, 6, np.float64, topic, "state"), XYZ_M + VXYZ_MPS),
            "valid": col(valid, n, None, bool, topic, "valid")}
    return Samples(topic, (("episode", e),), t, cols)
