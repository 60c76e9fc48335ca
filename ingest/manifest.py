"""The manifest of a dataset: which inputs were ingested, and the commit point of every run.

Layout under the dataset folder::

    manifest/log-<session>.jsonl   commit log of one ingest session (one JSON object a line)
    manifest/manifest.parquet      every entry of every log, consolidated (rebuilt at the end
                                   of each session; key-value metadata "dpp.log_offsets"
                                   says how far into each log it reaches)

Each ingest session (one ``dpp ingest`` run, or one shard of an array job) appends to
its own log, so concurrent shards never write the same file; a line is written with a
single ``write`` and fsynced before the session goes on. **Appending a run's entry is
the commit point of the run**: its Parquet files are renamed into place only after it
(``files``: table -> final path; ``temps``: table -> the temporary file it came from, so
an interrupted rename is rolled forward), and readers (``ingest.dataset.Dataset``)
expose exactly the runs that the latest entries reference. A log line cut short by a
kill (no trailing newline) is ignored.

An entry (dict): ``path`` (absolute, as ingested), ``rel_path`` (the same file relative to
the dataset folder, '/'-separated, or None when no relative path exists: see
``ingest.places.relative_path``), ``size_bytes``, ``mtime_ns``,
``sha256``, ``run_id``, ``status`` ("ingested", "partial", "skipped" or "failed"),
``duplicate_of`` (for "skipped": the path that holds the same content), ``complete``,
``messages_kept``, ``simulated_s`` (s of log time), ``channels`` (topic -> schema,
messages, samples, declared_messages, declared_samples, table), ``rows`` (table -> rows),
``files``, ``temps``, ``errors``, ``warnings`` (one line each), ``stopped`` (why a partial
file ended), ``dpp_version``, ``recording_schema_version``, ``dataset_schema_version``,
``session``, ``seq``, ``committed_unix_ns``; an entry that moved a run to a new place has
``relocated_from`` (the old path), and the old place gets an entry with status "relocated"
and ``relocated_to``.

The state (``ManifestState``): the latest entry of every input, an input being named by its
*key* (``ingest.places.entry_key``: ``rel_path`` when there is one, else ``path``), so that a dataset moved
together with its recordings still knows them; a run is *active* when the latest entry of
some input references it with status ingested, partial or skipped; its rows are those
written by its ingesting entry (the last ingested/partial entry with that run_id). Shard
manifests merge by construction: the state is computed over all logs. ``places.locate`` finds an
entry's recording (relative path first, then the absolute path as ingested).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import time
import uuid
from typing import Any, Iterable

import pyarrow as pa
import pyarrow.parquet as pq

from ingest.atomic import host_token
from ingest.places import entry_key
from ingest.atomic import write_parquet as write_parquet_atomic  # (the name the ingest modules use)

MANIFEST_DIR = "manifest"
CONSOLIDATED = "manifest.parquet"
LOCK = ".lock"
ACTIVE_STATUSES = ("ingested", "partial", "skipped")
DATA_STATUSES = ("ingested", "partial")

_FLAT = [
    ("path", pa.string()), ("rel_path", pa.string()), ("status", pa.string()), ("run_id", pa.string()), ("sha256", pa.string()),
    ("size_bytes", pa.int64()), ("mtime_ns", pa.int64()), ("complete", pa.bool_()),
    ("messages_kept", pa.int64()), ("simulated_s", pa.float64()), ("duplicate_of", pa.string()),
    ("error", pa.string()), ("errors", pa.list_(pa.string())), ("warnings", pa.list_(pa.string())),
    ("channels_json", pa.string()), ("rows_json", pa.string()),
    ("dpp_version", pa.string()), ("recording_schema_version", pa.string()), ("dataset_schema_version", pa.string()),
    ("session", pa.string()), ("seq", pa.int64()), ("committed_unix_ns", pa.int64()), ("entry_json", pa.string()),
]
MANIFEST_SCHEMA = pa.schema(_FLAT, metadata={"dpp.table": "manifest"})


def new_session(shard: str = "") -> str:
    """A unique session name: UTC time, host, pid, shard, random suffix."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return f"{stamp}-{host_token()}-{os.getpid()}{shard}-{uuid.uuid4().hex[:6]}"


def _entry_key(e: dict) -> tuple:
    return (e.get("committed_unix_ns", 0), e.get("session", ""), e.get("seq", 0))


@dataclasses.dataclass
class ManifestState:
    """Entries in commit order and what they imply (see the module docstring)."""

    entries: list[dict]
    latest: dict[str, dict]  # entry_key -> latest entry
    ingest_entry: dict[str, dict]  # run_id -> the entry whose files hold its rows
    active: set[str]  # run_ids visible in the dataset
    refs: dict[str, int] = dataclasses.field(default_factory=dict)  # run_id -> latest entries referencing it

    @classmethod
    def build(cls, entries: Iterable[dict]) -> ManifestState:
        ordered = sorted(entries, key=_entry_key)
        latest: dict[str, dict] = {}
        ingest_entry: dict[str, dict] = {}
        for e in ordered:
            latest[entry_key(e)] = e
            if e.get("status") in DATA_STATUSES and e.get("run_id"):
                ingest_entry[e["run_id"]] = e
        state = cls(ordered, latest, ingest_entry, set())
        state.recompute()
        return state

    def recompute(self) -> None:
        """Recount the references of every run (after editing ``latest`` by hand)."""
        self.refs = {}
        for e in self.latest.values():
            if e.get("status") in ACTIVE_STATUSES and e.get("run_id"):
                self.refs[e["run_id"]] = self.refs.get(e["run_id"], 0) + 1
        self.active = {r for r in self.refs if r in self.ingest_entry}

    def _ref(self, run_id: str, delta: int) -> None:
        n = self.refs.get(run_id, 0) + delta
        if n > 0:
            self.refs[run_id] = n
        else:
            self.refs.pop(run_id, None)
        if n > 0 and run_id in self.ingest_entry:
            self.active.add(run_id)
        else:
            self.active.discard(run_id)

    def add(self, entry: dict) -> None:
        """Apply a newly committed entry (O(1))."""
        self.entries.append(entry)
        key = entry_key(entry)
        old = self.latest.get(key)
        if entry.get("status") in DATA_STATUSES and entry.get("run_id"):
            self.ingest_entry[entry["run_id"]] = entry
        self.latest[key] = entry
        if old is not None and old.get("status") in ACTIVE_STATUSES and old.get("run_id"):
            self._ref(old["run_id"], -1)
        if entry.get("status") in ACTIVE_STATUSES and entry.get("run_id"):
            self._ref(entry["run_id"], +1)

    def run_files(self, run_id: str) -> dict[str, str]:
        """table -> file (relative to the dataset) of an active run."""
        e = self.ingest_entry.get(run_id)
        return dict(e.get("files", {})) if e else {}


def _read_log(path: str, offset: int = 0) -> tuple[list[dict], int]:
    """Entries of one log from byte ``offset``; returns (entries, offset after the last
    complete line). A last line without its newline (a killed writer) is ignored."""
    entries: list[dict] = []
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        return entries, offset
    end = data.rfind(b"\n") + 1
    for line in data[:end].splitlines():
        if not line.strip():
            continue
        try:
            e = json.loads(line)
        except ValueError:
            continue  # a damaged line: skipped (its run stays invisible and is re-ingested)
        if isinstance(e, dict) and "path" in e:
            entries.append(e)
    return entries, offset + end


def load_entries(root: str) -> tuple[list[dict], dict[str, int]]:
    """Every entry of the dataset at ``root`` (consolidated table plus log tails) and the
    byte offset reached in each log."""
    mdir = os.path.join(root, MANIFEST_DIR)
    entries: list[dict] = []
    offsets: dict[str, int] = {}
    cpath = os.path.join(mdir, CONSOLIDATED)
    if os.path.exists(cpath):
        table = pq.read_table(cpath, columns=["entry_json"])
        meta = table.schema.metadata or {}
        offsets = json.loads(meta.get(b"dpp.log_offsets", b"{}"))
        entries = [json.loads(s) for s in table.column("entry_json").to_pylist()]
    seen = {(e.get("session"), e.get("seq")) for e in entries}
    if os.path.isdir(mdir):
        for name in sorted(os.listdir(mdir)):
            if not (name.startswith("log-") and name.endswith(".jsonl")):
                continue
            new, end = _read_log(os.path.join(mdir, name), offsets.get(name, 0))
            for e in new:
                key = (e.get("session"), e.get("seq"))
                if key not in seen:
                    seen.add(key)
                    entries.append(e)
            offsets[name] = end
    return entries, offsets


def load_state(root: str) -> ManifestState:
    """The ManifestState of the dataset at ``root`` (empty if it has no manifest)."""
    return ManifestState.build(load_entries(root)[0])


class LogWriter:
    """Appends the entries of one session to ``manifest/log-<session>.jsonl`` (created at
    the first append, so a session that commits nothing writes nothing)."""

    def __init__(self, root: str, session: str) -> None:
        self.root = root
        self.session = session
        self.path = os.path.join(root, MANIFEST_DIR, f"log-{session}.jsonl")
        self._fd: int | None = None
        self.seq = 0
        self.wrote = False  # at least one entry was appended

    def stamp(self, entry: dict) -> dict:
        """A copy of ``entry`` with this session's name, the next sequence number and the
        commit time (unix ns); ``write`` it to commit it."""
        entry = dict(entry)
        entry["session"] = self.session
        entry["seq"] = self.seq
        entry["committed_unix_ns"] = time.time_ns()
        self.seq += 1
        return entry

    def write(self, entries: list[dict]) -> None:
        """Append stamped entries with one write and one fsync (a group commit)."""
        data = b"".join((json.dumps(e, sort_keys=True, allow_nan=True) + "\n").encode("utf-8") for e in entries)
        if self._fd is None:
            os.makedirs(os.path.dirname(self.path), exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            _fsync_dir(os.path.dirname(self.path))
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)
        self.wrote = True

    def append(self, entry: dict) -> dict:
        """Stamp ``entry`` and append it durably; returns the stamped entry."""
        entry = self.stamp(entry)
        self.write([entry])
        return entry

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _flat_row(e: dict) -> dict[str, Any]:
    errors = list(e.get("errors") or [])
    return {
        "path": e.get("path"), "rel_path": e.get("rel_path"), "status": e.get("status"), "run_id": e.get("run_id"), "sha256": e.get("sha256"),
        "size_bytes": e.get("size_bytes"), "mtime_ns": e.get("mtime_ns"), "complete": e.get("complete"),
        "messages_kept": e.get("messages_kept"), "simulated_s": e.get("simulated_s"),
        "duplicate_of": e.get("duplicate_of"), "error": errors[0] if errors else None, "errors": errors,
        "warnings": list(e.get("warnings") or []),
        "channels_json": json.dumps(e.get("channels") or {}, sort_keys=True),
        "rows_json": json.dumps(e.get("rows") or {}, sort_keys=True),
        "dpp_version": e.get("dpp_version"), "recording_schema_version": e.get("recording_schema_version"),
        "dataset_schema_version": e.get("dataset_schema_version"), "session": e.get("session"),
        "seq": e.get("seq"), "committed_unix_ns": e.get("committed_unix_ns"),
        "entry_json": json.dumps(e, sort_keys=True, allow_nan=True),
    }


def entries_table(entries: Iterable[dict]) -> pa.Table:
    """The manifest entries as an Arrow table (MANIFEST_SCHEMA), nested fields as JSON text."""
    rows = [_flat_row(e) for e in entries]
    return pa.Table.from_pylist(rows, schema=MANIFEST_SCHEMA)


def consolidate(root: str) -> str:
    """Rewrite ``manifest/manifest.parquet`` from every log (atomically, under an flock
    so two sessions ending together do not interleave); returns its path."""
    mdir = os.path.join(root, MANIFEST_DIR)
    os.makedirs(mdir, exist_ok=True)
    with open(os.path.join(mdir, LOCK), "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            entries, offsets = load_entries(root)
            table = entries_table(sorted(entries, key=_entry_key))
            meta = dict(table.schema.metadata or {})
            meta[b"dpp.log_offsets"] = json.dumps(offsets, sort_keys=True).encode()
            table = table.replace_schema_metadata(meta)
            final = write_parquet_atomic(table, os.path.join(mdir, CONSOLIDATED))
            _fsync_dir(mdir)
            return final
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


def latest_table(state: ManifestState) -> pa.Table:
    """The latest entry of every input, sorted by path (MANIFEST_SCHEMA)."""
    return entries_table(sorted(state.latest.values(), key=lambda e: (e["path"], entry_key(e))))


__all__ = ["ManifestState", "LogWriter", "MANIFEST_DIR", "MANIFEST_SCHEMA", "consolidate", "entries_table",
           "latest_table", "load_entries", "load_state", "new_session"]
