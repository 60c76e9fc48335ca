"""Frames and paddle poses, accepted a chunk at a time (the two bulk channels of a recording).

A chunk's frames are indexed, not decoded (where each payload lives, its encoding, the
camera's frame number), and its paddle poses parsed together (ingest.recording.
fastdecode.paddle_poses), each in one vectorised pass per channel; ``episode_of`` gives
each item the episode open at its place in the chunk (from the episode markers between
them). ``BulkRows`` adds the rows to the buffers (ingest.batches) and the counts to the
tally (ingest.tally).
"""

from __future__ import annotations

import numpy as np

from ingest.batches import Buffers
from ingest.recording import channels as ch
from ingest.recording.decoding import Channel
from ingest.recording.fastdecode import ImageFormats
from ingest.tally import C_FRAMES_LEFT, Tally


def episode_of(marks: list, which: int, n: int) -> np.ndarray:
    """Episode of each of ``n`` items from the (frames, paddles, episode) change marks."""
    out = np.empty(n, np.int64)
    for (start, ep), nxt in zip([(m[which], m[2]) for m in marks], [m[which] for m in marks[1:]] + [n]):
        out[start:nxt] = ep
    return out


class BulkRows:
    """Accepts frames and paddle poses into ``buffers`` and ``tally`` (``channels``: the
    extractor's channel id -> Channel, shared)."""

    def __init__(self, tally: Tally, buffers: Buffers, channels: dict[int, Channel]) -> None:
        self.tally, self.buffers, self.channels = tally, buffers, channels
        self.frame_index = [0, 0]  # frames of each camera so far
        self.image_formats = ImageFormats()

    def times(self, times: np.ndarray) -> np.ndarray:
        """Widen the time range by ``times`` (in arrival order); returns them from t0."""
        tally = self.tally
        if tally.t0 is None:
            tally.time(int(times[0]))
        tally.time(int(times.min()))
        tally.time(int(times.max()))
        return times - tally.t0

    def paddles(self, recs: list, eps: np.ndarray, poses: np.ndarray) -> None:
        """Accept the paddle poses of one chunk (``poses``: their (n, 7) translation and rotation)."""
        t = self.times(np.fromiter((r[1] for r in recs), np.int64, len(recs)))
        self.tally.accepted(ch.ROBOT_PADDLE, len(recs), len(recs))
        self.tally.check_order(ch.ROBOT_PADDLE, t)
        self.buffers.add("paddle", {"episode": eps, "t_ns": t, "pose": poses}, len(recs))

    def frames(self, chunk_offset: int, frames: list, eps: np.ndarray, data, message_offset: int | None = None) -> None:
        """Index the frames of one chunk (vectorised per channel): ``frames`` holds
        (channel id, log time, payload offset, size), ``eps`` the open episode of each;
        ``message_offset``: the file offset of a frame outside any chunk."""
        arr = np.array(frames, dtype=np.int64)
        cids, times, offs, sizes = arr.T
        n = len(frames)
        t = self.times(times)
        cam = np.empty(n, np.int32)
        enc = np.empty(n, np.int32)
        index = np.empty(n, np.int64)
        code = self.buffers.encoding_code
        for cid in np.unique(cids).tolist():
            topic, schema_name, _kind, camera = self.channels[cid]
            sel = np.flatnonzero(cids == cid)
            k = sel.size
            self.tally.accepted(topic, k, k)
            self.tally.check_order(topic, t[sel])
            cam[sel] = camera
            index[sel] = np.arange(self.frame_index[camera], self.frame_index[camera] + k)
            self.frame_index[camera] += k
            if schema_name == ch.RAW_IMAGE:
                enc[sel] = code("raw")
                continue
            # the usual case: every payload ends with the channel's known tail (format, frame id)
            fmt, ok = self.image_formats.known(cid, data, offs[sel], sizes[sel])
            if fmt is not None:
                enc[sel[ok]] = code(fmt)
            for i in sel[~ok].tolist():
                enc[i] = code(self.image_formats.format(cid, data, int(offs[i]), int(sizes[i])))
        for e, c in zip(*np.unique(np.stack([eps, cam]), axis=1)):
            if e >= 0:
                self.tally.count(int(e), C_FRAMES_LEFT + int(c), int(np.count_nonzero((eps == e) & (cam == c))))
        self.buffers.add("frames", {
            "episode": eps, "camera": cam, "t_ns": t, "frame_index": index, "encoding": enc,
            "chunk_offset": np.full(n, chunk_offset, np.int64),
            "message_offset": offs if message_offset is None else np.full(n, message_offset, np.int64),
            "size_bytes": sizes}, n)


__all__ = ["BulkRows", "episode_of"]
