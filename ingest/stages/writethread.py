"""The recording's writer on a thread of its own, so that the simulator's compiled loop
(which releases the GIL) runs while the previous segment is encoded and written.

``WriteThread`` runs calls one after another on one thread, in the order they were
submitted, at most ``depth`` of them waiting (``submit`` blocks beyond that, so memory
stays bounded). The first error stops the calls; ``submit`` and ``close`` raise it in the
caller's thread. The calls see their arguments after ``submit`` returns, so the caller
must not change them afterwards (a simulator segment is a copy; its images are not).
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Callable


class WriteThread:
    """Ordered calls on one background thread (see the module docstring)."""

    def __init__(self, depth: int = 4, name: str = "dpp-writer") -> None:
        self._work: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Queue fn(*args, **kwargs) after the calls submitted before it."""
        self._raise()
        self._work.put((fn, args, kwargs))

    def close(self) -> None:
        """Wait for every submitted call; raise the first error of one. Idempotent."""
        if self._thread.is_alive():
            self._work.put(None)
            self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def _loop(self) -> None:
        while True:
            item = self._work.get()
            if item is None:
                return
            if self._error is None:
                fn, args, kwargs = item
                try:
                    fn(*args, **kwargs)
                except BaseException as exc:  # handed to the caller's thread by submit/close
                    self._error = exc


__all__ = ["WriteThread"]
