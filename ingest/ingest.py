"""``dpp ingest``: MCAP recordings -> the Parquet dataset (batch, incremental, atomic).

``ingest(paths, out, ...)`` expands the inputs (files, folders searched recursively for
``*.mcap``, globs), sorts them, keeps this shard's share (``shard_index::num_shards``),
and runs one task per file (``ingest_task``: one streaming pass, see ingest.extract) on
an executor (in-process for one worker, a spawn process pool, or Ray). The driver
commits the results **in the sorted input order**, so the dataset does not depend on
which worker finished first:

1. a file whose key (its path relative to the dataset, see ingest.manifest), size and
   mtime match its latest manifest entry is hashed again; the same hash means skipped
   ("already ingested"): nothing is written at all, unless the file is now at another
   absolute path (the dataset and its recordings moved together): then the run is
   *relocated* (below);
2. content already ingested under another name (same run_id) is skipped as a duplicate
   (a manifest entry records it; its temporary files are deleted), unless the run's
   recording is no longer where the dataset says (or is this very file under another
   name): then the run is **relocated** to this path: a new entry for this input takes
   over the run's rows (its ``runs`` row rewritten with the new path, atomically like any
   file of a run), the old place gets an entry with status "relocated", and the summary
   lists the input as relocated. A file whose size matches a run whose recording is
   missing is hashed before any extraction, so relocating a moved folder costs a hash
   per file;
3. otherwise the run's temporary Parquet files are fsynced, its manifest entry is
   appended and fsynced (**the commit point**), then each file is renamed to
   ``<table>/<run_id>.parquet``; a run that replaces another at the same path (a changed
   file) has the old run's files removed after the commit;
4. a failed file gets a manifest entry with its errors (unless the same content failed
   the same way before) and no rows.

At start the driver rolls forward renames interrupted by a kill (committed entry,
temporary file still there), removes files of runs no longer referenced and temporary
files of dead processes on this host, and at the end it rewrites
``manifest/manifest.parquet``. A kill -9 at any moment therefore leaves only whole
files, and no file of an uncommitted run under a visible name; re-running completes
the job. Ingest sessions hold the dataset lock shared (``manifest.DatasetLock``), so
``dpp compact`` (ingest.compact, which moves runs into compacted files shared by many
runs) never runs beside one; ingest never removes a compacted file.

Errors: bad inputs never stop the batch; each problem is one line naming the file
(``IngestSummary.lines()``). Usage errors (no inputs, bad flags) raise ConfigError.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import glob
import json
import os
import queue
import resource
import threading
import time
import traceback
from typing import Any, Callable

import pyarrow as pa
import pyarrow.compute  # noqa: F401 (pa.compute)
import pyarrow.parquet as pq

from dpp import __version__
from ingest import atomic
from ingest.recording import channels as ch
from ingest import manifest as mf
from ingest import tables as tb
from ingest.executors import make_executor
from ingest.extract import extract
from ingest.recording import identity
from pipeline.errors import ConfigError, DppError

DATASET_FILE = "dataset.json"


class IngestError(DppError):
    """The dataset folder cannot be used (not a dpp dataset, unsupported version, I/O)."""


# ---------------------------------------------------------------------------------------
# inputs


def expand_inputs(paths: list[str], extensions: tuple[str, ...] = (".mcap",)) -> tuple[list[str], list[str]]:
    """(sorted absolute paths of the recordings named by ``paths``, inputs that matched
    nothing). Folders are searched recursively for files ending in ``extensions``
    (``*.mcap``; with a topic map also ``*.db3``, to be refused by name; hidden folders
    skipped), so a rosbag2 bag folder gives its MCAP files; other paths may be files of any
    name or glob patterns."""
    found: set[str] = set()
    missing: list[str] = []

    def add_dir(d: str) -> None:
        for dirpath, dirnames, filenames in os.walk(d):
            dirnames[:] = sorted(n for n in dirnames if not n.startswith("."))
            for name in filenames:
                if name.lower().endswith(extensions) and not name.startswith("."):
                    found.add(os.path.realpath(os.path.join(dirpath, name)))

    for p in paths:
        if os.path.isdir(p):
            add_dir(p)
        elif os.path.lexists(p):
            found.add(os.path.realpath(p))
        elif glob.has_magic(p):
            matches = glob.glob(p, recursive=True)
            if not matches:
                missing.append(p)
            for m in matches:
                if os.path.isdir(m):
                    add_dir(m)
                else:
                    found.add(os.path.realpath(m))
        else:
            missing.append(p)
    return sorted(found), missing


def shard(files: list[str], shard_index: int | None, num_shards: int | None) -> list[str]:
    """This shard's files: every ``num_shards``-th file of the sorted list from ``shard_index``."""
    if shard_index is None and num_shards is None:
        return files
    if shard_index is None or num_shards is None:
        raise ConfigError("--shard-index and --num-shards go together")
    if num_shards < 1 or not 0 <= shard_index < num_shards:
        raise ConfigError(f"--shard-index/--num-shards: expected 0 <= index < shards, got {shard_index}/{num_shards}")
    return files[shard_index::num_shards]


# ---------------------------------------------------------------------------------------
# the dataset folder


def open_dataset(out: str) -> str:
    """Create (or check) the dataset folder ``out``; returns its absolute path."""
    root = os.path.abspath(out)
    info_path = os.path.join(root, DATASET_FILE)
    if os.path.exists(info_path):
        try:
            with open(info_path, encoding="utf-8") as f:
                info = json.load(f)
        except (OSError, ValueError) as exc:
            raise IngestError(f"{info_path}: unreadable dataset description ({exc})") from None
        version = str(info.get("schema_version"))
        if not isinstance(info, dict) or info.get("format") != "dpp-dataset" or version != tb.SCHEMA_VERSION:
            raise IngestError(f"{root}: dataset schema version {version!r} of format {info.get('format')!r}; "
                              f"this dpp writes version {tb.SCHEMA_VERSION}")
        _write_contract(root, info)  # a dataset made by an older dpp gets the current description
        return root
    if os.path.isdir(root) and any(not n.startswith(".") for n in os.listdir(root)):
        raise ConfigError(f"--out {out}: the folder exists, is not empty and is not a dpp dataset "
                          f"(no {DATASET_FILE}); choose a new or empty folder")
    if os.path.exists(root) and not os.path.isdir(root):
        raise ConfigError(f"--out {out}: exists and is not a folder")
    os.makedirs(root, exist_ok=True)
    _write_contract(root, None)
    return root


EMPTY_FILE = "empty.parquet"
"""In every table folder: no rows, the table's schema (so ``<table>/*.parquet`` always names
at least one file, and an empty table reads as zero rows with its columns)."""


def dataset_description(created_by: str | None = None) -> dict[str, Any]:
    """The content of ``dataset.json``: format and versions, the tables, where their files
    are, each table's columns with dtype and unit (ingest.tables.describe), the channels each
    table comes from, and the unit suffixes."""
    from ingest.extract import TOPIC_TABLE

    topics: dict[str, list[str]] = {}
    for topic, table in TOPIC_TABLE.items():
        topics.setdefault(table, []).append(topic)
    return {
        "format": "dpp-dataset", "schema_version": tb.SCHEMA_VERSION, "recording_schema_version": ch.SCHEMA_VERSION,
        "created_by": created_by or f"dpp ingest {__version__}",
        "tables": list(tb.TABLES),
        "files": "<table>/*.parquet: one file per run, named <run_id>.parquet, or compacted files c-*.parquet "
                 "holding many runs sorted by run_id (dpp compact; a run re-ingested since leaves superseded rows in "
                 "them until the next dpp compact: ingest.dataset.Dataset reads only the visible rows), and "
                 + EMPTY_FILE + " (no rows, the table's schema); derived tables in derived/<table>/*.parquet",
        "columns": {t: tb.describe(t) for t in tb.TABLES},
        "topics": {t: sorted(topics.get(t, [])) for t in tb.TABLES},
        "units": dict(tb.UNITS),
        "time": "t_ns: int64 ns since the recording start (runs.start_log_time_ns, the log time of its first "
                "message)",
    }


def _write_contract(root: str, info: dict | None) -> None:
    """Write dataset.json (atomically, only when its content changes) and the empty file of
    every table folder that lacks one: idempotent, so a re-run writes nothing."""
    want = dataset_description(None if info is None else info.get("created_by"))
    if info != want:
        atomic.write_bytes(os.path.join(root, DATASET_FILE), (json.dumps(want, indent=2, sort_keys=True) + "\n").encode())
    for table in tb.TABLES:
        path = os.path.join(root, table, EMPTY_FILE)
        if not os.path.exists(path):
            os.makedirs(os.path.dirname(path), exist_ok=True)
            mf.write_parquet_atomic(tb.schema(table).empty_table(), path)


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host still runs (a zombie counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
        return state not in (b"Z", b"X")
    except (OSError, IndexError):
        return True


def recover(root: str, state: mf.ManifestState) -> dict[str, int]:
    """Bring the folder in line with the manifest after a kill: roll forward renames of
    committed runs, forget runs whose files are lost (their inputs get re-ingested),
    remove files of runs no longer referenced and temporary files of dead processes of
    this host. Returns counts of what was done."""
    done = {"rolled_forward": 0, "lost_runs": 0, "removed_files": 0, "removed_temps": 0}
    lost = []
    for run_id in sorted(state.active):
        e = state.ingest_entry[run_id]
        temps = e.get("temps") or {}
        for table, rel in (e.get("files") or {}).items():
            final = os.path.join(root, rel)
            tmp = temps.get(table)
            # a committed entry's temporary file that still exists was never renamed (a
            # relocation rewrites the runs file of a run whose final file exists already)
            if tmp and os.path.exists(os.path.join(root, tmp)):
                os.replace(os.path.join(root, tmp), final)
                done["rolled_forward"] += 1
            elif not os.path.exists(final):
                lost.append(run_id)
                break
    for run_id in lost:
        done["lost_runs"] += 1
        state.ingest_entry.pop(run_id, None)
        for key in [k for k, e in state.latest.items() if e.get("run_id") == run_id]:
            del state.latest[key]
    state.recompute()
    for run_id, e in list(state.ingest_entry.items()):
        if run_id in state.active:
            continue
        for rel in (e.get("files") or {}).values():
            p = os.path.join(root, rel)
            if mf.own_file(rel, run_id) and os.path.exists(p):  # a compacted file is compaction's to remove
                os.remove(p)
                done["removed_files"] += 1
    me = mf.host_token()
    for table in tb.TABLES:
        folder = os.path.join(root, table)
        if not os.path.isdir(folder):
            continue
        for name in os.listdir(folder):
            if not (name.startswith(".") and name.endswith(".tmp")):
                continue
            parts = name.split(".")  # .<table>.<host>-<pid>-<random>.parquet.tmp
            token = parts[2].rsplit("-", 2) if len(parts) == 5 else []
            if len(token) == 3 and token[0] == me and token[1].isdigit() and not _pid_alive(int(token[1])):
                os.remove(os.path.join(folder, name))
                done["removed_temps"] += 1
    return done


# ---------------------------------------------------------------------------------------
# the per-file task (runs in a worker)


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def ingest_task(spec: dict) -> dict:
    """Process one input: ``spec`` = {"path", "dataset", "prior": latest manifest entry or
    None}. Returns a result dict ("kind": "cached" when the file is unchanged since its
    prior entry, else "extracted" with the fields of ingest.extract.Extraction). Never
    raises for a bad file."""
    t_start = time.perf_counter()
    cpu_start = _cpu_s()
    path, root, prior = spec["path"], spec["dataset"], spec.get("prior")
    topic_map = spec.get("map")
    map_sha = topic_map.sha256 if topic_map is not None else None
    token = atomic.unique_token()
    try:
        try:
            st = os.stat(path)
        except OSError as exc:
            return {"kind": "extracted", "path": path, "status": "failed", "errors": [f"cannot read the file "
                    f"({exc.strerror})"], "size_bytes": 0, "mtime_ns": 0, "wall_s": 0.0, "peak_rss_mb": _peak_rss_mb()}
        if (prior and prior.get("sha256") and prior.get("size_bytes") == st.st_size
                and prior.get("mtime_ns") == st.st_mtime_ns and prior.get("dpp_version") == __version__
                and prior.get("map_sha256") == map_sha):
            sha = identity.file_sha256(path)
            if sha == prior["sha256"]:
                return {"kind": "cached", "path": path, "sha256": sha, "run_id": prior.get("run_id"),
                        "status": prior.get("status"), "errors": list(prior.get("errors") or []),
                        "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns,
                        "wall_s": time.perf_counter() - t_start, "peak_rss_mb": _peak_rss_mb()}
        if spec.get("moved") and topic_map is None:  # the size of a run whose recording is missing: hash first
            sha = identity.file_sha256(path)
            if sha in spec["moved"]:
                return {"kind": "moved", "path": path, "sha256": sha, "run_id": identity.run_id(sha),
                        "status": "ingested", "errors": [], "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns,
                        "wall_s": time.perf_counter() - t_start, "cpu_s": _cpu_s() - cpu_start,
                        "peak_rss_mb": _peak_rss_mb()}
        if topic_map is not None:
            from ingest.ros2.extract import extract_ros2

            ext = extract_ros2(path, root, token, topic_map)
            ext.map_sha256 = map_sha
            res = ext.to_dict()
        else:
            res = extract(path, root, token).to_dict()
    except Exception as exc:  # a bug, or an I/O error of the dataset folder: never stop the batch
        last = traceback.extract_tb(exc.__traceback__)[-1]
        res = {"path": path, "status": "failed", "size_bytes": 0, "mtime_ns": 0, "files": {},
               "errors": [f"internal error {type(exc).__name__}: {exc} ({os.path.basename(last.filename)}:"
                          f"{last.lineno})"]}
    res["kind"] = "extracted"
    res["wall_s"] = time.perf_counter() - t_start
    res["cpu_s"] = _cpu_s() - cpu_start
    res["peak_rss_mb"] = _peak_rss_mb()
    return res


# ---------------------------------------------------------------------------------------
# summary


@dataclasses.dataclass
class IngestSummary:
    """What one ``dpp ingest`` did (``to_dict`` is the --json object)."""

    dataset: str
    session: str
    files: int = 0
    ingested: int = 0
    skipped: int = 0
    relocated: int = 0  # runs whose recording moved here (path updated, no rows rewritten but the runs row)
    partial: int = 0
    failed: list[dict] = dataclasses.field(default_factory=list)  # {path, error, status}: every input with an error
    partials: list[dict] = dataclasses.field(default_factory=list)  # {path, messages_kept, reason}
    warnings: list[dict] = dataclasses.field(default_factory=list)  # {path, warning}
    relocations: list[dict] = dataclasses.field(default_factory=list)  # {path, run_id, relocated_from}
    inputs: list[dict] = dataclasses.field(default_factory=list)
    messages: int = 0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    workers: int = 1
    executor: str = "local"
    peak_worker_rss_mb: float = 0.0
    task_cpu_s: float = 0.0  # CPU seconds of the per-file tasks (their process, all threads)
    recovered: dict[str, int] = dataclasses.field(default_factory=dict)
    shard: str | None = None
    compaction: dict | None = None  # ingest(..., compact=True): the CompactSummary as a dict

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0

    def lines(self) -> list[str]:
        """One line per problem: ``<path>: error: ...``, ``<path>: partial: ...``, ``<path>: warning: ...``."""
        out = []
        for rec in self.inputs:
            for e in rec.get("errors") or []:
                out.append(f"{rec['path']}: error: {e}")
            if rec["status"] == "partial" and not rec.get("errors"):
                out.append(f"{rec['path']}: partial: {rec.get('stopped') or 'salvaged'}; kept "
                           f"{rec.get('messages_kept', 0)} messages up to the last complete chunk")
            for w in rec.get("warnings") or []:
                out.append(f"{rec['path']}: warning: {w}")
        return out


# ---------------------------------------------------------------------------------------
# committing (driver side)


class _Committer:
    """Applies task results to the dataset in input order (see the module docstring)."""

    def __init__(self, root: str, state: mf.ManifestState, log: mf.LogWriter) -> None:
        self.root = root
        self.state = state
        self.log = log
        self.pool = cf.ThreadPoolExecutor(max_workers=16, thread_name_prefix="dpp-fsync")  # fsyncs overlap

    def close(self) -> None:
        self.pool.shutdown(wait=True)

    def _entry(self, res: dict, status: str, **extra) -> dict:
        keys = ("path", "size_bytes", "mtime_ns", "sha256", "run_id", "complete", "messages_kept", "simulated_s",
                "channels", "rows", "errors", "warnings", "recording_schema_version", "stopped", "map_sha256")
        e = {k: res.get(k) for k in keys}
        e["rel_path"] = mf.relative_path(res["path"], self.root) if res.get("path") else None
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

    def _discard(self, res: dict) -> None:
        for rel in (res.get("files") or {}).values():
            _remove(os.path.join(self.root, rel))

    def _drop_inactive(self, run_ids: set[str]) -> None:
        for run_id in run_ids:
            if run_id and run_id not in self.state.active:
                e = self.state.ingest_entry.get(run_id)
                for rel in ((e or {}).get("files") or {}).values():
                    if mf.own_file(rel, run_id):  # rows in a compacted file stay until dpp compact rewrites it
                        _remove(os.path.join(self.root, rel))

    def _moved_here(self, holder: dict, path: str) -> bool:
        """Whether the run of ``holder`` should move to ``path``: its recording is not where
        its key says (moved, deleted) or is this very file under another name."""
        if not mf.at_key(holder, self.root):
            return True
        try:
            return os.path.samefile(mf.key_location(holder, self.root), path)
        except OSError:
            return False

    def _relocate(self, res: dict, rec: dict, holder: dict, key: str
                  ) -> tuple[dict, dict | None, list[tuple[str, str]], set[str]]:
        """Move the run of ``holder`` to the input ``res`` (same content, new place): a new
        entry with the holder's rows and this path; the runs row rewritten (from this
        extraction's files when there are any, else the run's runs file with the new path
        and rel_path); the old place, when it is another input, marked "relocated"."""
        path, run_id = res["path"], holder["run_id"]
        if res.get("files"):  # a fresh extraction of the same content: its files replace the run's
            temps = dict(res["files"])
            entry = self._entry(res, res["status"], files={t: f"{t}/{run_id}.parquet" for t in temps}, temps=temps)
        else:
            entry = copy.deepcopy(holder)
            for k in ("session", "seq", "committed_unix_ns", "duplicate_of"):
                entry.pop(k, None)
            entry.update(path=path, rel_path=mf.relative_path(path, self.root), size_bytes=res["size_bytes"],
                         mtime_ns=res["mtime_ns"], dpp_version=__version__, dataset_schema_version=tb.SCHEMA_VERSION)
            temps = entry["temps"] = {"runs": self._rewrite_runs(holder, path, entry["rel_path"])}
            entry["files"]["runs"] = f"runs/{run_id}.parquet"  # (a compacted runs file is never overwritten)
        entry["relocated_from"] = holder["path"]
        entries = [self.log.stamp(entry)]
        if mf.entry_key(holder) != key:
            old = self.state.latest.get(mf.entry_key(holder))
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
        if mf.compacted_name(holder["files"]["runs"]):  # the run's row out of a compacted file
            table = table.filter(pa.compute.equal(table.column("run_id"), holder["run_id"]))
        for name, value in (("path", path), ("rel_path", rel_path)):
            i = table.schema.get_field_index(name)
            table = table.set_column(i, table.schema.field(i), pa.array([value] * table.num_rows, pa.string()))
        rel = f"runs/.runs.{atomic.unique_token()}.parquet.tmp"
        pq.write_table(table.replace_schema_metadata(tb.schema("runs").metadata), os.path.join(self.root, rel),
                       compression="zstd")
        return rel

    def commit_group(self, results: list[dict]) -> list[dict]:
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

    def _decide(self, res: dict) -> tuple[dict, dict | None, list[tuple[str, str]], set[str]]:
        """(summary record, manifest entry to append or None, (temp, final) renames, run_ids
        that may lose their last reference) for one result."""
        state, path = self.state, res["path"]
        key = mf.input_key(path, self.root)
        prior = state.latest.get(key)
        before = {prior.get("run_id")} if prior and prior.get("run_id") else set()
        rec = {"path": path, "run_id": res.get("run_id"), "errors": list(res.get("errors") or []),
               "warnings": [] if res["kind"] == "cached" else list(res.get("warnings") or []),
               "messages_kept": res.get("messages_kept", 0), "simulated_s": res.get("simulated_s", 0.0),
               "rows": res.get("rows") or {}, "stopped": res.get("stopped"), "duplicate_of": None,
               "wall_s": res.get("wall_s", 0.0), "cpu_s": res.get("cpu_s", 0.0),
               "peak_rss_mb": res.get("peak_rss_mb", 0.0)}
        if res["kind"] == "cached":
            rec["status"] = "failed" if res["status"] == "failed" else "skipped"
            rec["reason"] = "already ingested" if rec["status"] == "skipped" else "unchanged since it failed"
            rec["messages_kept"] = 0
            holder = state.ingest_entry.get(res.get("run_id"))
            if (rec["status"] == "skipped" and prior.get("path") != path and holder is not None
                    and mf.entry_key(holder) == key):  # the dataset and its recordings moved together
                return self._relocate(res, rec, holder, key)
            return rec, None, [], set()
        status = res["status"]
        run_id = res.get("run_id")
        if res["kind"] == "moved":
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
            entry = self._entry({**holder, **{k: res[k] for k in ("path", "size_bytes", "mtime_ns")}}, "skipped",
                                duplicate_of=holder["path"])
            entry.update(rows={}, errors=[], warnings=[], channels=None)
            return rec, self.log.stamp(entry), [], before
        if status == "failed":
            self._discard(res)
            rec["status"] = "failed"
            same = (prior is not None and prior.get("status") == "failed" and prior.get("sha256") == res.get("sha256")
                    and prior.get("errors") == rec["errors"] and prior.get("size_bytes") == res.get("size_bytes")
                    and prior.get("mtime_ns") == res.get("mtime_ns"))
            if same:
                return rec, None, [], set()
            return rec, self.log.stamp(self._entry(res, "failed")), [], before
        if run_id in state.active:
            holder = state.ingest_entry[run_id]
            if (holder["path"] != path if mf.entry_key(holder) == key else self._moved_here(holder, path)):
                return self._relocate(res, rec, holder, key)
            self._discard(res)
            rec.update(status="skipped", messages_kept=0, rows={}, errors=[], warnings=[])
            if mf.entry_key(holder) == key:
                rec["reason"] = "already ingested"
            else:
                rec["reason"] = f"duplicate of {holder['path']}"
                rec["duplicate_of"] = holder["path"]
            unchanged = (prior is not None and prior.get("run_id") == run_id
                         and prior.get("status") in mf.ACTIVE_STATUSES
                         and prior.get("mtime_ns") == res.get("mtime_ns")
                         and prior.get("size_bytes") == res.get("size_bytes"))
            if unchanged:
                return rec, None, [], set()
            entry = self._entry(res, "skipped", duplicate_of=rec["duplicate_of"])
            entry["rows"] = {}
            entry["errors"] = []
            entry["warnings"] = []
            return rec, self.log.stamp(entry), [], before
        temps = dict(res.get("files") or {})
        files = {table: f"{table}/{run_id}.parquet" for table in temps}
        entry = self.log.stamp(self._entry(res, status, files=files, temps=temps))
        rec["status"] = status
        renames = [(os.path.join(self.root, temps[t]), os.path.join(self.root, files[t])) for t in temps]
        return rec, entry, renames, before - {run_id}


# ---------------------------------------------------------------------------------------
# the batch


def ingest(paths: list[str], out: str, *, workers: int = 1, executor: Any = "local", ray_address: str | None = None,
           shard_index: int | None = None, num_shards: int | None = None,
           progress: Callable[[int], None] | None = None, topic_map: Any = None,
           compact: bool = False) -> IngestSummary:
    """Ingest the recordings named by ``paths`` into the dataset folder ``out``; see the
    module docstring. ``progress(n)`` is called as inputs finish. Raises ConfigError for
    usage errors; problems of single files are reported in the summary, never raised.
    ``executor`` may also be an executor object (ingest.executors), which is then used
    as is and not closed (benchmarks keep a warm pool across runs). ``topic_map``: an
    ``ingest.ros2.topicmap.TopicMap``: the inputs are ROS 2 bags (MCAP files, bag folders) read
    with it (ingest.ros2.extract) into the same tables; the map's hash joins the run_id and
    the manifest entry, so a changed map re-ingests the bags. ``compact``: compact the
    dataset afterwards (ingest.compact; ``summary.compaction``), unless another ingest
    session is still running (then it says so and leaves it to ``dpp compact``)."""
    t_start = time.perf_counter()
    if not paths:
        raise ConfigError("no input paths given")
    files, missing = expand_inputs(paths, (".mcap", ".db3") if topic_map is not None else (".mcap",))
    mine = shard(files, shard_index, num_shards)
    if not files and not missing:
        raise ConfigError(f"no MCAP recordings found in {', '.join(paths)}")
    if not files:  # a failed command creates no dataset
        raise IngestError(f"{', '.join(missing)}: no such file or directory (nothing to ingest)")
    own_executor = isinstance(executor, str)
    # the executor first (an unusable one, e.g. Ray not installed, is refused before the dataset is made)
    ex = make_executor(executor, workers, ray_address) if own_executor else executor
    try:
        root = open_dataset(out)
    except BaseException:
        if own_executor:
            ex.close()
        raise
    shard_tag = "" if num_shards is None else f"-s{shard_index}of{num_shards}"
    session = mf.new_session(shard_tag)
    if not own_executor:
        workers = executor.workers
    summary = IngestSummary(dataset=root, session=session, workers=workers,
                            executor=executor if own_executor else type(executor).__name__,
                            shard=None if num_shards is None else f"{shard_index}/{num_shards}")
    lock = mf.DatasetLock(root, exclusive=False)  # shared with other ingest sessions, never beside dpp compact
    lock.acquire()
    try:
        state = mf.load_state(root)
        summary.recovered = recover(root, state)
    except BaseException:
        lock.release()
        if own_executor:
            ex.close()
        raise
    log = mf.LogWriter(root, session)
    committer = _Committer(root, state, log)
    records: list[dict] = [{"path": p, "status": "failed", "errors": ["no such file or directory"],
                            "warnings": [], "messages_kept": 0} for p in missing]
    specs = [{"path": p, "dataset": root, "prior": _prior(state.latest.get(mf.input_key(p, root))), "map": topic_map}
             for p in mine]
    if topic_map is None:  # a ROS 2 run's id is not its file's hash: relocation by hash is for dpp recordings
        _mark_moved(specs, state, root)

    # results are committed in input order by a committer thread (its fsyncs overlap the work)
    work: queue.Queue = queue.Queue()
    failure: list[BaseException] = []
    committed: list[dict | None] = [None] * len(specs)

    def commit_loop() -> None:
        stop = False
        while not stop:
            group = [work.get()]
            while len(group) < 64:  # whatever else is ready joins the group commit
                try:
                    group.append(work.get_nowait())
                except queue.Empty:
                    break
            if group[-1] is None:
                stop = True
                group.pop()
            if not group:
                continue
            try:
                if not failure:
                    for (i, _res), rec in zip(group, committer.commit_group([res for _i, res in group])):
                        committed[i] = rec
            except BaseException as exc:  # an I/O error of the dataset folder: stop the batch
                failure.append(exc)
            if progress is not None:
                progress(len(group))

    thread = threading.Thread(target=commit_loop, name="dpp-ingest-commit", daemon=True)
    thread.start()
    try:
        buffered: dict[int, dict] = {}
        next_i = 0
        for i, res in ex.run(ingest_task, specs):
            if isinstance(res, BaseException):  # the worker process died on this file
                res = {"kind": "extracted", "path": specs[i]["path"], "status": "failed", "files": {},
                       "errors": [f"the worker processing this file died ({type(res).__name__}: {res})"]}
            buffered[i] = res
            while next_i in buffered:
                work.put((next_i, buffered.pop(next_i)))
                next_i += 1
            if failure:
                break
    finally:
        work.put(None)
        thread.join()
        committer.close()
        if own_executor:
            ex.close()
        log.close()
        lock.release()
    if failure:
        raise IngestError(f"{root}: cannot write the dataset ({failure[0]})") from failure[0]
    records += [r for r in committed if r is not None]
    if log.wrote:
        mf.consolidate(root)
    if compact:  # after this session's lock is released; skipped while another session still ingests
        from ingest.compact import compact as compact_dataset

        summary.compaction = compact_dataset(root, block=False).to_dict()
    records.sort(key=lambda r: r["path"])
    summary.inputs = records
    summary.files = len(records)
    for r in records:
        st = r["status"]
        if st == "ingested":
            summary.ingested += 1
        elif st == "skipped":
            summary.skipped += 1
        elif st == "relocated":
            summary.relocated += 1
            summary.relocations.append({"path": r["path"], "run_id": r.get("run_id"),
                                        "relocated_from": r.get("relocated_from")})
        elif st == "partial":
            summary.partial += 1
            summary.partials.append({"path": r["path"], "messages_kept": r.get("messages_kept", 0),
                                     "reason": r.get("stopped")})
        if r.get("errors"):
            summary.failed.append({"path": r["path"], "error": "; ".join(r["errors"]), "status": st})
        for w in r.get("warnings") or []:
            summary.warnings.append({"path": r["path"], "warning": w})
        if st in ("ingested", "partial"):
            summary.messages += int(r.get("messages_kept") or 0)
            summary.simulated_s += float(r.get("simulated_s") or 0.0)
        summary.peak_worker_rss_mb = max(summary.peak_worker_rss_mb, float(r.get("peak_rss_mb") or 0.0))
        summary.task_cpu_s += float(r.get("cpu_s") or 0.0)
    summary.wall_s = time.perf_counter() - t_start
    return summary


def _mark_moved(specs: list[dict], state: mf.ManifestState, root: str) -> None:
    """Give every new input (no prior entry) whose size is that of a run whose recording is
    not where the dataset says the hashes of those runs (``spec["moved"]``): its task hashes
    it first and, when it is one of them, returns at once (a relocation, no extraction)."""
    new = [s for s in specs if s["prior"] is None]
    if not new or not state.active:
        return
    missing: dict[int, list[str]] = {}
    for run_id in state.active:
        e = state.ingest_entry[run_id]
        if e.get("sha256") and not mf.at_key(e, root):
            missing.setdefault(e.get("size_bytes"), []).append(e["sha256"])
    if not missing:
        return
    for spec in new:
        try:
            size = os.path.getsize(spec["path"])
        except OSError:
            continue
        if size in missing:
            spec["moved"] = sorted(missing[size])


def _prior(entry: dict | None) -> dict | None:
    if entry is None:
        return None
    return {k: entry.get(k) for k in ("sha256", "size_bytes", "mtime_ns", "status", "run_id", "errors", "dpp_version",
                                      "map_sha256")}


__all__ = ["IngestError", "IngestSummary", "expand_inputs", "ingest", "ingest_task", "open_dataset", "recover", "shard"]
