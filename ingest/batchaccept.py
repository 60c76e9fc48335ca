"""Accepting decoded batch messages (ball states, modes, behaviours, blobs, control inputs,
joints): the counts to the ``ingest.tally.Tally``, the rows to their table's buffer.

``accept_batches`` takes the messages of one table from one chunk at once (a
``ingest.recording.chunkdecode.GroupColumns``: each column concatenated over the messages,
in chunk order) and adds one ``ingest.batches.BatchPiece``; a single message decoded on
its own is the same with one message (``one_message``). The counts are those of the
messages accepted one by one in their order: per-episode sums, and the time order of
each topic checked message by message whenever its times are not already in order.
"""

from __future__ import annotations

import numpy as np

from ingest.batches import STATE_COLS, VAR_COLS, BatchPiece, Buffers
from ingest.recording import channels as ch
from ingest.recording.chunkdecode import GroupColumns
from ingest.recording.decoding import CAMERA_OF, K_BLOB, K_CONTROL, K_IMPACT, K_MODE, K_POKE, K_STATE, K_TRUTH_IMPACT
from ingest.tally import C_JOINTS, C_MIC, C_MODES, C_OBSERVER, C_POKES, C_SWITCHES, C_TRUTH, C_TRUTH_IMPACTS, Tally


def one_message(scalars: dict, cols: dict) -> GroupColumns:
    """One decoded batch message (``fast_decode_batch`` / ``wire.decode_batch``) as a group."""
    return GroupColumns(1, cols, {k: np.array([v.size], np.int64) for k, v in cols.items()},
                        {k: [v] for k, v in scalars.items()})


def _per_episode(tally: Tally, e: np.ndarray, values: np.ndarray, slot: int) -> None:
    """``tally.count(e[i], slot, values[i])`` for every message i (summed per episode)."""
    if e.size == 1:
        tally.count(int(e[0]), slot, int(values[0]))
        return
    keys, inv = np.unique(e, return_inverse=True)
    sums = np.bincount(inv, weights=values, minlength=keys.size)
    for k, s in zip(keys.tolist(), sums.tolist()):
        tally.count(k, slot, int(s))


def _check_order(tally: Tally, topic: str, t: np.ndarray, lens: np.ndarray) -> None:
    """``tally.check_order(topic, rows of message i)`` for each message in order."""
    if lens.size == 1 or t.size == 0:
        tally.check_order(topic, t)
        return
    prev = tally.last_t.get(topic)
    if (prev is None or t[0] >= prev) and not (t[1:] < t[:-1]).any():
        tally.last_t[topic] = int(t[-1])  # in order: what the per-message checks would leave
        return
    ends = np.cumsum(lens)
    for a, b in zip((ends - lens).tolist(), ends.tolist()):
        tally.check_order(topic, t[a:b])


def accept_batches(tally: Tally, buffers: Buffers, kind: int, table: str, topics: list[str], cids: np.ndarray,
                   log_times: np.ndarray, gc: GroupColumns, behaviour_names: tuple[str, ...] = ()) -> None:
    """Accept the messages of ``gc`` (channel ids ``cids``, topics ``topics[i]`` of the
    i-th distinct id in ``cids`` order of np.unique, log times ``log_times``) into ``table``."""
    tally.time(int(log_times.min()))
    tally.time(int(log_times.max()))
    t0 = tally.t0
    lens = gc.counts["t_ns"]
    e = np.asarray(gc.scalars["episode"], np.int64)
    cols = dict(gc.columns)
    t = cols["t_ns"]
    if t0:
        t = t - t0
        cols["t_ns"] = t
    ids = np.unique(cids)
    for cid, topic in zip(ids.tolist(), topics):
        if ids.size == 1:
            sel_t, sel_lens, k = t, lens, lens.size
        else:
            mine = cids == cid
            sel_lens = lens[mine]
            sel_t = t[np.repeat(mine, lens)]
            k = int(np.count_nonzero(mine))
        _check_order(tally, topic, sel_t, sel_lens)
        tally.accepted(topic, k, int(sel_lens.sum()))
    n = t.size
    per_msg: dict = {}
    names: tuple[str, ...] = ()
    if kind == K_STATE:
        topic = topics[0]
        v = cols.pop("var_diag").reshape(n, 6)
        finite = np.isfinite(cols["x_m"])
        for name in STATE_COLS[1:]:
            finite &= np.isfinite(cols[name])
        finite &= np.isfinite(v).all(axis=1)
        bad = n - int(np.count_nonzero(finite))
        if bad:
            tally.nonfinite[topic] = tally.nonfinite.get(topic, 0) + bad
        for j, name in enumerate(VAR_COLS):
            cols[name] = v[:, j]
        cols["finite"] = finite
        _per_episode(tally, e, lens, C_OBSERVER if topic == ch.OBSERVER_STATE else C_TRUTH)
    elif kind == K_MODE and table == "behaviours":
        cols["behaviour"] = cols.pop("mode").astype(np.int8)
        names = behaviour_names
    elif kind == K_MODE:
        cols["mode"] = cols["mode"].astype(np.int8)
        sc = gc.scalars
        per_msg["version"] = list(sc["thresholds_version"])
        per_msg["k"] = np.stack([np.asarray(sc[k], np.float64) for k in ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")],
                                axis=1)
        _per_episode(tally, e, lens, C_MODES)
        sw = cols["switched"]
        if e.size == 1:
            _per_episode(tally, e, np.array([np.count_nonzero(sw)]), C_SWITCHES)
        else:  # switches of each message: differences of the running count at the message ends
            running = np.concatenate([[0], np.cumsum(sw, dtype=np.int64)])
            ends = np.cumsum(lens)
            _per_episode(tally, e, running[ends] - running[ends - lens], C_SWITCHES)
    elif kind == K_BLOB:
        code = {cid: CAMERA_OF[topic] for cid, topic in zip(ids.tolist(), topics)}
        per_msg["camera"] = np.array([code[c] for c in cids.tolist()], np.int32)
    elif kind == K_CONTROL:
        if t0:
            cols["estimate_t_ns"] = cols["estimate_t_ns"] - t0
    else:
        _per_episode(tally, e, lens, C_JOINTS)
    buffers.add_batch(table, BatchPiece(lens, e, cols, per_msg, names))


EVENTS = {K_IMPACT: (C_MIC, ("amplitude",)),
           K_TRUTH_IMPACT: (C_TRUTH_IMPACTS, ("amplitude", "x_m", "y_m", "z_m", "vn_rel_mps", "kind")),
           K_POKE: (C_POKES, ("dvx_mps", "dvy_mps", "dvz_mps"))}
"""Per event kind: its per-episode counter and the values of its table's rows after (episode, t_ns)."""


def accept_events(tally: Tally, buffers: Buffers, kind: int, table: str, topic: str, log_times: np.ndarray,
                  gc: GroupColumns) -> None:
    """Accept one-sample event messages (impacts, pokes: their scalars in ``gc``) into
    ``table``: one row tuple each, as ``ingest.extract`` accepts them one by one."""
    slot, fields = EVENTS[kind]
    tally.time(int(log_times.min()))
    tally.time(int(log_times.max()))
    m = gc.n_messages
    tally.accepted(topic, m, m)
    e = np.asarray(gc.scalars["episode"], np.int64)
    t = np.asarray(gc.scalars["t_ns"], np.int64) - (tally.t0 or 0)
    _check_order(tally, topic, t, np.ones(m, np.int64))
    _per_episode(tally, e, np.ones(m, np.int64), slot)
    add = buffers.add
    for row in zip(e.tolist(), t.tolist(), *(np.asarray(gc.scalars[f]).tolist() for f in fields)):
        add(table, row, 1)


__all__ = ["EVENTS", "accept_batches", "accept_events", "one_message"]
