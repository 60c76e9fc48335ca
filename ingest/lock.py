"""The dataset's compaction lock: ingest sessions share it, dpp compact holds it alone."""

from __future__ import annotations

import fcntl
import os

from ingest.manifest import MANIFEST_DIR

COMPACT_LOCK = ".compact.lock"


class DatasetLock:
    """The dataset's compaction lock (``manifest/.compact.lock``, an flock): ingest sessions
    hold it shared (shards run together), ``dpp compact`` holds it exclusive, so a
    compaction never runs beside an ingest that could commit a new version of a run it is
    copying. ``acquire(block=False)`` returns False when it is held the other way."""

    def __init__(self, root: str, exclusive: bool) -> None:
        self.path = os.path.join(root, MANIFEST_DIR, COMPACT_LOCK)
        self.exclusive = exclusive
        self._f = None

    def acquire(self, block: bool = True) -> bool:
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        f = open(self.path, "a+")
        flags = (fcntl.LOCK_EX if self.exclusive else fcntl.LOCK_SH) | (0 if block else fcntl.LOCK_NB)
        try:
            fcntl.flock(f.fileno(), flags)
        except BlockingIOError:
            f.close()
            return False
        self._f = f
        return True

    def release(self) -> None:
        if self._f is not None:
            fcntl.flock(self._f.fileno(), fcntl.LOCK_UN)
            self._f.close()
            self._f = None

    def __enter__(self) -> DatasetLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


__all__ = ["COMPACT_LOCK", "DatasetLock"]
