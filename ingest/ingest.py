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

The pieces: the per-file task is ``ingest.filetask.ingest_task`` (an ``IngestTask`` in, a
``FileResult`` out; extraction: ingest.extract, or ingest.ros2.extract with a topic map), the committing ``ingest.commit`` (Committer,
CommitThread), the folder's description and recovery ``ingest.folder``.

Errors: bad inputs never stop the batch; each problem is one line naming the file
(``IngestSummary.lines()``). Usage errors (no inputs, bad flags) raise ConfigError.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import os
import time
from typing import Any, Callable

from ingest import manifest as mf
from ingest.lock import DatasetLock
from ingest import places
from ingest.commit import Committer, CommitThread
from ingest.executors import make_executor
from ingest.preload import INGEST as INGEST_PRELOAD
from ingest.filetask import FileResult, IngestTask, PriorEntry, handing_over_writes, ingest_task
from ingest.folder import IngestError, open_dataset, recover
from pipeline.errors import ConfigError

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

    def count(self, records: list[dict]) -> None:
        """Set the inputs (sorted by path) and the totals from their summary records."""
        records.sort(key=lambda r: r["path"])
        self.inputs = records
        self.files = len(records)
        for r in records:
            st = r["status"]
            if st == "ingested":
                self.ingested += 1
            elif st == "skipped":
                self.skipped += 1
            elif st == "relocated":
                self.relocated += 1
                self.relocations.append({"path": r["path"], "run_id": r.get("run_id"),
                                         "relocated_from": r.get("relocated_from")})
            elif st == "partial":
                self.partial += 1
                self.partials.append({"path": r["path"], "messages_kept": r.get("messages_kept", 0),
                                      "reason": r.get("stopped")})
            if r.get("errors"):
                self.failed.append({"path": r["path"], "error": "; ".join(r["errors"]), "status": st})
            for w in r.get("warnings") or []:
                self.warnings.append({"path": r["path"], "warning": w})
            if st in ("ingested", "partial"):
                self.messages += int(r.get("messages_kept") or 0)
                self.simulated_s += float(r.get("simulated_s") or 0.0)
            self.peak_worker_rss_mb = max(self.peak_worker_rss_mb, float(r.get("peak_rss_mb") or 0.0))
            self.task_cpu_s += float(r.get("cpu_s") or 0.0)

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
# the batch


# the local pool's workers are forked from a forkserver that loaded the task's code and kernels once
# (ingest.executors.LocalExecutor, ingest.preload)
PRELOAD = INGEST_PRELOAD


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
    mine, missing = _inputs(paths, topic_map is not None, shard_index, num_shards)
    own_executor = isinstance(executor, str)
    # the executor first (an unusable one, e.g. Ray not installed, is refused before the dataset is made)
    ex = make_executor(executor, workers, ray_address, starting_help=True, preload=PRELOAD) if own_executor else executor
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
    lock = DatasetLock(root, exclusive=False)  # shared with other ingest sessions, never beside dpp compact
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
    committer = Committer(root, state, log)
    records: list[dict] = [{"path": p, "status": "failed", "errors": ["no such file or directory"],
                            "warnings": [], "messages_kept": 0} for p in missing]
    specs = [IngestTask(p, root, PriorEntry.of(state.latest.get(places.input_key(p, root))), topic_map)
             for p in mine]
    if topic_map is None:  # a ROS 2 run's id is not its file's hash: relocation by hash is for dpp recordings
        specs = _mark_moved(specs, state, root)

    # results are committed in input order by a committer thread (its fsyncs overlap the work)
    commits = CommitThread(committer, len(specs), progress)
    ran = False  # the loop ended without an exception
    try:
        with handing_over_writes():  # a task run here returns before its writes end (the committer waits)
            for i, res in ex.run(ingest_task, specs):
                if isinstance(res, BaseException):  # the worker process died on this file
                    res = FileResult.failed(specs[i].path, f"the worker processing this file died "
                                                           f"({type(res).__name__}: {res})")
                commits.put(i, res)
                if commits.failure:
                    break
        ran = True
    finally:
        try:
            try:
                commits.close()
            finally:
                committer.close()
        finally:
            try:
                if own_executor:
                    ex.close()
            finally:
                try:
                    log.close()
                finally:
                    lock.release()
                    if log.wrote and not commits.failure:  # the manifest covers what was committed
                        if ran:
                            mf.consolidate(root)
                        else:  # never hiding the exception on its way out
                            with contextlib.suppress(Exception):
                                mf.consolidate(root)
    failure = commits.failure
    if failure:
        raise IngestError(f"{root}: cannot write the dataset ({failure[0]})") from failure[0]
    records += [r for r in commits.committed if r is not None]
    if compact:  # after this session's lock is released; skipped while another session still ingests
        from ingest.compact import compact as compact_dataset

        summary.compaction = compact_dataset(root, block=False).to_dict()
    summary.count(records)
    summary.wall_s = time.perf_counter() - t_start
    return summary


def _inputs(paths: list[str], bags: bool, shard_index: int | None, num_shards: int | None
            ) -> tuple[list[str], list[str]]:
    """(this shard's recordings, inputs that matched nothing); raises ConfigError or
    IngestError when there is nothing to ingest (a failed command creates no dataset)."""
    if not paths:
        raise ConfigError("no input paths given")
    files, missing = expand_inputs(paths, (".mcap", ".db3") if bags else (".mcap",))
    mine = shard(files, shard_index, num_shards)
    if not files and not missing:
        raise ConfigError(f"no MCAP recordings found in {', '.join(paths)}")
    if not files:
        raise IngestError(f"{', '.join(missing)}: no such file or directory (nothing to ingest)")
    return mine, missing


def _mark_moved(specs: list[IngestTask], state: mf.ManifestState, root: str) -> list[IngestTask]:
    """The tasks, each new input (no prior entry) whose size is that of a run whose recording
    is not where the dataset says given the hashes of those runs (``IngestTask.moved``): its
    task hashes it first and, when it is one of them, returns at once (a relocation, no
    extraction)."""
    if not state.active or all(s.prior is not None for s in specs):
        return specs
    missing: dict[int, list[str]] = {}
    for run_id in state.active:
        e = state.ingest_entry[run_id]
        if e.get("sha256") and not places.at_key(e, root):
            missing.setdefault(e.get("size_bytes"), []).append(e["sha256"])
    if not missing:
        return specs
    out = []
    for spec in specs:
        size = None
        if spec.prior is None:
            try:
                size = os.path.getsize(spec.path)
            except OSError:
                pass
        out.append(dataclasses.replace(spec, moved=tuple(sorted(missing[size]))) if size in missing else spec)
    return out


__all__ = ["FileResult", "IngestError", "IngestSummary", "IngestTask", "expand_inputs", "ingest", "ingest_task",
           "open_dataset", "recover", "shard"]
