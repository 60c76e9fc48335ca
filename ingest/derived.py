"""Derived tables of a dataset: written with their provenance, read back (part of ``ingest.dataset.Dataset``).

A derived table lives in ``derived/<name>/<part>.parquet``; each file carries its
provenance (inputs, parameters, dpp version, time) in the Parquet key-value metadata
``dpp.provenance`` and is written atomically (temporary name, fsync, rename), so a reader
sees either the old or the new version of a part. A part named after a run holds only
that run's rows, so reading some runs opens only their parts.
"""

from __future__ import annotations

import json
import os
import re
import time
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.version import __version__
from ingest import manifest as mf
from ingest import tables as tb
from ingest.folder import DERIVED_DIR
from ingest.readerrors import DatasetError

NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
"""A derived table's name."""


class DerivedTables:
    """The derived-table methods of ``ingest.dataset.Dataset`` (which gives ``path`` and
    the manifest state ``_state``)."""

    def derived_tables(self) -> list[str]:
        d = os.path.join(self.path, DERIVED_DIR)
        if not os.path.isdir(d):
            return []
        return sorted(n for n in os.listdir(d) if NAME.match(n) and os.path.isdir(os.path.join(d, n)))

    def _parts_of(self, paths: list[str], runs: list[str]) -> list[str]:
        """The part files that may hold rows of ``runs``: a part named after a run of the
        dataset holds only that run's rows (``write_derived`` checks it), so the parts of
        other runs are not opened; parts with other names (e.g. "all") may hold any run."""
        chosen, known = set(runs), set(self._state.active)
        keep = []
        for p in paths:
            part = os.path.basename(p)[:-len(".parquet")]
            if part in chosen or part not in known:
                keep.append(p)
        return keep

    def _derived_files(self, name: str) -> tuple[pa.Schema, list[str]]:
        if not NAME.match(name):
            raise DatasetError(f"{self.path}: unknown table {name!r}")
        d = os.path.join(self.path, DERIVED_DIR, name)
        if not os.path.isdir(d):
            raise DatasetError(f"{self.path}: unknown table {name!r}; ingest tables are {', '.join(tb.TABLES)}"
                               + (f"; derived: {', '.join(self.derived_tables())}" if self.derived_tables() else ""))
        paths = sorted(os.path.join(d, n) for n in os.listdir(d) if n.endswith(".parquet") and not n.startswith("."))
        if not paths:
            raise DatasetError(f"{self.path}: derived table {name!r} has no parts")
        schema = pq.read_schema(paths[0])
        return schema, paths

    def write_derived(self, name: str, table, provenance: dict[str, Any], *, part: str = "all") -> str:
        """Write (or atomically replace) part ``part`` of the derived table ``name``.

        ``table``: a pyarrow Table or a pandas DataFrame (column names with units, and
        ``run_id``/``episode`` columns when rows belong to runs). ``provenance``: a JSON-
        serialisable dict with at least "inputs" (what it was computed from, e.g. run_ids,
        table names, file hashes) and "parameters"; the dpp version, dataset schema
        version, table name, part, row count and time (unix ns) are added. Use one part
        per run (``part=run_id``) for per-run stages, the default "all" for whole-dataset
        results. Returns the file path."""
        if not NAME.match(name) or name in tb.TABLES or name == "manifest":
            raise DatasetError(f"write_derived: table name {name!r} must match [a-z][a-z0-9_]* and not be an "
                               f"ingest table ({', '.join(tb.TABLES)})")
        if not re.match(r"^[A-Za-z0-9_\-]{1,64}$", str(part)):
            raise DatasetError(f"write_derived: part {part!r} must be 1-64 letters, digits, '_' or '-'")
        if not isinstance(provenance, dict) or "inputs" not in provenance or "parameters" not in provenance:
            raise DatasetError("write_derived: provenance must be a dict with 'inputs' and 'parameters'")
        if not isinstance(table, pa.Table):
            try:
                table = pa.Table.from_pandas(table, preserve_index=False)
            except Exception as exc:
                raise DatasetError(f"write_derived: expected a pyarrow Table or pandas DataFrame ({exc})") from None
        if str(part) in self._state.active and "run_id" in table.schema.names and table.num_rows:
            ids = pc.unique(table.column("run_id").cast(pa.string())).to_pylist()
            if ids != [str(part)]:
                raise DatasetError(f"write_derived: part {part!r} is named after a run, so its rows must all have "
                                   f"run_id {part!r}; got run_id(s) {', '.join(map(str, ids[:5]))}")
        prov = dict(provenance)
        prov.update({"dpp_version": __version__, "dataset_schema_version": tb.SCHEMA_VERSION, "table": name,
                     "part": str(part), "rows": table.num_rows, "created_unix_ns": time.time_ns()})
        try:
            text = json.dumps(prov, sort_keys=True, allow_nan=True, default=str)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"write_derived: provenance is not JSON-serialisable ({exc})") from None
        meta = dict(table.schema.metadata or {})
        meta.pop(b"pandas", None)
        meta.update({b"dpp.table": name.encode(), b"dpp.schema_version": tb.SCHEMA_VERSION.encode(),
                     b"dpp.provenance": text.encode()})
        table = table.replace_schema_metadata(meta)
        folder = os.path.join(self.path, DERIVED_DIR, name)
        os.makedirs(folder, exist_ok=True)
        return mf.write_parquet_atomic(table, os.path.join(folder, f"{part}.parquet"))

    def provenance(self, name: str, part: str | None = None) -> dict[str, Any] | dict[str, dict[str, Any]]:
        """The provenance of a derived table: of one part, or {part: provenance} of all."""
        _schema, paths = self._derived_files(name)
        if part is not None:
            own = [p for p in paths if os.path.basename(p) == f"{part}.parquet"]
            paths = own or paths  # (not found: the error below lists the parts)
        out = {}
        for p in paths:
            meta = pq.read_schema(p).metadata or {}
            out[os.path.basename(p)[:-len(".parquet")]] = json.loads(meta.get(b"dpp.provenance", b"{}"))
        if part is not None:
            if part not in out:
                raise DatasetError(f"derived table {name!r} has no part {part!r} (parts: {', '.join(sorted(out))})")
            return out[part]
        return out


__all__ = ["DerivedTables", "NAME"]
