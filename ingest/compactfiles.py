"""The files of a compaction (ingest.compact): streams of runs' rows in, compacted files out.

``loose_stream`` reads the rows of runs kept in per-run files (read ahead on threads),
``compacted_stream`` the rows of the live runs of an existing compacted file, each as
(run_id, rows) in run_id order, so ``heapq.merge`` of them is the new file's order.
``CompactWriter`` writes them into compacted files of one table: row groups of whole
runs, a new file after ``file_rows`` rows, every file under a temporary name (the same
hidden ``.<table>.<token>.parquet.tmp`` names as ingest's, so the same recovery removes
them) and fsynced before the commit.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
from typing import Callable, Iterator

import pyarrow as pa
import pyarrow.parquet as pq

from ingest import atomic
from ingest import manifest as mf
from ingest import tables as tb
from ingest.rows import temp_name

_WINDOW = 64  # per-run files read ahead


def loose_stream(root: str, table: str, runs: list[str], state: mf.ManifestState, schema: pa.Schema,
                  pool: cf.ThreadPoolExecutor) -> Iterator[tuple[str, pa.Table]]:
    """Rows of runs kept in per-run files (sorted run_ids), read ahead on threads."""
    def read(run_id: str) -> pa.Table:
        rel = state.ingest_entry[run_id]["files"][table]
        return pq.read_table(os.path.join(root, rel), schema=schema)

    pending: list[tuple[str, cf.Future]] = []
    it = iter(runs)
    for run_id in it:
        pending.append((run_id, pool.submit(read, run_id)))
        if len(pending) >= _WINDOW:
            break
    while pending:
        run_id, fut = pending.pop(0)
        nxt = next(it, None)
        if nxt is not None:
            pending.append((nxt, pool.submit(read, nxt)))
        yield run_id, fut.result()


def compacted_stream(path: str, live: set[str], schema: pa.Schema) -> Iterator[tuple[str, pa.Table]]:
    """The rows of the ``live`` runs of a compacted file, run by run (the file is in run_id
    order, runs contiguous), one row group at a time."""
    pf = pq.ParquetFile(path)
    current: str | None = None
    parts: list[pa.Table] = []
    for i in range(pf.num_row_groups):
        rg = pf.read_row_group(i).cast(schema)
        ids = rg.column("run_id").to_numpy(zero_copy_only=False)
        start = 0
        n = len(ids)
        while start < n:
            rid = ids[start]
            end = start + 1
            while end < n and ids[end] == rid:
                end += 1
            if rid != current:
                if current is not None and current in live and parts:
                    yield current, pa.concat_tables(parts)
                current, parts = rid, []
            if rid in live:
                parts.append(rg.slice(start, end - start))
            start = end
    if current is not None and current in live and parts:
        yield current, pa.concat_tables(parts)


class CompactWriter:
    """Writes runs into compacted files of one table: row groups of whole runs, a new file
    after ``file_rows`` rows; every file is written under a temporary name and fsynced."""

    def __init__(self, root: str, table: str, cid: str, schema: pa.Schema, row_group_rows: int, file_rows: int,
                 after_row_group: Callable[[], None] | None = None) -> None:
        self.root, self.table, self.cid = root, table, cid
        meta = dict(schema.metadata or {})
        meta[b"dpp.compaction"] = cid.encode()
        self.schema = schema.with_metadata(meta)
        self.row_group_rows, self.file_rows = row_group_rows, file_rows
        self.opts = dict(tb.parquet_options(schema), sorting_columns=[pq.SortingColumn(schema.get_field_index("run_id"))])
        self.files: list[tuple[str, str]] = []  # (temporary rel, final rel)
        self.run_file: dict[str, str] = {}  # run_id -> final rel
        self.rows = 0
        self._writer: pq.ParquetWriter | None = None
        self._file_rows = 0
        self._buf: list[pa.Table] = []
        self._buf_rows = 0
        self._after = after_row_group

    def _open(self) -> None:
        tmp = temp_name(self.table, atomic.unique_token())
        final = f"{self.table}/c-{self.cid}-{len(self.files):03d}.parquet"
        self.files.append((tmp, final))
        self._writer = pq.ParquetWriter(os.path.join(self.root, tmp), self.schema, **self.opts)
        self._file_rows = 0

    def add(self, run_id: str, rows: pa.Table) -> None:
        if self._writer is None or (self._file_rows and self._file_rows + self._buf_rows >= self.file_rows
                                    and not self._buf):
            self._close_file()
            self._open()
        self.run_file[run_id] = self.files[-1][1]
        if rows.num_rows:
            self._buf.append(rows.select(self.schema.names).cast(self.schema))
            self._buf_rows += rows.num_rows
        if self._buf_rows >= self.row_group_rows:
            self._flush()
            if self._file_rows >= self.file_rows:
                self._close_file()

    def _flush(self) -> None:
        if not self._buf:
            return
        t = pa.concat_tables(self._buf).combine_chunks()
        n = t.num_rows
        self._writer.write_table(t, row_group_size=n if n <= 2 * self.row_group_rows else self.row_group_rows)
        self._file_rows += n
        self.rows += n
        self._buf, self._buf_rows = [], 0
        if self._after is not None:
            self._after()

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._flush()
        self._writer.close()
        self._writer = None
        atomic.fsync(os.path.join(self.root, self.files[-1][0]))

    def close(self) -> None:
        self._close_file()

    def abort(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:
                pass
            self._writer = None
        for tmp, _final in self.files:
            try:
                os.remove(os.path.join(self.root, tmp))
            except FileNotFoundError:
                pass


__all__ = ["CompactWriter", "compacted_stream", "loose_stream"]
