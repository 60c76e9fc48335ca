"""MCAP recorder of the dpp recording contract, used by the simulator and by rig code.

One ``Recorder`` writes one MCAP file (one session, one or more episodes)::

    with Recorder.open("run.mcap", RunMetadata(source="sim", seed="7"), calibration) as rec:
        rec.episode_start(0, t_ns, seed=7, pos_m=p0, vel_mps=v0)
        rec.add_ball_states(channels.OBSERVER_STATE, 0, t_ns, pos, vel, var_diag, valid, contact)
        rec.write_frame("left", t_ns, image)
        rec.episode_end(0, t_ns, "success", time_to_rest_s=2.5)

Times are integer nanoseconds of log time (``t_ns``); every other quantity is in SI
units named in the argument (``_m``, ``_mps``, ``_rad``, ``_radps``, ``_px``, ``_jpkg``,
``_s``).

Batching (ingest.recording.batching): samples of the high-rate channels (ball states,
modes, blobs, joints, control inputs), added in bulk or one at a time, are buffered per
channel and written as one columnar message (``dpp.*Batch``, ingest.recording.wire) per
channel and batch window of ``batch_s``; events (impacts, pokes, episode markers),
frames, calibrations and paddle poses are one message each, written immediately.

Crash safety: at every multiple of ``flush_s`` of log time the batches holding earlier
samples are written and the MCAP chunk is closed and flushed to the OS, so a crashed
process leaves a file whose complete chunks can be salvaged (ingest.recording.reader).
The file is written in place, never renamed.

Determinism: identical calls give a byte-identical file; nothing reads the clock.
At close the recorder writes the metadata record "dpp.counts" (topic -> number of
samples, i.e. rows, written) next to "dpp.run" (RunMetadata, written at open).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Callable

import numpy as np

from ingest.recording import channels as ch
from ingest.recording import events, samples
from ingest.recording import wire
from ingest.recording.batching import Batches, BatchScalars
from ingest.recording.checks import col, t_array, t_scalar, unit_quaternion
from ingest.recording.checks import episode as check_episode
from ingest.recording.foxglove import (calibration_message, camera_transform, file_descriptor_set, frame_message,
                                       frame_transform_bytes, set_timestamp)
from ingest.recording.mcapout import COMPRESSIONS, McapOut
from ingest.recording.opening import check_options, create, static_messages
from ingest.recording.rowpack import RowLayout
from ingest.recording.runmeta import FRAME_ENCODINGS, RunMetadata
from pipeline.errors import RecordingError

METADATA_ABORTED = "dpp.aborted"


class Recorder:
    """Writes one dpp MCAP recording. Create with ``Recorder.open``; close with ``close()``
    or use it as a context manager. Not thread-safe.

    The recorder routes: each method checks its arguments (ingest.recording.samples,
    events, foxglove), hands batch samples to the buffers (ingest.recording.batching)
    and writes everything else at once."""

    def __init__(self, *_args: Any, **_kwargs: Any) -> None:
        raise TypeError("use Recorder.open(path, metadata, ...)")

    # -- lifecycle ----------------------------------------------------------------------

    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        metadata: RunMetadata,
        calibration: dict[str, dict] | None = None,
        *,
        camera_poses: dict[str, tuple] | None = None,
        obstacles: list[tuple] | None = None,
        cup: tuple | None = None,
        compression: str = "zstd",
        zstd_level: int | None = None,
        frame_encoding: str = "raw",
        batch_s: float = 1.0,
        flush_s: float = 1.0,
        chunk_size: int = 1 << 20,
        jpeg_quality: int = 95,
        extra_metadata: dict[str, dict[str, str]] | None = None,
    ) -> Recorder:
        """Create the MCAP file at ``path`` (refused if it exists) and start a session.

        ``metadata``: written at once as the "dpp.run" record. ``calibration``: camera
        name ("left"/"right") -> foxglove.CameraCalibration fields (see
        ``write_calibration``), written at the log time of the first data added.
        ``camera_poses``: camera name -> (translation_m (3,), quaternion_xyzw (4,)), the
        static world -> camera_<name> transform (see ``write_camera_transform``), written
        with the calibrations. ``obstacles``: the workspace's boxes as (name, min_m (3,),
        max_m (3,)), written with the calibrations as one foxglove.SceneUpdate on
        /workspace/scene (nothing without obstacles); ``cup``: the workspace's cup as
        (floor centre (3,), inner radius, wall, rim height) [m], drawn in the same scene.
        ``compression``: "zstd", "lz4" or "none"; ``zstd_level``: the level of zstd chunks
        (None: zstd's default, 3; ingest.recording.mcapout.ZSTD_LEVELS). ``frame_encoding``: how frames are
        stored: "raw" (foxglove.RawImage mono8), "png" or "jpeg" (foxglove.CompressedImage,
        JPEG at ``jpeg_quality``). ``extra_metadata``: further MCAP metadata records
        (name -> str -> str), e.g. "dpp.calibration" with the cameras' intrinsics AND
        extrinsics, which foxglove.CameraCalibration cannot carry. ``batch_s`` (s of log
        time): length of a batch window;
        ``flush_s`` (s): chunk flush period; ``chunk_size`` (bytes): a chunk is also
        closed when it grows past this.
        """
        check_options(path, metadata, compression, frame_encoding, batch_s, flush_s, jpeg_quality, zstd_level)
        pending = static_messages(calibration, camera_poses, obstacles, cup)
        metadata = dataclasses.replace(metadata, frame_encoding=frame_encoding)
        stream = create(path)
        self = object.__new__(cls)
        self.path = os.fspath(path)
        self.metadata = metadata
        self.frame_encoding = frame_encoding
        self._stream = stream
        self._jpeg_quality = int(jpeg_quality)
        self._out = McapOut(stream, compression, chunk_size, zstd_level)
        self._samples = self._out.rows  # rows written per topic (the "dpp.counts" record)
        self._batches = Batches(self.path, int(round(batch_s * 1e9)), int(round(flush_s * 1e9)),
                                self._out.write, self._out.flush, self._write_pending_calibration)
        self._last_mode: dict[int, int] = {}
        self._last_behaviour: dict[int, int] = {}
        self._behaviour_names = tuple(json.loads(metadata.behaviour_names)) if metadata.behaviour_names else ()
        self._episodes_open: set[int] = set()
        self._episodes_done: set[int] = set()
        self._obstacle_ends: dict[str, str] = {}
        self._pending_calibration = pending
        self._closed = False
        self._helpers: dict[str, Any] = {}
        self._out.start(self.path, metadata.to_dict(), extra_metadata)
        return self

    def close(self) -> None:
        """Write all buffered batches, the "dpp.counts" record and the MCAP summary, and
        close the file. Calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._batches.emit_all()
            if self._pending_calibration:
                self._write_pending_calibration(self._batches.clock_ns or 0)
            counts = {topic: str(n) for topic, n in self._samples.items()}
            self._out.metadata(ch.METADATA_COUNTS, counts)
            if self._obstacle_ends:  # only episodes that ended on an obstacle
                self._out.metadata(ch.METADATA_OBSTACLES, dict(self._obstacle_ends))
            self._out.finish()
        finally:
            self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def sample_counts(self) -> dict[str, int]:
        """Samples (rows) written so far per topic, buffered ones not included."""
        return dict(self._samples)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self._closed:
            try:
                self._out.metadata(METADATA_ABORTED, {"exception": f"{exc_type.__name__}: {exc}"})
            except Exception:  # the file stays salvageable; the original error matters more
                pass
        self.close()

    # -- camera data --------------------------------------------------------------------

    def write_calibration(self, camera: str, t_ns: int, fields: dict) -> None:
        """Write a foxglove.CameraCalibration for ``camera`` at ``t_ns`` (ns).

        ``fields``: width, height (px), K (3x3 row-major, px), P (3x4 row-major, px),
        optional D, R (3x3), distortion_model, frame_id (default camera_<camera>).
        """
        topic = ch.calibration_topic(camera)
        t = t_scalar(t_ns, topic)
        msg = calibration_message(camera, t, fields)
        self._event(topic, t, ch.CAMERA_CALIBRATION, msg.SerializeToString())

    def write_camera_transform(self, camera: str, t_ns: int, translation_m, quaternion_xyzw) -> None:
        """Write the static pose of ``camera`` at ``t_ns`` (ns) as foxglove.FrameTransform
        world -> camera_<camera> on /camera/<camera>/transform: ``translation_m`` (3,) the
        camera centre in the world (m), ``quaternion_xyzw`` the unit quaternion of the
        camera's axes in the world (x right, y down, z along the view)."""
        topic = ch.transform_topic(camera)
        t = t_scalar(t_ns, topic)
        msg = camera_transform(camera, t, translation_m, quaternion_xyzw)
        self._event(topic, t, ch.FRAME_TRANSFORM, msg.SerializeToString())

    def write_frame(self, camera: str, t_ns: int, image: np.ndarray | bytes, encoding: str | None = None) -> None:
        """Write one camera frame at ``t_ns`` (ns).

        ``image``: a (height, width) uint8 array (grey levels), stored in the recorder's
        frame encoding (RawImage mono8, or PNG/JPEG-encoded CompressedImage), or bytes
        already encoded as PNG/JPEG. ``encoding``: what ``image`` is ("raw" for an array,
        "png"/"jpeg" for bytes); it must agree with the recorder's frame encoding
        (default: that encoding).
        """
        topic = ch.image_topic(camera)
        t = t_scalar(t_ns, topic)
        schema_name, data = frame_message(camera, t, image, encoding, self.frame_encoding, self._jpeg_quality)
        self._event(topic, t, schema_name, data)

    # -- batch channels (bulk) ------------------------------------------------------------

    def add_ball_states(self, topic: str, episode: int, t_ns: np.ndarray, pos_m: np.ndarray, vel_mps: np.ndarray,
                        var_diag: np.ndarray, valid: np.ndarray, contact: np.ndarray) -> None:
        """Add n ball-state samples to ``topic`` (/observer/state or /truth/state).

        ``t_ns`` (n,) int ns, non-decreasing; ``pos_m`` (n,3) m; ``vel_mps`` (n,3) m/s;
        ``var_diag`` (n,6) variances of x,y,z (m^2) and vx,vy,vz ((m/s)^2); ``valid``,
        ``contact`` (n,) bool.
        """
        self._add(samples.ball_states(topic, episode, t_ns, pos_m, vel_mps, var_diag, valid, contact))

    def add_modes(self, episode: int, t_ns: np.ndarray, mode: np.ndarray, eta_jpkg: np.ndarray, phi_m: np.ndarray,
                  kappa_mps: np.ndarray, switched: np.ndarray | None = None, *, thresholds_version: str,
                  k1_jpkg: float, k2_m: float, k3_mps: float, k4_jpkg: float) -> None:
        """Add n controller-mode samples to /controller/mode.

        ``mode`` (n,) ints indexing ``channels.MODE_NAMES`` (0 juggle, 1 catch, 2 palm,
        3 hold); features ``eta_jpkg`` (J/kg),
        ``phi_m`` (m), ``kappa_mps`` (m/s), each (n,); ``switched`` (n,) bool, true where
        the mode changed at this sample (None: computed against the previous sample of
        the same episode; the first sample of an episode is not a switch). The
        thresholds K1 (J/kg), K2 (m), K3 (m/s), K4 (J/kg) and their version apply to all
        n samples; a change of them starts a new batch.
        """
        s = samples.modes(episode, t_ns, mode, eta_jpkg, phi_m, kappa_mps, switched, self._last_mode,
                          thresholds_version=thresholds_version, k1_jpkg=k1_jpkg, k2_m=k2_m, k3_mps=k3_mps,
                          k4_jpkg=k4_jpkg)
        self._add(s)
        if s.t_ns.size:
            self._last_mode[s.scalars[0][1]] = int(s.columns["mode"][-1])

    def add_behaviours(self, episode: int, t_ns: np.ndarray, behaviour: np.ndarray, eta_jpkg: np.ndarray,
                       phi_m: np.ndarray, kappa_mps: np.ndarray) -> None:
        """Add n behaviour samples to /controller/behaviour (runs of a deployment file only:
        the recorder was opened with ``RunMetadata.behaviour_names``).

        ``behaviour`` (n,) ints indexing the run's behaviour names (priority order, the last
        one "hold"); features ``eta_jpkg`` (J/kg), ``phi_m`` (m), ``kappa_mps`` (m/s) about
        that behaviour's own goal point (NaN for hold); ``switched`` is set where the behaviour
        changed against the episode's previous sample (the loop logs a sample at every
        change; the first of an episode is not a switch). The batch's thresholds_version is the deployment's
        sha256 prefix; its K1..K4 are not used (0)."""
        if not self._behaviour_names:
            raise RecordingError(f"{ch.CONTROLLER_BEHAVIOUR}: the recording has no deployment "
                                 "(RunMetadata.behaviour_names is empty)")
        s = samples.modes(episode, t_ns, behaviour, eta_jpkg, phi_m, kappa_mps, None, self._last_behaviour,
                          **dict(self.behaviour_scalars()), topic=ch.CONTROLLER_BEHAVIOUR,
                          names=self._behaviour_names)
        self._add(s)
        if s.t_ns.size:
            self._last_behaviour[s.scalars[0][1]] = int(s.columns["mode"][-1])

    def add_blobs(self, camera: str, episode: int, t_ns: np.ndarray, uv_px: np.ndarray, mass: np.ndarray,
                  found: np.ndarray, window_uv_px: np.ndarray, window_half_px: np.ndarray) -> None:
        """Add n window-manager blob detections of ``camera`` to /camera/<camera>/blobs.

        ``uv_px`` (n,2) centroid (column u, row v) in px; ``mass`` (n,) blob zeroth
        moment (grey levels); ``found`` (n,) bool; ``window_uv_px`` (n,2) search-window
        centre, px; ``window_half_px`` (n,) window half size, px.
        """
        self._add(samples.blobs(camera, episode, t_ns, uv_px, mass, found, window_uv_px, window_half_px))

    def add_joints(self, episode: int, t_ns: np.ndarray, q_ref_rad: np.ndarray, q_rad: np.ndarray,
                   qd_ref_radps: np.ndarray, qd_radps: np.ndarray) -> None:
        """Add n joint-state samples to /robot/joints.

        Each array is (n,3) in joint order (phi, theta, psi): reference and measured
        angles (rad) and rates (rad/s).
        """
        self._add(samples.joints(episode, t_ns, q_ref_rad, q_rad, qd_ref_radps, qd_radps))

    def add_control_inputs(self, episode: int, t_ns: np.ndarray, estimate_t_ns: np.ndarray, state: np.ndarray,
                           valid: np.ndarray) -> None:
        """Add n control-step inputs to /controller/input (one per servo tick).

        ``t_ns`` (n,) int ns: time of each control step, non-decreasing; ``estimate_t_ns``
        (n,) int ns: time of the newest measurement in the estimate; ``state`` (n,6): the
        ball estimate for the step time, x, y, z (m) and vx, vy, vz (m/s); ``valid`` (n,)
        bool: the observer's validity flag.
        """
        self._add(samples.control_inputs(episode, t_ns, estimate_t_ns, state, valid))

    def add_rows(self, layout: RowLayout, episode: int, t_ns: np.ndarray, rows: np.ndarray, t0_ns: int = 0,
                 scalars: BatchScalars = ()) -> None:
        """Add n samples of a batch channel as rows of a structured array (the short path
        of the simulator's segment streams, ingest.recording.rowpack): ``layout`` maps the
        rows' fields onto the wire columns of its topic; ``t_ns`` (n,) int64 the samples'
        log times (non-negative, non-decreasing); ``t0_ns`` the offset of ns fields (the
        control inputs' estimate times); ``scalars`` the batch scalars after the episode,
        as (field, value) pairs in field order, as the ``add_*`` method of the topic gives
        them (modes: thresholds_version, then k1..k4 as floats). The batch holds the same
        samples, and is written as the same bytes, as the ``add_*`` call with the
        columns ``Rows.columns()``."""
        topic = layout.topic
        spec = ch.CHANNELS.get(topic)
        if spec is None or spec.schema_name != layout.schema_name:
            raise RecordingError(f"add_rows: layout of {layout.schema_name} for topic {topic!r}")
        e = check_episode(episode, topic)
        t = t_ns if type(t_ns) is np.ndarray and t_ns.dtype == np.int64 else t_array(t_ns, topic)
        n = t.size
        if rows.shape != (n,):
            raise RecordingError(f"{topic}: expected {n} rows for {n} times, got shape {rows.shape}")
        if n:
            if t[0] < 0:
                raise RecordingError(f"{topic}: expected t_ns >= 0, got {t[0]}")
            if n > 1 and (t[1:] < t[:-1]).any():
                t_array(t, topic)  # raises, naming the first sample out of order
        self._check_open(topic)
        self._batches.add(topic, (("episode", e), *scalars), t, layout.rows(rows, t, t0_ns))
        if n and layout.mode_field is not None:
            last = self._last_behaviour if topic == ch.CONTROLLER_BEHAVIOUR else self._last_mode
            last[e] = int(rows[layout.mode_field][-1])

    @property
    def behaviour_names(self) -> tuple[str, ...]:
        """The run's behaviour names (RunMetadata.behaviour_names; empty without a deployment)."""
        return self._behaviour_names

    def last_behaviour(self, episode: int) -> int | None:
        """The behaviour of the episode's latest /controller/behaviour sample, None before the first."""
        return self._last_behaviour.get(episode)

    def behaviour_scalars(self) -> tuple:
        """The /controller/behaviour batch's scalars, (field, value) pairs: the deployment's sha256
        prefix as its thresholds_version, K1..K4 unused (0)."""
        return (("thresholds_version", self.metadata.deployment_sha256[:12]), ("k1_jpkg", 0.0), ("k2_m", 0.0),
                ("k3_mps", 0.0), ("k4_jpkg", 0.0))

    def helper(self, name: str, make: Callable[["Recorder"], Any]) -> Any:
        """A helper object of this recording, made by ``make(self)`` at the first call with
        ``name`` (the simulator's ``segmentchunk.SegmentChunker``)."""
        got = self._helpers.get(name)
        if got is None:
            got = self._helpers[name] = make(self)
        return got

    # -- batch channels (one sample) -------------------------------------------------------

    def ball_state(self, topic: str, episode: int, t_ns: int, pos_m, vel_mps, var_diag, valid: bool, contact: bool) -> None:
        """One ball-state sample (units as ``add_ball_states``); buffered and batched."""
        self.add_ball_states(topic, episode, np.array([t_scalar(t_ns, topic)]),
                             np.reshape(pos_m, (1, 3)), np.reshape(vel_mps, (1, 3)),
                             np.reshape(var_diag, (1, 6)), np.array([valid]), np.array([contact]))

    def mode(self, episode: int, t_ns: int, mode: int, eta_jpkg: float, phi_m: float, kappa_mps: float,
             switched: bool | None = None, **thresholds: Any) -> None:
        """One controller-mode sample (units and keyword thresholds as ``add_modes``)."""
        self.add_modes(episode, np.array([t_scalar(t_ns, ch.CONTROLLER_MODE)]), np.array([mode]),
                       np.array([eta_jpkg]), np.array([phi_m]), np.array([kappa_mps]),
                       None if switched is None else np.array([switched]), **thresholds)

    def blob(self, camera: str, episode: int, t_ns: int, uv_px, mass: float, found: bool, window_uv_px,
             window_half_px: float) -> None:
        """One blob detection (units as ``add_blobs``)."""
        self.add_blobs(camera, episode, np.array([t_scalar(t_ns, ch.blobs_topic(camera))]),
                       np.reshape(uv_px, (1, 2)), np.array([mass]), np.array([found]),
                       np.reshape(window_uv_px, (1, 2)), np.array([window_half_px]))

    def joint_state(self, episode: int, t_ns: int, q_ref_rad, q_rad, qd_ref_radps, qd_radps) -> None:
        """One joint-state sample (units as ``add_joints``)."""
        self.add_joints(episode, np.array([t_scalar(t_ns, ch.ROBOT_JOINTS)]),
                        np.reshape(q_ref_rad, (1, 3)), np.reshape(q_rad, (1, 3)),
                        np.reshape(qd_ref_radps, (1, 3)), np.reshape(qd_radps, (1, 3)))

    # -- events -----------------------------------------------------------------------------

    def impact(self, topic: str, episode: int, t_ns: int, amplitude: float, *, pos_m=None,
               vn_rel_mps: float | None = None, kind: int = 0) -> None:
        """One impact on ``topic``: /mic/impacts (time and ``amplitude``, full scale 1) or
        /truth/impacts (also ``pos_m`` (3,) m, ``vn_rel_mps`` normal speed relative to the
        paddle in m/s, ``kind`` 0 impact / 1 contact begins / 2 contact ends)."""
        scalars = events.impact(topic, episode, t_ns, amplitude, pos_m, vn_rel_mps, kind)
        self._event(topic, scalars["t_ns"], ch.IMPACT, wire.encode_batch(ch.IMPACT, scalars, {}))

    def add_impacts(self, topic: str, episode: int, t_ns, amplitude, *, pos_m=None, vn_rel_mps=None, kind=None) -> None:
        """n impacts at once (arrays of the arguments of ``impact``; pos_m (n,3)): each is
        written as ``impact`` writes it (the same checks, made once for the arrays, and the
        same bytes, ``events.impact_messages``)."""
        t = t_array(t_ns, topic)
        n = t.size
        amp = col(amplitude, n, None, np.float64, topic, "amplitude")
        if n == 0:
            return
        for ti, data in events.impact_messages(topic, episode, t, amp, pos_m, vn_rel_mps, kind):
            self._event(topic, ti, ch.IMPACT, data)

    def poke(self, episode: int, t_ns: int, dv_mps) -> None:
        """One disturbance on /truth/pokes: velocity change ``dv_mps`` (3,) in m/s."""
        scalars = events.poke(episode, t_ns, dv_mps)
        self._event(ch.TRUTH_POKES, scalars["t_ns"], ch.POKE, wire.encode_batch(ch.POKE, scalars, {}))

    def episode_start(self, episode: int, t_ns: int, *, seed: int, pos_m, vel_mps) -> None:
        """Mark the start of ``episode`` on /episode: the throw's ``seed`` (uint64) and
        the initial ball position ``pos_m`` (3,) m and velocity ``vel_mps`` (3,) m/s."""
        e = check_episode(episode, ch.EPISODE)
        t_scalar(t_ns, ch.EPISODE)
        if e in self._episodes_open or e in self._episodes_done:
            raise RecordingError(f"{self.path} {ch.EPISODE}: episode {e} was already started")
        scalars = events.episode_start(e, t_ns, seed, pos_m, vel_mps)
        self._event(ch.EPISODE, scalars["t_ns"], ch.EPISODE_MARKER,
                    wire.encode_batch(ch.EPISODE_MARKER, scalars, {}))
        self._episodes_open.add(e)

    def episode_end(self, episode: int, t_ns: int, outcome: int | str, time_to_rest_s: float = math.nan,
                    obstacle: str = "") -> None:
        """Mark the end of ``episode``: ``outcome`` (name or number: 1 success, 2 dropped,
        3 out_of_reach, 4 timeout, 5 hit_obstacle, 6 paddle_collision, 0 none;
        pipeline.outcomes) and ``time_to_rest_s`` (s, NaN if it never came
        to rest). ``obstacle``: the workspace box of a hit_obstacle / paddle_collision end,
        kept for the "dpp.obstacles" metadata record written at close (episode -> box).
        Writes the buffered batches first."""
        topic = ch.EPISODE
        e = check_episode(episode, topic)
        t = t_scalar(t_ns, topic)
        if e not in self._episodes_open:
            state = "already ended" if e in self._episodes_done else "never started"
            raise RecordingError(f"{self.path} {topic}: cannot end episode {e}: it {state}")
        code = events.outcome_code(outcome)
        self._batches.advance(t)
        self._batches.emit_all()
        scalars = events.episode_end(e, t, code, time_to_rest_s)
        self._event(topic, t, ch.EPISODE_MARKER, wire.encode_batch(ch.EPISODE_MARKER, scalars, {}))
        self._episodes_open.discard(e)
        self._episodes_done.add(e)
        if obstacle:
            self._obstacle_ends[str(e)] = str(obstacle)
        self._last_mode.pop(e, None)
        self._last_behaviour.pop(e, None)

    def episodes_open(self) -> frozenset:
        """The episodes started and not yet ended."""
        return frozenset(self._episodes_open)

    def paddle_pose(self, t_ns: int, quaternion_xyzw) -> None:
        """Write the blade-frame orientation as foxglove.FrameTransform world -> paddle
        (translation zero, rotation the unit quaternion (x, y, z, w), |q| = 1 within 1e-5)."""
        topic = ch.ROBOT_PADDLE
        t = t_scalar(t_ns, topic)
        x, y, z, w = unit_quaternion(quaternion_xyzw, topic)
        self._event(topic, t, ch.FRAME_TRANSFORM, frame_transform_bytes(t, x, y, z, w))

    def add_paddle_poses(self, t_ns, quaternions_xyzw) -> None:
        """n paddle poses at once: ``t_ns`` (n,) ns, ``quaternions_xyzw`` (n,4) unit quaternions."""
        topic = ch.ROBOT_PADDLE
        t = t_array(t_ns, topic)
        q = col(quaternions_xyzw, t.size, 4, np.float64, topic, "quaternions_xyzw")
        norms = np.sqrt((q * q).sum(axis=1))
        bad = ~(np.abs(norms - 1.0) < 1e-5)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RecordingError(f"{topic}: expected unit quaternions (x, y, z, w), got norm {norms[i]!r} at index {i}")
        self._check_open(topic)
        advance, write = self._batches.advance, self._out.write
        for ti, (x, y, z, w) in zip(t.tolist(), q.tolist()):
            advance(ti)
            write(topic, ch.FRAME_TRANSFORM, ti, frame_transform_bytes(ti, x, y, z, w), 1)

    # -- internals ----------------------------------------------------------------------

    def _check_open(self, topic: str) -> None:
        if self._closed:
            raise RecordingError(f"{self.path} {topic}: the recorder is closed")

    def _write(self, topic: str, schema_name: str, t_ns: int, data: bytes, rows: int) -> None:
        self._out.write(topic, schema_name, t_ns, data, rows)

    def _event(self, topic: str, t_ns: int, schema_name: str, data: bytes) -> None:
        self._check_open(topic)
        self._batches.advance(t_ns)
        self._out.write(topic, schema_name, t_ns, data, 1)

    def _add(self, s: samples.Samples) -> None:
        self._check_open(s.topic)
        self._batches.add(s.topic, s.scalars, s.t_ns, s.columns)

    def _write_pending_calibration(self, t_ns: int) -> None:
        """The calibrations and camera transforms given to ``open``, at the first data's time."""
        pending, self._pending_calibration = self._pending_calibration, []
        for topic, schema_name, msg in pending:
            for target in (msg.entities if schema_name == ch.SCENE_UPDATE else (msg,)):
                set_timestamp(target, t_ns)
            self._write(topic, schema_name, t_ns, msg.SerializeToString(), 1)


__all__ = ["Recorder", "RunMetadata", "file_descriptor_set", "FRAME_ENCODINGS", "COMPRESSIONS"]
