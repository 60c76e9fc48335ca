"""A whole simulator segment into the MCAP chunk in one compiled call (the simulator's
short path; the recording contract unchanged).

``Recorder.add_rows`` and the event calls cost some fifty microseconds of Python per
message (argument checks, the batching's bookkeeping, ``Rows.encode``, mcap's record and
index), and the simulator writes ~27 messages per simulated second. ``SegmentChunker``
does a segment's batch streams and events (the calls ``ingest.stages.segmentwrite``
makes, in their order) in one call of ``_segment``: the kernel computes the log times,
runs the recorder's batching (``ingest.recording.batching``: windows of ``batch_ns``,
flush periods, the buffers' order, the chunk closes past ``chunk_size``) over them,
encodes every message (the batch columns with ``rowpack.col_values``, from the
``RowLayout`` tables; the events' fields from the wire codec's field table,
``wirespec.message_spec``) and lays out the MCAP message records; Python then hands the
records to the chunk a run at a time (``McapOut.write_records``), with mcap's own chunk
close between the runs, and puts the batching's state back (pending rows stay ``Rows``
pieces, so the general path carries on from it).

The same calls, so the same bytes: the general path is the specification, and the
short path is only taken where it gives exactly what the general path would. It declines
(``write`` returns False, the caller then makes the general calls) when the recorder's
state is one it does not model: no clock yet, a channel not registered yet (its record
goes into the chunk at the first message), a buffer of another topic or other scalars
or pieces that are not ``Rows`` of the slot's layout, a closed recorder, mcap's chunk
layout not the one ``McapOut`` knows; and when a value would be refused (a negative or
backward time, an enum or kind out of range, a quaternion not of unit norm), so that the
general path raises its own error. tests/test_segmentchunk.py compares whole files.
"""

from __future__ import annotations

import struct

import numpy as np
from numba import njit

from ingest.recording import channels as ch
from ingest.recording.batching import _Buffer
from ingest.recording.foxglove import _PADDLE_FRAMES, _QUATERNION_TAGS
from ingest.recording.mcapout import _MESSAGE_HEAD as _MCAP_MESSAGE_HEAD
from ingest.recording.rowpack import OP_ENUM, OP_NS, RowLayout, Rows, _load8, _store, col_values, col_width, put_varint
from ingest.recording.wirespec import T, message_spec

# batch slot info (int64 columns): time source (0: float s at byte 0 of the row, 1: int64 ns
# at byte 0; either plus the episode's t0), the offset of the rows' ns fields (Rows.t0_ns), the slot's rows of the layout table, head and tail bytes in
# ``ends``, channel id, first entry in ``tcur``; and in row k the slot k-th in
# ``channels.CHANNELS`` order (the order Batches.emit_all writes the buffers in)
I_TSRC, I_T0, I_LAY0, I_LAY1, I_HEAD0, I_HEAD1, I_TAIL0, I_TAIL1, I_CID, I_TOFF, I_EMIT = range(11)
# batch slot state (int64, in and out): a buffer pending, its window, first and last log time,
# rows, order among the buffers, its first row (of carry + current rows); the topic's last
# time given (and whether one was), the next sequence number; messages and rows written
S_HAS, S_WINDOW, S_FIRST, S_LAST, S_N, S_RANK, S_START, S_HASLAST, S_LASTT, S_SEQ, S_MSGS, S_ROWS = range(12)
# event slot info: channel id, rows of the field table, message kind (0 dpp scalars, 1 paddle
# FrameTransform), first entry in ``tev``, times checked non-decreasing (one call for all: 1;
# a call each, pokes: 0); state: sequence number, messages written
E_CID, E_F0, E_F1, E_KIND, E_TOFF, E_ORDERED = range(6)
# event field table: tag, wire type (0 double, 1 fixed64, 2 varint), source (0 episode, 1 log
# time, 2 float64 at byte off, 3 int64 at byte off), byte offset, limit (varints from int64: [0, limit))
F_TAG, F_TYPE, F_SRC, F_OFF, F_LIMIT = range(5)
# the clock (in and out): clock, next flush time, batch and flush period [ns], the chunk's
# bytes and messages, chunk_size, episode, next buffer rank, the episode's time offset t0 [ns];
# the end of an episode [ns] or -1: after the segment the clock is moved there and every
# buffer written (Recorder.episode_end's Batches.advance and Batches.emit_all)
C_CLOCK, C_NEXT, C_BN, C_FN, C_FILL, C_CMSGS, C_CSIZE, C_EP, C_RANK, C_T0, C_END = range(11)
# message table: slot (batch slots, then event slots), log time, record start and end in
# ``out``, rows; marks: messages before it, kind (0 the flush of a flush period, 1 the chunk
# past chunk_size)
M_SLOT, M_T, M_POS0, M_POS1, M_ROWS = range(5)
MARK_FLUSH, MARK_FULL = 0, 1

_MESSAGE_HEAD = _MCAP_MESSAGE_HEAD.size  # opcode 1, length 8, channel 2, sequence 4, log time 8, publish time 8
assert _MCAP_MESSAGE_HEAD.format.lstrip("<") == "BQHIQQ"  # the offsets _head writes (1, 9, 11, 15, 23)
_U0, _U1, _U8, _U9, _UHEAD = np.uint64(0), np.uint64(1), np.uint64(8), np.uint64(9), np.uint64(_MESSAGE_HEAD)
_BAD = np.uint64(0xFFFFFFFFFFFFFFFF)
_OPCODE_MESSAGE = 0x05  # MCAP Message record


@njit(cache=True, nogil=True, inline="always")
def _head(out, pos0, pos1, cid, seq, t):
    """The MCAP Message record header (mcapout's _MESSAGE_HEAD) at out[pos0:pos0 + 31] for data
    ending at pos1."""
    out[pos0] = np.uint8(_OPCODE_MESSAGE)
    _store(out, pos0 + _U1, pos1 - pos0 - _U9, _U8)
    _store(out, pos0 + _U9, np.uint64(cid), np.uint64(2))
    _store(out, pos0 + np.uint64(11), np.uint64(seq) & np.uint64(0xFFFFFFFF), np.uint64(4))
    _store(out, pos0 + np.uint64(15), np.uint64(t), _U8)
    _store(out, pos0 + np.uint64(23), np.uint64(t), _U8)


@njit(cache=True, nogil=True, inline="always")
def _copy(out, pos, src, a, b):
    for i in range(a, b):
        out[pos] = src[i]
        pos += _U1
    return pos


@njit(cache=True, nogil=True)
def _written(slot, t, pos0, pos1, rows, clk, msgs, marks, cur):
    """Book one message record out[pos0:pos1] (mcap's chunk check after it)."""
    m = cur[0]
    msgs[m, M_SLOT] = slot
    msgs[m, M_T] = t
    msgs[m, M_POS0] = np.int64(pos0)
    msgs[m, M_POS1] = np.int64(pos1)
    msgs[m, M_ROWS] = rows
    cur[0] = m + 1
    cur[2] = np.int64(pos1)
    clk[C_FILL] += np.int64(pos1 - pos0)
    clk[C_CMSGS] += 1
    if clk[C_FILL] > clk[C_CSIZE]:
        k = cur[1]
        marks[k, 0] = m + 1
        marks[k, 1] = MARK_FULL
        cur[1] = k + 1
        clk[C_FILL] = 0
        clk[C_CMSGS] = 0


@njit(cache=True, nogil=True)
def _emit(s, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur):
    """The batch message of slot s's buffer (rows start .. start + n of carry + current)."""
    start, cnt = bstate[s, S_START], bstate[s, S_N]
    nc = carry[s].shape[0]
    n = rows[s].shape[0]
    to = binfo[s, I_TOFF]
    tc = tcur[to:to + n]
    t0 = binfo[s, I_T0]
    pos0 = np.uint64(cur[2])
    pos = _copy(out, pos0 + _UHEAD, ends, binfo[s, I_HEAD0], binfo[s, I_HEAD1])
    a, b = start, start + cnt
    for c in range(binfo[s, I_LAY0], binfo[s, I_LAY1]):
        pos = put_varint(out, pos, np.uint64(lays[c, 0]))
        pos = put_varint(out, pos, np.uint64(cnt) * np.uint64(lays[c, 2]) * col_width(lays[c, 1]))
        if a < nc:
            pos = col_values(out, pos, carry[s], carry_t[s], t0, lays, c, np.uint64(a), np.uint64(min(b, nc)))
        if b > nc:
            pos = col_values(out, pos, rows[s], tc, t0, lays, c, np.uint64(max(a, nc) - nc), np.uint64(b - nc))
    pos = _copy(out, pos, ends, binfo[s, I_TAIL0], binfo[s, I_TAIL1])
    seq = bstate[s, S_SEQ]
    _head(out, pos0, pos, binfo[s, I_CID], seq, bstate[s, S_LAST])
    bstate[s, S_SEQ] = seq + 1
    bstate[s, S_MSGS] += 1
    bstate[s, S_ROWS] += cnt
    bstate[s, S_HAS] = 0
    _written(s, bstate[s, S_LAST], pos0, pos, cnt, clk, msgs, marks, cur)


@njit(cache=True, nogil=True)
def _advance(t, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur):
    """Batches.advance: the clock to t; past a flush time the buffers holding earlier
    samples are written (in the order they were started) and the chunk is closed."""
    if t > clk[C_CLOCK]:
        clk[C_CLOCK] = t
    if t >= clk[C_NEXT]:
        fn = clk[C_FN]
        boundary = (t // fn) * fn
        while True:
            pick = -1
            for s in range(binfo.shape[0]):
                if bstate[s, S_HAS] and bstate[s, S_FIRST] < boundary and (
                        pick < 0 or bstate[s, S_RANK] < bstate[pick, S_RANK]):
                    pick = s
            if pick < 0:
                break
            _emit(pick, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
        k = cur[1]
        marks[k, 0] = cur[0]
        marks[k, 1] = MARK_FLUSH
        cur[1] = k + 1
        if clk[C_CMSGS] > 0:  # mcap closes a chunk that holds messages
            clk[C_FILL] = 0
            clk[C_CMSGS] = 0
        clk[C_NEXT] = boundary + fn


@njit(cache=True, nogil=True)
def _event(e, i, t, ev_rows, ev_info, ev_state, flds, quat, ft_mid, out, cur, ep, f8):
    """Event i of event slot e at out[cur[2]:] (its record); returns the end position."""
    pos0 = np.uint64(cur[2])
    pos = pos0 + _UHEAD
    if ev_info[e, E_KIND] == 1:  # foxglove.FrameTransform world -> paddle (foxglove.frame_transform_bytes)
        sec, nsec = t // 1_000_000_000, t % 1_000_000_000
        ts = 0
        if sec:
            ts += 1 + _varint_len(np.uint64(sec))
        if nsec:
            ts += 1 + _varint_len(np.uint64(nsec))
        out[pos] = np.uint8(0x0A)
        out[pos + _U1] = np.uint8(ts)
        pos += np.uint64(2)
        if sec:
            out[pos] = np.uint8(0x08)
            pos = put_varint(out, pos + _U1, np.uint64(sec))
        if nsec:
            out[pos] = np.uint8(0x10)
            pos = put_varint(out, pos + _U1, np.uint64(nsec))
        pos = _copy(out, pos, ft_mid, 0, ft_mid.shape[0])
        f8u = f8.view(np.uint64)
        nz = 0
        for j in range(4):
            f8[0] = quat[i, j]
            if f8u[0] != 0:
                nz += 1
        out[pos] = np.uint8(0x2A)
        out[pos + _U1] = np.uint8(9 * nz)
        pos += np.uint64(2)
        for j in range(4):
            f8[0] = quat[i, j]
            bits = f8u[0]
            if bits != 0:
                out[pos] = np.uint8(9 + 8 * j)
                _store(out, pos + _U1, bits, _U8)
                pos += _U9
        return pos
    r = ev_rows[e]
    for f in range(ev_info[e, E_F0], ev_info[e, E_F1]):
        typ, src = flds[f, F_TYPE], flds[f, F_SRC]
        off = np.uint64(flds[f, F_OFF])
        if src == 0:
            v = np.uint64(ep)
        elif src == 1:
            v = np.uint64(t)
        else:
            v = _load8(r, i, off)
        if v == 0:  # proto3 omits a default value (a double's +0.0; -0.0 is written)
            continue
        out[pos] = np.uint8(flds[f, F_TAG])
        pos += _U1
        if typ == 2:
            pos = put_varint(out, pos, v)
        else:
            _store(out, pos, v, _U8)
            pos += _U8
    return pos


@njit(cache=True, nogil=True, inline="always")
def _varint_len(v):
    n = 1
    while v >= np.uint64(0x80):
        v >>= np.uint64(7)
        n += 1
    return n


@njit(cache=True, nogil=True)
def _segment(rows, carry, carry_t, tcur, binfo, bstate, lays, ends, ev_rows, ev_info, ev_state, flds, quat, tev,
             ft_mid, clk, out, msgs, marks):
    """One segment's batch rows and events into MCAP message records in ``out`` (see the
    module docstring); returns (messages, marks), or (-1, 0) where the general path must
    run (a value it refuses), having changed nothing but scratch (tcur, tev, out)."""
    f8 = np.empty(1, np.float64)
    f8u = f8.view(np.uint64)
    ep = clk[C_EP]
    # -- the log times, and every check the general path makes
    for s in range(binfo.shape[0]):
        r = rows[s]
        n = r.shape[0]
        if n == 0:
            continue
        to, t0 = binfo[s, I_TOFF], binfo[s, I_T0]
        for i in range(n):
            if binfo[s, I_TSRC] == 0:
                f8u[0] = _load8(r, i, _U0)
                tcur[to + i] = clk[C_T0] + np.int64(np.rint(f8[0] * 1e9))
            else:
                tcur[to + i] = clk[C_T0] + np.int64(_load8(r, i, _U0))
        if tcur[to] < 0 or (bstate[s, S_HASLAST] and tcur[to] < bstate[s, S_LASTT]):
            return -1, 0
        for i in range(1, n):
            if tcur[to + i] < tcur[to + i - 1]:
                return -1, 0
        tc = tcur[to:to + n]
        for c in range(binfo[s, I_LAY0], binfo[s, I_LAY1]):
            if lays[c, 1] == OP_NS or lays[c, 1] == OP_ENUM:  # (written into out, overwritten below)
                if col_values(out, _U0, r, tc, t0, lays, c, _U0, np.uint64(n)) == _BAD:
                    return -1, 0
                nc = carry[s].shape[0]
                if nc and col_values(out, _U0, carry[s], carry_t[s], t0, lays, c, _U0, np.uint64(nc)) == _BAD:
                    return -1, 0
    for e in range(ev_info.shape[0]):
        r = ev_rows[e]
        n = r.shape[0]
        to = ev_info[e, E_TOFF]
        for i in range(n):
            f8u[0] = _load8(r, i, _U0)
            t = clk[C_T0] + np.int64(np.rint(f8[0] * 1e9))
            if t < 0 or (i > 0 and ev_info[e, E_ORDERED] != 0 and t < tev[to + i - 1]):
                return -1, 0
            tev[to + i] = t
            for f in range(ev_info[e, E_F0], ev_info[e, E_F1]):
                if flds[f, F_SRC] == 3:
                    x = np.int64(_load8(r, i, np.uint64(flds[f, F_OFF])))
                    if x < 0 or x >= flds[f, F_LIMIT]:
                        return -1, 0
            if ev_info[e, E_KIND] == 1:
                x, y, z, w = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
                if not abs(np.sqrt(x * x + y * y + z * z + w * w) - 1.0) < 1e-5:
                    return -1, 0
    # -- the batching, message by message
    cur = np.zeros(3, np.int64)  # messages, marks, position in out
    for s in range(binfo.shape[0]):
        n = rows[s].shape[0]
        if n == 0:
            continue
        to = binfo[s, I_TOFF]
        nc = carry[s].shape[0]
        bn, fn = clk[C_BN], clk[C_FN]
        i = 0
        while i < n:
            ti = tcur[to + i]
            w, p = ti // bn, ti // fn
            j = i + 1
            while j < n and tcur[to + j] // bn == w and tcur[to + j] // fn == p:
                j += 1
            _advance(ti, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
            if bstate[s, S_HAS] and bstate[s, S_WINDOW] != w:
                _emit(s, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
            if not bstate[s, S_HAS]:
                bstate[s, S_HAS] = 1
                bstate[s, S_WINDOW] = w
                bstate[s, S_FIRST] = ti
                bstate[s, S_START] = nc + i
                bstate[s, S_N] = 0
                bstate[s, S_RANK] = clk[C_RANK]
                clk[C_RANK] += 1
            last = tcur[to + j - 1]
            bstate[s, S_LAST] = last
            bstate[s, S_N] += j - i
            if last > clk[C_CLOCK]:
                clk[C_CLOCK] = last
            i = j
        bstate[s, S_HASLAST] = 1
        bstate[s, S_LASTT] = tcur[to + n - 1]
    nb = binfo.shape[0]
    for e in range(ev_info.shape[0]):
        to = ev_info[e, E_TOFF]
        for i in range(ev_rows[e].shape[0]):
            t = tev[to + i]
            _advance(t, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
            pos0 = np.uint64(cur[2])
            pos = _event(e, i, t, ev_rows, ev_info, ev_state, flds, quat, ft_mid, out, cur, ep, f8)
            seq = ev_state[e, 0]
            _head(out, pos0, pos, ev_info[e, E_CID], seq, t)
            ev_state[e, 0] = seq + 1
            ev_state[e, 1] += 1
            _written(nb + e, t, pos0, pos, 1, clk, msgs, marks, cur)
    if clk[C_END] >= 0:
        _advance(clk[C_END], rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
        for k in range(nb):
            s = binfo[k, I_EMIT]
            if bstate[s, S_HAS]:
                _emit(s, rows, carry, carry_t, tcur, binfo, bstate, lays, ends, clk, out, msgs, marks, cur)
    return cur[0], cur[1]


_EMPTY_ROWS = np.empty((0, 1), np.uint8)
_EMPTY_T = np.empty(0, np.int64)
_NO_QUAT = np.empty((0, 4), np.float64)
_F8S = struct.pack


def _exact_key(scalars: tuple) -> tuple:
    """A key equal for two tuples of slots' scalars (each a tuple of (field, value) pairs)
    only when they encode the same bytes: the values, with every float's bits beside them
    (0.0 == -0.0 as numbers, not as bytes)."""
    floats = [v for sc in scalars for _k, v in sc if type(v) is float]
    return scalars, _F8S(f"<{len(floats)}d", *floats)
_FT_MID = np.frombuffer(_PADDLE_FRAMES, np.uint8).copy()
assert [t[0] for t in _QUATERNION_TAGS] == [9 + 8 * j for j in range(4)]  # the kernel's tags


def _u8(a: np.ndarray) -> np.ndarray:
    """A structured array's rows as uint8 (n, itemsize), the same memory (a copy if not
    contiguous; ``ndarray.view`` checks the fields in Python, twice as slow)."""
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return np.ndarray((a.shape[0], a.dtype.itemsize), np.uint8, a)


class EventSlot:
    """An event topic of the short path: messages of ``schema_name`` from rows of ``dtype``
    (time in float s at byte 0), each wire field from ``sources`` (name -> "episode",
    "time", ("f8", field[, j]), ("i8", field, limit) or None: not written), or with
    ``sources`` None the paddle's foxglove.FrameTransform; ``ordered``: the times are checked
    non-decreasing (one recorder call for all of them) or only >= 0 (a call each)."""

    def __init__(self, topic: str, schema_name: str, dtype: np.dtype, sources: dict | None, ordered: bool) -> None:
        self.topic, self.schema_name, self.dtype, self.ordered = topic, schema_name, np.dtype(dtype), ordered
        self.kind = 0 if sources is not None else 1
        rows = []
        if sources is not None:
            spec = message_spec(schema_name)
            if set(sources) != {f.name for f in spec.fields}:
                raise ValueError(f"{topic}: sources {sorted(sources)} are not the fields of {schema_name}")
            wire_type = {T.TYPE_DOUBLE: 0, T.TYPE_FIXED64: 1, T.TYPE_UINT32: 2, T.TYPE_UINT64: 2}
            for f in spec.fields:  # field-number order, as the codec writes them
                src = sources[f.name]
                if src is None:  # not written (the general path leaves it at its default)
                    continue
                if len(f.tag) != 1 or f.ftype not in wire_type:
                    raise ValueError(f"{f.where}: not a field the short path writes")
                typ = wire_type[f.ftype]
                if src == "episode":
                    if typ != 2:
                        raise ValueError(f"{f.where}: the episode is a varint")
                    rows.append([f.tag[0], typ, 0, 0, 0])
                elif src == "time":
                    if typ != 1:
                        raise ValueError(f"{f.where}: the time is fixed64")
                    rows.append([f.tag[0], typ, 1, 0, 0])
                else:
                    kind, name = src[0], src[1]
                    ftype, off = self.dtype.fields[name][:2]
                    if kind == "f8" and typ == 0 and ftype.base == np.dtype("<f8"):
                        j = src[2] if len(src) > 2 else 0
                        rows.append([f.tag[0], typ, 2, off + 8 * j, 0])
                    elif kind == "i8" and typ == 2 and ftype == np.dtype("<i8"):
                        rows.append([f.tag[0], typ, 3, off, int(src[2])])
                    else:
                        raise ValueError(f"{f.where}: source {src!r} does not fit")
        self.fields = np.array(rows, np.int64).reshape(-1, 5)


class SegmentChunker:
    """The short path of one recorder for batch slots of the layouts ``batch`` (in the order
    of the recorder calls it replaces) and the event slots ``events`` (see the module
    docstring). ``write`` takes one segment; made once per recorder (``Recorder.chunker``)."""

    def __init__(self, rec, batch: tuple[RowLayout, ...], events: tuple[EventSlot, ...]) -> None:
        self._rec = rec
        self.batch, self.events = batch, events
        tables, self._lay = [], []
        at = 0
        for lay in batch:
            tables.append(lay.table)
            self._lay.append((at, at + len(lay.table)))
            at += len(lay.table)
        self._lays = np.ascontiguousarray(np.concatenate(tables), dtype=np.int64)
        fl, self._flds_at = [], []
        at = 0
        for ev in events:
            fl.append(ev.fields)
            self._flds_at.append((at, at + len(ev.fields)))
            at += len(ev.fields)
        self._flds = np.ascontiguousarray(np.concatenate(fl), dtype=np.int64).reshape(-1, 5)
        self._slot_of = {lay.topic: s for s, lay in enumerate(batch)}
        order = {topic: i for i, topic in enumerate(ch.CHANNELS)}
        self._emit_order = sorted(range(len(batch)), key=lambda s: order.get(batch[s].topic, len(order)))
        self._bound = [lay._bound for lay in batch]
        self._over = [_MESSAGE_HEAD + 11 * len(lay.names) for lay in batch]
        self._ends: dict[tuple, tuple[np.ndarray, list]] = {}  # (scalars, their floats' bits) -> ends
        # the same memo by the scalars' identity (ids -> (the scalars, ends)): the tuples are made
        # once (stable, _episode_scalars) and are immutable, so the same objects have the same bytes
        self._ends_by_id: dict[tuple, tuple[tuple, tuple[np.ndarray, list]]] = {}
        self._ep_sc: dict[tuple, tuple[tuple, tuple]] = {}  # (episode, id(extra)) -> (extra, scalars)
        self._stable: dict[str, tuple[tuple, object]] = {}
        self._out = np.empty(1 << 16, np.uint8)
        self._msgs = np.empty((64, 5), np.int64)
        self._marks = np.empty((16, 2), np.int64)
        self._tev = np.empty(256, np.int64)

    def stable(self, name: str, keys: tuple, make):
        """``make()``, made again only when ``keys`` are not the objects of the last call of
        ``name``: for values made from immutable objects (a str, a NamedTuple, a frozen
        dataclass), whose identity then stands for their value bit for bit."""
        hit = self._stable.get(name)
        if hit is not None and len(hit[0]) == len(keys) and all(a is b for a, b in zip(hit[0], keys)):
            return hit[1]
        value = make()
        self._stable[name] = (keys, value)
        return value

    def _episode_scalars(self, episode: int, extra: tuple) -> tuple:
        """(("episode", episode),) + extra, the same tuple object for the same ``extra``
        object (see ``stable``), so that a carried buffer's scalars are known by identity."""
        key = (episode, id(extra))
        hit = self._ep_sc.get(key)
        if hit is not None and hit[0] is extra:
            return hit[1]
        if len(self._ep_sc) >= 64:
            self._ep_sc.clear()
        sc = (("episode", episode),) + extra
        self._ep_sc[key] = (extra, sc)
        return sc

    def _ends_of(self, used: list) -> tuple[np.ndarray, list]:
        """``_scalar_ends`` of the slots' scalars ``used``, memoised by their identity."""
        ids = tuple(map(id, used))
        hit = self._ends_by_id.get(ids)
        if hit is not None and all(a is b for a, b in zip(hit[0], used)):
            return hit[1]
        got = self._scalar_ends(tuple(used))
        if len(self._ends_by_id) >= 64:
            self._ends_by_id.clear()
        self._ends_by_id[ids] = (tuple(used), got)
        return got

    def _scalar_ends(self, scalars: tuple) -> tuple[np.ndarray, list]:
        """The head and tail bytes of every batch slot's messages for their scalars (a tuple
        of (field, value) pairs per slot), memoised by exact value (floats by their bits)."""
        key = _exact_key(scalars)
        got = self._ends.get(key)
        if got is not None:
            return got
        parts, at, spans = [], 0, []
        for lay, sc in zip(self.batch, scalars):
            head, tail = lay.ends(dict(sc))
            spans.append((at, at + len(head), at + len(head), at + len(head) + len(tail)))
            parts.append(head + tail)
            at += len(head) + len(tail)
        got = (np.frombuffer(b"".join(parts) or b"\0", np.uint8).copy(), spans)
        if len(self._ends) < 64:
            self._ends[key] = got
        return got

    def write(self, episode: int, t0_ns: int, batch: list, events: list) -> bool:
        """One segment: ``batch`` per batch slot (rows, time source 0/1, t0 of the rows' ns
        fields, the scalars after the episode) or None; ``events`` per event slot its rows
        (or None), and last the paddle's quaternions (n, 4). False (nothing written) where
        the general path must run."""
        return self._write(episode, t0_ns, batch, events, -1)

    def end(self, episode: int, t_ns: int) -> bool:
        """What ``Recorder.episode_end(episode, t_ns, ...)`` writes before the episode's end
        marker: the clock moved to ``t_ns`` (a flush crossed writes the earlier buffers and
        closes the chunk) and every pending batch written, in ``channels.CHANNELS`` order;
        the marker itself is the caller's (the general call, which then finds nothing
        pending). False (nothing written) where the general path must run: the recorder
        would refuse the call, or its state is not one ``write`` models."""
        rec = self._rec
        if (type(episode) is not int or type(t_ns) is not int or t_ns < 0 or episode not in rec._episodes_open
                or not 0 <= episode <= 0xFFFFFFFF):
            return False
        n = len(self.batch)
        return self._write(episode, 0, [None] * n, [None] * (len(self.events) + 1), t_ns)

    def _write(self, episode: int, t0_ns: int, batch: list, events: list, end_ns: int) -> bool:
        rec = self._rec
        out_ = rec._out
        fast = out_._fast
        bt = rec._batches
        if rec._closed or fast is None or bt.clock_ns is None:
            return False
        chans = out_._channel_ids
        seqs = out_._sequence
        last_t = bt._last_t
        buffers = bt._buffers
        slot_of = self._slot_of
        for tp in buffers:
            if tp not in slot_of:
                return False
        binfo, bstate = [], []
        rows, carry, carry_t, used, ncs = [], [], [], [], []
        total = size = 0
        ep_sc = self._episode_scalars(episode, ())
        for s, lay in enumerate(self.batch):
            b = batch[s]
            topic = lay.topic
            if b is not None and len(b[0]):
                a = b[0]
                if a.dtype != lay.dtype or a.ndim != 1 or topic not in chans:
                    return False
                r = _u8(a)
                n, tsrc, t0, sc = r.shape[0], b[1], b[2], self._episode_scalars(episode, b[3])
            else:
                r, n, tsrc, t0, sc = _EMPTY_ROWS, 0, 0, 0, ep_sc
            buf = buffers.get(topic)
            if buf is None:
                carry.append(_EMPTY_ROWS)
                carry_t.append(_EMPTY_T)
                nc = 0
                st = [0, 0, 0, 0, 0, 0, 0]
            else:
                if topic not in chans:  # its first message registers the channel
                    return False
                pieces = buf.pieces
                for p in pieces:
                    if type(p) is not Rows or p.layout is not lay:
                        return False
                c = pieces[0] if len(pieces) == 1 else Rows.join(pieces)
                if c is None or len(c) != buf.n or n and (c.t0_ns != t0 or buf.scalars is not sc and (
                        buf.scalars != sc or _exact_key((buf.scalars,)) != _exact_key((sc,)))):
                    return False  # equal but for a float's bits (0.0, -0.0; review16c 2): the general path
                if not n:
                    sc, t0 = buf.scalars, c.t0_ns
                cr = _u8(c.rows)
                carry.append(cr)
                carry_t.append(c.t_ns if c.t_ns.dtype == np.int64 and c.t_ns.flags.c_contiguous
                               else np.ascontiguousarray(c.t_ns, dtype=np.int64))
                nc = cr.shape[0]
                st = [1, buf.window, buf.first_t, buf.last_t, nc, 0, 0]
            lt = last_t.get(topic)
            st += (0, 0) if lt is None else (1, lt)
            st += (seqs.get(topic, 0), 0, 0)
            bstate.append(st)
            l0, l1 = self._lay[s]
            binfo.append([tsrc, t0, l0, l1, 0, 0, 0, 0, chans.get(topic, 0), total, self._emit_order[s]])
            rows.append(r)
            used.append(sc)
            ncs.append(nc)
            total += n
            size += (nc + n) * self._bound[s] + (n + 2) * self._over[s] + 8 * max(n, nc)
        for rank, tp in enumerate(buffers):
            bstate[slot_of[tp]][S_RANK] = rank
        ends, spans = self._ends_of(used)
        for s in range(len(self.batch)):
            binfo[s][I_HEAD0:I_TAIL1 + 1] = spans[s]
            size += (spans[s][3] - spans[s][0]) * (rows[s].shape[0] + 2)
        ev_info, ev_state, ev_rows = [], [], []
        nev = 0
        ne = len(self.events)
        quat = events[ne] if events[ne] is not None else _NO_QUAT
        for e, ev in enumerate(self.events):
            a = events[e]
            r = _EMPTY_ROWS
            if a is not None and len(a):
                if a.dtype != ev.dtype or a.ndim != 1 or ev.topic not in chans:
                    return False
                r = _u8(a)
            if ev.kind == 1 and quat.shape != (r.shape[0], 4):
                return False
            ev_rows.append(r)
            f0, f1 = self._flds_at[e]
            ev_info.append([chans.get(ev.topic, 0), f0, f1, ev.kind, nev, ev.ordered])
            ev_state.append([seqs.get(ev.topic, 0), 0])
            nev += r.shape[0]
            size += r.shape[0] * (_MESSAGE_HEAD + 128)
        if quat.dtype != np.float64 or not quat.flags.c_contiguous:
            quat = np.ascontiguousarray(quat, dtype=np.float64)
        cb = fast._chunks
        clk = np.array([bt.clock_ns, bt._next_flush_ns, bt.batch_ns, bt.flush_ns, cb.record_writer._buffer.tell(),
                        cb.num_messages, fast._chunk_size, episode, len(buffers), t0_ns, end_ns], np.int64)
        if self._out.shape[0] < size:
            self._out = np.empty(max(size, 2 * self._out.shape[0]), np.uint8)
        nmsg = total + 2 * len(self.batch) + nev + 2
        if self._msgs.shape[0] < nmsg:
            self._msgs = np.empty((2 * nmsg, 5), np.int64)
            self._marks = np.empty((2 * nmsg, 2), np.int64)
        if self._tev.shape[0] < nev:
            self._tev = np.empty(2 * nev, np.int64)
        tcur = np.empty(total, np.int64)
        binfo_a = np.array(binfo, np.int64)
        bstate_a = np.array(bstate, np.int64)
        ev_state_a = np.array(ev_state, np.int64)
        nm, nk = _segment(tuple(rows), tuple(carry), tuple(carry_t), tcur, binfo_a, bstate_a, self._lays, ends,
                          tuple(ev_rows), np.array(ev_info, np.int64), ev_state_a, self._flds, quat, self._tev,
                          _FT_MID, clk, self._out, self._msgs, self._marks)
        if nm < 0:
            return False
        self._commit(nm, nk, bstate_a, ev_state_a, binfo_a, batch, used, ncs, tcur, clk, episode)
        return True

    def _commit(self, nm, nk, bstate, ev_state, binfo, batch, used, ncs, tcur, clk, episode) -> None:
        """The records into the chunk (mcap's closes between the runs) and the state back."""
        rec = self._rec
        out_, bt = rec._out, rec._batches
        cids = [int(c) for c in binfo[:, I_CID]] + [out_._channel_ids.get(ev.topic, 0) for ev in self.events]
        msgs = self._msgs[:nm].tolist()
        data = memoryview(self._out)
        fast = out_._fast
        k = 0
        for upto, kind in self._marks[:nk].tolist():
            if upto > k:
                fast.add_records(data, msgs[k:upto], cids)
                k = upto
            if kind == MARK_FLUSH:
                out_.flush()
            else:
                fast.finalize_full()
        if nm > k:
            fast.add_records(data, msgs[k:nm], cids)
        topics = [lay.topic for lay in self.batch] + [ev.topic for ev in self.events]
        seqs = bstate[:, S_SEQ].tolist() + ev_state[:, 0].tolist()
        sent = bstate[:, S_ROWS].tolist() + ev_state[:, 1].tolist()
        counted = bstate[:, S_MSGS].tolist() + ev_state[:, 1].tolist()
        for i, tp in enumerate(topics):
            if counted[i]:
                out_._sequence[tp] = seqs[i]
                out_.rows[tp] = out_.rows.get(tp, 0) + sent[i]
        bt.clock_ns, bt._next_flush_ns = int(clk[C_CLOCK]), int(clk[C_NEXT])
        old = bt._buffers
        kept = []
        st = bstate.tolist()
        for s, lay in enumerate(self.batch):
            b = batch[s]
            n = 0 if b is None else len(b[0])
            if n:
                bt._last_t[lay.topic] = st[s][S_LASTT]
                if lay.mode_field is not None:
                    last = rec._last_behaviour if lay.topic == ch.CONTROLLER_BEHAVIOUR else rec._last_mode
                    last[episode] = int(b[0][lay.mode_field][-1])
            if not st[s][S_HAS]:
                continue
            buf = old.get(lay.topic)
            if n == 0:  # untouched
                kept.append((st[s][S_RANK], lay.topic, buf))
                continue
            to = int(binfo[s, I_TOFF])
            tc = tcur[to:to + n]
            start = st[s][S_START]
            if buf is not None and start == 0:  # the pending buffer goes on
                buf.pieces.append(Rows(lay, b[0], tc, b[2]))
            else:
                buf = _Buffer(used[s], st[s][S_WINDOW], st[s][S_FIRST])
                i0 = start - ncs[s]
                buf.pieces.append(Rows(lay, b[0][i0:], tc[i0:], b[2]))
            buf.last_t, buf.n = st[s][S_LAST], st[s][S_N]
            kept.append((st[s][S_RANK], lay.topic, buf))
        kept.sort(key=lambda x: x[0])
        bt._buffers = {tp: buf for _r, tp, buf in kept}
