"""Committing extraction results to the dataset, in input order (the driver side of dpp ingest).

``Committer.commit_group(results)`` applies a group of per-file results
(``ingest.filetask.FileResult``) as one group commit: each is decided in order (ingested,
skipped as already ingested or as a duplicate, relocated, failed: see the ingest.ingest
docstring), every new run's temporary files are fsynced in parallel, all manifest entries
are appended with one write and one fsync (**the commit point**), then the files are
renamed into place and the files of runs no longer referenced are removed. A result whose
Parquet writes were handed over (``ingest.filetask.settle``) is waited for first, so no file
is fsynced, and no entry written, before every write of its run has ended.
``CommitThread`` runs the commits on a thread in input order while the workers go on
(its fsyncs overlap their work).
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import os
import queue
import threading
from typing import TYPE_CHECKING, Any, Callable, Mapping

import pyarrow as pa
import pyarrow.compute  # noqa: F401 (pa.compute)
import pyarrow.parquet as pq

from pipeline.version import __version__
from ingest import atomic
from ingest import manifest as mf
from ingest import places
from ingest import tables as tb
from ingest.filetask import settle
from ingest.folder import remove_quietly
from ingest.rows import temp_name

if TYPE_CHECKING:
    from ingest.filetask import FileResult



class Committer:
    """Applies task results to the dataset in input order (see the module docstring)."""

    def __init__(self, root: str, state: mf.ManifestState, log: mf.LogWriter) -> None:
        self.root = root
        self.state = state
        self.log = log
        self.pool = cf.ThreadPoolExecutor(max_workers=16, thread_name_prefix="dpp-fsync")  # fsyncs overlap

    def close(self) -> None:
        self.pool.shutdown(wait=True)

    def _entry(self, res: Mapping[str, Any], status: str, **extra) -> dict:
        """A manifest entry from the fields of a result (or of an entry)."""
        keys = ("path", "size_bytes", "mtime_ns", "sha256", "run_id", "complete", "messages_kept", "simulated_s",
                "channels", "rows", "errors", "warnings", "recording_schema_version", "stopped", "map_sha256")
        e = {k: res.get(k) for k in keys}
        e["rel_path"] = places.relative_path(res["path"], self.root) if res.get("path") else None
        e["status"] = status
        e["errors"] = list(res.get("errors") or [])
        e["warnings"] = list(res.get("warnings") or [])
        e["dpp_version"] = __version__
        e["dataset_schema_version"] = tb.SCHEMA_VERSION
        e["duplicate_of"] = None
        e["files"] = {}
        e["temps"] = {}
        e.update(extra)
        return e

    def _discard(self, res: FileResult) -> None:
        for rel in res.files.values():
            remove_quietly(os.path.join(self.root, rel))

    def _drop_inactive(self, run_ids: set[str]) -> None:
        for run_id in run_ids:
            if run_id and run_id not in self.state.active:
                e = self.state.ingest_entry.get(run_id)
                for rel in ((e or {}).get("files") or {}).values():
                    if places.own_file(rel, run_id):  # rows in a compacted file stay until dpp compact rewrites it
                        remove_quietly(os.path.join(self.root, rel))

    def _moved_here(self, holder: dict, path: str) -> bool:
        """Whether the run of ``holder`` should move to ``path``: its recording is not where
        its key says (moved, deleted) or is this very file under another name."""
        if not places.at_key(holder, self.root):
            return True
        try:
            return os.path.samefile(places.key_location(holder, self.root), path)
        except OSError:
            return False

    def _relocate(self, res: FileResult, rec: dict, holder: dict, key: str
                  ) -> tuple[dict, dict | None, list[tuple[str, str]], set[str]]:
        """Move the run of ``holder`` to the input ``res`` (same content, new place): a new
        entry with the holder's rows and this path; the runs row rewritten (from this
        extraction's files when there are any, else the run's runs file with the new path
        and rel_path); the old place, when it is another input, marked "relocated"."""
        path, run_id = res.path, holder["run_id"]
        if res.files:  # a fresh extraction of the same content: its files replace the run's
            temps = dict(res.files)
            entry = self._entry(dataclasses.asdict(res), res.status, files={t: f"{t}/{run_id}.parquet" for t in temps}, temps=temps)
        else:
            entry = copy.deepcopy(holder)
            for k in ("session", "seq", "committed_unix_ns", "duplicate_of"):
                entry.pop(k, None)
            entry.update(path=path, rel_path=places.relative_path(path, self.root), size_bytes=res.size_bytes,
                         mtime_ns=res.mtime_ns, dpp_version=__version__, dataset_schema_version=tb.SCHEMA_VERSION)
            temps = entry["temps"] = {"runs": self._rewrite_runs(holder, path, entry["rel_path"])}
            entry["files"]["runs"] = f"runs/{run_id}.parquet"  # (a compacted runs file is never overwritten)
        entry["relocated_from"] = holder["path"]
        entries = [self.log.stamp(entry)]
        if places.entry_key(holder) != key:
            old = self.state.latest.get(places.entry_key(holder))
            if old is not None and old.get("run_id") == run_id and old.get("status") in mf.ACTIVE_STATUSES:
                gone = {k: holder.get(k) for k in ("path", "rel_path", "size_bytes", "mtime_ns", "sha256", "run_id")}
                gone.update(status="relocated", relocated_to=path, files={}, temps={}, rows={}, errors=[],
                            warnings=[], duplicate_of=None, dpp_version=__version__,
                            dataset_schema_version=tb.SCHEMA_VERSION)
                entries.append(self.log.stamp(gone))
        rec.update(status="relocated", relocated_from=holder["path"], reason=f"moved from {holder['path']}",
                   messages_kept=0, rows={}, errors=[], warnings=[])
        renames = [(os.path.join(self.root, temps[t]), os.path.join(self.root, entry["files"][t])) for t in temps]
        return rec, entries, renames, set()

    def _rewrite_runs(self, holder: dict, path: str, rel_path: str | None) -> str:
        """A temporary copy of the run's runs file with the new path; returns it relative to
        the dataset (the committer fsyncs it and renames it after the commit point)."""
        final = os.path.join(self.root, holder["files"]["runs"])
        tmp_old = (holder.get("temps") or {}).get("runs")
        if not os.path.exists(final) and tmp_old and os.path.exists(os.path.join(self.root, tmp_old)):
            final = os.path.join(self.root, tmp_old)  # committed, not yet renamed
        table = pq.read_table(final, schema=tb.schema("runs"))
        if places.compacted_name(holder["files"]["runs"]):  # the run's row out of a compacted file
            table = table.filter(pa.compute.equal(table.column("run_id"), holder["run_id"]))
        for name, value in (("path", path), ("rel_path", rel_path)):
            i = table.schema.get_field_index(name)
            table = table.set_column(i, table.schema.field(i), pa.array([value] * table.num_rows, pa.string()))
        rel = temp_name("runs", atomic.unique_token())
        pq.write_table(table.replace_schema_metadata(tb.schema("runs").metadata), os.path.join(self.root, rel),
                       compression="zstd")
        return rel

    def commit_group(self, results: list[FileResult]) -> list[dict]:
        """Apply results (in input order) as one group commit: decide each in order, fsync
        every new run's temporary files in parallel, append all entries with one write
        and one fsync (the commit point), then rename the files into place and remove the
        files of runs that are no longer referenced. Returns the inputs' summary records."""
        entries: list[dict] = []
        renames: list[tuple[str, str]] = []
        to_sync: list[str] = []
        maybe_inactive: set[str] = set()
        records = []
        for res in results:
            res = settle(res)  # its Parquet writes ended (a task run in this process may hand them over)
            rec, entry, new_files, before = self._decide(res)
            records.append(rec)
            for e in ([] if entry is None else entry if isinstance(entry, list) else [entry]):
                entries.append(e)
                self.state.add(e)
            maybe_inactive |= before
            for tmp, final in new_files:
                to_sync.append(tmp)
                renames.append((tmp, final))
        if to_sync:
            list(self.pool.map(atomic.fsync, to_sync))
        if entries:
            self.log.write(entries)  # the commit point of every run in the group
        for tmp, final in renames:
            try:
                os.replace(tmp, final)
            except FileNotFoundError:  # a concurrent session's recovery rolled it forward already
                if not os.path.exists(final):
                    raise
        self._drop_inactive(maybe_inactive)
        return records

    def _decide(self, res: FileResult) -> tuple[dict, dict | None, list[tuple[str, str]], set[str]]:
        """(summary record, manifest entry to append or None, (temp, final) renames, run_ids
        that may lose their last reference) for one result."""
        state, path = self.state, res.path
        key = places.input_key(path, self.root)
        prior = state.latest.get(key)
        before = {prior.get("run_id")} if prior and prior.get("run_id") else set()
        rec = {"path": path, "run_id": res.run_id, "errors": list(res.errors),
               "warnings": [] if res.kind == "cached" else list(res.warnings),
               "messages_kept": res.messages_kept, "simulated_s": res.simulated_s,
               "rows": res.rows, "stopped": res.stopped, "duplicate_of": None,
               "wall_s": res.wall_s, "cpu_s": res.cpu_s, "peak_rss_mb": res.peak_rss_mb}
        if res.kind == "cached":
            rec["status"] = "failed" if res.status == "failed" else "skipped"
            rec["reason"] = "already ingested" if rec["status"] == "skipped" else "unchanged since it failed"
            rec["messages_kept"] = 0
            holder = state.ingest_entry.get(res.run_id)
            if (rec["status"] == "skipped" and prior.get("path") != path and holder is not None
                    and places.entry_key(holder) == key):  # the dataset and its recordings moved together
                return self._relocate(res, rec, holder, key)
            return rec, None, [], set()
        status = res.status
        run_id = res.run_id
        if res.kind == "moved":
            holder = state.ingest_entry.get(run_id)
            if holder is None or run_id not in state.active:
                rec.update(status="failed", errors=[f"run {run_id} left the dataset while this file was being "
                                                    "checked; run dpp ingest again"])
                return rec, None, [], set()
            if self._moved_here(holder, path):
                return self._relocate(res, rec, holder, key)
            # another copy took the run over earlier in this session: a duplicate of it
            rec.update(status="skipped", reason=f"duplicate of {holder['path']}", duplicate_of=holder["path"],
                       messages_kept=0)
            entry = self._entry({**holder, "path": res.path, "size_bytes": res.size_bytes, "mtime_ns": res.mtime_ns}, "skipped",
                                duplicate_of=holder["path"])
            entry.update(rows={}, errors=[], warnings=[], channels=None)
            return rec, self.log.stamp(entry), [], before
        if status == "failed":
            self._discard(res)
            rec["status"] = "failed"
            same = (prior is not None and prior.get("status") == "failed" and prior.get("sha256") == res.sha256
                    and prior.get("errors") == rec["errors"] and prior.get("size_bytes") == res.size_bytes
                    and prior.get("mtime_ns") == res.mtime_ns)
            if same:
                return rec, None, [], set()
            return rec, self.log.stamp(self._entry(dataclasses.asdict(res), "failed")), [], before
        if run_id in state.active:
            holder = state.ingest_entry[run_id]
            if (holder["path"] != path if places.entry_key(holder) == key else self._moved_here(holder, path)):
                return self._relocate(res, rec, holder, key)
            self._discard(res)
            rec.update(status="skipped", messages_kept=0, rows={}, errors=[], warnings=[])
            if places.entry_key(holder) == key:
                rec["reason"] = "already ingested"
            else:
                rec["reason"] = f"duplicate of {holder['path']}"
                rec["duplicate_of"] = holder["path"]
            unchanged = (prior is not None and prior.get("run_id") == run_id
                         and prior.get("status") in mf.ACTIVE_STATUSES
                         and prior.get("mtime_ns") == res.mtime_ns
                         and prior.get("size_bytes") == res.size_bytes)
            if unchanged:
                return rec, None, [], set()
            entry = self._entry(dataclasses.asdict(res), "skipped", duplicate_of=rec["duplicate_of"])
            entry["rows"] = {}
            entry["errors"] = []
            entry["warnings"] = []
            return rec, self.log.stamp(entry), [], before
        temps = dict(res.files)
        files = {table: f"{table}/{run_id}.parquet" for table in temps}
        entry = self.log.stamp(self._entry(dataclasses.asdict(res), status, files=files, temps=temps))
        rec["status"] = status
        renames = [(os.path.join(self.root, temps[t]), os.path.join(self.root, files[t])) for t in temps]
        return rec, entry, renames, before - {run_id}


class CommitThread:
    """Commits results on a thread, in input order, in groups of whatever is ready (up to
    64). ``put(i, result)`` in any order; ``close()`` waits for the last commit. An error
    of the dataset folder stops the commits (``failure``); ``committed[i]`` is input i's
    summary record."""

    def __init__(self, committer: Committer, n: int, progress: Callable[[int], None] | None) -> None:
        self.committer, self.progress = committer, progress
        self.work: queue.Queue = queue.Queue()
        self.failure: list[BaseException] = []
        self.committed: list[dict | None] = [None] * n
        self.buffered: dict[int, FileResult] = {}
        self.next_i = 0
        self.thread = threading.Thread(target=self._loop, name="dpp-ingest-commit", daemon=True)
        self.thread.start()

    def put(self, i: int, res: FileResult) -> None:
        """Hand over the result of input ``i`` (committed once every input before it is)."""
        self.buffered[i] = res
        while self.next_i in self.buffered:
            self.work.put((self.next_i, self.buffered.pop(self.next_i)))
            self.next_i += 1

    def close(self) -> None:
        self.work.put(None)
        self.thread.join()

    def _loop(self) -> None:
        stop = False
        while not stop:
            group = [self.work.get()]
            while len(group) < 64:  # whatever else is ready joins the group commit
                try:
                    group.append(self.work.get_nowait())
                except queue.Empty:
                    break
            if group[-1] is None:
                stop = True
                group.pop()
            if not group:
                continue
            try:
                if not self.failure:
                    for (i, _res), rec in zip(group, self.committer.commit_group([res for _i, res in group])):
                        self.committed[i] = rec
            except BaseException as exc:  # an I/O error of the dataset folder: stop the batch
                self.failure.append(exc)
            if self.progress is not None:
                self.progress(len(group))


__all__ = ["CommitThread", "Committer"]
