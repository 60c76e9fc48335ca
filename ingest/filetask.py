"""The per-file task of ``dpp ingest`` and its typed hand-offs (it runs in a worker).

``IngestTask`` is what the driver (``ingest.ingest``) hands a worker: the input's path, the
dataset folder, the input's latest manifest entry as a ``PriorEntry`` (or None), the
topic map of ROS 2 bags, and the hashes of missing runs of the input's size (``moved``).
``ingest_task`` returns a ``FileResult``: an ``ingest.extraction.Extraction`` plus what
kind of result it is ("extracted"; "cached": unchanged since its prior entry, nothing
read but the hash; "moved": the content of a run whose recording went missing, nothing
extracted) and the task's wall time, CPU time and peak memory. The committer
(``ingest.commit``) turns results into manifest entries. All three records are plain
dataclasses of paths, strings and numbers, so they pickle to a process pool or Ray.

Within ``handing_over_writes()`` a task run on that thread (the driver's own: one worker,
or a pool's caller while its workers start) returns as soon as its tables are handed to
the Parquet writer threads, with the writes still running (``FileResult.pending_writes``),
so the next file is read while they end. The committer calls ``settle(result)`` first: it
waits for them, and a write that failed makes the result the failed one the task would
have returned had it waited itself. A task run anywhere else (a pool worker, Ray) waits
for its writes before it returns, as before. At most two files' writes are outstanding:
the task waits for the previous file's before it returns.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import resource
import threading
import time
import traceback
from typing import Any, Iterator, Mapping

from ingest import atomic
from ingest.extract import extract
from ingest.extraction import Extraction
from ingest.recording import identity
from pipeline.version import __version__


@dataclasses.dataclass(frozen=True)
class PriorEntry:
    """The fields of an input's latest manifest entry that decide whether it changed."""

    sha256: str | None = None
    size_bytes: int | None = None
    mtime_ns: int | None = None
    status: str | None = None
    run_id: str | None = None
    errors: tuple[str, ...] = ()
    dpp_version: str | None = None
    map_sha256: str | None = None

    @classmethod
    def of(cls, entry: Mapping[str, Any] | None) -> "PriorEntry | None":
        """The prior of a manifest entry (a dict of the manifest log), or None."""
        if entry is None:
            return None
        names = [f.name for f in dataclasses.fields(cls)]
        values = {k: entry.get(k) for k in names}
        values["errors"] = tuple(values["errors"] or ())
        return cls(**values)


@dataclasses.dataclass(frozen=True)
class IngestTask:
    """One input of a batch: see the module docstring."""

    path: str
    dataset: str
    prior: PriorEntry | None = None
    topic_map: Any = None  # ingest.ros2.topicmap.TopicMap: the input is a ROS 2 bag
    moved: tuple[str, ...] = ()  # sha256 of missing runs with this input's size: hash before extracting


@dataclasses.dataclass
class FileResult(Extraction):
    """What one task produced (see the module docstring)."""

    kind: str = "extracted"  # "extracted" | "cached" | "moved"
    wall_s: float = 0.0
    cpu_s: float = 0.0
    peak_rss_mb: float = 0.0

    @classmethod
    def failed(cls, path: str, error: str) -> "FileResult":
        """A result with one error and nothing extracted."""
        return cls(path=path, size_bytes=0, mtime_ns=0, errors=[error])


_HERE = threading.local()  # .hand_over: tasks run on this thread hand their writes over; .previous


@contextlib.contextmanager
def handing_over_writes() -> Iterator[None]:
    """Tasks run on this thread within the block hand their Parquet writes over (see the
    module docstring); every result they return must go through ``settle``."""
    _HERE.hand_over, _HERE.previous = True, None
    try:
        yield
    finally:
        _HERE.hand_over, _HERE.previous = False, None


def settle(res: FileResult) -> FileResult:
    """The result once its handed-over writes have ended (see the module docstring): ``res``
    itself, or, when a write failed, the failed result of that error (its files removed)."""
    writes = res.pending_writes
    if writes is None:
        return res
    res.pending_writes = None
    try:
        writes.finish()
    except Exception as exc:  # what ingest_task says of an error raised by extract
        writes.discard()
        failed = _internal_error(res.path, exc)
        failed.wall_s, failed.cpu_s, failed.peak_rss_mb = res.wall_s, res.cpu_s, res.peak_rss_mb
        return failed
    return res


def _internal_error(path: str, exc: BaseException) -> FileResult:
    last = traceback.extract_tb(exc.__traceback__)[-1]
    return FileResult.failed(path, f"internal error {type(exc).__name__}: {exc} "
                                   f"({os.path.basename(last.filename)}:{last.lineno})")


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _unchanged(prior: PriorEntry | None, st: os.stat_result, map_sha: str | None) -> bool:
    return bool(prior and prior.sha256 and prior.size_bytes == st.st_size and prior.mtime_ns == st.st_mtime_ns
                and prior.dpp_version == __version__ and prior.map_sha256 == map_sha)


def ingest_task(task: IngestTask) -> FileResult:
    """Process one input (see the module docstring). Never raises for a bad file: an
    unreadable file, a broken contract or an internal error is the result's error."""
    t_start = time.perf_counter()
    cpu_start = _cpu_s()
    path, root, prior, topic_map = task.path, task.dataset, task.prior, task.topic_map
    map_sha = topic_map.sha256 if topic_map is not None else None
    try:
        try:
            st = os.stat(path)
        except OSError as exc:
            res = FileResult.failed(path, f"cannot read the file ({exc.strerror})")
            res.peak_rss_mb = _peak_rss_mb()
            return res
        if _unchanged(prior, st, map_sha):
            sha = identity.file_sha256(path)
            if sha == prior.sha256:
                return FileResult(kind="cached", path=path, size_bytes=st.st_size, mtime_ns=st.st_mtime_ns,
                                  sha256=sha, run_id=prior.run_id, status=prior.status,
                                  errors=list(prior.errors), wall_s=time.perf_counter() - t_start,
                                  peak_rss_mb=_peak_rss_mb())
        if task.moved and topic_map is None:  # the size of a run whose recording is missing: hash first
            sha = identity.file_sha256(path)
            if sha in task.moved:
                return FileResult(kind="moved", path=path, size_bytes=st.st_size, mtime_ns=st.st_mtime_ns,
                                  sha256=sha, run_id=identity.run_id(sha), status="ingested",
                                  wall_s=time.perf_counter() - t_start, cpu_s=_cpu_s() - cpu_start,
                                  peak_rss_mb=_peak_rss_mb())
        token = atomic.unique_token()
        if topic_map is not None:
            from ingest.ros2.extract import extract_ros2

            ext = extract_ros2(path, root, token, topic_map)
            ext.map_sha256 = map_sha
        else:
            ext = extract(path, root, token, hand_over_writes=getattr(_HERE, "hand_over", False))
        res = FileResult(**{f.name: getattr(ext, f.name) for f in dataclasses.fields(Extraction)})
        if ext.pending_writes is not None:
            res.pending_writes = ext.pending_writes
            previous, _HERE.previous = getattr(_HERE, "previous", None), ext.pending_writes
            if previous is not None:  # at most two files' writes outstanding (their errors stay for settle)
                previous.wait()
    except Exception as exc:  # a bug, or an I/O error of the dataset folder: never stop the batch
        res = _internal_error(path, exc)
    res.wall_s = time.perf_counter() - t_start
    res.cpu_s = _cpu_s() - cpu_start
    res.peak_rss_mb = _peak_rss_mb()
    return res


__all__ = ["FileResult", "IngestTask", "PriorEntry", "handing_over_writes", "ingest_task", "settle"]
