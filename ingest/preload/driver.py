"""A forkserver's first preload (ingest.executors puts it before the stage's): Ctrl-C is the driver's to
handle, and the forkserver dies with the driver.

- SIGINT is ignored from here on (multiprocessing's forkserver ignores it after its preload; a Ctrl-C in
  the preload's 1-2 s printed its traceback and killed it; ``dpp`` prints "interrupted" and kills it).
- When the driver started it from its main thread it says so, giving its pid in ``DPP_FORKSERVER_DRIVER``
  (ingest.executors._ensure_forkserver, removed here so no child inherits it): the kernel then sends the
  forkserver SIGKILL when the driver dies (``prctl(PR_SET_PDEATHSIG)``: a kill -9 of the driver in the
  preload, which multiprocessing only notices after it); if the driver died while the signal was being
  set, the forkserver leaves at once. Otherwise (started from another thread, or the driver gone before
  this check) it leaves as multiprocessing's does: once its preload is done and the driver and every
  worker have closed its alive pipe (the workers leave with the driver, ingest.executors._watch_driver).

Linux only (the forkserver is used there only); never raises.
"""

import contextlib
import os
import signal

with contextlib.suppress(Exception):
    signal.signal(signal.SIGINT, signal.SIG_IGN)

with contextlib.suppress(Exception):
    _driver = os.environ.pop("DPP_FORKSERVER_DRIVER", "")
    if _driver.isdigit() and os.getppid() == int(_driver):
        import ctypes

        _PR_SET_PDEATHSIG = 1
        _libc = ctypes.CDLL(None, use_errno=True)
        if _libc.prctl(ctypes.c_int(_PR_SET_PDEATHSIG), ctypes.c_ulong(signal.SIGKILL), ctypes.c_ulong(0),
                       ctypes.c_ulong(0), ctypes.c_ulong(0)) == 0 and os.getppid() != int(_driver):
            os._exit(0)  # the driver died before the signal was set
