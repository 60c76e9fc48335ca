"""``dpp compact DATASET``: the per-run Parquet files of a dataset merged into few large ones.

``dpp ingest`` writes one file per run and table (``<table>/<run_id>.parquet``): cheap to
commit, but 10,000 recordings make ~130,000 files, and a scan opens every one. Compaction
copies the rows of many runs into *compacted files* ``<table>/c-<compaction>-<k>.parquet``:

- rows sorted by ``run_id``, each run's rows contiguous and in recording order (as its
  per-run file has them); row groups hold whole runs (``ROW_GROUP_ROWS`` rows or more; a
  longer run is split), so the row-group statistics of ``run_id`` (min/max, written for
  every column) let a reader of some runs skip the others' row groups; the Parquet footer
  says the file is sorted by ``run_id``; the encodings of every dataset file
  (``ingest.tables.parquet_options``);
- a new file is started after ``FILE_ROWS`` rows, so a batch of 10,000 small recordings
  gives one file per table.

**Commit point.** The compacted files are written under temporary names (hidden, removed
by the next ingest or compaction if the process dies), fsynced, then one manifest log
entry per moved run is appended with one write and one fsync: a copy of the run's
ingesting entry whose ``files`` name the compacted file for the moved tables (``temps``
its temporary name, so an interrupted rename is rolled forward, as for ingest). Only
after that are the files renamed into place and the superseded per-run files removed.
A kill -9 at any moment leaves the dataset showing every run exactly once (the old files
before the commit, the new ones after); re-running ``dpp compact`` finishes the job
(rolls renames forward, removes left-over per-run files and unreferenced compacted
files). Compaction holds the dataset lock exclusively (``ingest.lock.DatasetLock``), ingest
sessions hold it shared, so a compaction never runs beside an ingest.

**Visibility.** A run's rows are those in the files of its latest ingesting entry (as
before); a compacted file may also hold rows of runs that no longer reference it (a
recording that changed and was re-ingested, or relocated with a fresh extraction):
``Dataset.load`` reads a compacted file only for the runs that reference it (a
``run_id`` filter pushed down to pyarrow) and ingest never removes a compacted file.
The next ``dpp compact`` rewrites every compacted file that holds such superseded rows,
so after it the table folders hold exactly the visible rows again (what a glob
``<table>/*.parquet`` in DuckDB or pandas reads). Small compacted files (fewer than
``SMALL_ROWS`` rows, from compacting small batches) are merged into the new file too.

Idempotent: a dataset without per-run files, superseded rows or small compacted files is
left alone (nothing written). Derived tables (``derived/<name>/<part>.parquet``, written
per run by estimate/relabel) are not compacted: they are replaced one part at a time by
the stages that own them.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import heapq
import os
import time
import uuid
from typing import Any, Callable

from ingest import manifest as mf
from ingest.lock import DatasetLock
from ingest import places
from ingest import tables as tb
from ingest.compactfiles import CompactWriter, compacted_stream, loose_stream
from pipeline.errors import DppError

ROW_GROUP_ROWS = 131_072
"""Rows of a compacted file's row group (whole runs: a group ends at the first run boundary
after this many rows; a run longer than twice this is split)."""
FILE_ROWS = 50_000_000
"""Rows of one compacted file before the next one is started."""
SMALL_ROWS = 1_000_000
"""A compacted file with fewer live rows is merged into the next compaction's file."""
_READERS = 8  # threads reading per-run files ahead of the writer


class CompactError(DppError):
    """The dataset cannot be compacted (not a dataset, locked, I/O)."""


@dataclasses.dataclass
class CompactSummary:
    """What one ``dpp compact`` did (``to_dict`` is the --json object)."""

    dataset: str
    compaction: str | None = None  # the id in the new files' names, None when nothing was done
    skipped: str | None = None  # why nothing was attempted (another session holds the dataset)
    runs: int = 0  # runs that moved into compacted files (in one table or more)
    kept_runs: int = 0  # active runs left in their per-run files (their input now names another run)
    tables: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)  # table -> counts
    files_before: int = 0
    files_after: int = 0
    bytes_before: int = 0
    bytes_after: int = 0
    removed_files: int = 0
    recovered: dict[str, int] = dataclasses.field(default_factory=dict)
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def table_files(root: str, table: str) -> list[str]:
    """The visible-name Parquet files of a table folder (not the hidden temporary ones, not
    ``empty.parquet``)."""
    folder = os.path.join(root, table)
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return []
    return sorted(n for n in names if n.endswith(".parquet") and not n.startswith(".") and n != "empty.parquet")


def _folder_stats(root: str) -> tuple[int, int]:
    n = size = 0
    for table in tb.TABLES:
        for name in table_files(root, table):
            n += 1
            try:
                size += os.path.getsize(os.path.join(root, table, name))
            except OSError:
                pass
    return n, size


def compacted_contents(state: mf.ManifestState) -> dict[str, set[str]]:
    """Compacted file (relative path) -> the runs whose rows it holds: every run of an entry
    that ever named it (compaction writes those entries together with the file)."""
    out: dict[str, set[str]] = {}
    for e in state.entries:
        run_id = e.get("run_id")
        for rel in (e.get("files") or {}).values():
            if places.compacted_name(rel):
                out.setdefault(rel, set()).add(run_id)
    return out


def _sweep(root: str, state: mf.ManifestState) -> int:
    """Remove what a compaction killed after its commit left behind: per-run files of runs
    whose entry names another file for that table, and compacted files no active run
    names. Only under the exclusive lock (no ingest running). Returns the files removed."""
    referenced: set[str] = set()
    for run_id in state.active:
        referenced.update((state.ingest_entry[run_id].get("files") or {}).values())
    removed = 0
    for table in tb.TABLES:
        for name in table_files(root, table):
            rel = f"{table}/{name}"
            if rel in referenced:
                continue
            stale = places.compacted_name(rel) or (name[:-len(".parquet")] in state.active)
            if stale:
                os.remove(os.path.join(root, rel))
                removed += 1
    return removed


# ---------------------------------------------------------------------------------------


def _plan(root: str, table: str, state: mf.ManifestState, movable: set[str], contents: dict[str, set[str]],
          small_rows: int) -> tuple[list[str], dict[str, set[str]]]:
    """(runs to copy out of per-run files, {compacted file: live runs to copy}) for one table;
    nothing when the table is compact already."""
    loose: list[str] = []
    live: dict[str, set[str]] = {}
    rows: dict[str, int] = {}
    for run_id in state.active:
        e = state.ingest_entry[run_id]
        rel = (e.get("files") or {}).get(table)
        if rel is None:
            continue
        if places.compacted_name(rel):
            live.setdefault(rel, set()).add(run_id)
            rows[rel] = rows.get(rel, 0) + int((e.get("rows") or {}).get(table) or 0)
        elif run_id in movable:
            loose.append(run_id)
    rewrite = {}
    for rel, runs in live.items():
        dirty = bool(contents.get(rel, set()) - runs)
        small = rows[rel] < small_rows
        if (dirty or small) and runs <= movable:
            rewrite[rel] = runs
    if not loose and len(rewrite) <= 1 and not any(contents.get(rel, set()) - runs for rel, runs in rewrite.items()):
        return [], {}  # already compact (one small compacted file alone is left as it is)
    return sorted(loose), rewrite


def compact(dataset: str, *, block: bool = True, row_group_rows: int = ROW_GROUP_ROWS, file_rows: int = FILE_ROWS,
            small_rows: int = SMALL_ROWS, progress: Callable[[int], None] | None = None) -> CompactSummary:
    """Compact the dataset folder ``dataset`` (see the module docstring). ``block=False``:
    return at once (``summary.skipped`` says why) when an ingest session holds the dataset.
    ``progress(n)`` is called as tables finish. Raises CompactError."""
    from ingest.folder import DATASET_FILE, recover

    t0 = time.perf_counter()
    root = os.path.abspath(dataset)
    if not os.path.exists(os.path.join(root, DATASET_FILE)):
        raise CompactError(f"{root}: not a dpp dataset (no {DATASET_FILE}; make one with dpp ingest)")
    summary = CompactSummary(dataset=root)
    lock = DatasetLock(root, exclusive=True)
    if not lock.acquire(block=block):
        summary.skipped = "another session (an ingest) is using the dataset; run dpp compact when it ends"
        return summary
    try:
        _compact_locked(root, summary, recover, row_group_rows, file_rows, small_rows, progress)
    except OSError as exc:
        raise CompactError(f"{root}: cannot compact the dataset ({exc})") from None
    finally:
        lock.release()
    summary.wall_s = time.perf_counter() - t0
    return summary


def _compact_locked(root, summary, recover, row_group_rows, file_rows, small_rows, progress) -> None:
    state = mf.load_state(root)
    summary.recovered = recover(root, state)
    summary.removed_files = _sweep(root, state)
    summary.files_before, summary.bytes_before = _folder_stats(root)
    # a run moves only if its ingesting entry is the latest entry of its input (a copy of it
    # then takes its place); otherwise that input now names another run and the run stays
    movable = {r for r in state.active if state.latest.get(places.entry_key(state.ingest_entry[r])) is state.ingest_entry[r]}
    summary.kept_runs = len(state.active) - len(movable)
    contents = compacted_contents(state)
    plans = {t: _plan(root, t, state, movable, contents, small_rows) for t in tb.TABLES}
    plans = {t: p for t, p in plans.items() if p[0] or p[1]}
    if not plans:
        summary.files_after, summary.bytes_after = summary.files_before, summary.bytes_before
        return
    cid = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:6]
    writers: list[CompactWriter] = []
    moved: dict[str, dict[str, tuple[str, str]]] = {}  # run_id -> table -> (final rel, temporary rel)
    old: dict[str, set[str]] = {}  # table -> files superseded
    pool = cf.ThreadPoolExecutor(max_workers=_READERS, thread_name_prefix="dpp-compact")
    try:
        for table, (loose, rewrite) in plans.items():
            schema = tb.schema(table)
            w = CompactWriter(root, table, cid, schema, row_group_rows, file_rows, _test_hook)
            writers.append(w)
            streams = [loose_stream(root, table, loose, state, schema, pool)]
            streams += [compacted_stream(os.path.join(root, rel), runs, schema) for rel, runs in sorted(rewrite.items())]
            for run_id, rows in heapq.merge(*streams, key=lambda item: item[0]):
                w.add(run_id, rows)
            w.close()
            tmp_of = dict((final, tmp) for tmp, final in w.files)
            for run_id, final in w.run_file.items():
                moved.setdefault(run_id, {})[table] = (final, tmp_of[final])
            old[table] = {state.ingest_entry[r]["files"][table] for r in loose} | set(rewrite)
            summary.tables[table] = {"runs": len(w.run_file), "rows": w.rows, "files": len(w.files),
                                     "from_run_files": len(loose), "from_compacted_files": len(rewrite)}
            if progress is not None:
                progress(1)
    except BaseException:
        for w in writers:
            w.abort()
        raise
    finally:
        pool.shutdown(wait=True)
    # the commit point: one entry per moved run, one write, one fsync
    log = mf.LogWriter(root, mf.new_session("-compact"))
    entries = []
    for run_id in sorted(moved):
        holder = state.ingest_entry[run_id]
        e = copy.deepcopy(holder)
        for k in ("session", "seq", "committed_unix_ns", "relocated_from"):
            e.pop(k, None)
        e["files"] = dict(e.get("files") or {})
        e["temps"] = {}
        for table, (final, tmp) in moved[run_id].items():
            e["files"][table] = final
            e["temps"][table] = tmp
        e["compaction"] = cid
        entries.append(log.stamp(e))
    try:
        log.write(entries)
    finally:
        log.close()
    _test_hook()
    for w in writers:
        for tmp, final in w.files:
            os.replace(os.path.join(root, tmp), os.path.join(root, final))
        mf._fsync_dir(os.path.join(root, w.table))
    _test_hook()
    for table, rels in old.items():
        for rel in rels:
            try:
                os.remove(os.path.join(root, rel))
                summary.removed_files += 1
            except FileNotFoundError:
                pass
    mf.consolidate(root)
    summary.compaction = cid
    summary.runs = len(moved)
    summary.files_after, summary.bytes_after = _folder_stats(root)


def _test_hook() -> None:
    """Called after every row group written and after the commit and the renames; the
    kill -9 tests replace it (in a child process) with one that kills the process."""


def describe_summary(s: CompactSummary) -> str:
    """One line for the CLI."""
    if s.skipped:
        return f"compaction skipped: {s.skipped}"
    if s.compaction is None:
        return (f"nothing to compact: {s.files_before} data files ({s.bytes_before / 1e6:.1f} MB) in "
                f"{len(tb.TABLES)} tables" + (f", {s.removed_files} left-over files removed" if s.removed_files else ""))
    rows = sum(t["rows"] for t in s.tables.values())
    return (f"compacted {s.runs} runs ({rows} rows in {len(s.tables)} tables): {s.files_before} -> {s.files_after} data "
            f"files, {s.bytes_before / 1e6:.1f} -> {s.bytes_after / 1e6:.1f} MB in {s.wall_s:.1f} s")


__all__ = ["FILE_ROWS", "ROW_GROUP_ROWS", "SMALL_ROWS", "CompactError", "CompactSummary", "compact",
           "compacted_contents", "describe_summary", "table_files"]
