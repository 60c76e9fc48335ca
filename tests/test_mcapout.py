"""The recorder's short path for messages into the mcap chunk (ingest.recording.mcapout):
byte-identical to mcap's own Writer.add_message, and used."""

from __future__ import annotations

import dataclasses

from dpp.resources import HAND_TUNED, default_text
from ingest.recording import mcapout
from ingest.recording.reader import read_info
from ingest.stages import simulate as sim
from ingest.thresholds import ThresholdsFile
from pipeline.params import SimConfig


def test_short_path_writes_the_bytes_of_mcaps_add_message(tmp_path, monkeypatch):
    monkeypatch.setattr(sim, "SIM_ZSTD_LEVEL", None)  # mcap's own chunk close for both (tests/test_rowpack.py)
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    fast_job, = sim.plan_jobs(tmp_path / "fast", 2, 23, 2, cfg, th)
    slow_job, = sim.plan_jobs(tmp_path / "slow", 2, 23, 2, cfg, th)
    made = []
    of = mcapout._ChunkFastPath.of.__func__

    def spy(cls, writer):
        made.append(of(cls, writer))
        return made[-1]

    monkeypatch.setattr(mcapout._ChunkFastPath, "of", classmethod(spy))
    sim.run_job(fast_job)
    assert made and all(f is not None for f in made)  # mcap 1.x: the short path was taken
    monkeypatch.setattr(mcapout._ChunkFastPath, "of", classmethod(lambda cls, writer: None))
    sim.run_job(slow_job)
    fast, slow = (open(j.path, "rb").read() for j in (fast_job, slow_job))
    assert len(fast) > 10_000 and fast == slow
    assert read_info(fast_job.path) is not None
