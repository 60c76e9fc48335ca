"""A forkserver's first preload (ingest.executors puts it before the stage's): Ctrl-C is the driver's to
handle, and the forkserver dies with the driver.

- SIGINT is ignored from here on (multiprocessing's forkserver ignores it after its preload; a Ctrl-C in
  the preload's 1-2 s printed its traceback and killed it; ``dpp`` prints "interrupted" and kills it).
- When the driver's main thread started it (the forkserver is a child of that thread: Linux's
  ``/proc/PPID/task/PPID/children``, the main thread's id being the process's), the kernel is told to
  send the forkserver SIGKILL when the driver dies (``prctl(PR_SET_PDEATHSIG)``: a kill -9 of the driver
  in the preload, which multiprocessing only notices after it); if the driver died while the signal was
  being set, the forkserver leaves at once. That signal follows the thread that forked the child, and only
  the main thread lives as long as the process: a forkserver started by another thread (a pool's) is not
  told, and leaves as multiprocessing's does, once its preload is done and the driver and every worker
  have closed its alive pipe (the workers leave with the driver, ingest.executors._watch_driver). The
  check reads the kernel's record of the parent thread, not a flag of the driver's environment, which
  every thread of the driver shares (and which a thread may not set safely while another reads it).

Linux only (the forkserver is used there only); never raises.
"""

import contextlib
import os
import signal

with contextlib.suppress(Exception):
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _forked_by_main_thread(ppid: int) -> bool:
    """Whether this process is a child of its parent's main thread (False when it cannot be told)."""
    try:
        with open(f"/proc/{ppid}/task/{ppid}/children") as f:
            return str(os.getpid()) in f.read().split()
    except OSError:
        return False


with contextlib.suppress(Exception):
    _driver = os.getppid()
    if _driver > 1 and _forked_by_main_thread(_driver):
        import ctypes

        _PR_SET_PDEATHSIG = 1
        _libc = ctypes.CDLL(None, use_errno=True)
        if _libc.prctl(ctypes.c_int(_PR_SET_PDEATHSIG), ctypes.c_ulong(signal.SIGKILL), ctypes.c_ulong(0),
                       ctypes.c_ulong(0), ctypes.c_ulong(0)) == 0 and os.getppid() != _driver:
            os._exit(0)  # the driver died before the signal was set
