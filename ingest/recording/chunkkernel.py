"""Compiled (numba) kernels over one decompressed MCAP chunk: its message index, and its
batch messages decoded straight into columns, each in one call per chunk.

Both take the chunk as a uint8 array and only *accept* what they were built for; anything
else is reported (a status other than OK) and the caller takes the Python path, which
gives every result and every error message exactly as before:

- ``index_chunk(b)``: (status, channel ids, log times (ns), payload offsets, payload sizes)
  of a chunk holding nothing but message records that fit (status NOT_PLAIN for a chunk
  with any other record, a malformed record or a log time >= 2**63);
- ``decode_batches(b, offs, sizes, grp, kind_tab, slot_tab, item_tab, count_tab, vmax_tab)``:
  the messages at ``b[offs[i]:offs[i] + sizes[i]]``, each of the message layout ``grp[i]``,
  in the canonical encoding ``ingest.recording.fastdecode.fast_decode_batch`` reads
  (one-byte keys, each packed column once, one-byte uint32 values) with each string field
  once: raw scalar values, string and column (start, length) in the chunk, and every
  column of every layout concatenated over its messages in one byte buffer. Status
  BAD_MESSAGE (with the message's index) where ``fast_decode_batch`` would return None,
  where a string field occurs twice (Python checks every copy is UTF-8; the kernel would
  see only the last), where a column does not hold ``count_tab[g, slot]`` values per
  sample (samples: the values of column slot 0, the times), or where a uint32 column
  holds a value above ``vmax_tab[g, slot]``;
- ``paddle_poses(b, offs, sizes, frames)``: the poses of a chunk's paddle transforms in the
  recorder's layout (for ``ingest.recording.fastdecode.paddle_poses``);
- ``ends_with(b, offs, ends, row, tails, lens)``: which payloads end with their channel's known
  tail (for ``ingest.recording.fastdecode.ImageFormats.known``).

Layout tables (``ingest.recording.chunkdecode`` builds them from the descriptors):
``kind_tab[g, key]`` the field kind of key byte ``key`` in layout g (0: not a field),
``slot_tab[g, key]`` its slot (column of the outputs), ``item_tab[g, slot]`` the bytes
of one element of a packed column (0 for scalars). The kernels call nothing outside this file (numba's
cache stamp is this file's).
"""

from __future__ import annotations

import numpy as np
from numba import njit

OK, NOT_PLAIN, BAD_MESSAGE = 0, 1, 2

# field kinds (kind_tab); packed columns first
P_F8, P_F4, P_I8, P_BOOL, P_U32 = 1, 2, 3, 4, 5
S_U32, S_U64, S_BOOL, S_F8, S_F4, S_FIXED64, S_STRING = 11, 12, 13, 14, 15, 16, 17
LAST_PACKED = P_U32

_OP_MESSAGE = 5
_MSG_HEAD = 31  # record header (9) + channel id, sequence, log time, publish time (22)


@njit(cache=True, nogil=True)
def _u64(b, p):
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(b[p + k]) << np.uint64(8 * k)
    return v


@njit(cache=True, nogil=True)
def index_chunk(b):
    """See the module docstring."""
    n = b.size
    m = 0
    p = 0
    while p < n:  # pass 1: every record a message that fits, counted
        if p + _MSG_HEAD > n or b[p] != _OP_MESSAGE:
            return NOT_PLAIN, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), \
                np.zeros(0, np.int64)
        ln = _u64(b, p + 1)
        if ln < np.uint64(22) or ln > np.uint64(n - p - 9) or b[p + 22] >= 0x80:  # log time >= 2**63
            return NOT_PLAIN, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), \
                np.zeros(0, np.int64)
        p += 9 + np.int64(ln)
        m += 1
    cid = np.empty(m, np.int64)
    t = np.empty(m, np.int64)
    off = np.empty(m, np.int64)
    size = np.empty(m, np.int64)
    p = 0
    for i in range(m):
        ln = np.int64(_u64(b, p + 1))
        cid[i] = np.int64(b[p + 9]) | (np.int64(b[p + 10]) << 8)
        t[i] = np.int64(_u64(b, p + 15))
        off[i] = p + _MSG_HEAD
        size[i] = ln - 22
        p += 9 + ln
    return OK, cid, t, off, size


@njit(cache=True, nogil=True)
def decode_batches(b, offs, sizes, grp, kind_tab, slot_tab, item_tab, count_tab, vmax_tab):
    """See the module docstring. Returns (status, index of the first message not in the
    canonical layout or -1, scal (m, F) uint64 raw scalar values (doubles as their bits;
    strings: start offset in ``b``), plen (m, F) bytes of each column or string,
    col_bytes (one buffer), col_start (G * F + 1,) where column (g, slot) starts in it)."""
    m = offs.size
    n_g, n_f = item_tab.shape
    scal = np.zeros((m, n_f), np.uint64)
    plen = np.zeros((m, n_f), np.int64)
    pstart = np.zeros((m, n_f), np.int64)
    for i in range(m):
        g = grp[i]
        pos = offs[i]
        end = pos + sizes[i]
        seen = 0
        while pos < end:
            key = b[pos]
            kind = kind_tab[g, key]
            if kind == 0:
                return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
            slot = slot_tab[g, key]
            pos += 1
            if kind <= LAST_PACKED or kind == S_STRING:
                if pos >= end:
                    return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
                ln = np.int64(b[pos])
                pos += 1
                if ln >= 0x80:
                    ln &= 0x7F
                    shift = 7
                    while True:
                        if pos >= end or shift > 28:
                            return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), \
                                np.zeros(n_g * n_f + 1, np.int64)
                        c = np.int64(b[pos])
                        pos += 1
                        ln |= (c & 0x7F) << shift
                        if c < 0x80:
                            break
                        shift += 7
                stop = pos + ln
                if stop > end:
                    return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
                if (seen >> slot) & 1:  # a column or string twice: Python decodes (and checks) each copy
                    return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
                seen |= 1 << slot
                if kind != S_STRING:
                    if ln % item_tab[g, slot] != 0:
                        return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), \
                            np.zeros(n_g * n_f + 1, np.int64)
                    if kind == P_U32:
                        for k in range(pos, stop):
                            if b[k] >= 0x80 or b[k] > vmax_tab[g, slot]:
                                return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), \
                                    np.zeros(n_g * n_f + 1, np.int64)
                pstart[i, slot] = pos
                plen[i, slot] = ln
                scal[i, slot] = np.uint64(pos)
                pos = stop
            elif kind == S_F8 or kind == S_FIXED64:
                if pos + 8 > end:
                    return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
                scal[i, slot] = _u64(b, pos)
                pos += 8
            elif kind == S_F4:
                if pos + 4 > end:
                    return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
                v = np.uint64(0)
                for k in range(4):
                    v |= np.uint64(b[pos + k]) << np.uint64(8 * k)
                scal[i, slot] = v
                pos += 4
            else:  # varints: uint32, uint64, bool
                v = np.uint64(0)
                shift = 0
                while True:
                    if pos >= end or shift > 63:
                        return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), \
                            np.zeros(n_g * n_f + 1, np.int64)
                    c = b[pos]
                    pos += 1
                    v |= np.uint64(c & 0x7F) << np.uint64(shift)
                    if c < 0x80:
                        break
                    shift += 7
                if kind == S_BOOL:
                    v = np.uint64(1) if v != np.uint64(0) else np.uint64(0)
                elif kind == S_U32:
                    v &= np.uint64(0xFFFFFFFF)
                scal[i, slot] = v
        n = plen[i, 0] // item_tab[g, 0] if item_tab[g, 0] else 0
        for s in range(n_f):
            if count_tab[g, s] and plen[i, s] != count_tab[g, s] * n * item_tab[g, s]:
                return BAD_MESSAGE, i, scal, plen, np.zeros(0, np.uint8), np.zeros(n_g * n_f + 1, np.int64)
    col_start = np.zeros(n_g * n_f + 1, np.int64)
    for i in range(m):
        base = grp[i] * n_f
        for s in range(n_f):
            if item_tab[grp[i], s]:
                col_start[base + s + 1] += plen[i, s]
    for c in range(n_g * n_f):
        col_start[c + 1] += col_start[c]
    out = np.empty(col_start[-1], np.uint8)
    fill = col_start[:-1].copy()
    for i in range(m):
        base = grp[i] * n_f
        for s in range(n_f):
            k = plen[i, s]
            if k and item_tab[grp[i], s]:
                c = base + s
                out[fill[c]:fill[c] + k] = b[pstart[i, s]:pstart[i, s] + k]
                fill[c] += k
    return OK, -1, scal, plen, out, col_start


@njit(cache=True, nogil=True)
def paddle_poses(b, offs, sizes, frames):
    """(raw (n, 7) uint64: the bits of each pose's tx, ty, tz (zero), qx, qy, qz, qw; mask)
    of the foxglove.FrameTransform payloads ``b[offs[i]:offs[i] + sizes[i]]``, the mask
    saying which are in the layout the dpp recorder writes: timestamp (0x0a, its length),
    ``frames`` (parent and child frame ids, empty translation), then the rotation field
    (0x2a 36) of four tagged doubles (0x09, 0x11, 0x19, 0x21). Others' rows are zero."""
    n = offs.size
    out = np.zeros((n, 7), np.uint64)
    ok = np.zeros(n, np.bool_)
    nf = frames.size
    for i in range(n):
        o = offs[i]
        q = o + sizes[i] - 38
        f = q - nf
        if f - o < 2 or b[o] != 0x0A or b[o + 1] != f - o - 2:
            continue
        if b[q] != 0x2A or b[q + 1] != 36 or b[q + 2] != 0x09 or b[q + 11] != 0x11 or b[q + 20] != 0x19 \
                or b[q + 29] != 0x21:
            continue
        same = True
        for k in range(nf):
            if b[f + k] != frames[k]:
                same = False
                break
        if not same:
            continue
        for j in range(4):
            out[i, 3 + j] = _u64(b, q + 3 + 9 * j)
        ok[i] = True
    return out, ok


@njit(cache=True, nogil=True)
def ends_with(b, offs, ends, row, tails, lens):
    """Mask of the payloads ``b[offs[i]:ends[i]]`` that are longer than the tail
    ``tails[row[i], :lens[row[i]]]`` and end with it (``row[i]`` < 0: no tail, False)."""
    n = ends.size
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        r = row[i]
        if r < 0:
            continue
        k = lens[r]
        e = ends[i]
        if e - k <= offs[i]:
            continue
        same = True
        for j in range(k):
            if b[e - k + j] != tails[r, j]:
                same = False
                break
        ok[i] = same
    return ok


__all__ = ["BAD_MESSAGE", "NOT_PLAIN", "OK", "decode_batches", "ends_with", "index_chunk", "paddle_poses"]
