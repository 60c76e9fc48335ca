"""What one call of the simulator's loop hands over: a ``Segment`` of typed sample streams.

Each stream is a numpy structured array whose dtype is spelled once, here: the compiled
loop writes its log buffers by field name (``rec.pos_m[:] = p``), and the recorder, the
tests and the fits read them by the same names (``seg.truth["pos_m"]``), never by column
index. Field names carry their units and follow the recorder's argument names
(``ingest.recorder.Recorder.add_ball_states`` and the rest), so a stream goes to disk
field for field. Times ``t_s`` are seconds since the episode start; the control input
keeps the integer nanoseconds the control step saw.

Streams concatenate across segments with ``np.concatenate`` and filter with boolean masks
like any array; ``concat(segments, name)`` joins one stream of an episode.

The loop's side: ``Logs`` holds one fixed-size buffer per stream and the row counts (one
record, ``LOGS_DTYPE``) and the images;
``push`` hands out the next row, the loop stops before a buffer can overflow (``room``),
and ``take_segment`` copies the filled rows out, so memory stays bounded whatever the
episode length.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, NamedTuple

import numpy as np
from numba import njit

TRUTH_DTYPE = np.dtype([     # the true ball at every camera frame time
    ("t_s", "f8"), ("pos_m", "f8", (3,)), ("vel_mps", "f8", (3,)),
    ("contact", "?"),          # resting on the blade
    ("q_rad", "f8", (3,)),     # the joints at the same time (not recorded; for the tests)
])
OBSERVER_STATE_DTYPE = np.dtype([  # the observer's posterior after each delivered measurement
    ("t_s", "f8"), ("pos_m", "f8", (3,)), ("vel_mps", "f8", (3,)),
    ("var_diag", "f8", (6,)),  # variances of x, y, z [m^2] and vx, vy, vz [(m/s)^2]
    ("valid", "?"),
])
MODE_DTYPE = np.dtype([      # the controller's mode and features (every 17th tick and at switches)
    ("t_s", "f8"), ("mode", "i8"), ("eta_jpkg", "f8"), ("phi_m", "f8"), ("kappa_mps", "f8"),
    ("switched", "?"),
    ("behaviour", "i8"),       # the row of the behaviour table that ran (-1: hold); with the default
                               # palm/catch/juggle deployment one row per mode
])
BLOB_DTYPE = np.dtype([      # one camera's window-manager detection per frame
    ("t_s", "f8"), ("uv_px", "f8", (2,)), ("mass", "f8"), ("found", "?"),
    ("window_uv_px", "f8", (2,)), ("window_half_px", "f8"),
])
JOINT_DTYPE = np.dtype([     # commanded and measured joints (every JOINT_EVERY ticks)
    ("t_s", "f8"), ("q_ref_rad", "f8", (3,)), ("q_rad", "f8", (3,)),
    ("qd_ref_radps", "f8", (3,)), ("qd_radps", "f8", (3,)),
])
IMPACT_DTYPE = np.dtype([    # true ball-blade events
    ("t_s", "f8"), ("pos_m", "f8", (3,)),
    ("vn_rel_mps", "f8"),      # normal velocity relative to the blade before the event
    ("kind", "i8"),            # IMPACT_BOUNCE, IMPACT_LANDING or IMPACT_LIFTOFF
    ("amplitude", "f8"),       # the microphone amplitude of a bounce, else 0
])
IMPACT_BOUNCE, IMPACT_LANDING, IMPACT_LIFTOFF = 0, 1, 2
MIC_DTYPE = np.dtype([("t_s", "f8"), ("amplitude", "f8")])  # microphone events (impacts, false alarms)
# microphone events as the loop handed them to the observer (pipeline.observer_deliver.hear_impact),
# in that order: the start time of the tick that delivered it [s] and the event's own time (the mic
# stream's t_s, jittered) [s]. The loop's in-memory trace for a replay (a LiveObserver fed the loop's
# sensing); not recorded (the recording's /mic/impacts carries time and amplitude)
MIC_DELIVERED_DTYPE = np.dtype([("t_s", "f8"), ("event_t_s", "f8")])
POKE_DTYPE = np.dtype([("t_s", "f8"), ("dv_mps", "f8", (3,))])  # velocity kicks given to the ball
PADDLE_DTYPE = np.dtype([("t_s", "f8"), ("q_rad", "f8", (3,))])  # the paddle pose (frame times, or 10 Hz)
FRAME_DTYPE = np.dtype([     # one stereo frame pair
    ("t_s", "f8"),
    ("dropped", "i8"),         # bit 0: the left image dropped, bit 1: the right one
])
CONTROL_DTYPE = np.dtype([   # the control step's input at every servo tick
    ("t_ns", "i8"), ("estimate_t_ns", "i8"),
    ("state", "f8", (6,)),     # the estimate it acted on: x, y, z [m], vx, vy, vz [m/s]
    ("valid", "?"),
])


@dataclasses.dataclass
class Segment:
    """Samples produced by one call of the loop (dtypes above)."""

    truth: np.ndarray
    observer: np.ndarray
    modes: np.ndarray
    blobs: tuple[np.ndarray, np.ndarray]  # left, right
    joints: np.ndarray
    truth_impacts: np.ndarray
    mic: np.ndarray
    pokes: np.ndarray
    paddle: np.ndarray
    frame_times: np.ndarray        # (n,) s
    frame_dropped: np.ndarray      # (n, 2) bool
    frames: np.ndarray | None      # (n, 2, H, W) uint8 view into the runner's buffer
    control: np.ndarray
    mic_delivered: np.ndarray      # MIC_DELIVERED_DTYPE: not recorded


def concat(segments: Iterable[Segment], name: str, camera: int | None = None) -> np.ndarray:
    """One stream of consecutive segments joined (``camera`` 0 or 1 for the blobs)."""
    parts = [getattr(s, name) if camera is None else getattr(s, name)[camera] for s in segments]
    return np.concatenate(parts)


CAP_SAMPLES = 128   # rows per 60 Hz stream per segment
CAP_MODES = 4096
CAP_JOINTS = 512
CAP_EVENTS = 256
CAP_CONTROL = 1100  # one row per servo tick: a 1 s segment at 1 kHz
# a segment delivers the events it logged plus at most the queue (simtick.MIC_QUEUE) carried over from
# the one before, so this stream is never the one that ends a segment (room): the recording's
# segments, and so the recordings, are as without it
CAP_MIC_DELIVERED = CAP_EVENTS + 16

# the streams in Logs order (the counts' index), their dtypes and capacities
C_TRUTH, C_OBS, C_MODE, C_BLOB0, C_BLOB1, C_JOINT, C_TIMP, C_MIC, C_POKE, C_PADDLE, C_FRAME, C_CTRL, C_MICD = range(13)
_STREAMS = ((TRUTH_DTYPE, CAP_SAMPLES), (OBSERVER_STATE_DTYPE, CAP_SAMPLES), (MODE_DTYPE, CAP_MODES),
            (BLOB_DTYPE, CAP_SAMPLES), (BLOB_DTYPE, CAP_SAMPLES), (JOINT_DTYPE, CAP_JOINTS),
            (IMPACT_DTYPE, CAP_EVENTS), (MIC_DTYPE, CAP_EVENTS), (POKE_DTYPE, CAP_EVENTS),
            (PADDLE_DTYPE, CAP_SAMPLES), (FRAME_DTYPE, CAP_SAMPLES), (CONTROL_DTYPE, CAP_CONTROL),
            (MIC_DELIVERED_DTYPE, CAP_MIC_DELIVERED))


LOG_STREAMS = ("truth", "observer", "modes", "blob0", "blob1", "joints", "impacts", "mic", "pokes", "paddle",
               "frame_meta", "control", "mic_delivered")  # the Logs fields of the streams, C_* order

# The loop's log buffers as one record: a field per stream (dtypes and capacities above),
# the rows filled per stream (counts, C_* order) and the rows per stream (caps). The
# record's fields are views without a reference count of their own, so the per-tick steps
# hand them around at no cost (numba NRT: an array of its own costs an atomic increment
# and decrement at every hand-over).
LOGS_DTYPE = np.dtype([(name, dt, (cap,)) for name, (dt, cap) in zip(LOG_STREAMS, _STREAMS)]
                      + [("counts", "i8", (len(_STREAMS),)), ("caps", "i8", (len(_STREAMS),))])


class Logs(NamedTuple):
    """The loop's log buffers: ``buffers`` a 1-row LOGS_DTYPE array (the compiled loop takes
    its row, ``buffers[0]``) and ``frames`` the images, (CAP_SAMPLES, 2, H, W) uint8 with
    frames on, else (1, 2, 1, 1)."""

    buffers: np.ndarray
    frames: np.ndarray
    streams: tuple = ()  # the buffers' stream fields as views (LOG_STREAMS order), made once


def new_logs(frame_shape: tuple[int, int] | None) -> Logs:
    """Empty buffers; frame_shape (H, W) when frames are rendered, else None."""
    bufs = np.zeros(1, dtype=LOGS_DTYPE)
    bufs["caps"][0] = [cap for _dt, cap in _STREAMS]
    frames = (np.zeros((CAP_SAMPLES, 2) + tuple(frame_shape), dtype=np.uint8) if frame_shape is not None
              else np.zeros((1, 2, 1, 1), dtype=np.uint8))
    return Logs(bufs, frames, tuple(bufs[name][0] for name in LOG_STREAMS))


def _copy_rows(src: np.ndarray) -> np.ndarray:
    # a copy of the bytes (one memcpy): numpy's copy of a structured array goes field by
    # field, which for the 1 kHz control stream cost 18 us a segment
    out = np.empty(src.shape[0], src.dtype)
    out.view(np.uint8)[:] = src.view(np.uint8)
    return out


def take_segment(logs: Logs, frames_on: bool) -> Segment:
    """The rows filled since the counts were reset, copied out (the images: a view)."""
    b = logs.buffers
    n = b["counts"][0].tolist()
    views = logs.streams or tuple(b[name][0] for name in LOG_STREAMS)
    out = [_copy_rows(v[:k]) if c != C_FRAME else None for c, (v, k) in enumerate(zip(views, n))]
    nf = n[C_FRAME]
    meta = views[C_FRAME][:nf]
    flags = meta["dropped"]
    return Segment(
        truth=out[C_TRUTH], observer=out[C_OBS], modes=out[C_MODE], blobs=(out[C_BLOB0], out[C_BLOB1]),
        joints=out[C_JOINT], truth_impacts=out[C_TIMP], mic=out[C_MIC], pokes=out[C_POKE],
        paddle=out[C_PADDLE], frame_times=meta["t_s"].copy(),
        frame_dropped=np.stack([(flags & 1) > 0, (flags & 2) > 0], axis=1),
        frames=logs.frames[:nf] if frames_on else None,
        control=out[C_CTRL], mic_delivered=out[C_MICD])


@njit(cache=True, inline="always")
def push(buf, counts, ch: int):
    """The record for a new sample in stream ch (its row index counted), or the last row
    again when the buffer is full (``room`` keeps the loop from getting there)."""
    i = counts[ch]
    if i >= buf.shape[0]:
        return buf[buf.shape[0] - 1]
    counts[ch] = i + 1
    return buf[i]


@njit(cache=True, inline="always")
def room(counts, caps) -> bool:
    """Room for one more servo tick: five rows free in every buffer (a tick writes at most
    four impacts, and a microphone row for each bounce and a false alarm)."""
    for ch in range(counts.shape[0]):
        if counts[ch] >= caps[ch] - 4:
            return False
    return True
