"""The stage runner's parts: the per-run wrapper, the summary, the windowed submit loop."""
import dataclasses
import threading

import pytest

from ingest.executors import InlineExecutor, executor_for, windowed
from ingest.stages.runner import FAILED, OK, RunResult, RunTask, StageError, StageSummary, guarded
from pipeline.errors import ConfigError


def test_guarded_turns_a_bad_run_into_a_failed_result_and_times_every_run():
    task = RunTask("ds", "abc123")

    def ok(t, res):
        res.episodes, res.status = 3, OK
        res.skip_episode(2, "ball lost")

    def stage_error(t, res):
        res.frames = 7
        raise StageError(f"run {t.run_id}: no joint samples")

    def os_error(t, res):
        raise FileNotFoundError(2, "No such file or directory", "x.mcap")

    r = guarded(ok, task)
    assert (r.status, r.episodes, r.error, r.wall_s >= 0) == (OK, 3, "", True)
    assert [(e.run_id, e.episode, e.error) for e in r.episode_errors] == [("abc123", 2, "ball lost")]
    r = guarded(stage_error, task)
    assert (r.status, r.error, r.frames) == (FAILED, "run abc123: no joint samples", 7)
    r = guarded(os_error, task)
    assert r.status == FAILED and r.error.startswith("run abc123: ") and "x.mcap" in r.error
    with pytest.raises(ZeroDivisionError):  # a defect is not a bad run: it is not swallowed
        guarded(lambda t, res: 1 / 0, task)


def test_summary_counts_and_lines():
    s = StageSummary("estimate", "ds")
    a = RunResult("a", OK, episodes=2, frames=10, simulated_s=3.0, note="from blobs")
    a.skip_episode(1, "lost")
    for r in (a, RunResult("b", "skipped", episodes=4, simulated_s=9.0), RunResult("c", error="run c: bad")):
        s.add(r)
    assert (s.runs, s.done, s.skipped, s.episodes, s.frames, s.simulated_s, s.exit_code) == (3, 1, 1, 6, 10, 3.0, 1)
    assert s.lines() == ["run c: error: run c: bad", "run a episode 1: warning: skipped: lost",
                         "run a: note: from blobs"]
    d = s.to_dict()
    assert d["failed"] == [{"run_id": "c", "error": "run c: bad"}] and d["results"][0]["episode_errors"][0]["episode"] == 1


def test_windowed_keeps_at_most_window_items_in_flight_and_yields_each_once():
    in_flight, most = set(), [0]
    lock = threading.Lock()

    def submit(item):
        with lock:
            in_flight.add(item)
            most[0] = max(most[0], len(in_flight))
        return item

    def finished(handles):
        h = min(handles)  # one at a time, oldest first
        in_flight.discard(h)
        yield h, h * 10

    got = list(windowed(list(range(20)), 3, submit, finished))
    assert sorted(got) == [(i, i * 10) for i in range(20)] and most[0] == 3
    assert list(windowed([], 3, submit, finished)) == []


def test_executor_for_closes_what_it_made_and_leaves_a_given_one_open():
    closed = []

    @dataclasses.dataclass
    class Given(InlineExecutor):
        def close(self):
            closed.append("given")

    g = Given()
    with executor_for(g, 1) as ex:
        assert ex is g
    assert closed == []
    with executor_for("local", 1) as ex:
        assert isinstance(ex, InlineExecutor)
    with pytest.raises(ConfigError, match="--executor"):
        with executor_for("nope", 1):
            pass


_EX = None  # the executor under test, seen by a task run in this process only


def _where(item: tuple[int, int, str]) -> tuple[int, int, bool]:
    """(item, pid of the process that ran it, whether item 1 had started in a worker by the
    time this one ended). A worker marks each item it starts (a file in ``item[2]``). In the
    calling process (pid ``item[1]``) item 0 waits until a pool worker is warm (up to 300 s:
    a loaded machine) and then up to 20 s for item 1 to start in a worker."""
    import os
    import time

    i, caller, marks = item
    if os.getpid() != caller:
        open(os.path.join(marks, str(i)), "w").close()
        return i, os.getpid(), False
    t_end = time.monotonic() + 300
    while not _EX._warm() and time.monotonic() < t_end:
        time.sleep(0.01)
    t_end = time.monotonic() + 20
    while not os.path.exists(os.path.join(marks, "1")) and time.monotonic() < t_end:
        time.sleep(0.01)
    return i, os.getpid(), os.path.exists(os.path.join(marks, "1"))


def test_a_starting_pool_runs_the_first_task_in_the_caller_and_the_next_ones_at_once_in_its_workers(tmp_path):
    import os

    from ingest.executors import LocalExecutor

    global _EX
    me = os.getpid()
    ex = _EX = LocalExecutor(2, starting_help=True)
    try:
        got = sorted(ex.run(_where, [(i, me, str(tmp_path)) for i in range(50)]))
    finally:
        ex.close()
        _EX = None
    assert [i for i, _ in got] == list(range(50)) and [r[0] for _, r in got] == list(range(50))
    pids = [r[1] for _, r in got]
    assert ex.ran_here == 1 and pids[0] == me and me not in pids[1:]  # item 0 here; warm after it: none more
    assert got[0][1][2], "item 1 did not start in a worker while the caller ran item 0"


def _die_on(item: tuple[int, int, int]) -> int:
    """Item ``item[1]`` SIGKILLs the pool worker running it; every item takes 20 ms."""
    import os
    import signal
    import time

    i, bad, caller = item
    if i == bad and os.getpid() != caller:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.02)
    return i


def test_a_worker_killed_on_one_item_fails_that_item_only_and_the_rest_runs():
    import os

    from ingest.executors import LocalExecutor

    me = os.getpid()
    ex = LocalExecutor(2, window=4)  # fewer in flight than items: the pool is refilled after the death
    try:
        got = list(ex.run(_die_on, [(i, 5, me) for i in range(20)]))
    finally:
        ex.close()
    assert sorted(i for i, _ in got) == list(range(20))
    out = dict(got)
    assert type(out[5]).__name__ == "WorkerDied" and "died" in str(out[5]), out[5]
    assert [out[i] for i in range(20) if i != 5] == [i for i in range(20) if i != 5]
    assert ex.pools_replaced == 2  # after the death beside others, after the death alone


class _NoPrivateProcesses:
    """A pool seen without ``_processes`` and ``terminate_workers`` (a Python that changed them)."""

    def __init__(self, pool) -> None:
        self._inner = pool

    def __getattr__(self, name):
        if name in ("_processes", "terminate_workers"):
            raise AttributeError(name)
        return getattr(self._inner, name)


@pytest.mark.parametrize("hidden", [False, True])
def test_closing_a_starting_pool_stops_its_workers_and_never_raises(hidden):
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, starting_help=True)
    procs = list(ex._pool._processes.values())
    assert procs and not ex._warm()
    if hidden:
        ex._pool = _NoPrivateProcesses(ex._pool)
    ex.close()
    assert all(not p.is_alive() for p in procs)


def _log_buffered(folder: str) -> int:
    """Log one record through a MemoryHandler (flushed only by logging's shutdown) into a
    file of this process's own."""
    import logging
    import logging.handlers
    import os

    log = logging.getLogger("dpp.test.worker_exit")
    if not log.handlers:
        target = logging.FileHandler(os.path.join(folder, f"log.{os.getpid()}"))
        log.addHandler(logging.handlers.MemoryHandler(1000, target=target, flushOnClose=True))
        log.setLevel(logging.INFO)
        log.propagate = False
    log.info("from %d", os.getpid())
    return os.getpid()


@pytest.mark.parametrize("preload", [None, ("ingest.preload.ingest",)], ids=["spawned", "forked"])
def test_a_pool_workers_fast_exit_still_shuts_logging_down(tmp_path, preload):
    """A spawned worker's last words run from its exit handlers; a forkserver's child leaves by
    os._exit (no exit handlers), so its last words are a multiprocessing finalizer
    (ingest.executors._start_worker). Either way every worker's log is flushed."""
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, preload=preload)
    assert ex.forked == (preload is not None)
    try:
        pids = {pid for _, pid in ex.run(_log_buffered, [str(tmp_path)] * 4)}
    finally:
        ex.close()
    for pid in pids:
        assert (tmp_path / f"log.{pid}").read_text().count(f"from {pid}") >= 1


def _whose(item: tuple[int, int, float]) -> tuple[int, int, int]:
    """(item, pid, parent pid) after ``item[2]`` seconds of sleep."""
    import os
    import time

    time.sleep(item[2])
    return item[0], os.getpid(), os.getppid()


@pytest.mark.parametrize("help_", [False, True])
def test_a_forkserver_pool_runs_every_item_once_in_forked_workers_or_the_caller(help_):
    """A pool with a preload forks its workers from the forkserver (their parent is not the caller);
    with starting_help the caller runs items while the forkserver starts (its first submits wait for
    the preload, on a thread), and every item is yielded exactly once whichever process ran it."""
    import os

    from ingest.executors import LocalExecutor

    me = os.getpid()
    ex = LocalExecutor(2, starting_help=help_, preload=("ingest.preload.estimate",))
    try:
        got = sorted(ex.run(_whose, [(i, me, 0.05) for i in range(24)]))
    finally:
        ex.close()
    assert [i for i, _ in got] == list(range(24)) and [r[0] for _, r in got] == list(range(24))
    workers = {r[1] for _, r in got if r[1] != me}
    assert workers and all(r[2] != me for _, r in got if r[1] != me)  # forked by the forkserver
    here = sum(r[1] == me for _, r in got)
    assert here == ex.ran_here and (help_ or here == 0)


def test_closing_a_forkserver_pool_while_it_starts_never_raises():
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, starting_help=True, preload=("ingest.preload.estimate",))
    ex.close()  # the start cancelled (tests/test_pool_start.py: without waiting for the preload)
    assert ex._started.is_set() and not ex._starter.is_alive()


@pytest.mark.parametrize("platform", ["darwin", "win32"])
def test_a_pool_with_a_preload_spawns_its_workers_off_linux(monkeypatch, platform):
    """The forkserver is Linux's only (ingest.executors._forkserver_here): on macOS a fork of a
    process whose native libraries run threads can crash, and Windows has none; there a pool
    with a preload is a spawn pool, prestart does nothing, and every item runs once."""
    import os
    import sys

    from ingest import executors

    monkeypatch.setattr(sys, "platform", platform)
    assert not executors._forkserver_here()
    assert executors._context(("ingest.preload.estimate",)).get_start_method() == "spawn"
    executors.prestart_for(2, "local", ("ingest.preload.estimate",))  # a no-op, never raises
    if platform != "darwin":
        return  # multiprocessing's own spawn differs on Windows: not run under a faked platform
    me = os.getpid()
    ex = executors.LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        got = sorted(ex.run(_whose, [(i, me, 0.0) for i in range(6)]))
    finally:
        ex.close()
    assert not ex.forked
    assert [r[0] for _, r in got] == list(range(6))
    assert all(r[2] == me for _, r in got if r[1] != me)  # spawned by this process itself
