"""The dpp extractor's fast path for a chunk of message records (``ingest.extract``).

A chunk the scanner indexed as arrays (``ingest.recording.mcaprecords.ChunkIndex``: it
holds only message records) is taken whole: its batch messages are decoded and checked in
one compiled call (``ingest.recording.chunkdecode``), its frames indexed and its paddle
poses parsed as arrays (``ingest.indexing``); the few other messages (episode markers,
impacts, pokes, calibrations, camera transforms) are decoded and accepted one by one as
before. The decoded batches wait (``pending``) and are accepted a table at a time
(``ingest.batchaccept``) when ``flush`` is called: by the extractor before it accepts any
batch message itself and when the pass ends, and here once FLUSH_ROWS rows wait. The rows of
each table, and every count, are those of the message-by-message path. The chunk's CRC is
verified before phase 2 (accepting): with ISA-L's CRC (``isal``, ``crc.FAST``) by the scanner
at once, with zlib's (no ``isal``) on the scanner's helper thread while phase 1 (decoding)
runs. A mismatch stops the pass with nothing of the chunk kept, as before.

``ChunkPath.take(unit)`` returns False, having changed nothing, whenever the chunk is not
one it can take that way: a message on a channel not yet known, a message on a topic that
has more than one channel id (the Python path checks a topic's time order message by
message and numbers a camera's frames chunk by chunk; over a flushed group this path would
do both per channel id), a batch message not in the canonical layout (a string field
twice, for one) or with columns of different lengths, a behaviour index beyond the run's
behaviour names, a message that does not decode. The extractor then runs the message-by-
message path on the same chunk, which accepts it or gives the error it always gave.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np

from ingest.batchaccept import accept_batches, accept_events
from ingest import batches
from ingest.indexing import episode_of, open_episode
from ingest.recording.chunkdecode import ChunkDecoder
from ingest.recording.chunksplit import split_chunk
from ingest.recording.decoding import BATCH_COLUMNS, K_EPISODE, K_FRAME, K_JOINT, K_PADDLE, Undecodable

if TYPE_CHECKING:
    from ingest.extract import _Extractor
    from ingest.recording.scan import ChunkUnit


class ChunkPath:
    """The fast path of one extraction (``ex``: the extractor, whose state it updates)."""

    def __init__(self, ex: "_Extractor", tables: dict[str, str]) -> None:
        self.ex = ex
        self.tables = tables  # topic -> table
        self.decoder = ChunkDecoder()
        self.kind_of = np.full(1 << 16, -1, np.int16)  # channel id -> message kind (-1: not known)
        self.group_of = np.full(1 << 16, -1, np.int64)  # channel id -> decoder group (batches)
        self.group_info: dict[int, tuple[int, str]] = {}  # group -> (kind, table)
        self._known = -1  # len(ex.channels) when kind_of was filled
        self.pending: list[tuple] = []  # (ChunkPart, channel ids, log times) of chunks taken
        self.pending_rows = 0

    def _lookup(self) -> None:
        channels = self.ex.channels
        if len(channels) == self._known:
            return
        self.kind_of[:] = -1
        ids_of = Counter(info.topic for info in channels.values())
        for cid, info in channels.items():
            if ids_of[info.topic] > 1:  # a topic on two channel ids: left -1 (see the module docstring)
                continue
            self.kind_of[cid] = info.kind
            if info.kind < K_EPISODE:  # batches, impacts, pokes: decoded by the kernel
                table = self.tables[info.topic]
                counts = {name: 6 if name == "var_diag" else 1 for name in BATCH_COLUMNS.get(info.schema_name, ())}
                vmax = {"mode": len(self.ex.behaviour_names) - 1} if table == "behaviours" else {}
                g = self.decoder.group((table, info.schema_name), info.schema_name, counts, vmax)
                self.group_of[cid] = g
                self.group_info[g] = (info.kind, table)
        self._known = len(channels)

    def flush(self) -> None:
        """Accept the decoded batches, frames and paddle poses of the chunks taken so far."""
        ex = self.ex
        ex.bulk.flush()
        self.pending_rows = 0
        if not self.pending:
            return
        parts = [p for p, _, _ in self.pending]
        grp = np.concatenate([p.grp for p in parts])
        cids = np.concatenate([c for _, c, _ in self.pending])
        times = np.concatenate([t for _, _, t in self.pending])
        self.pending = []
        for g, gc in self.decoder.gather(parts).items():
            kind, table = self.group_info[g]
            sel = grp == g
            c = cids[sel]
            topics = [ex.channels[k].topic for k in np.unique(c).tolist()]
            if kind <= K_JOINT:
                accept_batches(ex.tally, ex.buffers, kind, table, topics, c, times[sel], gc, ex.behaviour_names)
            else:
                accept_events(ex.tally, ex.buffers, kind, table, topics[0], times[sel], gc)

    def take(self, unit: "ChunkUnit") -> bool:
        """Accept the chunk ``unit`` whole (see the module docstring); False: nothing done."""
        ex = self.ex
        idx = unit.records
        cid, times, offs, sizes = idx.cid, idx.log_time, idx.offset, idx.size
        if cid.size == 0:
            return False
        self._lookup()
        ok, batch, event, n_events, frames, paddles, single = split_chunk(
            cid, times, offs, sizes, self.kind_of, self.group_of, K_EPISODE, K_JOINT, K_FRAME, K_PADDLE)
        if not ok:
            return False
        # phase 1: decode everything (nothing of the extraction changes)
        part = None
        if batch.shape[1]:
            part = self.decoder.decode(idx.u8, batch[0], batch[1], batch[2])
            if part is None:
                return False
            # impacts, pokes: slot 0 is their t_ns scalar
            if n_events and (part.scal[event, 0] >= np.uint64(1 << 63)).any():
                return False  # beyond int64 ns: the Python path says what it says
            rows = int(part.plen[:, 0].sum()) // 8 + n_events  # slot 0: times, 8 bytes a row
        data = unit.data
        where = f"chunk at byte {unit.offset}"
        items = []
        episode = ex.tally.current_episode  # provisional: markers are applied in phase 2
        marks = [(0, 0, episode)]
        try:
            for i, frames_before, paddles_before in single.T.tolist():
                o = int(offs[i])
                item = ex._decode(int(cid[i]), int(times[i]), data[o:o + int(sizes[i])], where)
                if item.kind == K_EPISODE:
                    episode = open_episode(episode, item.value)
                    marks.append((frames_before, paddles_before, episode))
                items.append(item)
            poses = ex._parse_paddles(*paddles, data) if paddles.shape[1] else None
        except Undecodable:
            return False
        except Exception:  # on a damaged chunk its CRC mismatch is the error
            ex.scan.verify(unit)
            raise
        ex.scan.verify(unit)  # the chunk's CRC (computed meanwhile): a mismatch stops the pass, nothing kept
        # phase 2: accept (cannot fail)
        tally = ex.tally
        if tally.t0 is None:  # the recording starts with this chunk's first message
            tally.time(int(times[0]))
        for item in items:
            ex._accept(item)
        if part is not None:
            self.pending.append((part, batch[3], batch[4]))
            self.pending_rows += rows  # an event is one row
        n_frames, n_paddles = frames.shape[1], paddles.shape[1]
        if n_frames:
            ex.bulk.defer_frames(unit.offset, *frames, episode_of(marks, 0, n_frames), data)
        if n_paddles:
            ex.bulk.defer_paddles(paddles[1], episode_of(marks, 1, n_paddles), poses)
        self.pending_rows += n_frames + n_paddles
        if self.pending_rows >= batches.FLUSH_ROWS:
            self.flush()
        return True


__all__ = ["ChunkPath"]
