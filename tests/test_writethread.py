"""The recording's writer thread (ingest.stages.writethread): calls in order, errors handed
to the caller, and a no-frames recording written on it byte-identical to one written in
line with the simulation."""

from __future__ import annotations

import dataclasses
import threading

import pytest

from dpp.resources import HAND_TUNED, default_text
from ingest.stages import simulate as sim
from ingest.stages.writethread import WriteThread
from ingest.thresholds import ThresholdsFile
from pipeline.params import SimConfig


def test_calls_run_in_submission_order_on_another_thread():
    seen, threads = [], set()

    def note(i, scale=1):
        seen.append(i * scale)
        threads.add(threading.get_ident())

    w = WriteThread(depth=2)
    for i in range(50):
        w.submit(note, i, scale=2)
    w.close()
    w.close()  # idempotent
    assert seen == [2 * i for i in range(50)]
    assert threads and threading.get_ident() not in threads


def test_first_error_stops_the_calls_and_reaches_the_caller():
    seen = []

    def fail():
        raise OSError("disk full")

    w = WriteThread(depth=1)
    w.submit(seen.append, 1)
    w.submit(fail)
    w.submit(seen.append, 2)  # may be queued before the failure is seen: never run
    with pytest.raises(OSError, match="disk full"):
        for i in range(100):  # submit raises once the thread has failed, at the latest close does
            w.submit(seen.append, 3 + i)
        w.close()
    with pytest.raises(OSError, match="disk full"):
        w.close()
    assert seen == [1]


class _InLine:
    """The synchronous writer: every call at once, in the caller's thread."""

    def submit(self, fn, *args, **kwargs):
        fn(*args, **kwargs)

    def close(self):
        pass


def test_recording_on_the_writer_thread_is_byte_identical_to_in_line(tmp_path, monkeypatch):
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    threaded = sim.plan_jobs(tmp_path / "a", 3, 17, 3, cfg, th)
    in_line = sim.plan_jobs(tmp_path / "b", 3, 17, 3, cfg, th)
    used = []

    class Spy(WriteThread):
        def submit(self, fn, *args, **kwargs):
            used.append(fn)
            super().submit(fn, *args, **kwargs)

    monkeypatch.setattr(sim, "WriteThread", Spy)
    r1 = sim.run_job(threaded[0])
    assert sim.write_segment in used  # the segments went through the thread
    monkeypatch.setattr(sim, "WriteThread", _InLine)
    r2 = sim.run_job(in_line[0])
    assert r1 == r2 and len(r1) == 3
    a, b = (open(j[0].path, "rb").read() for j in (threaded, in_line))
    assert len(a) > 10_000 and a == b
