"""The simulator's short recording path (ingest.recording.rowpack, Recorder.add_rows): the
same bytes as the general path; the zstd levels a recording may ask for (mcap's only)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dpp.resources import HAND_TUNED, default_text
from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.reader import iter_decoded, read_info
from ingest.recording.rowpack import Rows
from ingest.recording.recorder import Recorder, RunMetadata
from ingest.stages import segmentwrite as sw
from ingest.stages import simulate as sim
from ingest.thresholds import ThresholdsFile
from pipeline import segments as sg
from pipeline.errors import RecordingError
from pipeline.params import SimConfig

LAYOUTS = (sw.TRUTH_ROWS, sw.OBSERVER_ROWS, sw.MODE_ROWS, *sw.BLOB_ROWS, sw.JOINT_ROWS, sw.CONTROL_ROWS)


def _random_rows(dtype: np.dtype, n: int, rng: np.random.Generator) -> np.ndarray:
    """Rows of a segment dtype with awkward floats (NaN, -0.0, inf, float32 overflow)."""
    rows = np.zeros(n, dtype)
    raw = rows.view(np.uint8).reshape(n, dtype.itemsize)
    for name in dtype.names:
        base, off = dtype.fields[name][0].base, dtype.fields[name][1]
        size = dtype.fields[name][0].itemsize
        if base == np.dtype("f8"):
            v = rng.normal(scale=10.0, size=size // 8 * n)
            v[rng.random(v.size) < 0.1] = rng.choice([np.nan, -0.0, np.inf, -np.inf, 1e39, 1e-310], size=1)
            raw[:, off:off + size] = v.reshape(n, -1).view(np.uint8)
        elif base == np.dtype("i8"):
            raw[:, off:off + size] = rng.integers(0, 3, size=(n, size // 8)).astype("<i8").view(np.uint8)
        else:  # bool
            raw[:, off:off + size] = rng.random((n, size)) < 0.5
    return rows


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda lay: lay.topic)
def test_packed_rows_are_the_bytes_of_encode_batch(layout):
    rng = np.random.default_rng(7)
    for n in (1, 2, 17, 1000):
        rows = _random_rows(layout.dtype, n, rng)
        t = np.sort(rng.integers(0, 2**40, size=n)).astype(np.int64)
        r = layout.rows(rows, t, 123_456_789)
        scalars = {"episode": 300, "camera": "left", "thresholds_version": "v1", "k1_jpkg": 1.5, "k4_jpkg": -0.0}
        scalars = {k: v for k, v in scalars.items() if k in wire.message_spec(layout.schema_name).scalar_names}
        want = wire.encode_batch(layout.schema_name, scalars, r.columns())
        assert r.encode(scalars) == want
        _scalars, got = wire.decode_batch(layout.schema_name, want)
        assert np.array_equal(got["t_ns"], t)
        assert Rows.join([r[: n // 2], r[n // 2:]]).encode(scalars) == want


def test_out_of_range_values_are_refused_naming_the_column():
    md = np.zeros(3, sg.MODE_DTYPE)
    md["mode"] = [0, len(ch.MODE_NAMES), 1]  # outside the mode names
    with pytest.raises(RecordingError, match="/controller/mode: column mode out of range"):
        sw.MODE_ROWS.rows(md, np.arange(3, dtype=np.int64)).encode({"episode": 0})
    c = np.zeros(2, sg.CONTROL_DTYPE)
    c["estimate_t_ns"] = [-10, 0]
    with pytest.raises(RecordingError, match="estimate_t_ns out of range"):
        sw.CONTROL_ROWS.rows(c, np.arange(2, dtype=np.int64), 5).encode({"episode": 0})
    with pytest.raises(RecordingError, match="expected rows of dtype"):
        sw.MODE_ROWS.rows(c, np.arange(2, dtype=np.int64))


def test_add_rows_checks_times_and_tracks_the_mode(tmp_path):
    rec = Recorder.open(tmp_path / "r.mcap", RunMetadata(source="sim", seed="1"))
    md = np.zeros(3, sg.MODE_DTYPE)
    md["mode"] = [0, 1, 2]
    k = (("thresholds_version", "v"), ("k1_jpkg", 1.0), ("k2_m", 1.0), ("k3_mps", 1.0), ("k4_jpkg", 1.0))
    with pytest.raises(RecordingError, match="non-decreasing"):
        rec.add_rows(sw.MODE_ROWS, 0, np.array([5, 3, 9], np.int64), md, scalars=k)
    rec.add_rows(sw.MODE_ROWS, 0, np.array([1, 3, 9], np.int64), md, scalars=k)
    # the general path's switch tracking continues from the rows' last mode (palm)
    rec.add_modes(0, np.array([10], np.int64), np.array([2]), np.ones(1), np.ones(1), np.ones(1),
                  thresholds_version="v", k1_jpkg=1.0, k2_m=1.0, k3_mps=1.0, k4_jpkg=1.0)
    with pytest.raises(RecordingError, match="expected samples in time order"):
        rec.add_rows(sw.MODE_ROWS, 0, np.array([2, 20, 30], np.int64), md, scalars=k)
    rec.close()
    (m,) = [m for m in iter_decoded(tmp_path / "r.mcap", [ch.CONTROLLER_MODE])]
    assert list(m.data["mode"]) == [0, 1, 2, 2] and list(m.data["switched"]) == [False, False, False, False]


def _job(tmp_path, name, frames, level_patch=None):
    cfg = dataclasses.replace(SimConfig(), frames=frames, pokes=SimConfig().pokes._replace(rate_hz=0.5))
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    job, = sim.plan_jobs(tmp_path / name, 3 if not frames else 1, 31, 3, cfg, th)
    return job


@pytest.mark.parametrize("frames", [False, True])
def test_packed_segments_write_the_bytes_of_the_add_calls(tmp_path, monkeypatch, frames):
    fast = _job(tmp_path, "fast", frames)
    sim.run_job(fast)
    general = sw.write_segment
    monkeypatch.setattr(sim, "write_segment", lambda *a, **k: general(*a, packed=False, **k))
    monkeypatch.setattr(sim, "end_episode", lambda *a, **k: sw.end_episode(*a, chunked=False, **k))
    slow = _job(tmp_path, "slow", frames)
    sim.run_job(slow)
    a, b = (open(j.path, "rb").read() for j in (fast, slow))
    assert len(a) > 10_000 and a == b
    assert read_info(fast.path).complete


def test_zstd_levels_are_checked(tmp_path):
    meta = RunMetadata(source="sim", seed="1")
    for level, comp in ((99, "zstd"), (1.5, "zstd"), (True, "zstd"), (-1, "lz4"), (-1, "zstd"), (1, "zstd")):
        with pytest.raises(RecordingError, match="zstd_level"):
            Recorder.open(tmp_path / f"x{level}{comp}.mcap", meta, compression=comp, zstd_level=level)
    assert sim.SIM_ZSTD_LEVEL is None  # mcap's own chunk close for the simulator's recordings


def test_rows_need_one_log_time_each():
    """The packing kernel checks no index: a piece with fewer log times than rows is refused
    before it is packed (it read past the times before; review of e5304a9)."""
    layout = LAYOUTS[0]
    rows = _random_rows(layout.dtype, 5, np.random.default_rng(3))
    with pytest.raises(RecordingError, match="one log time per row"):
        layout.rows(rows, np.arange(4, dtype=np.int64), 0)
    assert len(layout.rows(rows, np.arange(5, dtype=np.int64), 0)) == 5
