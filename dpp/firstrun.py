"""The first run after installing: numba compiles dpp's kernels (``cache=True``) and keeps
them where numba's default cache locator puts them: beside the sources in ``__pycache__``
when that folder is writable (a checkout, a virtual environment), else in the per-user
cache folder (e.g. ``~/.cache/numba`` on Linux), or in ``NUMBA_CACHE_DIR`` when set. Later
runs load them in well under a second.

While a kernel compiles, ``install`` shows it: one line on stderr ("compiling ..., first
run only") and, on a progress bar given to ``attach``, a postfix and a ticking elapsed
time, so the command does not look frozen at 0. The CLI installs it when stderr is a
terminal and --quiet/--json are not given, and passes the wish to worker processes
through the ``DPP_COMPILE_NOTICE`` environment variable (``worker_init``)."""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any

from ingest.executors import on_worker_start

ENV = "DPP_COMPILE_NOTICE"
MESSAGE = "compiling the numba kernels, first run only (a minute or so; cached for later runs)"
PACKAGES = ("pipeline", "ingest", "reports", "dpp")


class CompileWatch:
    """Counts and times numba compilations of dpp's own functions in this process."""

    def __init__(self, stream=None, announce: bool = True, prefix: str = "dpp") -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.announce = announce
        self.prefix = prefix
        self.compiled = 0
        self.seconds = 0.0
        self._depth = 0
        self._t0 = 0.0
        self._said = False
        self._bars: list[Any] = []
        self._lock = threading.Lock()

    @property
    def compiling(self) -> bool:
        return self._depth > 0

    def _ours(self, event) -> bool:
        disp = (getattr(event, "data", None) or {}).get("dispatcher")
        mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
        return mod.split(".", 1)[0] in PACKAGES

    def on_start(self, event) -> None:
        if not self._ours(event):
            return
        with self._lock:
            self._depth += 1
            if self._depth == 1:
                self._t0 = time.perf_counter()
            first = not self._said
            self._said = True
        if first and self.announce:
            self._say(f"{self.prefix}: {MESSAGE}")
        for bar in list(self._bars):
            bar.set_postfix_str("compiling, first run only", refresh=False)

    def on_end(self, event) -> None:
        if not self._ours(event):
            return
        with self._lock:
            self._depth -= 1
            self.compiled += 1
            if self._depth == 0:
                self.seconds += time.perf_counter() - self._t0
                done = True
            else:
                done = False
        if done:
            for bar in list(self._bars):
                bar.set_postfix_str("", refresh=False)

    def _say(self, line: str) -> None:
        try:
            from tqdm import tqdm

            tqdm.write(line, file=self.stream)
        except Exception:  # noqa: BLE001 - a notice must never break a command
            print(line, file=self.stream, flush=True)

    def attach(self, bar) -> "BarTicker":
        """Keep ``bar`` (a tqdm) alive while it waits: redraw it twice a second (elapsed
        time moves) and show "compiling" while a kernel compiles. Returns the ticker
        (close it with the bar)."""
        self._bars.append(bar)
        return BarTicker(bar, self)


class BarTicker:
    """A daemon thread redrawing a tqdm bar every ``period_s`` until closed."""

    def __init__(self, bar, watch: CompileWatch | None = None, period_s: float = 0.5) -> None:
        self.bar, self.watch = bar, watch
        self._stop = threading.Event()
        self._thread = None
        if not getattr(bar, "disable", True):
            self._thread = threading.Thread(target=self._run, args=(period_s,), name="dpp-bar-ticker", daemon=True)
            self._thread.start()

    def _run(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            try:
                self.bar.refresh()
            except Exception:  # noqa: BLE001 - the bar was closed meanwhile
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.watch is not None and self.bar in self.watch._bars:
            self.watch._bars.remove(self.bar)


def progress_bar(total: int, desc: str, unit: str, disable: bool, stream=None):
    """A tqdm bar on ``stream`` (stderr) that is redrawn while it waits and shows
    "compiling" during a compile in this process; its close() stops the redrawing."""
    from tqdm import tqdm

    class _Bar(tqdm):
        def close(self) -> None:
            ticker = getattr(self, "_dpp_ticker", None)
            if ticker is not None:
                self._dpp_ticker = None
                ticker.close()
            super().close()

    bar = _Bar(total=total, desc=desc, unit=unit, disable=disable, file=stream if stream is not None else sys.stderr)
    bar._dpp_ticker = _WATCH.attach(bar) if _WATCH is not None else BarTicker(bar)
    return bar


_WATCH: CompileWatch | None = None


def install(announce: bool = True, stream=None, prefix: str = "dpp") -> CompileWatch:
    """Register the watch with numba's event API in this process (once); returns it."""
    global _WATCH
    if _WATCH is None:
        from numba.core import event

        class _Listener(event.Listener):
            def on_start(self, ev) -> None:
                if _WATCH is not None:
                    _WATCH.on_start(ev)

            def on_end(self, ev) -> None:
                if _WATCH is not None:
                    _WATCH.on_end(ev)

        _WATCH = CompileWatch(stream, announce, prefix)
        event.register("numba:compile", _Listener())
    return _WATCH


def watch() -> CompileWatch | None:
    """The installed watch of this process, if any."""
    return _WATCH


def worker_init() -> None:
    """Process-pool initializer: announce compilations in a worker when the CLI asked for
    it (``DPP_COMPILE_NOTICE=1`` in the environment). Registered with
    ``ingest.executors.on_worker_start`` when this module is imported."""
    if os.environ.get(ENV) == "1":
        install(prefix=f"dpp (worker {os.getpid()})")


on_worker_start(worker_init)


__all__ = ["ENV", "MESSAGE", "CompileWatch", "BarTicker", "install", "progress_bar", "watch", "worker_init"]
