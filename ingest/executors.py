"""Executors for per-file tasks: in-process, a local process pool, or Ray.

Each executor runs ``fn(item)`` for every item and yields ``(index, result)`` as tasks
finish (any order), keeping at most ``window`` tasks in flight so that a list of a
million inputs never becomes a million pending futures. When a task's process dies
(a crash, out of memory) the result is the exception instead. ``fn`` must be a module-level
function and items and results picklable (paths and records, never file contents).
``on_worker_start(fn)`` registers a module-level function that every new pool worker runs
first (the CLI registers its first-run compile notice, ``dpp.firstrun``, this way, so this
layer imports nothing above it).

- ``InlineExecutor``: runs in the calling process (one worker, no start-up cost).
- ``LocalExecutor(workers)``: ``concurrent.futures.ProcessPoolExecutor`` with the spawn
  start method (no inherited state: the same task code path as Ray). With
  ``preload=(module, ...)`` (``dpp ingest``, ``dpp estimate``, ``dpp relabel``) the workers are
  forked instead, on Linux (``_forkserver_here``; elsewhere a spawn pool), from a forkserver (a fresh interpreter, started once per process, that
  imports those modules first: ``ingest.preload.*``, which import the stage's code and load
  its compiled kernels' cache), so that start-up (1.1-1.8 s of CPU a worker here) is paid once
  for all workers instead of once in each, and a worker is warm the moment it is forked; the
  forkserver has no inherited state either (it is not a fork of the caller) and runs no Python
  thread (the idle thread pools its imports create, OpenBLAS's and jemalloc's, have fork
  handlers), and a task's code path is the spawn pool's. With
  ``starting_help=True`` (``dpp ingest``) the pool's workers are started at once, each
  running ``warm_up`` (the imports and the compiled kernels' cache: 1.5-2 s of CPU a
  process on this machine), and until the first of them is warm the calling process runs
  the tasks itself, in order; from then on every task goes to the workers. A cold batch
  then starts at once, and a batch shorter than the start-up never waits for it; results
  are the task's whichever process ran it (the driver commits them in input order). When the
  caller has run every task (or there was none) before a forkserver pool has forked a worker,
  ``run`` and ``close`` do not wait for the forkserver's preload either: the start is cancelled
  and the forkserver killed while it is in its preload (one that forked a worker for any pool of the
  process is kept: ``LocalExecutor._cancel_start``). A pool worker leaves when the
  process that started its pool dies (``_watch_driver``), and the forkserver, started from the
  main thread, dies with it too, also in its preload (``ingest.preload.driver``: ``PR_SET_PDEATHSIG``),
  which ignores Ctrl-C (the caller's to handle: ``dpp`` prints "interrupted"). So does every pool
  worker (``_ignore_ctrl_c``): a ``close`` during the caller's KeyboardInterrupt stops the workers rather
  than waiting for their tasks (uncommitted work, as after a kill -9), and no worker prints a traceback.
- ``RayExecutor(workers, address)``: the same function as a Ray remote task.
  ``address=None`` starts a local Ray with ``num_cpus=workers`` unless RAY_ADDRESS names
  a cluster; otherwise ``ray.init(address=...)`` joins that cluster (the nodes need dpp
  installed and the inputs and dataset on a shared file system).
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import contextlib
import itertools
import multiprocessing
import multiprocessing.util
import os
import sys
import threading
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Sequence

from pipeline.errors import ConfigError

EXECUTORS = ("local", "ray")

_WORKER_START: list[Callable[[], None]] = []


def on_worker_start(fn: Callable[[], None]) -> None:
    """Have every process-pool worker started from now on run ``fn()`` first (``fn`` must
    be a module-level function: it is pickled to the worker by reference)."""
    if fn not in _WORKER_START:
        _WORKER_START.append(fn)


def _start_worker(fns: tuple[Callable[[], None], ...], forked: bool = False) -> None:
    if forked:
        # a forkserver's child never runs the exit handlers (it leaves by os._exit after its bootstrap,
        # which runs multiprocessing's finalizers): the same last words through a finalizer
        multiprocessing.util.Finalize(None, _last_words, exitpriority=-100)
    else:
        atexit.register(_exit_now)  # registered first, so it runs last of the worker's exit handlers
    _ignore_ctrl_c()  # (a forked one inherits that from its forkserver already: ingest.preload.driver)
    _watch_driver()
    for fn in fns:
        fn()


def _ignore_ctrl_c() -> None:
    """A pool worker ignores SIGINT: a terminal's Ctrl-C reaches every process of the group, and it is the
    driver's to handle (``dpp`` prints "interrupted"). A worker that took it raised KeyboardInterrupt in its
    task or, idle, printed its traceback; the driver's ``LocalExecutor.close`` during a KeyboardInterrupt
    stops the workers instead of waiting for their tasks. Never raises."""
    with contextlib.suppress(Exception):
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _watch_driver() -> None:
    """A pool worker leaves the moment the process that started its pool (the driver) dies, killed
    -9 say: a daemon thread waits on multiprocessing's sentinel of the parent (a pipe whose only
    write end the driver holds, for a forked worker as for a spawned one: it reads as closed when
    the driver is gone) and then ends the process. Without it a worker waits for its next task
    forever (its task queue's write end is its own too), and a forked worker keeps the forkserver
    alive (every worker holds the forkserver's alive pipe). What the worker was doing is the
    driver's uncommitted work, as after a kill -9 of the process group. Never raises."""
    try:
        parent = multiprocessing.parent_process()
        if parent is None:
            return
        threading.Thread(target=_exit_with, args=(parent,), name="dpp-driver-watch", daemon=True).start()
    except Exception:  # noqa: BLE001 (a worker without the watch is a worker as before)
        pass


def _exit_with(parent: Any) -> None:
    parent.join()  # returns when the sentinel's pipe is closed: the driver has exited
    os._exit(1)


def _last_words() -> None:
    """``logging.shutdown`` and the standard streams flushed (a worker's exit; never raises)."""
    logging = sys.modules.get("logging")
    if logging is not None:
        with contextlib.suppress(Exception):
            logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            if stream is not None:
                stream.flush()


def _context(preload: Sequence[str] | None) -> Any:
    """The multiprocessing context of a pool: spawn, or with ``preload`` a forkserver that imports
    those modules before it forks any worker (where the platform has one; else spawn). The forkserver
    is one per process, started by the first pool that uses it: its preload list is that pool's (a
    later pool with other modules gets workers that import the rest themselves, the same code)."""
    if preload is None or not _forkserver_here():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    if _forkserver_pid() is None:  # not started yet
        ctx.set_forkserver_preload([DRIVER_PRELOAD, *(m for m in preload if m != DRIVER_PRELOAD)])
    return ctx


DRIVER_PRELOAD = "ingest.preload.driver"  # a forkserver's first import: it ignores Ctrl-C, dies with its driver
# this process's forkserver known to be past its preload, (pid, listener address), or None: it has forked a
# worker (recorded when a forked pool's submit returned: it returns once the worker is forked); _cancel_start
# keeps it. One record, as a process has one forkserver at a time: a later one replaces it, and the address
# (a new temporary name for every forkserver started) tells a forkserver that got a dead one's pid from it
_PAST_PRELOAD: tuple[int, Any] | None = None


def _ensure_forkserver() -> None:
    """Start this process's forkserver now unless it runs (``multiprocessing.forkserver.ensure_running``,
    from this thread). Started from the main thread, the forkserver has the kernel kill it when
    this process dies (``PR_SET_PDEATHSIG``, ingest.preload.driver, which sets it only when the driver's
    main thread is its parent: that signal follows the thread that started the child, and only the main
    thread lives as long as the process). Started from another thread it leaves as multiprocessing's
    does: when the driver and every worker are gone, once its preload is done."""
    from multiprocessing import forkserver

    forkserver.ensure_running()


def _mark_past_preload() -> None:
    """Record this process's forkserver as past its preload (call it after a forked pool's submit returned)."""
    global _PAST_PRELOAD
    key = _forkserver_key()
    if key is not None:
        _PAST_PRELOAD = key


def _past_preload() -> bool:
    """Whether this process's forkserver (the one running now) is the one recorded past its preload."""
    key = _forkserver_key()
    return key is not None and key == _PAST_PRELOAD


def _forkserver_key() -> tuple[int, Any] | None:
    """(pid, listener address) of this process's forkserver, None before it is started."""
    from multiprocessing import forkserver

    pid = _forkserver_pid()
    return None if pid is None else (pid, getattr(forkserver._forkserver, "_forkserver_address", None))


def _forkserver_pid() -> int | None:
    """This process's forkserver's pid (multiprocessing's record), None before it is started."""
    from multiprocessing import forkserver

    return getattr(forkserver._forkserver, "_forkserver_pid", None)


def _has_children(pid: int) -> bool:
    """Whether process ``pid`` has a child (Linux's /proc; True when it cannot be told)."""
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return bool(f.read().split())
    except OSError:
        pass
    try:
        for name in os.listdir("/proc"):
            if name.isdigit():
                with contextlib.suppress(OSError, IndexError, ValueError):
                    with open(f"/proc/{name}/stat") as f:
                        if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                            return True
        return False
    except OSError:
        return True


def _stop_forkserver() -> None:
    """Kill this process's forkserver (in its preload, say: multiprocessing's own stop waits for the
    preload) and reap it, leaving multiprocessing's record of it as before its start, so that a later
    pool starts a new one; never raises (with a Python whose private fields differ, nothing is done and
    the forkserver leaves when this process does)."""
    try:
        import signal
        from multiprocessing import forkserver

        fs = forkserver._forkserver
        with fs._lock:
            pid = fs._forkserver_pid
            if pid is None:
                return
            alive, address = fs._forkserver_alive_fd, fs._forkserver_address  # (read first: fields that differ,
            # nothing done)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
            _forget_forkserver(fs, pid, alive, address)
    except Exception:  # noqa: BLE001
        pass


def _forget_forkserver(fs: Any, pid: int, alive: int | None, address: Any) -> None:
    """multiprocessing's record of a forkserver that is gone (reaped) reset as before its start, and its
    listener's socket file removed, as multiprocessing's own stop does (else one is left in the process's
    temporary folder, until its exit, for every forkserver killed in its preload)."""
    global _PAST_PRELOAD
    if _PAST_PRELOAD is not None and _PAST_PRELOAD[0] == pid:
        _PAST_PRELOAD = None
    fs._forkserver_pid = fs._forkserver_alive_fd = fs._forkserver_address = None
    if alive is not None:
        with contextlib.suppress(OSError):
            os.close(alive)
    if isinstance(address, str) and address and not multiprocessing.util.is_abstract_socket_namespace(address):
        with contextlib.suppress(OSError):
            os.unlink(address)


def _reap_dead_forkserver(timeout: float = 1.0) -> None:
    """This process's forkserver, if it has died (a preload that raised, say), reaped within ``timeout``
    seconds and multiprocessing's record of it reset (else it stays a zombie until the next pool's
    start); a live one is left alone. Never raises."""
    try:
        import time
        from multiprocessing import forkserver

        fs = forkserver._forkserver
        deadline = time.monotonic() + timeout
        while True:
            with fs._lock:
                pid = fs._forkserver_pid
                if pid is None:
                    return
                alive, address = fs._forkserver_alive_fd, fs._forkserver_address
                try:
                    gone = os.waitpid(pid, os.WNOHANG)[0] == pid
                except ChildProcessError:
                    gone = True
                if gone:
                    _forget_forkserver(fs, pid, alive, address)
                    return
            if time.monotonic() >= deadline:
                return
            time.sleep(0.02)
    except Exception:  # noqa: BLE001
        pass


def _forkserver_here() -> bool:
    """A forkserver is used on Linux only: elsewhere it may be missing (Windows), and on macOS a
    child forked from a process that has imported numpy, numba and pyarrow (whose native threads
    run) can crash, which is why CPython's default there is spawn."""
    return sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods()


def prestart_for(workers: int, executor: str, preload: Sequence[str]) -> None:
    """``prestart(preload)`` when the command will run a local pool (``executor`` "local" and
    ``workers`` > 1): the one check the CLI's commands share."""
    if executor == "local" and workers > 1:
        prestart(preload)


def prestart(preload: Sequence[str]) -> None:
    """Start this process's forkserver now with ``preload`` (``_context``), so that its imports run
    beside the caller's own (a ``dpp`` command calls it before it imports its stage); a no-op where
    there is no forkserver or one is already running. Never raises (the pool starts it otherwise)."""
    try:
        if _forkserver_here():
            _context(preload)
            _ensure_forkserver()
    except Exception:  # noqa: BLE001
        pass


def _exit_now() -> None:
    """A pool worker's exit without the interpreter's teardown of its modules (numba,
    pyarrow: 0.3-1.5 s a worker on this machine, paid at the end of every pooled batch).
    Exit handlers run last-registered first, so those registered after this one (pyarrow's,
    llvmlite's and numba's, weakref.finalize's) still run before it; those registered
    before it would not run after ``os._exit``: of them ``logging.shutdown`` (logging is
    imported by concurrent.futures) is called here, and the standard streams are flushed
    (lines printed by later handlers); multiprocessing's own handler has already run in the
    worker's bootstrap. The pool lets a worker exit only after it has sent every result
    through its pipe, and a task closes every file it wrote before it returns."""
    _last_words()
    os._exit(0)


def windowed(items: Sequence[Any], window: int, submit: Callable[[Any], Any],
             finished: Callable[[list[Any]], Iterator[tuple[Any, Any]]]) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, outcome)`` of every item as it finishes, with at most ``window``
    submitted and not yet finished: ``submit(item)`` returns a handle (a future, a Ray
    reference), ``finished(handles)`` waits for at least one and yields ``(handle,
    outcome)`` of those done (outcome: the result, or the exception of a dead worker)."""
    pending: dict[Any, int] = {}
    it = iter(enumerate(items))
    while True:
        for i, item in itertools.islice(it, max(window - len(pending), 0)):
            pending[submit(item)] = i
        if not pending:
            return
        for handle, outcome in finished(list(pending)):
            yield pending.pop(handle), outcome


class InlineExecutor:
    workers = 1

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for i, item in enumerate(items):
            yield i, fn(item)

    def close(self) -> None:
        pass


class WorkerDied(Exception):
    """The outcome of an item whose pool worker died while it ran the item alone (killed,
    out of memory, a crash in compiled code): it was retried in a new pool after a first
    death, so it is this item's, not a neighbour's."""


def _stop_workers(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a pool's workers now (SIGTERM): ``terminate_workers`` (Python 3.14+), else the pool's private
    ``_processes``, looked up defensively; never raises (at worst ``shutdown`` then waits for them)."""
    try:
        stop = getattr(pool, "terminate_workers", None)
        if callable(stop):
            stop()
            return
        procs = getattr(pool, "_processes", None)
        for proc in list((procs or {}).values()):
            proc.terminate()
    except Exception:  # noqa: BLE001 (a private structure that changed: waiting is the fallback)
        pass


class LocalExecutor:
    def __init__(self, workers: int, window: int | None = None, starting_help: bool = False,
                 preload: Sequence[str] | None = None) -> None:
        self.workers = workers
        self.window = window or 4 * workers
        self._ctx = _context(preload)
        self.forked = self._ctx.get_start_method() == "forkserver"
        self.ran_here = 0  # tasks this process ran while the workers started
        self.retried = 0  # items retried alone in a new pool after a worker died beside them
        self.pools_replaced = 0
        self._starting: list[cf.Future] = []
        self._started = threading.Event()  # the pool exists and its first workers are forked
        self._cancel = threading.Event()  # close() came before the start ended: the starter gives up
        self._starter: threading.Thread | None = None
        if self.forked:
            with contextlib.suppress(Exception):  # (else the pool's first submit starts it)
                _ensure_forkserver()  # from this thread (the main one: it dies with this process)
        if starting_help and self.forked:
            # a forkserver pool's first submits wait for the forkserver's imports (its preload): made on a
            # thread, so that the caller runs tasks meanwhile; see the module docstring
            self._pool: Any = None
            self._starter = threading.Thread(target=self._start, name="dpp-pool-start", daemon=True)
            self._starter.start()
        else:
            self._pool = self._new_pool()
            # one warm-up per worker (submitting them starts every worker now); see the module docstring
            self._starting = [self._pool.submit(warm_up, 0.0) for _ in range(workers)] if starting_help else []
            self._started.set()

    def _start(self) -> None:
        """The starter thread: the pool and one readiness task per worker (a forked worker is warm
        at once: the task only says it is there); the started event is set whatever happens. When
        close() cancels the start (the forkserver killed in its preload: the submit waiting for it
        fails), it ends with what it has, and no spawn pool."""
        pool, starting = None, []
        try:
            pool = self._new_pool()
            for _ in range(self.workers):
                if self._cancel.is_set():
                    break
                starting.append(pool.submit(os.getpid))
                _mark_past_preload()
        except BrokenProcessPool:
            pass  # the run loop finds the pool broken and replaces it
        except Exception:  # noqa: BLE001 (the forkserver could not fork a worker: a spawn pool, the same tasks)
            if not self._cancel.is_set():
                if pool is not None:
                    with contextlib.suppress(Exception):
                        pool.shutdown(wait=False, cancel_futures=True)
                _reap_dead_forkserver()  # (one whose preload raised died: no zombie left)
                self._ctx, self.forked = multiprocessing.get_context("spawn"), False
                pool = self._new_pool()
                starting = [pool.submit(warm_up, 0.0) for _ in range(self.workers)]
        finally:
            if pool is None and not self._cancel.is_set():
                pool = self._new_pool()
            self._pool, self._starting = pool, starting
            self._started.set()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx,
                                      initializer=_start_worker, initargs=(tuple(_WORKER_START), self.forked))

    def _replace_pool(self) -> None:
        """A new pool for a broken one (the old one's processes are gone when this returns)."""
        self._starting = []  # the new pool's workers start cold; the caller does not help them
        with contextlib.suppress(Exception):
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool()
        self.pools_replaced += 1

    def _warm(self) -> bool:
        if not self._started.is_set():
            return False
        if self._starting and any(f.done() for f in self._starting):
            self._starting = []
        return not self._starting

    def _alone(self, fn: Callable[[Any], Any], item: Any) -> Any:
        """``fn(item)`` as the only task of the pool: its outcome, or WorkerDied if the worker
        died running it (the pool is then replaced)."""
        for _ in range(2):  # a pool found broken at submit died idle: not this item's doing, once more
            try:
                fut = self._pool.submit(fn, item)
            except BrokenProcessPool:
                self._replace_pool()
                continue
            exc = fut.exception()
            if isinstance(exc, BrokenProcessPool):
                self._replace_pool()
                return WorkerDied(f"its worker process died while ingesting it alone, after a first death "
                                  f"beside it (killed, out of memory, or a crash: {exc})")
            return fut.result() if exc is None else exc
        return WorkerDied("no new pool worker could be started for it")

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, outcome)`` of every item (see the module docstring). While no worker
        is warm the caller runs the next unsubmitted item itself, with ``workers`` items
        submitted to the pool beside it (a forkserver pool still starting: submitted by a thread
        the moment its workers are forked); then up to ``window`` items are in the pool. When a
        worker dies the pool is broken: every item then in flight is retried alone in a new
        pool, so only the item whose worker dies again gets WorkerDied; the rest go on."""
        if self._cancel.is_set():
            raise RuntimeError("LocalExecutor.run after close(): the executor runs no more items")
        n = len(items)
        pending: dict[cf.Future, int] = {}
        suspects: list[int] = []  # in flight when the pool broke
        state = {"next": 0, "broken": False}
        lock = threading.Lock()  # state and pending, shared with the feeder thread below

        def closed_meanwhile(feeder: bool) -> None:
            # the feeder thread of a run the caller left just stops; the caller's own thread must not
            # end its run with items neither run nor reported
            if not feeder:
                raise RuntimeError(f"LocalExecutor.run: the executor was closed during the run, with "
                                   f"{n - state['next']} of {n} items not submitted")

        def submit_upto(limit: int, feeder: bool = False) -> None:  # with the lock held, the pool started
            while not state["broken"] and state["next"] < n and len(pending) < limit:
                if self._cancel.is_set():  # closed
                    closed_meanwhile(feeder)
                    return
                try:
                    fut = self._pool.submit(fn, items[state["next"]])
                except BrokenProcessPool:
                    state["broken"] = True
                    return
                except RuntimeError:
                    if self._cancel.is_set():  # shut down by close() meanwhile (the same)
                        closed_meanwhile(feeder)
                        return
                    raise  # anything else ("can't start new thread"): the caller's error, never items dropped
                if self.forked:
                    _mark_past_preload()
                pending[fut] = state["next"]
                state["next"] += 1

        def collect(futures: Any) -> list[tuple[int, Any]]:
            out = []
            for fut in futures:
                with lock:
                    i = pending.pop(fut)
                exc = fut.exception()
                if isinstance(exc, BrokenProcessPool):
                    suspects.append(i)
                    state["broken"] = True
                else:
                    out.append((i, fut.result() if exc is None else exc))
            return out

        def snapshot() -> list[cf.Future]:
            with lock:
                return list(pending)

        def feed_when_started() -> None:
            self._started.wait()
            with lock, contextlib.suppress(Exception):
                # (a submit that fails here takes no item: the caller then runs the next items or submits
                # them itself, and meets the error there)
                submit_upto(self.workers, feeder=True)

        if not self._started.is_set():
            threading.Thread(target=feed_when_started, name="dpp-pool-feed", daemon=True).start()

        def run_all() -> Iterator[tuple[int, Any]]:
            while True:
                if state["broken"]:
                    # a broken pool fails its pending futures at once
                    yield from collect(cf.wait(snapshot()).done)
                    self._replace_pool()
                    for i in sorted(suspects):
                        self.retried += 1
                        yield i, self._alone(fn, items[i])
                    suspects.clear()
                    state["broken"] = False
                    continue
                if state["next"] < n and not self._warm():
                    with lock:
                        i = state["next"]  # the caller's, with the next ones in the pool at once
                        if i >= n:
                            continue
                        state["next"] += 1
                        if self._started.is_set():
                            submit_upto(self.workers)
                    self.ran_here += 1
                    out = fn(items[i])
                    yield i, out
                    yield from collect([f for f in snapshot() if f.done()])
                    continue
                if not self._started.is_set():
                    # every item taken, the pool still starting: nothing is in the pool (only a started pool
                    # is given items), so the batch is done without it; close() cancels its start
                    with lock:
                        if state["next"] >= n and not pending:
                            return
                    self._started.wait()
                with lock:
                    submit_upto(self.window)
                if state["broken"]:
                    continue
                futures = snapshot()
                if not futures:
                    return
                done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
                yield from collect(done)

        return run_all()

    def close(self) -> None:
        """Stop the pool; never raises (it runs after the batch's files are committed). A forkserver pool
        whose start has not ended (the caller ran every item, or there were none) does not wait for the
        forkserver's preload: the start is cancelled and the forkserver, which has then forked no
        worker, killed (a later pool starts a new one); see ``_cancel_start``.

        Called while a KeyboardInterrupt is on its way out (a Ctrl-C: in a ``finally`` or an ``except``
        block, ``sys.exc_info``), or interrupted itself, it stops the workers (they ignore Ctrl-C,
        ``_ignore_ctrl_c``) instead of waiting for their tasks: what they were doing is uncommitted work,
        as after a kill -9 (every write is atomic), and the interrupt goes on."""
        interrupted = isinstance(sys.exc_info()[1], KeyboardInterrupt)
        self._cancel.set()  # (closed: a later run raises)
        try:
            self._close(interrupted)
        except KeyboardInterrupt:  # a Ctrl-C during the close: the workers stopped all the same
            with contextlib.suppress(BaseException):
                self._close(True)
            raise
        except Exception:  # noqa: BLE001
            pass

    def _close(self, interrupted: bool) -> None:
        if self._starter is not None:
            self._cancel_start()
        if self._pool is None:
            return
        if interrupted or (self._starting and not self._warm()):
            # interrupted, or no worker is warm yet (all they ever ran is their warm-up, the imports): the
            # workers are stopped rather than waited for
            _stop_workers(self._pool)
        self._pool.shutdown(wait=True, cancel_futures=True)

    def _cancel_start(self) -> None:
        """End the starter thread: at once when it is done; else, while the pool is not started, the
        forkserver is killed (its preload is what the starter waits for: the submit fails and the thread
        ends), every 50 ms while the thread lives (a forkserver it started anew meanwhile goes the same
        way). A forkserver that has forked any worker (of any pool of this process: ``_past_preload``, or
        it has a child now) is past its preload and is kept, warm for a later pool: the start then ends
        in a moment and the pool is stopped as a started one."""
        self._cancel.set()
        while self._starter is not None and self._starter.is_alive():
            if not self._started.is_set():
                pid = _forkserver_pid()
                if pid is not None and not _past_preload() and not _has_children(pid):
                    _stop_forkserver()
            self._starter.join(0.05)


class RayExecutor:
    def __init__(self, workers: int, address: str | None = None, window: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray: Ray is not installed (pip install 'dpp[ray]', or make setup)") from None
        self._ray = ray
        self.workers = workers
        self.window = window or 4 * workers
        self._owns = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address or os.environ.get("RAY_ADDRESS"):
                ray.init(address=address or os.environ["RAY_ADDRESS"], **kwargs)
            else:
                # a private local instance; the project folder on the workers' import path
                root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
                env = {"env_vars": {"PYTHONPATH": os.pathsep.join(
                    p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}}
                ray.init(num_cpus=workers, runtime_env=env, **kwargs)
            self._owns = True

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)

        def finished(refs: list[Any]) -> Iterator[tuple[Any, Any]]:
            ready, _ = ray.wait(refs, num_returns=1)
            for ref in ready:
                try:
                    out = ray.get(ref)
                except Exception as exc:  # the task's worker died (e.g. out of memory)
                    out = exc
                yield ref, out

        return windowed(items, self.window, remote.remote, finished)

    def close(self) -> None:
        if self._owns:
            self._ray.shutdown()


def warm_up(delay_s: float = 0.3) -> int:
    """A task that imports the ingest code, loads the compiled chunk kernels' cache and
    waits ``delay_s`` seconds: run one per worker to start a pool before timing it.
    Returns the worker's pid."""
    import time

    import numpy as np
    import pyarrow as pa

    import ingest.filetask  # noqa: F401  (the imports are the point)
    from ingest.recording.chunkkernel import index_chunk
    from ingest.recording.chunksplit import split_chunk

    pa.array(np.zeros(1))  # pyarrow imports pandas on its first conversion from numpy
    index_chunk(np.frombuffer(b"", np.uint8))  # numba's first dispatch (the type of a chunk's bytes)
    e = np.zeros(0, np.int64)
    split_chunk(e, e, e, e, np.zeros(1, np.int16), e, 0, 0, 0, 0)  # (the types ingest.chunkpath gives it)

    time.sleep(delay_s)
    return os.getpid()


@contextlib.contextmanager
def executor_for(executor: Any, workers: int, address: str | None = None, starting_help: bool = False,
                 preload: Sequence[str] | None = None) -> Iterator[Any]:
    """The executor to run a batch on: for ``--executor`` text a new one (``make_executor``),
    closed at the end; an executor object is used as it is and left open for its owner."""
    if not isinstance(executor, str):
        yield executor
        return
    ex = make_executor(executor, workers, address, starting_help, preload)
    try:
        yield ex
    finally:
        ex.close()


def check_executor_args(kind: str, workers: int, address: str | None = None) -> None:
    """ConfigError for an ``--executor``, ``--workers`` and ``--ray-address`` that ``make_executor``
    refuses: checked by a stage before it knows whether it needs an executor at all (the same command
    line is refused whatever the dataset holds)."""
    if kind not in EXECUTORS:
        raise ConfigError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {kind!r}")
    if workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {workers}")
    if kind != "ray" and address:
        raise ConfigError("--ray-address is only used with --executor ray")


def make_executor(kind: str, workers: int, address: str | None = None, starting_help: bool = False,
                  preload: Sequence[str] | None = None):
    """The executor for ``--executor kind`` with ``workers`` workers (ConfigError if unknown);
    ``starting_help``: a local pool's caller runs tasks while its workers start; ``preload``: a local
    pool's workers forked from a forkserver that imported these modules (LocalExecutor)."""
    check_executor_args(kind, workers, address)
    if kind == "ray":
        return RayExecutor(workers, address)
    return InlineExecutor() if workers == 1 else LocalExecutor(workers, starting_help=starting_help, preload=preload)


__all__ = ["EXECUTORS", "InlineExecutor", "LocalExecutor", "RayExecutor", "WorkerDied", "check_executor_args",
           "executor_for", "make_executor",
           "prestart", "warm_up",
           "windowed"]
