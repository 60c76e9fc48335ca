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


def open_episode(episode: int, marker: dict) -> int:
    """The episode open after an episode marker (its scalars) when ``episode`` was open."""
    if marker["kind"] == ch.EPISODE_MARKER_START:
        return int(marker["episode"])
    if marker["kind"] == ch.EPISODE_MARKER_END and episode == int(marker["episode"]):
        return -1
    return episode


def _check_order(tally: Tally, topic: str, t: np.ndarray, pieces) -> None:
    """``tally.check_order(topic, piece)`` for each of ``pieces()`` in order, in one pass
    when ``t`` (their concatenation) is in order and follows the topic's last time."""
    if t.size == 0:
        return
    prev = tally.last_t.get(topic)
    if (prev is None or t[0] >= prev) and not (t[1:] < t[:-1]).any():
        tally.last_t[topic] = int(t[-1])
        return
    for piece in pieces():
        tally.check_order(topic, piece)


class BulkRows:
    """Accepts frames and paddle poses into ``buffers`` and ``tally`` (``channels``: the
    extractor's channel id -> Channel, shared). ``frames``/``paddles`` accept one chunk's
    at once; ``defer_frames``/``defer_paddles`` keep them (what needs the chunk's bytes
    done) until ``flush``, which accepts every chunk kept in one pass, each chunk's rows
    still one piece of its table (the same row groups)."""

    def __init__(self, tally: Tally, buffers: Buffers, channels: dict[int, Channel]) -> None:
        self.tally, self.buffers, self.channels = tally, buffers, channels
        self.frame_index = [0, 0]  # frames of each camera so far
        self.image_formats = ImageFormats()
        self.pending_frames: list[tuple] = []
        self.pending_paddles: list[tuple] = []
        self._known = -1  # len(channels) when _raw_ids was found
        self._raw_ids = np.zeros(0, np.int64)  # channels of raw images

    def times(self, times: np.ndarray) -> np.ndarray:
        """Widen the time range by ``times`` (in arrival order); returns them from t0."""
        tally = self.tally
        if tally.t0 is None:
            tally.time(int(times[0]))
        tally.time(int(times.min()))
        tally.time(int(times.max()))
        return times - tally.t0

    def paddles(self, times: np.ndarray, eps: np.ndarray, poses: np.ndarray) -> None:
        """Accept the paddle poses of one chunk (``times``: their log times in ns, ``poses``:
        their (n, 7) translation and rotation)."""
        self.defer_paddles(times, eps, poses)
        self.flush()

    def defer_paddles(self, times: np.ndarray, eps: np.ndarray, poses: np.ndarray) -> None:
        self.pending_paddles.append((times, eps, poses))

    def frames(self, chunk_offset: int, cids: np.ndarray, times: np.ndarray, offs: np.ndarray, sizes: np.ndarray,
               eps: np.ndarray, data, message_offset: int | None = None) -> None:
        """Index the frames of one chunk (vectorised per channel): channel ids, log times,
        payload offsets and sizes (int64 arrays), ``eps`` the open episode of each;
        ``message_offset``: the file offset of a frame outside any chunk."""
        self.defer_frames(chunk_offset, cids, times, offs, sizes, eps, data, message_offset)
        self.flush()

    def defer_frames(self, chunk_offset: int, cids: np.ndarray, times: np.ndarray, offs: np.ndarray,
                     sizes: np.ndarray, eps: np.ndarray, data, message_offset: int | None = None) -> None:
        """``frames`` up to what needs the chunk's bytes (each frame's encoding)."""
        self.pending_frames.append((chunk_offset, cids, times, offs, sizes, eps,
                                    self._encodings(cids, offs, sizes, data), message_offset))

    def _encodings(self, cids: np.ndarray, offs: np.ndarray, sizes: np.ndarray, data) -> np.ndarray:
        """The encoding code of each frame: "raw" on a raw-image channel, else the format
        its payload ends with (its channel's known tail, compared in one compiled pass; the
        others parsed, ``ImageFormats.format``)."""
        code = self.buffers.encoding_code
        if len(self.channels) != self._known:
            self._raw_ids = np.array([c for c, info in self.channels.items() if info.schema_name == ch.RAW_IMAGE],
                                     np.int64)
            self._known = len(self.channels)
        fmts, row, ok = self.image_formats.known(data, cids, offs, sizes)
        enc = np.array([code(f) for f in fmts] or [0], np.int32)[np.maximum(row, 0)]
        if self._raw_ids.size:
            raw = np.isin(cids, self._raw_ids)
            enc[raw] = code("raw")
            ok |= raw
        for i in np.flatnonzero(~ok).tolist():
            enc[i] = code(self.image_formats.format(int(cids[i]), data, int(offs[i]), int(sizes[i])))
        return enc

    def flush(self) -> None:
        """Accept the frames and paddle poses kept (see the class docstring)."""
        if self.pending_frames:
            items, self.pending_frames = self.pending_frames, []
            self._accept_frames(items)
        if self.pending_paddles:
            items, self.pending_paddles = self.pending_paddles, []
            t = self.times(np.concatenate([i[0] for i in items]))
            n = t.size
            self.tally.accepted(ch.ROBOT_PADDLE, n, n)
            ends = np.cumsum([i[0].size for i in items])
            _check_order(self.tally, ch.ROBOT_PADDLE, t, lambda: np.split(t, ends[:-1]))
            for (_times, eps, poses), b in zip(items, ends.tolist()):
                k = eps.size
                self.buffers.add("paddle", {"episode": eps, "t_ns": t[b - k:b], "pose": poses}, k)

    def _accept_frames(self, items: list[tuple]) -> None:
        one = len(items) == 1

        def cat(j):
            return items[0][j] if one else np.concatenate([i[j] for i in items])

        cids, eps = cat(1), cat(5)
        t = self.times(cat(2))
        n = cids.size
        ends = np.cumsum([i[1].size for i in items])
        cam = np.empty(n, np.int32)
        index = np.empty(n, np.int64)
        for cid in np.unique(cids).tolist():
            topic, _schema, _kind, camera = self.channels[cid]
            mine = cids == cid
            sel = np.flatnonzero(mine)
            k = sel.size
            self.tally.accepted(topic, k, k)
            _check_order(self.tally, topic, t[sel], lambda: [p[m] for p, m in zip(np.split(t, ends[:-1]),
                                                                                  np.split(mine, ends[:-1]))])
            cam[sel] = camera
            index[sel] = np.arange(self.frame_index[camera], self.frame_index[camera] + k)
            self.frame_index[camera] += k
        key = eps * 2 + cam
        for k, c in zip(*np.unique(key[eps >= 0], return_counts=True)):
            self.tally.count(int(k) // 2, C_FRAMES_LEFT + int(k) % 2, int(c))
        for (chunk_offset, _c, _t, offs, sizes, e, enc, message_offset), b in zip(items, ends.tolist()):
            k = e.size
            a = b - k
            self.buffers.add("frames", {
                "episode": e, "camera": cam[a:b], "t_ns": t[a:b], "frame_index": index[a:b], "encoding": enc,
                "chunk_offset": np.full(k, chunk_offset, np.int64),
                "message_offset": offs if message_offset is None else np.full(k, message_offset, np.int64),
                "size_bytes": sizes}, k)


__all__ = ["BulkRows", "episode_of", "open_episode"]
