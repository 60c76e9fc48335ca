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


def _where(item: tuple[int, int]) -> tuple[int, int]:
    """(item, pid of the process that ran it); in the calling process (pid ``item[1]``) it
    takes 0.2 s, so the pool's workers finish starting while the caller works."""
    import os
    import time

    if os.getpid() == item[1]:
        time.sleep(0.2)
    return item[0], os.getpid()


def test_a_starting_pool_runs_the_first_tasks_in_the_caller_then_only_in_its_workers():
    import os

    from ingest.executors import LocalExecutor

    me = os.getpid()
    ex = LocalExecutor(2, starting_help=True)
    try:
        got = sorted(ex.run(_where, [(i, me) for i in range(50)]))
    finally:
        ex.close()
    assert [i for i, _ in got] == list(range(50)) and [r[0] for _, r in got] == list(range(50))
    pids = [r[1] for _, r in got]
    k = ex.ran_here
    assert 1 <= k < 50 and pids[:k] == [me] * k and me not in pids[k:]  # a prefix here, the rest in workers

