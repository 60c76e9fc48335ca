"""The batch messages of one chunk decoded in one compiled call (the extractor's fast
path; ``ingest.recording.chunkkernel`` is the kernel), gathered per group over chunks.

``ChunkDecoder.group(key, schema_name, counts, vmax)`` gives the group number of a stream
of messages of one dpp schema (the extractor keys groups by table: observer and truth share
a schema but not a table); ``counts``: values per sample of each column (column -> 1 or 6),
``vmax``: the largest value accepted in a uint32 column. ``decode(b, offs, sizes, grp)``
decodes the messages ``b[offs[i]:offs[i] + sizes[i]]`` of groups ``grp[i]`` into a
``ChunkPart`` (a copy: it keeps nothing of ``b``), or returns None where
``ingest.recording.fastdecode.fast_decode_batch`` would return None for any of the
messages, a string is not UTF-8, a column's length disagrees with ``counts`` or a value
exceeds ``vmax``: the caller then decodes the chunk message by message, so every error
stays the one it was. ``gather(parts)`` gives a ``GroupColumns`` per group: each column
concatenated over the group's messages in the parts' order (dtypes as
``ingest.recording.wire.decode_batch`` gives them), each column's element count per
message and each scalar per message. The field layouts are fastdecode's (``layout``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ingest.recording import chunkkernel as kn
from ingest.recording import fastdecode as fd

_PACKED = {fd._P_F8: (kn.P_F8, "<f8"), fd._P_F4: (kn.P_F4, "<f4"), fd._P_I8: (kn.P_I8, "<i8"),
           fd._P_BOOL: (kn.P_BOOL, "u1"), fd._P_U32: (kn.P_U32, "u1")}
_SCALAR = {fd._S_BOOL: kn.S_BOOL, fd._S_F8: kn.S_F8, fd._S_F4: kn.S_F4, fd._S_FIXED64: kn.S_FIXED64,
           fd._S_STRING: kn.S_STRING}
_MAX_SLOTS = 16


class GroupColumns(NamedTuple):
    n_messages: int
    columns: dict[str, np.ndarray]  # column -> values of every message of the group, in chunk order
    counts: dict[str, np.ndarray]  # column -> (n_messages,) elements of each message
    scalars: dict[str, object]  # scalar -> (n_messages,) array (numbers) or list (strings)


class ChunkPart(NamedTuple):
    """The decoded batch messages of one chunk (kernel outputs, see chunkkernel)."""

    grp: np.ndarray
    scal: np.ndarray
    plen: np.ndarray
    out: np.ndarray
    col_start: np.ndarray
    strings: dict  # (group, slot) -> the string of each of the group's messages


class _Group(NamedTuple):
    kinds: tuple[int, ...]  # per slot (kernel kinds); slot 0 is t_ns
    names: tuple[str, ...]
    dtypes: tuple[str | None, ...]  # packed columns: wire dtype; scalars None
    strings: tuple[int, ...]  # slots of string scalars


class ChunkDecoder:
    """Groups of batch messages and their layout tables (see the module docstring)."""

    def __init__(self) -> None:
        self.ids: dict[tuple, int] = {}
        self.groups: list[_Group] = []
        self.tabs = [np.zeros((0, 256), np.int8), np.zeros((0, 256), np.int8)] + \
            [np.zeros((0, _MAX_SLOTS), np.int64) for _ in range(3)]  # kind, slot, item, count, vmax
        self._text: dict[bytes, str] = {}

    def group(self, key: tuple, schema_name: str, counts: dict[str, int], vmax: dict[str, int]) -> int:
        g = self.ids.get(key)
        if g is not None:
            return g
        layout = fd.layout(schema_name)
        fields = sorted(layout.by_key.items(), key=lambda kv: (kv[1][0] != "t_ns", kv[0]))
        rows = [np.zeros((1, 256), np.int8), np.zeros((1, 256), np.int8)] + \
            [np.zeros((1, _MAX_SLOTS), np.int64) for _ in range(3)]
        kind_row, slot_row, item_row, count_row, vmax_row = rows
        kinds, names, dtypes = [], [], []
        for slot, (keybyte, (name, kind)) in enumerate(fields):
            if kind < 0:
                k, dtype = _PACKED[kind]
                item_row[0, slot] = np.dtype(dtype).itemsize
                count_row[0, slot] = counts.get(name, 0)
                vmax_row[0, slot] = vmax.get(name, 255)
            else:
                k = _SCALAR.get(kind) or (kn.S_U32 if name in fd._U32_SCALARS else kn.S_U64)
                dtype = None
            kind_row[0, keybyte] = k
            slot_row[0, keybyte] = slot
            kinds.append(k)
            names.append(name)
            dtypes.append(dtype)
        g = self.ids[key] = len(self.groups)
        self.groups.append(_Group(tuple(kinds), tuple(names), tuple(dtypes),
                                  tuple(i for i, k in enumerate(kinds) if k == kn.S_STRING)))
        self.tabs = [np.vstack([t, r]) for t, r in zip(self.tabs, rows)]
        return g

    def decode(self, b: np.ndarray, offs: np.ndarray, sizes: np.ndarray, grp: np.ndarray) -> ChunkPart | None:
        """The chunk's decoded batch messages (see the module docstring), or None."""
        status, _bad, scal, plen, out, col_start = kn.decode_batches(b, offs, sizes, grp, *self.tabs)
        if status != kn.OK:
            return None
        strings: dict = {}
        text = self._text
        for i, g in enumerate(grp.tolist()):
            for slot in self.groups[g].strings:
                k = int(plen[i, slot])
                s = int(scal[i, slot])
                raw = bytes(b[s:s + k])
                value = text.get(raw)
                if value is None:
                    try:
                        value = raw.decode("utf-8")
                    except UnicodeDecodeError:
                        return None
                    if len(text) < 4096:
                        text[raw] = value
                strings.setdefault((g, slot), []).append(value)
        return ChunkPart(grp, scal, plen, out, col_start, strings)

    def gather(self, parts: list[ChunkPart]) -> dict[int, GroupColumns]:
        """{group: its messages of ``parts`` (in order) as one ``GroupColumns``}."""
        one = len(parts) == 1
        grp = parts[0].grp if one else np.concatenate([p.grp for p in parts])
        scal = parts[0].scal if one else np.concatenate([p.scal for p in parts])
        plen = parts[0].plen if one else np.concatenate([p.plen for p in parts])
        result = {}
        for g in np.unique(grp).tolist():
            spec = self.groups[g]
            rows = np.flatnonzero(grp == g)
            cols, counts, scalars = {}, {}, {}
            for slot, (kind, name, dtype) in enumerate(zip(spec.kinds, spec.names, spec.dtypes)):
                if dtype is not None:
                    c = g * _MAX_SLOTS + slot
                    raw = parts[0].out[parts[0].col_start[c]:parts[0].col_start[c + 1]] if one else \
                        np.concatenate([p.out[p.col_start[c]:p.col_start[c + 1]] for p in parts])
                    if kind == kn.P_BOOL:
                        arr = raw != 0
                    elif kind == kn.P_U32:
                        arr = raw.astype(np.uint32)
                    else:
                        arr = raw.view(dtype)
                    cols[name] = arr
                    counts[name] = plen[rows, slot] // np.dtype(dtype).itemsize
                elif kind == kn.S_STRING:
                    scalars[name] = [v for p in parts for v in p.strings.get((g, slot), ())]
                else:
                    raw = scal[rows, slot]
                    if kind == kn.S_F8:
                        scalars[name] = raw.view(np.float64)
                    elif kind == kn.S_F4:
                        scalars[name] = raw.astype(np.uint32).view(np.float32).astype(np.float64)
                    elif kind == kn.S_BOOL:
                        scalars[name] = raw != 0
                    else:
                        scalars[name] = raw
            result[g] = GroupColumns(rows.size, cols, counts, scalars)
        return result


__all__ = ["ChunkDecoder", "ChunkPart", "GroupColumns"]
