"""One compiled call (numba) that sorts a chunk's messages by what the extractor's fast path
does with them (``ingest.chunkpath``), in place of a score of numpy calls per chunk.

``split_chunk(cid, times, offs, sizes, kind_of, group_of, k_episode, k_joint, k_frame, k_paddle)``
takes the chunk's message index (``ingest.recording.mcaprecords.ChunkIndex``: channel ids,
log times, payload offsets and sizes) and the channel tables (``kind_of[channel id]``: the
message kind, -1 unknown; ``group_of[channel id]``: the batch decoder's group) and returns
``(ok, batch, event, n_events, frames, paddles, single)``:

- ``ok`` False when a message has a kind below 0 (the chunk is not the fast path's; the
  other outputs are then empty);
- ``batch``: a (5, n) array, the offsets, sizes, groups, channel ids and log times of the
  batch, impact and poke messages (kind < ``k_episode``), in chunk order; ``event``: which
  of them are impacts or pokes (kind > ``k_joint``), ``n_events`` of them;
- ``frames``, ``paddles``: (4, n) arrays, the channel ids, log times, offsets and sizes of the
  frames (kind ``k_frame``) and of the paddle poses (``k_paddle``), in chunk order;
- ``single``: a (3, n) array, the positions in the chunk of the other messages (episode
  markers, calibrations, camera transforms, anything else of kind >= ``k_episode``) and for
  each how many frames and how many paddle poses come before it (where an episode marker
  changes the open episode of the frames and poses).

The same as the numpy expressions it replaces (``np.flatnonzero`` of the kind masks, the
fancy indexing, ``np.searchsorted``), which tests/test_chunkpath.py checks on random
inputs; few outputs, because each array returned costs a boxing. It calls nothing outside
this file (numba's cache stamp is this file's).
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
            return False, np.zeros((5, 0), np.int64), np.zeros(0, np.bool_), 0, np.zeros((4, 0), np.int64), \
                np.zeros((4, 0), np.int64), np.zeros((3, 0), np.int64)
        if k < k_episode:
            nb += 1
        elif k == k_frame:
            nf += 1
        elif k == k_paddle:
            npad += 1
        else:
            ns += 1
    batch = np.empty((5, nb), np.int64)
    event = np.zeros(nb, np.bool_)
    frames = np.empty((4, nf), np.int64)
    paddles = np.empty((4, npad), np.int64)
    single = np.empty((3, ns), np.int64)
    nb = 0
    nf = 0
    npad = 0
    ns = 0
    n_events = 0
    for i in range(n):
        c = cid[i]
        k = kind_of[c]
        if k < k_episode:
            batch[0, nb] = offs[i]
            batch[1, nb] = sizes[i]
            batch[2, nb] = group_of[c]
            batch[3, nb] = c
            batch[4, nb] = times[i]
            if k > k_joint:
                event[nb] = True
                n_events += 1
            nb += 1
        elif k == k_frame:
            frames[0, nf] = c
            frames[1, nf] = times[i]
            frames[2, nf] = offs[i]
            frames[3, nf] = sizes[i]
            nf += 1
        elif k == k_paddle:
            paddles[0, npad] = c
            paddles[1, npad] = times[i]
            paddles[2, npad] = offs[i]
            paddles[3, npad] = sizes[i]
            npad += 1
        else:
            single[0, ns] = i
            single[1, ns] = nf
            single[2, ns] = npad
            ns += 1
    return True, batch, event, n_events, frames, paddles, single


__all__ = ["split_chunk"]
