"""The events of a dpp recording: checked arguments -> the scalars of one event message.

Impacts (/mic/impacts, /truth/impacts), pokes (/truth/pokes) and episode markers
(/episode) are one ``dpp.*`` message each; these functions check what a ``Recorder``
method was given and return the message's fields by wire name (times in ns, positions
in m, velocities in m/s, the outcome as its code in ``channels.OUTCOME_NAMES``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.checks import episode, t_scalar, vec
from ingest.recording.wirespec import message_spec
from pipeline.errors import RecordingError


def impact(topic: str, episode_: int, t_ns: int, amplitude: float, pos_m, vn_rel_mps, kind: int) -> dict[str, Any]:
    """The fields of one impact (``Recorder.impact``)."""
    if topic not in ch.IMPACT_TOPICS:
        raise RecordingError(f"impact: expected topic in {ch.IMPACT_TOPICS}, got {topic!r}")
    scalars: dict[str, Any] = {"episode": episode(episode_, topic), "t_ns": t_scalar(t_ns, topic),
                               "amplitude": float(amplitude)}
    if topic == ch.TRUTH_IMPACTS:
        if pos_m is None or vn_rel_mps is None:
            raise RecordingError(f"{topic}: expected pos_m and vn_rel_mps for a truth impact, "
                                 f"got pos_m={pos_m!r} vn_rel_mps={vn_rel_mps!r}")
        x, y, z = vec(pos_m, 3, topic, "pos_m")
        if kind not in (0, 1, 2):
            raise RecordingError(f"{topic}: expected kind 0/1/2 {ch.IMPACT_KIND_NAMES}, got {kind!r}")
        scalars.update(x_m=x, y_m=y, z_m=z, vn_rel_mps=float(vn_rel_mps), kind=int(kind))
    elif pos_m is not None or vn_rel_mps is not None or kind != 0:
        raise RecordingError(f"{topic}: microphone impacts carry only time and amplitude; got pos_m/vn_rel_mps/kind")
    return scalars


def _column(values, n: int, topic: str, name: str) -> np.ndarray:
    """``values`` as an array of shape (n,): one entry per impact, or a RecordingError."""
    a = np.asarray(values)
    if a.shape != (n,):
        raise RecordingError(f"{topic}: expected {name} of shape ({n},) for {n} impacts, got shape {a.shape}")
    return a


def impact_messages(topic: str, episode_: int, t: np.ndarray, amplitude: np.ndarray, pos_m, vn_rel_mps,
                    kind) -> list[tuple[int, bytes]]:
    """(t_ns, wire bytes) of n impacts (``Recorder.add_impacts``: t (n,) int64 ns, checked,
    amplitude (n,) float64; pos_m (n, 3), vn_rel_mps (n,), kind (n,) or None), the message
    of each the bytes ``wire.encode_batch`` gives for the fields ``impact`` makes of it: the
    same checks, made on the arrays, and each field encoded by the same function."""
    if topic not in ch.IMPACT_TOPICS:
        raise RecordingError(f"impact: expected topic in {ch.IMPACT_TOPICS}, got {topic!r}")
    n = t.size
    spec = message_spec(ch.IMPACT)
    f = {fd.name: fd for fd in spec.fields}
    enc = wire._scalar_bytes
    head = enc(spec, f["episode"], episode(episode_, topic))
    f_t, f_amp = f["t_ns"], f["amplitude"]
    times, amps = t.tolist(), [float(a) for a in amplitude.tolist()]
    if topic == ch.TRUTH_IMPACTS:
        if pos_m is None or vn_rel_mps is None:
            raise RecordingError(f"{topic}: expected pos_m and vn_rel_mps for a truth impact, "
                                 f"got pos_m={pos_m!r} vn_rel_mps={vn_rel_mps!r}")
        p = np.asarray(pos_m, dtype=float)
        if p.shape != (n, 3):
            raise RecordingError(f"{topic}: expected pos_m of shape ({n}, 3) for {n} impacts, got shape {p.shape}")
        p = p.tolist()
        vn = [float(x) for x in _column(vn_rel_mps, n, topic, "vn_rel_mps").tolist()]
        kinds = [0] * n if kind is None else [int(k) for k in _column(kind, n, topic, "kind").tolist()]
        for k in kinds:
            if k not in (0, 1, 2):
                raise RecordingError(f"{topic}: expected kind 0/1/2 {ch.IMPACT_KIND_NAMES}, got {k!r}")
        fx, fy, fz, fv, fk = f["x_m"], f["y_m"], f["z_m"], f["vn_rel_mps"], f["kind"]
        return [(ti, b"".join((head, enc(spec, f_t, ti), enc(spec, f_amp, a), enc(spec, fx, x), enc(spec, fy, y),
                               enc(spec, fz, z), enc(spec, fv, v), enc(spec, fk, k))))
                for ti, a, (x, y, z), v, k in zip(times, amps, p, vn, kinds)]
    if pos_m is not None or vn_rel_mps is not None or (kind is not None and any(_column(kind, n, topic, "kind") != 0)):
        raise RecordingError(f"{topic}: microphone impacts carry only time and amplitude; got pos_m/vn_rel_mps/kind")
    return [(ti, b"".join((head, enc(spec, f_t, ti), enc(spec, f_amp, a)))) for ti, a in zip(times, amps)]


def poke(episode_: int, t_ns: int, dv_mps) -> dict[str, Any]:
    """The fields of one poke (``Recorder.poke``): velocity change ``dv_mps`` (3,) m/s."""
    topic = ch.TRUTH_POKES
    e = episode(episode_, topic)
    t = t_scalar(t_ns, topic)
    dvx, dvy, dvz = vec(dv_mps, 3, topic, "dv_mps")
    return {"episode": e, "t_ns": t, "dvx_mps": dvx, "dvy_mps": dvy, "dvz_mps": dvz}


def episode_start(episode_: int, t_ns: int, seed: int, pos_m, vel_mps) -> dict[str, Any]:
    """The fields of an episode's start marker (``Recorder.episode_start``)."""
    topic = ch.EPISODE
    e = episode(episode_, topic)
    t = t_scalar(t_ns, topic)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
        raise RecordingError(f"{topic}: expected seed as an integer in [0, 2**64), got {seed!r}")
    x, y, z = vec(pos_m, 3, topic, "pos_m")
    vx, vy, vz = vec(vel_mps, 3, topic, "vel_mps")
    return {"episode": e, "t_ns": t, "kind": ch.EPISODE_MARKER_START, "outcome": 0,
            "time_to_rest_s": math.nan, "seed": int(seed),
            "x_m": x, "y_m": y, "z_m": z, "vx_mps": vx, "vy_mps": vy, "vz_mps": vz}


def outcome_code(outcome: int | str) -> int:
    """The code of an outcome given by name or number (``channels.OUTCOME_NAMES``)."""
    names = ch.OUTCOME_NAMES
    if isinstance(outcome, str):
        if outcome not in names:
            raise RecordingError(f"{ch.EPISODE}: expected outcome in {names}, got {outcome!r}")
        return names.index(outcome)
    if isinstance(outcome, (int, np.integer)) and not isinstance(outcome, bool) and 0 <= outcome < len(names):
        return int(outcome)
    raise RecordingError(f"{ch.EPISODE}: expected outcome in {names} or 0..{len(names) - 1}, got {outcome!r}")


def episode_end(e: int, t: int, code: int, time_to_rest_s: float) -> dict[str, Any]:
    """The fields of an episode's end marker (episode, time and outcome code checked)."""
    return {"episode": e, "t_ns": t, "kind": ch.EPISODE_MARKER_END, "outcome": code,
            "time_to_rest_s": float(time_to_rest_s)}
