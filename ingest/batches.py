"""The dpp extractor's buffered rows: decoded pieces per table -> Arrow tables -> files.

The extractor (``ingest.extract``) adds the rows of each accepted message as a *piece*
(a decoded batch's columns, one row tuple, or a chunk's frame or paddle arrays) to the
``Buffer`` of its table. ``Buffers.add`` flushes a table to a Parquet row group of its
streamed file whenever it holds ``FLUSH_ROWS`` rows, so memory stays bounded whatever
the recording length; ``Buffers.finish`` writes what is left (a table that never
reached ``FLUSH_ROWS`` in one write, one row group). ``build`` turns a buffer's pieces
into the table's Arrow rows, in the column order of ``ingest.tables``.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ingest import places
from ingest import tables as tb
from ingest.recording import channels as ch
from ingest.recording.runmeta import RunMetadata
from ingest.rows import TableFiles
from pipeline.columns import STATE_COLUMNS, VARIANCE_COLUMNS

if TYPE_CHECKING:
    from ingest.extraction import Extraction

FLUSH_ROWS = 131072  # rows per table buffered before a row group is written

STATE_COLS = STATE_COLUMNS    # pipeline.columns: the one spelling
VAR_COLS = VARIANCE_COLUMNS
MODE_COLS = ("mode", "eta_jpkg", "phi_m", "kappa_mps", "switched")
BLOB_COLS = ("u_px", "v_px", "mass", "found", "window_u_px", "window_v_px", "window_half_px")
JOINT_COLS = tb.columns("joints")[3:]
BATCH_TABLES = ("observer", "truth", "modes", "blobs", "joints", "control_inputs", "behaviours")
"""Tables whose pieces are decoded batches: (episode, rows, columns)."""


class Buffer:
    """Buffered rows of one table."""

    __slots__ = ("name", "schema", "pieces", "n", "written")

    def __init__(self, name: str) -> None:
        self.name = name
        self.schema = tb.schema(name)
        self.pieces: list = []
        self.n = 0
        self.written = 0


def _const_string(value: str, n: int) -> pa.Array:
    raw = value.encode("utf-8")
    offsets = np.arange(n + 1, dtype=np.int32) * len(raw)
    return pa.Array.from_buffers(pa.string(), n, [None, pa.py_buffer(offsets), pa.py_buffer(raw * n)])


def _cameras(codes) -> pa.Array:
    return pc.take(pa.array(list(ch.CAMERAS), pa.string()), pa.array(np.asarray(codes, np.int32)))


class BatchPiece(NamedTuple):
    """The rows of consecutive batch messages of one table: ``lens`` rows of each message,
    ``ep`` its episode, ``cols`` column -> values (rows of every message, in order),
    ``per_msg`` values of each message (modes: "version" strings and "k" (m, 4) gains;
    blobs: "camera" codes), ``names`` the run's behaviour names (behaviours)."""

    lens: np.ndarray
    ep: np.ndarray
    cols: dict
    per_msg: dict
    names: tuple = ()

    def split(self, k: int) -> tuple["BatchPiece", "BatchPiece"]:
        """(the first ``k`` messages, the rest)."""
        r = int(self.lens[:k].sum())
        return (BatchPiece(self.lens[:k], self.ep[:k], {c: v[:r] for c, v in self.cols.items()},
                           {c: v[:k] for c, v in self.per_msg.items()}, self.names),
                BatchPiece(self.lens[k:], self.ep[k:], {c: v[r:] for c, v in self.cols.items()},
                           {c: v[k:] for c, v in self.per_msg.items()}, self.names))


def _behaviour_names(pieces: list[BatchPiece], b: np.ndarray) -> pa.Array:
    """The name of each behaviour row ``b`` (its index) in the names of its own piece: a row
    group can hold rows read before and after a change of the run's names (a later dpp.run)."""
    first = pieces[0].names
    if all(p.names == first for p in pieces):
        return pc.take(pa.array(list(first), pa.string()), pa.array(b.astype(np.int32)))
    vocab: list[str] = []
    start: dict[tuple, int] = {}  # a piece's names -> where they start in vocab
    for p in pieces:
        if p.names not in start:
            start[p.names] = len(vocab)
            vocab += p.names
    shift = np.repeat(np.array([start[p.names] for p in pieces], np.int32),
                      [int(p.lens.sum()) for p in pieces])
    return pc.take(pa.array(vocab, pa.string()), pa.array(b.astype(np.int32) + shift))


def _batch_arrays(name: str, pieces: list[BatchPiece]) -> list:
    """The columns after run_id of a batch table."""
    one = len(pieces) == 1
    lens = pieces[0].lens if one else np.concatenate([p.lens for p in pieces])
    ep = np.repeat(pieces[0].ep if one else np.concatenate([p.ep for p in pieces]), lens)

    def col(key):
        return pieces[0].cols[key] if one else np.concatenate([p.cols[key] for p in pieces])

    def per_msg(key):
        return np.concatenate([p.per_msg[key] for p in pieces])

    if name in ("observer", "truth"):
        return [ep, col("t_ns")] + [col(c) for c in STATE_COLS + VAR_COLS] + \
            [col("valid"), col("contact"), col("finite")]
    if name == "modes":
        ver = pa.array([v for p in pieces for v in p.per_msg["version"]], pa.string())
        idx = np.repeat(np.arange(lens.size, dtype=np.int32), lens)
        k = per_msg("k")
        return [ep, col("t_ns")] + [col(c) for c in MODE_COLS] + [pc.take(ver, pa.array(idx))] + \
            [np.repeat(k[:, j], lens) for j in range(4)]
    if name == "behaviours":
        b = col("behaviour")
        return [ep, col("t_ns"), b, _behaviour_names(pieces, b)] + \
            [col(c) for c in ("eta_jpkg", "phi_m", "kappa_mps", "switched")]
    if name == "blobs":
        return [ep, _cameras(np.repeat(per_msg("camera"), lens)), col("t_ns")] + [col(c) for c in BLOB_COLS]
    if name == "control_inputs":
        return [ep] + [col(c) for c in tb.columns("control_inputs")[2:]]
    return [ep, col("t_ns")] + [col(c) for c in JOINT_COLS]


def _row_arrays(buf: Buffer) -> list:
    """The columns after run_id of a table whose pieces are row tuples."""
    cols = list(zip(*buf.pieces))
    if buf.name == "camera_transforms":
        cam, t, parent, child, *values = cols
        return [_cameras(cam), np.asarray(t, np.int64), pa.array(parent, pa.string()),
                pa.array(child, pa.string())] + [np.asarray(v, np.float64) for v in values]
    if buf.name == "calibrations":
        cam, t, fid, w, h, dm, d, k, r, p = cols
        return [_cameras(cam), np.asarray(t, np.int64), pa.array(fid, pa.string()), np.asarray(w, np.int64),
                np.asarray(h, np.int64), pa.array(dm, pa.string()), pa.array(d, tb._LIST), pa.array(k, tb._LIST),
                pa.array(r, tb._LIST), pa.array(p, tb._LIST)]
    arrays = []
    for f, values in zip(buf.schema.names[1:], cols):
        dtype = np.dtype(buf.schema.field(f).type.to_pandas_dtype())
        wide = np.int64 if dtype.kind in "iu" else dtype
        arrays.append(pa.array(np.asarray(values, dtype=wide).astype(dtype, copy=False)))
    return arrays


def build(buf: Buffer, run_id: str, encodings: list[str]) -> pa.Table:
    """The Arrow rows of ``buf``'s pieces; ``encodings``: the frame encodings by code."""
    name, pieces = buf.name, buf.pieces
    if name in BATCH_TABLES:
        arrays = _batch_arrays(name, pieces)
    elif name in ("paddle", "frames"):
        def cat(key):
            return np.concatenate([p[key] for p in pieces])
        if name == "paddle":
            pose = cat("pose")
            arrays = [cat("episode"), cat("t_ns")] + [pose[:, j] for j in range(7)]
        else:
            encoding = pc.take(pa.array(encodings, pa.string()), pa.array(cat("encoding")))
            arrays = [cat("episode"), _cameras(cat("camera")), cat("t_ns"), cat("frame_index"), encoding,
                      cat("chunk_offset"), cat("message_offset"), cat("size_bytes")]
    else:
        arrays = _row_arrays(buf)
    return pa.Table.from_arrays([_const_string(run_id, buf.n)] + arrays, schema=buf.schema)


class Buffers:
    """The buffers of every table the extractor fills, written through ``files``.
    ``run_id()`` gives the run_id when rows are built (flushed early, or at the end)."""

    def __init__(self, files: TableFiles, run_id: Callable[[], str]) -> None:
        self.files = files
        self.run_id = run_id
        self.tables = {name: Buffer(name) for name in tb.TABLES if name not in ("runs", "episodes")}
        self.encoding_codes: dict[str, int] = {}  # frame encoding -> code in the frames pieces

    def encoding_code(self, name: str) -> int:
        code = self.encoding_codes.get(name)
        if code is None:
            code = self.encoding_codes[name] = len(self.encoding_codes)
        return code

    def _build(self, buf: Buffer) -> pa.Table:
        return build(buf, self.run_id(), sorted(self.encoding_codes, key=self.encoding_codes.get))

    def add(self, name: str, piece, n: int) -> None:
        """Add a piece of ``n`` rows to table ``name`` (flushed at FLUSH_ROWS rows)."""
        buf = self.tables[name]
        buf.pieces.append(piece)
        buf.n += n
        if buf.n >= FLUSH_ROWS:
            self.flush(buf)

    def add_batch(self, name: str, piece: BatchPiece) -> None:
        """Add the rows of batch messages to table ``name``, flushed after the message at
        which the table reaches FLUSH_ROWS rows (as if they were added one by one)."""
        buf = self.tables[name]
        while True:
            full = np.flatnonzero(buf.n + np.cumsum(piece.lens) >= FLUSH_ROWS)
            if full.size == 0 or full[0] + 1 == piece.lens.size:
                self.add(name, piece, int(piece.lens.sum()))
                return
            head, piece = piece.split(int(full[0]) + 1)
            self.add(name, head, int(head.lens.sum()))

    def flush(self, buf: Buffer) -> None:
        if not buf.pieces:
            return
        arrow = self._build(buf)
        self.files.append(buf.name, arrow)
        buf.written += arrow.num_rows
        buf.pieces = []
        buf.n = 0

    def finish(self) -> None:
        """Write every table's remaining rows and close its file (rows counted in the result)."""
        res = self.files.res
        for buf in self.tables.values():
            if not self.files.streaming(buf.name):  # everything still in memory: one write, one row group
                if buf.pieces:
                    arrow = self._build(buf)
                    self.files.write_whole(buf.name, arrow)
                    buf.written = arrow.num_rows
                    buf.pieces = []
                res.rows[buf.name] = buf.written
                continue
            self.flush(buf)
            self.files.close(buf.name)


def runs_table(res: Extraction, path: str, out_dir: str, metadata: dict[str, dict[str, str]],
               meta: RunMetadata | None, t0: int | None, n_episodes: int) -> pa.Table:
    """The runs row of a dpp recording (from its metadata records: dpp.run, dpp.calibration)."""
    run = metadata.get(ch.METADATA_RUN, {})
    calib = metadata.get(ch.METADATA_CALIBRATION, {}).get("stereo_json", "")
    others = {k: v for k, v in metadata.items() if k != ch.METADATA_COUNTS}
    row = {
        "run_id": res.run_id, "path": path, "rel_path": places.relative_path(path, out_dir),
        "size_bytes": res.size_bytes, "sha256": res.sha256, "status": res.status, "complete": res.complete,
        "source": run.get("source", ""), "seed": run.get("seed", ""),
        "software_version": run.get("software_version", ""), "schema_version": run.get("schema_version", ""),
        "frame_encoding": meta.frame_encoding if meta else run.get("frame_encoding", ""),
        "thresholds_sha256": meta.thresholds_sha256 if meta else run.get("thresholds_sha256", ""),
        "config_json": run.get("config_json", ""), "thresholds_json": run.get("thresholds_json", ""),
        "created_by": run.get("created_by", ""), "calibration_json": calib,
        "metadata_json": json.dumps(others, sort_keys=True),
        "start_log_time_ns": t0 if t0 is not None else 0,
        "duration_s": res.simulated_s, "n_episodes": n_episodes,
        "n_messages": res.messages_kept,
    }
    return pa.Table.from_pylist([row], schema=tb.schema("runs"))


__all__ = ["BatchPiece", "Buffer", "Buffers", "FLUSH_ROWS", "build", "runs_table"]
