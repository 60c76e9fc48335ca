"""Where the report and the Rerun export read their tables from.

``Source.table(name, runs=None, episodes=None, columns=None)`` returns a pandas
DataFrame or None when the table does not exist. Two kinds:

* ``DatasetSource``: a dpp dataset through ``ingest.dataset.Dataset`` (the normal case,
  with the derived tables of the offline stages);
* ``RecordingsSource``: MCAP files and folders given directly (``open_source`` on them):
  they are ingested by ``dpp ingest``'s own code into a temporary dataset, removed by
  ``close()`` (or when the object is collected), so a damaged recording is salvaged or
  refused exactly as ``dpp ingest`` does it (``problems`` holds its one-line messages);
* ``MemorySource``: tables already in memory.

Every source is a context manager (``with open_source(paths) as src: ...``).
"""

from __future__ import annotations

import glob
import os
from typing import Iterable, Sequence

import pandas as pd

from ingest import tables as tb
from pipeline.errors import ConfigError, RecordingError


class Source:
    label: str = ""
    kind: str = ""
    path: str = ""

    def names(self) -> list[str]:
        raise NotImplementedError

    def has(self, name: str) -> bool:
        return name in self.names()

    def table(self, name: str, runs: Sequence[str] | None = None,
              episodes: Iterable[tuple[str, int]] | None = None,
              columns: Sequence[str] | None = None) -> pd.DataFrame | None:
        raise NotImplementedError

    def columns(self, name: str) -> list[str]:
        df = self.table(name)
        return [] if df is None else list(df.columns)

    problems: Sequence[str] = ()  # one line per input that was salvaged or refused ("PATH: error: ...")
    failed: int = 0  # inputs refused

    def close(self) -> None:
        """Release what the source holds (a temporary dataset)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class MemorySource(Source):
    def __init__(self, tables: dict[str, pd.DataFrame], label: str = "recordings", path: str = "") -> None:
        self._t = dict(tables)
        self.label = label
        self.kind = "recordings"
        self.path = path

    def names(self) -> list[str]:
        return [n for n in self._t if self._t[n] is not None]

    def add(self, name: str, df: pd.DataFrame) -> None:
        self._t[name] = df

    def table(self, name, runs=None, episodes=None, columns=None):
        df = self._t.get(name)
        if df is None:
            return None
        if runs is not None and "run_id" in df:
            df = df[df["run_id"].isin(list(runs))]
        if episodes is not None and "episode" in df:
            pairs = pd.DataFrame(list(episodes), columns=["run_id", "episode"])
            if not len(pairs):
                df = df.iloc[0:0]
            else:
                pairs["episode"] = pairs["episode"].astype(df["episode"].dtype)
                df = df.merge(pairs, on=["run_id", "episode"], how="inner")
        if columns is not None:
            df = df[[c for c in columns if c in df.columns]]
        return df.reset_index(drop=True)

    def columns(self, name):
        df = self._t.get(name)
        return [] if df is None else list(df.columns)


class DatasetSource(Source):
    def __init__(self, path: str | os.PathLike) -> None:
        from ingest.dataset import Dataset

        self.ds = Dataset(path)
        self.path = self.ds.path
        self.label = os.path.basename(self.ds.path.rstrip(os.sep)) or self.ds.path
        self.kind = "dataset"
        self._names = set(self.ds.tables())
        self._cols: dict[str, list[str]] = {}
        self._known: set[str] | None = None

    def names(self):
        return [n for n in self.ds.tables()]

    def columns(self, name):
        if name not in self._cols:
            if name in tb.TABLES:
                self._cols[name] = list(tb.columns(name))
            else:
                self._cols[name] = list(self.ds.load(name, as_="arrow").schema.names) if self.has(name) else []
        return self._cols[name]

    def table(self, name, runs=None, episodes=None, columns=None):
        if not self.has(name):
            return None
        cols = None
        if columns is not None:
            have = set(self.columns(name))
            cols = [c for c in columns if c in have]
        eps = list(episodes) if episodes is not None else None
        if eps is not None and not eps:
            return pd.DataFrame(columns=cols if cols is not None else self.columns(name))
        if runs is not None:
            if self._known is None:
                self._known = set(self.ds.run_ids)  # (once: run_ids sorts every run)
            runs = [r for r in runs if r in self._known]
            if "run_id" not in self.columns(name):
                runs = None
        df = self.ds.load(name, runs=runs, episodes=[(str(r), int(e)) for r, e in eps] if eps else None,
                          columns=cols)
        return df


class RecordingsSource(DatasetSource):
    """MCAP recordings read through a temporary dataset made by ``ingest.ingest.ingest``
    (one worker, quiet). ``problems``: the ingest's one line per salvaged or refused file;
    ``failed``: how many were refused. Raises RecordingError when no file could be read
    (the message is ingest's, naming each file)."""

    def __init__(self, files: Sequence[str], label: str, path: str = "") -> None:
        import tempfile

        from ingest.ingest import ingest

        self._tmp = tempfile.TemporaryDirectory(prefix="dpp-recordings-")
        try:
            summary = ingest(list(files), os.path.join(self._tmp.name, "dataset"))
        except BaseException:
            self._tmp.cleanup()
            raise
        self.problems = _problem_lines(summary)
        self.failed = len([r for r in summary.inputs if r["status"] == "failed"])
        if summary.ingested + summary.partial == 0:
            self._tmp.cleanup()
            raise RecordingError("; ".join(f"{f['path']}: {f['error']}" for f in summary.failed)
                                 or f"{label}: no recording could be read")
        super().__init__(os.path.join(self._tmp.name, "dataset"))
        self.label = label
        self.kind = "recordings"
        self.path = path

    def close(self) -> None:
        self._tmp.cleanup()


def _problem_lines(summary) -> list[str]:
    """One line per input that was refused ("PATH: error: ...") or salvaged ("PATH: warning:
    salvaged ...: what was lost"), and ingest's warnings, from an ingest summary."""
    out = []
    for rec in summary.inputs:
        errors = "; ".join(rec.get("errors") or [])
        if rec["status"] == "failed":
            out.append(f"{rec['path']}: error: {errors}")
        elif rec["status"] == "partial":
            why = errors or f"{rec.get('stopped') or 'salvaged'}; kept {rec.get('messages_kept', 0)} messages"
            out.append(f"{rec['path']}: warning: salvaged up to its last good chunk: {why}")
        elif errors:
            out.append(f"{rec['path']}: warning: {errors}")
        for w in rec.get("warnings") or []:
            out.append(f"{rec['path']}: warning: {w}")
    return out


def _mcap_files(paths: Sequence[str]) -> list[str]:
    files: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            files.extend(sorted(glob.glob(os.path.join(p, "**", "*.mcap"), recursive=True)))
        elif any(ch in p for ch in "*?["):
            files.extend(sorted(glob.glob(p, recursive=True)))
        elif os.path.isfile(p):
            files.append(p)
        else:
            raise ConfigError(f"{p}: no such file or folder")
    return list(dict.fromkeys(files))


def is_dataset(path: str) -> bool:
    from ingest.dataset import DATASET_FILE

    return os.path.isdir(path) and os.path.exists(os.path.join(path, DATASET_FILE))


def open_source(paths: str | Sequence[str]) -> Source:
    """A dataset folder (``dpp ingest`` output) or MCAP files/folders read directly."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [os.fspath(paths)]
    paths = [os.fspath(p) for p in paths]
    if len(paths) == 1 and is_dataset(paths[0]):
        return DatasetSource(paths[0])
    for p in paths:
        if is_dataset(p):
            raise ConfigError(f"{p}: a dataset must be the only input (got {len(paths)} inputs)")
    files = _mcap_files(paths)
    if not files:
        raise ConfigError(f"{', '.join(paths)}: neither a dpp dataset (no dataset.json) nor MCAP recordings")
    label = os.path.basename(paths[0].rstrip(os.sep)) if len(paths) == 1 else f"{len(files)} recordings"
    return RecordingsSource(files, label=label, path=paths[0] if len(paths) == 1 else "")


__all__ = ["DatasetSource", "MemorySource", "RecordingsSource", "Source", "is_dataset", "open_source"]
