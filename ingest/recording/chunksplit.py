"""One compiled call (numba) that sorts a chunk's messages by what the extractor's fast path
does with them (``ingest.chunkpath``), in place of a score of numpy calls per chunk.

``split_chunk(cid, times, offs, sizes, kind_of, group_of, k_episode, k_joint, k_frame, k_paddle)``
takes the chunk's message index (``ingest.recording.mcaprecords.ChunkIndex``: channel ids,
log times, payload offsets and sizes) and the channel tables (``kind_of[channel id]``: the
message kind, -1 unknown; ``group_of[channel id]``: the batch decoder's group) and returns
``(ok, b_offs, b_sizes, b_grp, b_cid, b_times, b_event, n_events, frames, paddles, single,
single_frames, single_paddles)``, where ``frames`` and ``paddles`` are each (channel ids, log
times, offsets, sizes):

- ``ok`` False when a message has a kind below 0 (the chunk is not the fast path's; the
  other outputs are then empty);
- the batch, impact and poke messages (kind < ``k_episode``), in chunk order: their offsets,
  sizes, groups, channel ids and log times; ``b_event``: which are impacts or pokes (kind >
  ``k_joint``), ``n_events`` of them;
- ``frames``, ``paddles``: the frames (kind ``k_frame``) and the paddle poses (``k_paddle``),
  in chunk order;
- ``single``: the positions of the other messages (episode markers, calibrations, camera
  transforms, anything else of kind >= ``k_episode``), and for each how many frames and
  paddle poses come before it in the chunk (``single_frames``, ``single_paddles``: where an
  episode marker changes the open episode of the frames and poses).

The same as the numpy expressions it replaces (``np.flatnonzero`` of the kind masks, the
fancy indexing, ``np.searchsorted``), which tests/test_chunkpath.py checks on random
inputs. It calls nothing outside this file (numba's cache stamp is this file's).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def split_chunk(cid, times, offs, sizes, kind_of, group_of, k_episode, k_joint, k_frame, k_paddle):
    """See the module docstring."""
    n = cid.size
    nb = 0
    nf = 0
    npad = 0
    ns = 0
    for i in range(n):
        k = kind_of[cid[i]]
        if k < 0:
            e = np.zeros(0, np.int64)
            return False, e, e, e, e, e, np.zeros(0, np.bool_), 0, (e, e, e, e), (e, e, e, e), e, e, e
        if k < k_episode:
            nb += 1
        elif k == k_frame:
            nf += 1
        elif k == k_paddle:
            npad += 1
        else:
            ns += 1
    b_offs = np.empty(nb, np.int64)
    b_sizes = np.empty(nb, np.int64)
    b_grp = np.empty(nb, np.int64)
    b_cid = np.empty(nb, np.int64)
    b_times = np.empty(nb, np.int64)
    b_event = np.zeros(nb, np.bool_)
    f_cid = np.empty(nf, np.int64)
    f_times = np.empty(nf, np.int64)
    f_offs = np.empty(nf, np.int64)
    f_sizes = np.empty(nf, np.int64)
    p_cid = np.empty(npad, np.int64)
    p_times = np.empty(npad, np.int64)
    p_offs = np.empty(npad, np.int64)
    p_sizes = np.empty(npad, np.int64)
    single = np.empty(ns, np.int64)
    single_frames = np.empty(ns, np.int64)
    single_paddles = np.empty(ns, np.int64)
    nb = 0
    nf = 0
    npad = 0
    ns = 0
    n_events = 0
    for i in range(n):
        c = cid[i]
        k = kind_of[c]
        if k < k_episode:
            b_offs[nb] = offs[i]
            b_sizes[nb] = sizes[i]
            b_grp[nb] = group_of[c]
            b_cid[nb] = c
            b_times[nb] = times[i]
            if k > k_joint:
                b_event[nb] = True
                n_events += 1
            nb += 1
        elif k == k_frame:
            f_cid[nf] = c
            f_times[nf] = times[i]
            f_offs[nf] = offs[i]
            f_sizes[nf] = sizes[i]
            nf += 1
        elif k == k_paddle:
            p_cid[npad] = c
            p_times[npad] = times[i]
            p_offs[npad] = offs[i]
            p_sizes[npad] = sizes[i]
            npad += 1
        else:
            single[ns] = i
            single_frames[ns] = nf
            single_paddles[ns] = npad
            ns += 1
    return True, b_offs, b_sizes, b_grp, b_cid, b_times, b_event, n_events, (f_cid, f_times, f_offs, f_sizes), \
        (p_cid, p_times, p_offs, p_sizes), single, single_frames, single_paddles


__all__ = ["split_chunk"]
