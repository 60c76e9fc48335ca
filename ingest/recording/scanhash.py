"""The scanner's hashing thread: SHA-256 of the whole file and CRC32 of its data section.

hashlib and ingest.recording.crc release the GIL, so hashing in a helper thread overlaps the parsing;
the scanner feeds every record's bytes as it reads them.
"""

from __future__ import annotations

import hashlib
import queue
import threading

from ingest.recording.crc import crc32 as _crc32


class Hasher:
    """SHA-256 of every byte fed and CRC32 of the bytes fed with ``crc=True``, computed in
    a helper thread (hashlib and the CRC release the GIL, so this overlaps the parsing). At
    most ``depth`` records wait in its queue."""

    BATCH_BYTES = 2 << 20  # bytes handed over at a time: few thread switches, a short wait at the end

    def __init__(self, depth: int = 8) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._batch: list = []
        self._batch_bytes = 0
        self._sha = hashlib.sha256()
        self._crc = 0
        self._hex: str | None = None
        self._thread = threading.Thread(target=self._run, name="dpp-scan-hash", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        update, crc32 = self._sha.update, _crc32
        crc = 0
        get = self._queue.get
        while True:
            item = get()
            if item is None:
                break
            if type(item) is threading.Event:  # a request for the CRC so far
                self._crc = crc
                item.set()
                continue
            for head, head_crc, body, body_crc in item:
                update(head)
                if head_crc:
                    crc = crc32(head, crc)
                if body:
                    update(body)
                    if body_crc:
                        crc = crc32(body, crc)
        self._crc = crc

    def feed(self, head: bytes, head_crc: bool, body: bytes = b"", body_crc: bool = False) -> None:
        self._batch.append((head, head_crc, body, body_crc))
        self._batch_bytes += len(body) + len(head)
        if self._batch_bytes >= self.BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if self._batch:
            self._queue.put(self._batch)
            self._batch = []
            self._batch_bytes = 0

    def crc(self) -> int:
        """The CRC32 of every crc=True byte fed so far (waits for the thread)."""
        self._flush()
        done = threading.Event()
        self._queue.put(done)
        done.wait()
        return self._crc

    def finish(self) -> str:
        """Stop the thread; returns the hex SHA-256 (idempotent)."""
        if self._hex is None:
            self._flush()
            self._queue.put(None)
            self._thread.join()
            self._hex = self._sha.hexdigest()
        return self._hex
