"""The forkserver pool's start and its processes' lives (ingest.executors, ingest.preload.driver; issue 13,
session 19): a batch the caller finishes before the pool has started (or an empty one) ends without waiting
for the forkserver's preload, and leaves no process; a kill -9 of the driver alone (not its process group)
takes its forkserver and workers with it, also in the preload; a Ctrl-C in the preload gives the CLI's
"interrupted" (exit 130) and no traceback. The slow preload used here (a module that sleeps 30 s after
the real one) makes "did not wait" and "left at once" exact: the bounds are a third of it.

Linux only (the forkserver is used there only). Processes are found in /proc (parent pids), a zombie
counting as gone."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SLOW_S = 30.0
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the forkserver pool is Linux's only")


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, None when it does not exist."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return fields[0], int(fields[1])
    except (OSError, IndexError, ValueError):
        return None


def _alive(pid: int) -> bool:
    s = _stat(pid)
    return s is not None and s[0] not in ("Z", "X")


def _descendants(pid: int) -> set[int]:
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            s = _stat(int(name))
            if s is not None:
                parent[int(name)] = s[1]
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in out]
        out.update(kids)
        todo += kids
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _wait_gone(pids: set[int], timeout: float) -> set[int]:
    """The pids still alive after up to ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    left = {p for p in pids if _alive(p)}
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = {p for p in left if _alive(p)}
    return left


def _kill_all(pids: set[int]) -> None:
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass


def _stop_forkserver() -> None:
    """This process's forkserver, if any, killed, reaped and forgotten (multiprocessing's own _stop)."""
    from multiprocessing import forkserver

    fs = forkserver._forkserver
    pid = fs._forkserver_pid
    if pid is not None:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
        fs._stop()  # (reaps it and clears multiprocessing's record of it)


@pytest.fixture
def fresh_forkserver():
    """This process's forkserver, if any, stopped before and after the test (a forkserver is one per
    process: its preload is the first pool's)."""
    _stop_forkserver()
    yield
    _stop_forkserver()


def _fs_pid() -> int | None:
    from multiprocessing import forkserver

    return forkserver._forkserver._forkserver_pid


@pytest.fixture
def slow_preload(tmp_path, monkeypatch, fresh_forkserver) -> str:
    """The name of a preload module (importable here and in a forkserver started from here) that
    imports dpp ingest's preload and then sleeps SLOW_S seconds (or DPP_TEST_SLOW_S's, read by the
    forkserver); this process's forkserver, if any, is stopped before and after. The tests check that
    the forkserver is in that preload when they act (its sleep has begun)."""
    name = f"dpp_test_slow_preload_{os.getpid()}"
    (tmp_path / f"{name}.py").write_text(f"import os\nimport time\n\nimport ingest.preload.ingest  # noqa: F401\n\n"
                                         f"open(os.path.join({str(tmp_path)!r}, f'sleeping.{{os.getpid()}}'), 'w').close()\n"
                                         f"time.sleep(float(os.environ.get('DPP_TEST_SLOW_S', {SLOW_S})))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    # (and for a forkserver: Python 3.11's imports its preload with its own sys.path, not the caller's)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    yield name


def _wait_sleeping(folder: pathlib.Path, forkserver: int, timeout: float = 120) -> None:
    """Until the forkserver ``forkserver`` is in the slow preload's sleep (its marker file exists)."""
    deadline = time.monotonic() + timeout
    while not (folder / f"sleeping.{forkserver}").exists():
        assert time.monotonic() < deadline and _alive(forkserver), "the forkserver never reached its preload's sleep"
        time.sleep(0.02)


def _square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("n", [0, 3], ids=["no-items", "caller-ran-all"])
def test_a_starting_forkserver_pool_that_no_item_needs_ends_at_once_and_leaves_no_process(slow_preload, tmp_path,
                                                                                            n, capfd):
    """The caller runs every item (or there is none) while the forkserver is in its preload: run and
    close return without waiting for it (main waited for all of it: here 30 s more), the forkserver is
    gone after close, with no worker, no other process and no thread of the pool left, and nothing
    printed."""
    from multiprocessing import forkserver

    from ingest.executors import LocalExecutor

    me = os.getpid()
    before = _descendants(me)
    ex = LocalExecutor(2, starting_help=True, preload=(slow_preload,))
    deadline = time.monotonic() + 10
    while forkserver._forkserver._forkserver_pid is None and time.monotonic() < deadline:
        time.sleep(0.01)
    fs = forkserver._forkserver._forkserver_pid
    assert fs is not None
    _wait_sleeping(tmp_path, fs)
    t0 = time.monotonic()
    try:
        got = sorted(ex.run(_square, list(range(n))))
    finally:
        ex.close()
    took = time.monotonic() - t0
    assert got == [(i, i * i) for i in range(n)] and ex.ran_here == n
    assert took < SLOW_S / 3, f"run + close took {took:.1f} s: they waited for the forkserver's preload"
    assert not _alive(fs), "the forkserver is still running after close"
    left = {p for p in _descendants(me) - before if _alive(p) and "resource_tracker" not in _cmdline(p)}
    assert not left, [(p, _cmdline(p)) for p in left]
    threads = [t for t in threading.enumerate() if t.name.startswith("dpp-pool") and t.is_alive()]
    for t in threads:
        t.join(5)
    assert not [t.name for t in threads if t.is_alive()]
    assert "Traceback" not in capfd.readouterr().err


def test_a_pool_started_after_a_cancelled_start_forks_warm_workers(slow_preload, tmp_path):
    """The forkserver killed by a cancelled start is forgotten: the next pool of the process starts a new
    one (with its own preload) and runs its items in workers forked from it (not a spawn pool's)."""
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, starting_help=True, preload=(slow_preload,))
    old = _fs_pid()
    assert old is not None
    _wait_sleeping(tmp_path, old)
    ex.close()
    assert not _alive(old) and _fs_pid() is None
    me = os.getpid()
    ex = LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        got = [out for _, out in ex.run(_pid_and_parent, [0.05] * 6)]
    finally:
        ex.close()
    new = _fs_pid()
    assert ex.forked and new is not None and new != old
    assert got and me not in {pid for pid, _ in got}
    assert {parent for _, parent in got} == {new}, (got, new)


def _pid_and_parent(delay_s: float) -> tuple[int, int]:
    time.sleep(delay_s)
    return os.getpid(), os.getppid()


def _children(pid: int) -> set[int]:
    return {c for c in _descendants(pid) if (_stat(c) or ("", 0))[1] == pid}


def test_a_warm_idle_forkserver_is_kept_by_a_later_pools_cancelled_start(fresh_forkserver, monkeypatch):
    """Pool A forks workers from the forkserver and closes: the forkserver is past its preload, with no
    child left. Pool B (the caller's help, no item) is closed before its start has forked a worker: the
    forkserver is kept, as _cancel_start's docstring says (session 19's code killed it, and the next pool
    paid the preload again), and pool C forks from that same forkserver. B's start is held before its
    first submit until close() has cancelled it (which order a real start takes is a race of
    milliseconds: review19a's probe saw both)."""
    from ingest.executors import LocalExecutor

    a = LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        assert [p for _, (_, p) in a.run(_pid_and_parent, [0.05] * 4)]
    finally:
        a.close()
    fs = _fs_pid()
    assert a.forked and fs is not None and _alive(fs)
    deadline = time.monotonic() + 20
    while _children(fs) and time.monotonic() < deadline:  # (A's workers leave and are reaped)
        time.sleep(0.05)
    assert not _children(fs)

    new_pool = LocalExecutor._new_pool

    def held(self):
        if threading.current_thread().name == "dpp-pool-start":
            self._cancel.wait(20)
            time.sleep(0.3)  # (several of _cancel_start's 50 ms passes)
        return new_pool(self)

    monkeypatch.setattr(LocalExecutor, "_new_pool", held)
    b = LocalExecutor(2, starting_help=True, preload=("ingest.preload.estimate",))
    try:
        assert list(b.run(_square, [])) == []
    finally:
        b.close()
    monkeypatch.setattr(LocalExecutor, "_new_pool", new_pool)
    assert _alive(fs) and _fs_pid() == fs, "the warm forkserver was killed by a pool whose start was cancelled"
    c = LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        got = [out for _, out in c.run(_pid_and_parent, [0.05] * 4)]
    finally:
        c.close()
    assert c.forked and {parent for _, parent in got} == {fs}


@pytest.mark.parametrize("starting_help", [True, False])
def test_run_after_close_raises_not_returns_nothing(starting_help):
    """A closed executor's run raises (review20a's S1: a closed forkserver executor that helped its
    start returned no outcome and no error for three items, where main's caller ran them; a pool
    without that help raised the pool's own "cannot schedule new futures after shutdown")."""
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, starting_help=starting_help, preload=("json",))
    ex.close()
    with pytest.raises(RuntimeError, match="after close"):
        list(ex.run(abs, [-1, -2, -3]))


class _FailingSubmits:
    """A pool whose ``submit`` raises RuntimeError from its ``k``-th call on, as CPython's does when a
    thread of the pool cannot start ("can't start new thread"); the rest is the real pool's."""

    def __init__(self, pool, k: int) -> None:
        self.pool, self.k, self.calls = pool, k, 0

    def submit(self, *args, **kwargs):
        self.calls += 1
        if self.calls >= self.k:
            raise RuntimeError("can't start new thread")
        return self.pool.submit(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.pool, name)


@pytest.mark.parametrize("k", [1, 3])
def test_a_runtime_error_of_a_submit_is_raised_by_run_not_the_items_dropped(k):
    """A RuntimeError of the pool's submit that close() did not cause comes out of run (session 19's run
    took it for "closed meanwhile" and ended: 0 or 2 of 6 items, no error; review19a's D1)."""
    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2)  # (a spawn pool: no start to cancel)
    ex._pool = _FailingSubmits(ex._pool, k)
    got = []
    try:
        with pytest.raises(RuntimeError, match="can't start new thread"):
            for r in ex.run(abs, [-i for i in range(6)]):
                got.append(r)
    finally:
        ex.close()
    assert len(got) <= k - 1


def test_a_forkserver_started_by_another_thread_does_not_die_with_that_thread(slow_preload, tmp_path, monkeypatch):
    """The kernel's death signal (PR_SET_PDEATHSIG) follows the thread that forked a child: a forkserver
    that a short-lived thread started must not have it, even while the main thread is starting one
    (session 19 told the forkserver by a process-wide environment variable, set by the main thread around
    its start: a forkserver another thread started then got the signal and was killed when that thread
    ended; review19a's G4). Here the variable is set as the main thread set it, a thread starts the
    forkserver and ends once the forkserver is in its preload (past ingest.preload.driver), and the
    forkserver is alive 2 s later."""
    from multiprocessing import forkserver

    from ingest import executors

    monkeypatch.setenv("DPP_FORKSERVER_DRIVER", str(os.getpid()))  # (session 19's flag; read by nothing now)
    executors._context((slow_preload,))
    pid: list[int] = []

    def start() -> None:
        forkserver.ensure_running()
        pid.append(_fs_pid())
        _wait_sleeping(tmp_path, pid[0])

    t = threading.Thread(target=start)
    t.start()
    t.join(150)
    assert not t.is_alive() and pid
    assert _wait_gone({pid[0]}, 2.0) == {pid[0]}, "the forkserver died with the thread that started it"


def test_a_forkserver_whose_preload_raised_is_reaped(fresh_forkserver, tmp_path, monkeypatch, capfd):
    """A preload that raises (not an ImportError) kills the forkserver: the pool falls back to spawned
    workers with every item run, and the dead forkserver is reaped and forgotten, not left a zombie for the
    rest of the driver's life (review19a's G5; main and session 19 left it)."""
    from ingest.executors import LocalExecutor

    name = f"dpp_test_bad_preload_{os.getpid()}"
    (tmp_path / f"{name}.py").write_text("raise ValueError('a preload that fails')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    ex = LocalExecutor(2, starting_help=True, preload=(name,))
    fs = _fs_pid()
    assert fs is not None
    try:
        assert ex._started.wait(120)  # (the start fell back to a spawn pool)
        got = sorted(ex.run(_square, list(range(6))))
    finally:
        ex.close()
    assert got == [(i, i * i) for i in range(6)] and not ex.forked
    assert _stat(fs) is None, f"the dead forkserver is {_stat(fs)}"
    assert _fs_pid() is None
    assert "a preload that fails" in capfd.readouterr().err  # (its traceback: the forkserver's own)


_DRIVER = r"""
import json, os, sys, time

from multiprocessing import forkserver
from ingest import executors

case = sys.argv[1]
if case == "workers":  # a pool whose forked workers have run tasks and wait for more
    ex = executors.LocalExecutor(2, preload=("ingest.preload.ingest",))
    pids = sorted({pid for _, pid in ex.run(executors.warm_up, [0.2] * 4)})
elif case == "prestart":  # dpp's prestart: the forkserver in its preload
    executors.prestart((sys.argv[2],))
    pids = []
else:  # "starting": a pool with the caller's help, the forkserver in its preload
    ex = executors.LocalExecutor(2, starting_help=True, preload=(sys.argv[2],))
    pids = []
while forkserver._forkserver._forkserver_pid is None:
    time.sleep(0.01)
print(json.dumps({"forkserver": forkserver._forkserver._forkserver_pid, "workers": pids}), flush=True)
time.sleep(600)
"""


@pytest.mark.parametrize("case", ["workers", "prestart", "starting"])
def test_a_kill_9_of_the_driver_alone_takes_its_forkserver_and_workers_with_it(slow_preload, tmp_path, case):
    """SIGKILL to the driver process only (not its group): its forkserver and every worker forked from
    it are gone within 10 s: with workers that have run tasks (they left their task queue's wait; main's
    waited forever and kept the forkserver), and with the forkserver in a 30 s preload (main's finished
    it first)."""
    if case != "workers" and not os.path.exists(f"/proc/self/task/{os.getpid()}/children"):
        # (review20a's N6: the kernel lacks CONFIG_PROC_CHILDREN, a gVisor sandbox say: ingest.preload.driver then
        # sets no PDEATHSIG, main's behaviour, and a forkserver in its preload outlives a kill -9 of its driver)
        pytest.skip("no /proc/PID/task/PID/children here: the forkserver cannot be told to die with its driver")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _DRIVER, case, slow_preload], cwd=ROOT, env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    family: set[int] = set()
    try:
        line = proc.stdout.readline()
        assert line, proc.stderr.read()[-3000:]
        seen = json.loads(line)
        family = _descendants(proc.pid)
        assert seen["forkserver"] in family and set(seen["workers"]) <= family
        # (the workers that ran a task: one at least; a second may have been forked and taken none)
        assert (len(seen["workers"]) >= 1) if case == "workers" else not seen["workers"]
        assert all(_alive(p) for p in [seen["forkserver"], *seen["workers"]])
        if case != "workers":
            _wait_sleeping(tmp_path, seen["forkserver"])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        left = _wait_gone(family, 10)
        assert not left, [(p, _cmdline(p)) for p in left]
    finally:
        _kill_all(family)
        proc.kill()
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()


_INTERRUPTED = r"""
import os
import signal
import sys
import time

# Ctrl-C as in a terminal's shell (a pytest-xdist worker ignores SIGINT, and its children inherit that)
signal.signal(signal.SIGINT, signal.default_int_handler)
from ingest import executors

executors.prestart(("ingest.preload.ingest", sys.argv[1]))  # the forkserver's preload: DPP_TEST_SLOW_S more
import ingest.ingest

marker = sys.argv[2]


def slow_task(item):  # the caller's first file: marked, then until the Ctrl-C (the pool never starts)
    open(marker, "w").close()
    time.sleep(600)


ingest.ingest.ingest_task = slow_task
from dpp.cli import main

sys.exit(main(sys.argv[3:]))
"""


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[str]:
    from test_ingest import _sim

    return _sim(tmp_path_factory.mktemp("pool_start"), 4, 61, 1, frames=False)


def test_ctrl_c_in_the_forkserver_preload_is_interrupted_without_a_traceback(slow_preload, recordings, tmp_path):
    """SIGINT to the whole process group (a terminal's Ctrl-C) while the forkserver is in its preload and
    `dpp ingest --workers 2` ingests its first file itself (_INTERRUPTED): "dpp ingest: interrupted", exit
    status 130, no traceback (main's forkserver printed its KeyboardInterrupt's), and no process of the
    group left. The signal is sent once both are marked: the forkserver in its preload's sleep (600 s
    here) and the caller in its first file's task (which waits for the signal), so no window of time
    is assumed."""
    marker = tmp_path / "task-started"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(tmp_path), os.environ.get("PYTHONPATH", "")]),
               DPP_TEST_SLOW_S="600")
    proc = subprocess.Popen([sys.executable, "-c", _INTERRUPTED, slow_preload, str(marker), "ingest", *recordings,
                             "--out", str(tmp_path / "ds"), "--workers", "2"], cwd=ROOT, env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    family: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        fs = None
        while fs is None and time.monotonic() < deadline:  # the forkserver, its preload's imports under way
            family = _descendants(proc.pid)
            fs = next((p for p in family if "forkserver" in _cmdline(p)), None)
            time.sleep(0.02)
        assert fs is not None
        _wait_sleeping(tmp_path, fs)
        deadline = time.monotonic() + 120
        while not marker.exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the caller never started its first file"
            time.sleep(0.02)
        assert _alive(fs) and not _children(fs)  # (still in its preload: 600 s of it)
        family = _descendants(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, (proc.returncode, err[-3000:])
        assert "dpp ingest: interrupted" in err and "Traceback" not in err, err[-3000:]
        left = _wait_gone(family | _descendants(proc.pid), 10)
        assert not left, [(p, _cmdline(p)) for p in left]
    finally:
        _kill_all(family)
        proc.kill()
        proc.wait()


_SLOW_TASK = """import os
import time


def slow_task(item):  # every item: marked with the pid of the process running it, then until the Ctrl-C
    if getattr(item, "check_only", False):  # (dpp estimate's up-to-date test, run here first: not up to date)
        from ingest.stages.runner import RunResult

        return RunResult(item.run_id)
    open(os.path.join(os.environ["DPP_TEST_MARKS"], f"task.{os.getpid()}"), "w").close()
    time.sleep(600)
"""

_INTERRUPTED_TASKS = r"""
import signal
import sys

signal.signal(signal.SIGINT, signal.default_int_handler)  # (a terminal's shell: see _INTERRUPTED)
import ingest.ingest
import ingest.stages.estimate
from dpp_test_slow_task import slow_task  # (pickled by reference: the workers import the same module)

ingest.ingest.ingest_task = slow_task
ingest.stages.estimate.estimate_run = slow_task
from dpp.cli import main

sys.exit(main(sys.argv[1:]))
"""


def _visible_files(folder: pathlib.Path) -> set[str]:
    """The files under ``folder`` that are not hidden (an atomic write's temporary is: ingest.atomic)."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()
            and not any(part.startswith(".") for part in p.relative_to(folder).parts)}


@pytest.mark.parametrize("command", ["ingest", "estimate"])
def test_ctrl_c_while_forked_workers_run_tasks_is_interrupted_without_a_traceback(fresh_forkserver, recordings,
                                                                                  tmp_path, command):
    """SIGINT to the whole process group (a terminal's Ctrl-C) while `dpp ingest --workers 2` (or `dpp
    estimate --workers 2`) of two items runs the first item itself and a forked worker the second, the
    pool's other worker idle (_INTERRUPTED_TASKS: every task waits for the signal): "dpp COMMAND:
    interrupted", exit status 130, no traceback (main's workers took the Ctrl-C: the idle one printed its
    KeyboardInterrupt's traceback), no process of the group left, nothing committed (no run ingested; no
    part of a derived table written). The signal is sent once the caller and a worker are marked in their
    tasks and the forkserver has forked both workers, so no window of time is assumed."""
    (tmp_path / "dpp_test_slow_task.py").write_text(_SLOW_TASK)
    marks = tmp_path / "marks"
    marks.mkdir()
    ds = tmp_path / "ds"
    if command == "ingest":
        args = ["ingest", *recordings[:2], "--out", str(ds), "--workers", "2"]
    else:
        from ingest.ingest import ingest

        ingest(recordings[:2], ds)  # (in this process: two runs)
        args = ["estimate", str(ds), "--workers", "2"]
    before = _visible_files(ds) if ds.exists() else set()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(tmp_path), os.environ.get("PYTHONPATH", "")]),
               DPP_TEST_MARKS=str(marks))
    proc = subprocess.Popen([sys.executable, "-c", _INTERRUPTED_TASKS, *args], cwd=ROOT, env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    family: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while True:
            family = _descendants(proc.pid)
            # (the driver's child: a worker forked from it has its command line too)
            fs = next((p for p in _children(proc.pid) if "forkserver" in _cmdline(p)), None)
            workers = _children(fs) if fs is not None else set()
            marked = {int(p.name.split(".")[1]) for p in marks.glob("task.*")}
            if proc.pid in marked and marked & workers and len(workers) == 2:
                break
            assert time.monotonic() < deadline and proc.poll() is None, \
                ("the caller and a forked worker never both ran a task beside a second worker", marked, workers)
            time.sleep(0.02)
        assert len(marked & workers) == 1  # (two items: the caller's and one worker's; the other worker idle)
        family = _descendants(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, (proc.returncode, err[-3000:])
        assert f"dpp {command}: interrupted" in err and "Traceback" not in err, err[-3000:]
        left = _wait_gone(family | _descendants(proc.pid), 10)
        assert not left, [(p, _cmdline(p)) for p in left]
        from ingest.dataset import Dataset

        if command == "ingest":
            assert Dataset(ds).run_ids == [] and len(Dataset(ds).manifest()) == 0
        else:
            assert _visible_files(ds) == before and len(Dataset(ds).run_ids) == 2
    finally:
        _kill_all(family)
        proc.kill()
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def test_a_stage_whose_every_run_is_up_to_date_starts_no_pool(fresh_forkserver, recordings, tmp_path, monkeypatch,
                                                               capsys):
    """`dpp estimate DS --workers 2` and `dpp relabel DS --workers 2` of a dataset whose runs are up to date
    start no forkserver and make no pool (main's prestart started the forkserver and killed it; the runs were
    tested in the pool), and refuse a bad --workers or --ray-address all the same; the same commands with
    --force do start them (the counts below see a start)."""
    import multiprocessing.forkserver

    from dpp.cli import main
    from ingest import executors
    from ingest.dataset import Dataset
    from ingest.ingest import ingest
    from ingest.stages.estimate import estimate_dataset
    from ingest.stages.relabel import relabel_dataset

    ds = tmp_path / "ds"
    ingest(recordings[:2], ds)
    assert estimate_dataset(ds).done == 2 and relabel_dataset(ds).done == 2  # (in this process: no pool)
    assert len(Dataset(ds).derived_tables()) == 4
    started = {"forkserver": 0, "pool": 0}
    ensure_running, init = multiprocessing.forkserver.ensure_running, executors.LocalExecutor.__init__

    def counted_ensure_running():
        started["forkserver"] += 1
        return ensure_running()

    def counted_init(self, *a, **k):
        started["pool"] += 1
        init(self, *a, **k)

    monkeypatch.setattr(multiprocessing.forkserver, "ensure_running", counted_ensure_running)
    monkeypatch.setattr(executors.LocalExecutor, "__init__", counted_init)
    for stage in ("estimate", "relabel"):
        capsys.readouterr()
        assert main([stage, str(ds), "--workers", "2", "--json"]) == 0
        s = json.loads(capsys.readouterr().out)
        assert (s["runs"], s["skipped"], s["done"]) == (2, 2, 0)
        assert started == {"forkserver": 0, "pool": 0}, (stage, started)
        assert _fs_pid() is None
        # the executor's arguments are refused all the same (review21 S2: they were checked only when an
        # executor was made, so an up-to-date dataset let --workers 0 through with exit status 0)
        for bad, why in ((["--workers", "0"], "--workers: expected at least 1, got 0"),
                         (["--ray-address", "127.0.0.1:1"], "--ray-address is only used with --executor ray")):
            assert main([stage, str(ds), *bad, "--json"]) == 2, (stage, bad)
            captured = capsys.readouterr()
            assert why in captured.err and not captured.out, (stage, bad, captured)
    assert main(["estimate", str(ds), "--workers", "2", "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["done"] == 2
    assert started["forkserver"] >= 1 and started["pool"] == 1


def test_a_stage_removes_the_temporaries_dead_writers_left_in_derived_tables(recordings, tmp_path):
    """A pool worker stopped at a Ctrl-C (SIGTERM: ingest.executors) or killed -9 in the middle of a part's
    atomic write leaves its hidden temporary file (review21 S3); the next estimate or relabel removes those
    of dead processes of this host, in every derived table, and keeps a live process's and another host's."""
    from ingest import atomic
    from ingest.ingest import ingest
    from ingest.stages.estimate import estimate_dataset
    from ingest.stages.relabel import relabel_dataset

    ds = tmp_path / "ds"
    ingest(recordings[:1], ds)
    assert estimate_dataset(ds).done == 1
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid, me = int(dead.stdout), atomic.host_token()
    folders = [ds / "derived" / t for t in ("states", "impacts_reestimated")]
    for n, stage in enumerate((estimate_dataset, relabel_dataset)):  # planted afresh before each stage
        planted = {}
        for k, folder in enumerate(folders):
            part = next(folder.glob("*.parquet")).name
            for who, token in (("dead", f"{me}-{dead_pid}-{n}000000{k}"), ("live", f"{me}-{os.getpid()}-{n}000000{k}"),
                               ("other host", f"elsewhere-{dead_pid}-{n}000000{k}")):
                path = folder / f".{part}.{token}.tmp"
                path.write_bytes(b"half a part")
                planted[path] = who
        stage(ds)
        for path, who in planted.items():
            assert path.exists() == (who != "dead"), (stage.__name__, path.name, who)
    assert len(list((ds / "derived").glob("*/.*.tmp"))) == 8


def test_a_stage_with_some_runs_up_to_date_skips_those_and_runs_the_others_once_in_order(recordings, tmp_path):
    """run_stage's tests in the caller stop at the first run not up to date; from there the executor tests
    and runs the rest: each run once, the results in the dataset's run order, one progress tick a run
    (review21 S1's mixed case: the first and third of four runs up to date)."""
    from ingest.dataset import Dataset
    from ingest.ingest import ingest
    from ingest.stages.estimate import estimate_dataset

    ds = tmp_path / "ds"
    ingest(recordings[:4], ds)
    order = Dataset(ds).run_ids
    assert estimate_dataset(ds, runs=[order[0], order[2]]).done == 2
    ticks = []
    s = estimate_dataset(ds, workers=2, progress=ticks.append)
    assert [r.run_id for r in s.results] == order and len(ticks) == 4
    assert [r.status for r in s.results] == ["skipped", "ok", "skipped", "ok"], s.results
    assert estimate_dataset(ds).skipped == 4


def test_the_cli_names_the_derived_tables_each_stage_writes(recordings, tmp_path):
    """dpp.commands.stages.OUTPUTS (what `dpp estimate`/`dpp relabel` list to tell, before importing the
    stage, whether every run may be up to date) are the tables the stages write, under ingest.folder's
    DERIVED_DIR."""
    from dpp.commands.stages import DERIVED_DIR, OUTPUTS
    from ingest import folder
    from ingest.dataset import Dataset
    from ingest.ingest import ingest
    from ingest.stages.estimate import estimate_dataset
    from ingest.stages.relabel import relabel_dataset

    ds = tmp_path / "ds"
    ingest(recordings[:1], ds)
    assert DERIVED_DIR == folder.DERIVED_DIR
    estimate_dataset(ds)
    assert tuple(Dataset(ds).derived_tables()) == tuple(sorted(OUTPUTS["estimate"]))
    relabel_dataset(ds)
    assert tuple(Dataset(ds).derived_tables()) == tuple(sorted(OUTPUTS["estimate"] + OUTPUTS["relabel"]))


def test_a_cancelled_start_leaves_no_listener_socket_file(slow_preload, tmp_path):
    """The forkserver killed in its preload by a cancelled start has its listener's socket file removed, as
    multiprocessing's own stop does (review20a's N4: main left one in the process's temporary folder for
    every cancelled start, until the process's exit)."""
    import multiprocessing.util
    from multiprocessing import forkserver

    from ingest.executors import LocalExecutor

    ex = LocalExecutor(2, starting_help=True, preload=(slow_preload,))
    fs, address = _fs_pid(), forkserver._forkserver._forkserver_address
    assert fs is not None
    if multiprocessing.util.is_abstract_socket_namespace(address):
        ex.close()
        pytest.skip("this Python's forkserver listens on an abstract socket: there is no file")
    _wait_sleeping(tmp_path, fs)
    assert os.path.exists(address)
    ex.close()
    assert not _alive(fs) and _fs_pid() is None
    assert not os.path.exists(address), f"the listener's socket file {address} was left"


def test_the_past_preload_record_is_one_forkserver_named_by_pid_and_address(fresh_forkserver, monkeypatch):
    """The record of the forkserver past its preload (what a cancelled start keeps) is one value, the
    forkserver's (pid, listener address), not a set of pids (review20a's N5): after the forkserver that
    forked pool A's workers died some other way (a SIGKILL from outside: multiprocessing then starts a new
    one for the next pool), pool B's forks make the record B's forkserver only (main's set kept A's pid for
    good: with that pid reused, a later forkserver would be taken for past its preload); a forkserver with
    the recorded pid but another address is not the recorded one; stopping it clears the record."""
    from multiprocessing import forkserver

    from ingest import executors

    a = executors.LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        assert [p for _, (_, p) in a.run(_pid_and_parent, [0.05] * 2)]
    finally:
        a.close()
    fs_a = _fs_pid()
    key_a = (fs_a, forkserver._forkserver._forkserver_address)
    assert a.forked and executors._PAST_PRELOAD == key_a and executors._past_preload()
    os.kill(fs_a, signal.SIGKILL)
    deadline = time.monotonic() + 20
    # until it can be reaped (left for multiprocessing to reap: WNOWAIT); a zombie's state shows before its
    # native threads have all exited, and multiprocessing would then take it for alive and connect to it
    while os.waitid(os.P_PID, fs_a, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
        assert time.monotonic() < deadline, "the killed forkserver never ended"
        time.sleep(0.02)
    b = executors.LocalExecutor(2, preload=("ingest.preload.estimate",))
    try:
        assert [p for _, (_, p) in b.run(_pid_and_parent, [0.05] * 2)]
    finally:
        b.close()
    fs_b = _fs_pid()
    key_b = (fs_b, forkserver._forkserver._forkserver_address)
    assert b.forked and fs_b != fs_a and key_b[1] != key_a[1]
    assert executors._PAST_PRELOAD == key_b and executors._past_preload()
    monkeypatch.setattr(forkserver._forkserver, "_forkserver_address", key_a[1])  # (B's pid, another forkserver's)
    assert not executors._past_preload()
    monkeypatch.undo()
    executors._stop_forkserver()
    assert executors._PAST_PRELOAD is None and _fs_pid() is None and not _alive(fs_b)
