"""Batching of the high-rate channels: the recorder's buffers and its log-time clock.

Samples added to a batch channel (ball states, modes, blobs, joints, control inputs)
wait in one buffer per channel and are written as one columnar message per channel and
batch window. Windows are aligned to multiples of ``batch_ns`` of log time and never
straddle a ``flush_ns`` boundary; a batch holds one episode and one set of batch
scalars (for the modes: the thresholds), so a change of them starts a new batch. A
batch's log time is the time of its last sample.

The clock (``advance``) moves with every sample and event the recorder writes; when it
reaches the next multiple of ``flush_ns`` the batches holding earlier samples are
written and the MCAP chunk is closed (``flush_chunk``), which is what makes a crashed
recording salvageable up to about ``flush_ns`` before the crash.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.rowpack import Rows
from pipeline.errors import RecordingError

BatchScalars = tuple[tuple[str, Any], ...]
"""The non-repeated fields of a batch message as (field name, value) pairs, shared by
every sample of the batch: equal pairs, same batch."""

Write = Callable[[str, str, int, bytes, int], None]  # (topic, schema, log time ns, data, samples)


class _Buffer:
    """Samples of one batch channel waiting to be written."""

    __slots__ = ("scalars", "window", "first_t", "last_t", "n", "pieces")

    def __init__(self, scalars: BatchScalars, window: int, first_t: int) -> None:
        self.scalars = scalars
        self.window = window
        self.first_t = first_t
        self.last_t = first_t
        self.n = 0
        self.pieces: list[dict[str, np.ndarray] | Rows] = []


class Batches:
    """The buffered batches and the log-time clock of one recording (see the module
    docstring). ``write`` writes one message, ``flush_chunk`` closes the MCAP chunk,
    ``start(t_ns)`` is called once, at the first time the clock is given; ``path``
    names the recording in errors."""

    def __init__(self, path: str, batch_ns: int, flush_ns: int, write: Write,
                 flush_chunk: Callable[[], None], start: Callable[[int], None]) -> None:
        self.path = path
        self.batch_ns = batch_ns
        self.flush_ns = flush_ns
        self.clock_ns: int | None = None
        self._next_flush_ns: int | None = None
        self._write = write
        self._flush_chunk = flush_chunk
        self._start = start
        self._buffers: dict[str, _Buffer] = {}
        self._last_t: dict[str, int] = {}

    def advance(self, t_ns: int) -> None:
        """Move the clock to ``t_ns``; on crossing a flush boundary write the batches
        holding earlier samples and close the chunk."""
        if self.clock_ns is None:
            self.clock_ns = t_ns
            self._next_flush_ns = (t_ns // self.flush_ns + 1) * self.flush_ns
            self._start(t_ns)
            return
        if t_ns > self.clock_ns:
            self.clock_ns = t_ns
        if t_ns >= self._next_flush_ns:
            boundary = (t_ns // self.flush_ns) * self.flush_ns
            for topic in [tp for tp, b in self._buffers.items() if b.first_t < boundary]:
                self._emit(topic)
            self._flush_chunk()
            self._next_flush_ns = boundary + self.flush_ns

    def add(self, topic: str, scalars: BatchScalars, t: np.ndarray, cols: dict[str, np.ndarray] | Rows) -> None:
        """Buffer n samples of a batch channel (``t`` their int64 ns, ``cols`` the wire
        columns, or the rows they are packed from: ingest.recording.rowpack), split at
        batch windows and flush periods."""
        n = t.size
        if n == 0:
            return
        last = self._last_t.get(topic)
        if last is not None and t[0] < last:
            raise RecordingError(
                f"{self.path} {topic}: expected samples in time order, got t_ns={int(t[0])} after t_ns={last}"
            )
        self._last_t[topic] = int(t[-1])
        t0, t1 = int(t[0]), int(t[-1])
        bn, fn = self.batch_ns, self.flush_ns
        if t0 // bn == t1 // bn and t0 // fn == t1 // fn:
            self._add_segment(topic, scalars, t0 // bn, t0, t1, n, cols)
            return
        w = t // bn
        p = t // fn
        cuts = np.flatnonzero((w[1:] != w[:-1]) | (p[1:] != p[:-1])) + 1
        bounds = [0, *cuts.tolist(), n]
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            seg = cols[i0:i1] if type(cols) is Rows else {k: v[i0:i1] for k, v in cols.items()}
            self._add_segment(topic, scalars, int(w[i0]), int(t[i0]), int(t[i1 - 1]), i1 - i0, seg)

    def _add_segment(self, topic: str, scalars: BatchScalars, window: int, t0: int, t1: int, n: int,
                     cols: dict[str, np.ndarray]) -> None:
        self.advance(t0)
        buf = self._buffers.get(topic)
        if buf is not None and (buf.window != window or buf.scalars != scalars):
            self._emit(topic)
            buf = None
        if buf is None:
            buf = self._buffers[topic] = _Buffer(scalars, window, t0)
        buf.pieces.append(cols)
        buf.last_t = t1
        buf.n += n
        if t1 > self.clock_ns:
            self.clock_ns = t1

    def _emit(self, topic: str) -> None:
        buf = self._buffers.pop(topic)
        schema_name = ch.CHANNELS[topic].schema_name
        scalars: dict[str, Any] = dict(buf.scalars)
        pieces = buf.pieces
        rows = None
        if all(type(p) is Rows for p in pieces):
            rows = pieces[0] if len(pieces) == 1 else Rows.join(pieces)
        if rows is not None:  # packed in one compiled call
            data = rows.encode(scalars)
        else:
            pieces = [p.columns() if type(p) is Rows else p for p in pieces]
            if len(pieces) == 1:
                cols = pieces[0]
            else:
                cols = {k: np.concatenate([p[k] for p in pieces]) for k in pieces[0]}
            data = wire.encode_batch(schema_name, scalars, cols)
        self._write(topic, schema_name, buf.last_t, data, buf.n)

    def emit_all(self) -> None:
        """Write every buffered batch, in the order of ``channels.CHANNELS``."""
        order = {topic: i for i, topic in enumerate(ch.CHANNELS)}
        for topic in sorted(self._buffers, key=lambda tp: order.get(tp, len(order))):
            self._emit(topic)
