"""Row writing: the temporary Parquet files of one extraction (both extractors write here).

Every table with rows for a run goes to ``<out_dir>/<table>/.<table>.<token>.parquet.tmp``
(names starting with "." are ignored by pyarrow.dataset, pandas and DuckDB globs), with
the dataset's Parquet settings (``ingest.tables.parquet_options``). ``TableFiles`` writes
a whole table at once on two writer threads (Parquet encoding releases the GIL, so it
overlaps building the next table) or streams row groups into an open writer (long
recordings, memory bounded); it records every file and row count in the ``Extraction``
and removes them all when the file fails. The committer (``ingest.ingest``) fsyncs the
files and decides whether and under which final name they become visible.
"""

from __future__ import annotations

import concurrent.futures
import os
from typing import TYPE_CHECKING, Any, Mapping

import pyarrow as pa
import pyarrow.parquet as pq

from ingest import tables as tb

if TYPE_CHECKING:
    from ingest.extraction import Extraction

_WRITERS = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="dpp-parquet")


def temp_name(table: str, token: str) -> str:
    """The temporary file of ``table`` for the extraction ``token``, relative to the dataset."""
    return f"{table}/.{table}.{token}.parquet.tmp"


class TableFiles:
    """The temporary table files of one extraction (see the module docstring)."""

    def __init__(self, out_dir: str, token: str, res: Extraction) -> None:
        self.out_dir, self.token, self.res = out_dir, token, res
        self.pending: list[concurrent.futures.Future] = []  # whole-table writes on the writer threads
        self.writers: dict[str, tuple[pq.ParquetWriter, str]] = {}  # table -> (open writer, relative path)
        self.rows: dict[str, int] = {}  # table -> rows written to its open writer

    def _path(self, name: str) -> tuple[str, str]:
        os.makedirs(os.path.join(self.out_dir, name), exist_ok=True)
        rel = temp_name(name, self.token)
        return rel, os.path.join(self.out_dir, rel)

    def write_whole(self, name: str, arrow: pa.Table) -> None:
        """Write table ``name`` whole (one row group), on the writer threads."""
        rel, path = self._path(name)
        self.res.files[name] = rel
        self.res.rows[name] = arrow.num_rows
        self.pending.append(_WRITERS.submit(pq.write_table, arrow, path, **tb.parquet_options(arrow.schema)))

    def write_columns(self, name: str, cols: Mapping[str, Any], run_id: str) -> None:
        """Write table ``name`` from ``cols`` (column -> values, every column of its schema
        but run_id); no rows: no file, 0 rows."""
        schema = tb.schema(name)
        n = len(next(iter(cols.values()))) if cols else 0
        if n == 0:
            self.res.rows[name] = 0
            return
        arrays = [pa.array([run_id] * n, pa.string()) if field.name == "run_id" else
                  pa.array(cols[field.name], field.type) for field in schema]
        self.write_whole(name, pa.Table.from_arrays(arrays, schema=schema))

    def append(self, name: str, arrow: pa.Table) -> None:
        """Add ``arrow`` as one row group to the streamed file of table ``name``."""
        if name not in self.writers:
            rel, path = self._path(name)
            self.writers[name] = (pq.ParquetWriter(path, arrow.schema, **tb.parquet_options(arrow.schema)), rel)
            self.rows[name] = 0
        self.writers[name][0].write_table(arrow, row_group_size=max(arrow.num_rows, 1))
        self.rows[name] += arrow.num_rows

    def streaming(self, name: str) -> bool:
        return name in self.writers

    def close(self, name: str) -> None:
        """Close the streamed file of table ``name`` (fsynced later by the committer)."""
        writer, rel = self.writers.pop(name)
        writer.close()
        self.res.files[name] = rel
        self.res.rows[name] = self.rows[name]

    def wait(self) -> None:
        """Wait for every pending write (their errors stay in their futures)."""
        for fut in self.pending:  # every write ends before the files are used or removed
            fut.exception()

    def finish(self) -> None:
        """Wait for every write; raises the first write error."""
        self.wait()
        pending, self.pending = self.pending, []
        for fut in pending:
            fut.result()

    def discard(self) -> None:
        """Remove every file of the extraction (after a failure)."""
        self.wait()
        self.pending = []
        rels = list(self.res.files.values())
        for writer, rel in self.writers.values():
            try:
                writer.close()
            except Exception:
                pass
            rels.append(rel)
        self.writers = {}
        for rel in rels:
            p = os.path.join(self.out_dir, rel)
            if os.path.exists(p):
                os.remove(p)
        self.res.files = {}


__all__ = ["TableFiles", "temp_name"]
