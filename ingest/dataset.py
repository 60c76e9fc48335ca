"""The one way into a dpp dataset: list runs and episodes, load tables, read frames
lazily from the recordings, and write derived tables with their provenance.

::

    from ingest.dataset import Dataset
    ds = Dataset("demo-out/dataset")
    ds.runs()                                   # one row per recording (pandas)
    ds.episodes(runs=["963f8f5b03d180de"])      # outcome, time to rest, counts
    obs = ds.load("observer", episodes=[0, 1], t_range=(0, 2_000_000_000),
                  columns=["run_id", "episode", "t_ns", "x_m", "z_m"])
    img = ds.read_frame(run_id, "left", t_ns=obs.t_ns[0])   # (height, width) uint8
    for t_ns, img in ds.iter_frames(run_id, "right"): ...
    ds.write_derived("estimates", table, {"inputs": {...}, "parameters": {...}}, part=run_id)

Visibility: a dataset shows exactly the *committed* runs, those referenced by the latest
manifest entry of some input (see ingest.manifest); rows of a run being ingested, or of
a run replaced by a newer version of its file, are never returned, even while their
files exist. Tables, columns and units are described in ingest.tables; ``t_ns`` is int64
ns since the recording start. Derived tables live in ``derived/<name>/<part>.parquet``;
each file carries its provenance (inputs, parameters, dpp version, time) in the Parquet
key-value metadata ``dpp.provenance`` and is written atomically (temporary name, fsync,
rename), so a reader sees either the old or the new version of a part.

Errors raise ``DatasetError`` (a DppError) naming the dataset and the problem.
"""

from __future__ import annotations

import json
import os
from typing import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads

from ingest import manifest as mf
from ingest import places
from ingest import tables as tb
from ingest.derived import DerivedTables
from ingest.folder import DATASET_FILE
from ingest.framestore import FrameAccess
from ingest.readerrors import DatasetError, as_format as _as, listify as _listify


class Dataset(FrameAccess, DerivedTables):
    """A dpp dataset folder (made by ``dpp ingest``). Cheap to open: it reads the manifest
    once; call ``refresh()`` to see runs committed since. Frames (``read_frame``,
    ``iter_frames``, ...) come from ingest.framestore, derived tables (``write_derived``,
    ``provenance``) from ingest.derived."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.path.abspath(os.fspath(path))
        info_path = os.path.join(self.path, DATASET_FILE)
        try:
            with open(info_path, encoding="utf-8") as f:
                self.info = json.load(f)
        except FileNotFoundError:
            raise DatasetError(f"{self.path}: not a dpp dataset (no {DATASET_FILE}; make one with dpp ingest)") from None
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{info_path}: unreadable ({exc})") from None
        version = str(self.info.get("schema_version"))
        if self.info.get("format") != "dpp-dataset" or version != tb.SCHEMA_VERSION:
            raise DatasetError(f"{self.path}: dataset schema version {version!r}; this dpp reads {tb.SCHEMA_VERSION}")
        self.schema_version = version
        self._frame_cache: dict[tuple[str, str], dict[str, np.ndarray]] = {}
        self._chunk_cache: tuple[tuple[str, int], bytes] | None = None
        self.refresh()

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}: {len(self._state.active)} runs)"

    # -- runs and the manifest ------------------------------------------------------------

    def refresh(self) -> None:
        """Re-read the manifest (runs committed by an ingest running meanwhile appear)."""
        self._state = mf.load_state(self.path)
        self._compacted: dict[str, set[str]] | None = None
        self._rank: dict[str, int] | None = None
        self._frame_cache.clear()

    @property
    def run_ids(self) -> list[str]:
        """The committed runs, ordered by the path of their recording."""
        st = self._state
        return sorted(st.active, key=lambda r: (st.ingest_entry[r]["path"], r))

    def manifest(self, as_: str = "pandas"):
        """The latest manifest entry of every input (path, status, run_id, sha256, counts,
        errors ...; nested fields as JSON text), sorted by path."""
        return _as(mf.latest_table(self._state), as_)

    def runs(self, as_: str = "pandas", columns: Sequence[str] | None = None):
        """The runs table: one row per committed recording, ordered by path."""
        return self.load("runs", columns=columns, as_=as_)

    def episodes(self, runs: str | Iterable[str] | None = None, as_: str = "pandas",
                 columns: Sequence[str] | None = None):
        """The episodes table (outcome, time to rest, counts), ordered by run and episode."""
        return self.load("episodes", runs=runs, columns=columns, as_=as_)

    def tables(self) -> list[str]:
        """Names of the ingest tables, then the derived tables present."""
        return list(tb.TABLES) + self.derived_tables()

    def _check_runs(self, runs) -> list[str]:
        wanted = _listify(runs, "runs")
        if wanted is None:
            return self.run_ids
        unknown = [r for r in wanted if r not in self._state.active]
        if unknown:
            raise DatasetError(f"{self.path}: unknown run(s) {', '.join(map(str, unknown))} "
                               f"({len(self._state.active)} committed runs)")
        return sorted(dict.fromkeys(wanted), key=self._run_rank().__getitem__)

    def files(self, table: str, runs: str | Iterable[str] | None = None) -> list[str]:
        """Paths of the Parquet files holding the visible rows of an ingest ``table``
        (optionally of some runs only), in run order, each once. A compacted file
        (``c-*.parquet``, see ingest.compact) holds rows of many runs, possibly of runs
        that are no longer visible: read tables with ``load``, which selects the rows."""
        return [p for p, _runs, _whole in self._file_groups(table, runs)]

    def _file_groups(self, table: str, runs) -> list[tuple[str, list[str], bool]]:
        """[(path, the chosen runs whose rows it holds, whether those are all the rows it
        holds)] for an ingest ``table``, in run order. A file missing because a compaction
        or re-ingest replaced it since this Dataset read the manifest: the manifest is read
        again once."""
        if table not in tb.TABLES:
            raise DatasetError(f"{self.path}: unknown table {table!r}; ingest tables are {', '.join(tb.TABLES)}"
                               + (f"; derived: {', '.join(self.derived_tables())}" if self.derived_tables() else ""))
        for attempt in (0, 1):
            try:
                return self._groups_once(table, runs)
            except DatasetError:
                if attempt:
                    raise
                self.refresh()
        raise AssertionError("unreachable")

    def _groups_once(self, table: str, runs) -> list[tuple[str, list[str], bool]]:
        groups: dict[str, tuple[str, list[str]]] = {}
        for run_id in self._check_runs(runs):
            e = self._state.ingest_entry[run_id]
            rel = (e.get("files") or {}).get(table)
            if rel is None:
                continue  # no rows of this table in this run
            if rel in groups:
                groups[rel][1].append(run_id)
                continue
            p = os.path.join(self.path, rel)
            if not os.path.exists(p):  # committed but not yet renamed: read the temporary file
                tmp = (e.get("temps") or {}).get(table)
                if tmp and os.path.exists(os.path.join(self.path, tmp)):
                    p = os.path.join(self.path, tmp)
                else:
                    raise DatasetError(f"{self.path}: file {rel} of run {run_id} is missing "
                                       "(re-run dpp ingest to repair)")
            groups[rel] = (p, [run_id])
        out = []
        for rel, (p, chosen) in groups.items():
            whole = not places.compacted_name(rel) or set(chosen) == self._contents().get(rel, set())
            out.append((p, chosen, whole))
        return out

    def _contents(self) -> dict[str, set[str]]:
        """Compacted file -> the runs it holds (from the manifest; cached until refresh)."""
        if self._compacted is None:
            from ingest.compact import compacted_contents

            self._compacted = compacted_contents(self._state)
        return self._compacted

    # -- tables -----------------------------------------------------------------------------

    def load(self, table: str, runs: str | Iterable[str] | None = None,
             episodes: int | Iterable[int] | Iterable[tuple[str, int]] | None = None,
             t_range: tuple[int | None, int | None] | None = None, columns: Sequence[str] | None = None,
             filter: pc.Expression | None = None, as_: str = "pandas"):
        """Rows of ``table`` (an ingest or a derived table) as a pandas DataFrame
        (``as_="pandas"``) or a pyarrow Table (``as_="arrow"``).

        ``runs``: run_id or list of run_ids (default: every committed run).
        ``episodes``: episode numbers (in every selected run) or (run_id, episode) pairs.
        ``t_range``: (t0_ns, t1_ns), half-open on ``t_ns`` (ns since the recording start);
        either end may be None. ``columns``: a subset of columns. ``filter``: any further
        pyarrow.compute expression. Rows come in run order, then recording order.
        """
        pairs = None
        eps = _listify(episodes, "episodes")
        if eps is not None and eps and isinstance(eps[0], tuple):
            pairs = {}
            for item in eps:
                if len(item) != 2:
                    raise DatasetError(f"episodes: expected (run_id, episode) pairs, got {item!r}")
                pairs.setdefault(item[0], set()).add(int(item[1]))
            runs = sorted(pairs) if runs is None else [r for r in _listify(runs, "runs") if r in pairs]
            eps = None
        groups = None
        if table in tb.TABLES:
            schema = tb.schema(table)
            groups = self._file_groups(table, runs)
            paths = [p for p, _r, _w in groups]
        else:
            schema, paths = self._derived_files(table)
            if runs is not None or pairs is not None:
                if "run_id" not in schema.names:
                    raise DatasetError(f"derived table {table!r} has no run_id column: cannot select runs")
                paths = self._parts_of(paths, self._check_runs(runs))
        names = schema.names
        expr = filter
        def conj(e):
            return e if expr is None else expr & e
        if table not in tb.TABLES and "run_id" in names:
            chosen = self._check_runs(runs)
            expr = conj(pc.field("run_id").isin(chosen))
        if eps is not None:
            if "episode" not in names:
                raise DatasetError(f"table {table!r} has no episode column")
            expr = conj(pc.field("episode").isin([int(e) for e in eps]))
        if pairs is not None:
            if "episode" not in names:
                raise DatasetError(f"table {table!r} has no episode column")
            parts = [(pc.field("run_id") == r) & pc.field("episode").isin(sorted(es)) for r, es in pairs.items()]
            any_pair = parts[0]
            for p in parts[1:]:
                any_pair = any_pair | p
            expr = conj(any_pair)
        if t_range is not None:
            t_col = "t_ns" if "t_ns" in names else ("start_t_ns" if "start_t_ns" in names else None)
            if t_col is None:
                raise DatasetError(f"table {table!r} has no t_ns column for t_range")
            t0, t1 = t_range
            if t0 is not None:
                expr = conj(pc.field(t_col) >= int(t0))
            if t1 is not None:
                expr = conj(pc.field(t_col) < int(t1))
        if columns is not None:
            unknown = [c for c in columns if c not in names]
            if unknown:
                raise DatasetError(f"table {table!r} has no column(s) {unknown}; columns are {names}")
            columns = list(columns)
        if not paths:
            out = schema.empty_table()
            out = out.select(columns) if columns is not None else out
            return _as(out, as_)
        if groups is None or all(whole and len(chosen) == 1 for _p, chosen, whole in groups):
            data = pads.dataset(paths, schema=schema, format="parquet")  # one file per run: in run order
            out = data.to_table(columns=columns, filter=expr)
            return _as(out, as_)
        return _as(self._load_compacted(schema, groups, columns, expr), as_)

    def _load_compacted(self, schema: pa.Schema, groups, columns, expr) -> pa.Table:
        """Rows from files some of which hold many runs (compacted): a file read whole when
        all its runs are chosen, else with a run_id filter (a range and a set, so pyarrow
        skips the other runs' row groups by their statistics); then put in run order."""
        cols = None if columns is None else list(columns) + ([] if "run_id" in columns else ["run_id"])
        whole = [p for p, _chosen, w in groups if w]
        pieces = []
        if whole:
            pieces.append(pads.dataset(whole, schema=schema, format="parquet").to_table(columns=cols, filter=expr))
        for p, chosen, w in groups:
            if w:
                continue
            if len(chosen) == 1:
                sel = pc.field("run_id") == chosen[0]
            else:
                sel = ((pc.field("run_id") >= min(chosen)) & (pc.field("run_id") <= max(chosen))
                       & pc.field("run_id").isin(chosen))
            pieces.append(pads.dataset([p], schema=schema, format="parquet").to_table(
                columns=cols, filter=sel if expr is None else expr & sel))
        out = pa.concat_tables(pieces) if len(pieces) > 1 else pieces[0]
        order = [r for _p, chosen, _w in groups for r in chosen]
        if len(order) > 1 and out.num_rows:
            pos = pc.index_in(out.column("run_id"), value_set=pa.array(sorted(order, key=self._run_rank().__getitem__)))
            pos = pos.to_numpy(zero_copy_only=False) if isinstance(pos, pa.ChunkedArray) else pos.to_numpy()
            if np.any(pos[1:] < pos[:-1]):
                out = out.take(np.argsort(pos, kind="stable"))
        if columns is not None:
            out = out.select(list(columns))
        return out

    def _run_rank(self) -> dict[str, int]:
        if self._rank is None:
            self._rank = {r: i for i, r in enumerate(self.run_ids)}
        return self._rank


__all__ = ["Dataset", "DatasetError"]
