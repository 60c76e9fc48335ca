"""The simulator's one-call segment path (ingest.recording.segmentchunk): the same files as
the recorder's general calls, byte for byte, where the goldens' runs may not go: empty
segments, events only, an episode boundary inside a batch window, buffers carried over
several segments, a chunk filled to exactly chunk_size and past it, values the general
path refuses. Each case also checks that the short path really ran (it may decline)."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest

from dpp.resources import HAND_TUNED, default_text
from ingest.deployment import read_deployment
from ingest.recording import channels as ch
from ingest.recording import mcapout
from ingest.recording import segmentchunk as sc
from ingest.recording.reader import iter_decoded, read_info
from ingest.recording.recorder import Recorder, RunMetadata
from ingest.stages import segmentwrite as sw
from ingest.stages import simulate as sim
from ingest.thresholds import ThresholdsFile
from pipeline import segments as sg
from pipeline.errors import RecordingError
from pipeline.params import SimConfig, Thresholds

TH = Thresholds(k1_jpkg=1.5, k2_m=0.25, k3_mps=-0.0, k4_jpkg=2.0)
PATHS = {"chunked": {}, "packed": {"chunked": False}, "general": {"packed": False}}


@pytest.fixture
def taken(monkeypatch):
    """Counts the segments the short path wrote (True) and declined (False)."""
    got = {True: 0, False: 0}
    write = sc.SegmentChunker.write

    def counted(self, *a, **k):
        ok = write(self, *a, **k)
        got[ok] += 1
        return ok

    monkeypatch.setattr(sc.SegmentChunker, "write", counted)
    return got


def _rows(dtype, t_s, rng):
    """Rows of a segment stream at times t_s, other fields random (awkward floats included)."""
    rows = np.zeros(len(t_s), dtype)
    for name in dtype.names:
        base, shape = dtype.fields[name][0].base, dtype.fields[name][0].shape
        size = (len(t_s),) + shape
        if base == np.dtype("f8"):
            v = rng.normal(size=size)
            v.ravel()[rng.random(v.size) < 0.05] = -0.0
            v.ravel()[rng.random(v.size) < 0.05] = 0.0
            rows[name] = v
        elif base == np.dtype("i8"):
            rows[name] = rng.integers(0, 3, size=size)
        else:
            rows[name] = rng.random(size) < 0.5
    rows["t_s" if "t_s" in dtype.names else "t_ns"] = t_s
    return rows


def _times(a, b, hz, rng, jitter=True):
    t = np.arange(np.ceil(a * hz), np.ceil(b * hz)) / hz
    if jitter:
        t = t + rng.uniform(0, 0.3 / hz, size=t.size)
    return t[(t >= a) & (t < b)]


def segment(a, b, rng, *, streams=True, events=True, rates=None):
    """A synthetic simulator segment of episode time [a, b) s (fields random)."""
    rates = rates or {}
    on = lambda name: streams if not isinstance(streams, (set, frozenset)) else name in streams  # noqa: E731
    ev = lambda name: events if not isinstance(events, (set, frozenset)) else name in events  # noqa: E731

    def stream(name, dtype, hz):
        t = _times(a, b, rates.get(name, hz), rng) if on(name) else np.empty(0)
        return _rows(dtype, t, rng)

    def event(name, dtype, n):
        t = np.sort(rng.uniform(a, b, size=n if ev(name) else 0))
        return _rows(dtype, t, rng)

    modes = stream("modes", sg.MODE_DTYPE, 57.0)
    modes["mode"] = rng.integers(0, 4, size=len(modes))
    control = _rows(sg.CONTROL_DTYPE, np.empty(0), rng)
    if on("control"):
        t = _times(a, b, rates.get("control", 1000.0), rng, jitter=False)
        control = _rows(sg.CONTROL_DTYPE, np.empty(len(t)), rng)
        control["t_ns"] = np.round(t * 1e9).astype(np.int64)
        control["estimate_t_ns"] = np.maximum(control["t_ns"] - 5_000_000, 0)
    impacts = event("impacts", sg.IMPACT_DTYPE, 3)
    impacts["kind"] = rng.integers(0, 3, size=len(impacts))
    mic = event("mic", sg.MIC_DTYPE, 4)[::-1].copy()  # out of order: the writer sorts them
    if len(mic):
        mic["amplitude"][0] = -0.5  # clipped to 0
    paddle = stream("paddle", sg.PADDLE_DTYPE, 10.0)
    return sg.Segment(
        truth=stream("truth", sg.TRUTH_DTYPE, 60.0), observer=stream("observer", sg.OBSERVER_STATE_DTYPE, 60.0),
        modes=modes, blobs=(stream("blob0", sg.BLOB_DTYPE, 60.0), stream("blob1", sg.BLOB_DTYPE, 60.0)),
        joints=stream("joints", sg.JOINT_DTYPE, 250.0), truth_impacts=impacts, mic=mic,
        pokes=event("pokes", sg.POKE_DTYPE, 1), paddle=paddle, frame_times=np.empty(0),
        frame_dropped=np.zeros((0, 2), bool), frames=None, control=control,
        mic_delivered=np.zeros(0, sg.MIC_DELIVERED_DTYPE))


def record(path, plan, how, ths=None, **opts):
    """A recording of ``plan`` (episodes: (episode, t0_ns, [segments], end_offset_s)) written
    the way ``how`` (a PATHS key), every segment under TH or under the next of ``ths``, each
    episode ended by ``end_episode`` (its pending batches in one compiled call for
    "chunked"); returns its bytes."""
    ths = iter(ths) if ths is not None else None
    ends = []
    with Recorder.open(path, RunMetadata(source="sim", seed="5"), **opts) as rec:
        for ep, t0_ns, segs, end_s in plan:
            rec.episode_start(ep, t0_ns, seed=5, pos_m=[0.0, 0.1, 1.0], vel_mps=[0.0, 0.0, 0.5])
            for seg in segs:
                sw.write_segment(rec, ep, t0_ns, seg, TH if ths is None else next(ths), "v7", **PATHS[how])
            ends.append(sw.end_episode(rec, ep, t0_ns + int(round(end_s * 1e9)), "success", time_to_rest_s=1.25,
                                       chunked=how == "chunked"))
    return path.read_bytes()


def same_files(tmp_path, plan, taken, **opts):
    """The three paths' files are equal, and the short path wrote every segment but (at
    most) the two warm-up ones; returns the bytes."""
    got = {}
    for how in PATHS:
        before = dict(taken)
        got[how] = record(tmp_path / f"{how}.mcap", plan, how, **opts)
        if how == "chunked":
            declined = taken[False] - before[False]
            assert declined <= 2 and taken[True] - before[True] == sum(len(p[2]) for p in plan) - declined
    assert got["chunked"] == got["packed"] == got["general"]
    assert read_info(tmp_path / "chunked.mcap").complete
    return got["chunked"]


def warm(rng):
    """The first segments, with every stream and event, up to past the first flush period:
    they register the channels (a batch channel at its first message), which the short path
    leaves to the general one."""
    return [segment(0.0, 0.5, rng), segment(0.5, 1.2, rng)]


def test_segments_of_two_episodes_give_the_general_files(tmp_path, taken):
    """Whole segments; the second episode starts inside the batch window the first one ends
    in (t0 not on a window), so a window holds two episodes' batches."""
    rng = np.random.default_rng(1)
    plan = [(0, 0, [*warm(rng), segment(1.2, 2.4, rng), segment(2.4, 3.1, rng)], 3.1),
            (1, 3_250_000_000, [segment(0.0, 1.0, rng), segment(1.0, 2.0, rng), segment(2.0, 2.3, rng)], 2.3),
            (2, 5_600_000_123, [segment(0.0, 1.0, rng), segment(1.0, 1.6, rng)], 1.6)]
    assert len(same_files(tmp_path, plan, taken)) > 50_000


def test_empty_segments_and_events_only(tmp_path, taken):
    rng = np.random.default_rng(2)
    no_streams = dict(streams=False)
    plan = [(0, 0, [*warm(rng), segment(1.2, 2.0, rng, **no_streams), segment(2.0, 2.2, rng, streams=False,
                                                                            events=False),
                    segment(2.2, 2.2, rng), segment(2.2, 2.2, rng, streams=False, events=False), segment(2.2, 3.5, rng, **no_streams),
                    segment(3.5, 3.6, rng, streams={"modes"}, events={"mic"}),
                    segment(3.6, 4.6, rng, streams={"control", "paddle"}, events=False)], 4.7),
            (1, 5_000_000_000, [segment(0.0, 2.5, rng, **no_streams), segment(2.5, 3.0, rng, streams=False,
                                                                              events=False)], 3.0)]
    same_files(tmp_path, plan, taken)


def test_buffers_carried_over_several_segments(tmp_path, taken):
    """Batch windows (2.5 s) longer than the segments, flush periods (1.5 s) of their own:
    a buffer goes on over several segments and a flush writes some buffers and not others."""
    rng = np.random.default_rng(3)
    segs = warm(rng) + [segment(1.2 + 0.3 * k, 1.5 + 0.3 * k, rng, events=k % 3 == 0) for k in range(20)]
    plan = [(0, 700_000_000, segs, 6.5), (1, 8_100_000_000, [segment(0.0, 0.3, rng), segment(0.3, 4.0, rng)], 4.0)]
    same_files(tmp_path, plan, taken, batch_s=2.5, flush_s=1.5)


@pytest.mark.parametrize("which", [[0, 0, 1, 1, 1], [0, 0, 1, 0, 0]])
def test_thresholds_equal_but_for_a_zeros_sign_give_the_general_files(tmp_path, taken, which):
    """review16c 2: k3 -0.0 and then 0.0 inside one batch window are equal as numbers, so
    the general path keeps the buffer and writes its first scalars; the short path wrote the
    new ones (one /controller/mode message of other bytes). Now it declines such a segment."""
    rng = np.random.default_rng(12)
    segs = [*warm(rng), segment(1.2, 1.25, rng), segment(1.25, 1.3, rng), segment(1.3, 2.2, rng)]
    ths = [(TH, Thresholds(k1_jpkg=1.5, k2_m=0.25, k3_mps=0.0, k4_jpkg=2.0))[w] for w in which]
    got = {how: record(tmp_path / f"{how}.mcap", [(0, 0, segs, 2.2)], how, ths=ths, batch_s=1.0) for how in PATHS}
    assert got["chunked"] == got["packed"] == got["general"]
    assert taken[False] >= 3  # the two warm-up segments and the first under the other sign


def test_chunks_closed_past_chunk_size(tmp_path, taken):
    """Small chunks: mcap closes one past chunk_size in the middle of a segment, several times."""
    rng = np.random.default_rng(4)
    plan = [(0, 0, warm(rng) + [segment(1.2 + k, 2.2 + k, rng) for k in range(4)], 5.2)]
    same_files(tmp_path, plan, taken, chunk_size=9000, flush_s=3.0, batch_s=0.25)


def test_a_chunk_filled_to_exactly_chunk_size(tmp_path, taken, monkeypatch):
    """chunk_size equal to the chunk's bytes after one of the short path's messages: mcap
    closes only past it (the chunk then holds more), as the general path."""
    rng = np.random.default_rng(5)
    plan = [(0, 0, [*warm(rng), segment(1.2, 2.2, rng), segment(2.2, 3.2, rng)], 3.2)]
    fills = []
    add = mcapout._ChunkFastPath.add_message

    def tracked(self, *a):
        add(self, *a)
        fills.append(self._chunks.record_writer._buffer.tell())

    monkeypatch.setattr(mcapout._ChunkFastPath, "add_message", tracked)
    record(tmp_path / "probe.mcap", plan, "packed", flush_s=10.0, batch_s=0.25)
    monkeypatch.setattr(mcapout._ChunkFastPath, "add_message", add)
    exact = fills[len(fills) * 2 // 3]  # after a message of the last segment (the short path's)
    data = same_files(tmp_path, plan, taken, flush_s=10.0, batch_s=0.25, chunk_size=exact)
    # one byte less and the chunk closes right after that message: another file
    less = tmp_path / "less"
    less.mkdir()
    assert same_files(less, plan, taken, flush_s=10.0, batch_s=0.25, chunk_size=exact - 1) != data


def test_refused_values_raise_the_general_error(tmp_path, taken):
    """A value the general path refuses: the short path declines and the general path raises."""
    rng = np.random.default_rng(6)
    bad = segment(1.2, 2.2, rng)
    bad.truth_impacts["kind"][0] = 7
    with pytest.raises(RecordingError, match="kind"):
        record(tmp_path / "a.mcap", [(0, 0, [*warm(rng), bad], 2.2)], "chunked")
    assert taken == {True: 0, False: 3}
    back = segment(1.2, 2.2, rng)
    back.truth["t_s"][5] = back.truth["t_s"][4] - 0.01
    with pytest.raises(RecordingError, match="non-decreasing"):
        record(tmp_path / "b.mcap", [(0, 0, [*warm(rng), back], 2.2)], "chunked")
    assert taken == {True: 0, False: 6}


def _job(tmp_path, name, episodes, deployment=None, seed=77):
    cfg = dataclasses.replace(SimConfig(), frames=False, pokes=SimConfig().pokes._replace(rate_hz=0.7))
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    job, = sim.plan_jobs(tmp_path / name, episodes, seed, episodes, cfg, th, deployment=deployment)
    return job


def test_simulated_runs_give_the_general_files(tmp_path, taken, monkeypatch):
    """run_job end to end (pokes on): the short path against the general calls."""
    fast = _job(tmp_path, "fast", 4)
    sim.run_job(fast)
    assert taken[True] > 10 and taken[False] <= 4  # it declines only where a channel is new
    general = sw.write_segment
    monkeypatch.setattr(sim, "write_segment", lambda *a, **k: general(*a, packed=False, **k))
    monkeypatch.setattr(sim, "end_episode", lambda *a, **k: sw.end_episode(*a, chunked=False, **k))
    slow = _job(tmp_path, "slow", 4)
    sim.run_job(slow)
    a, b = (open(j.path, "rb").read() for j in (fast, slow))
    assert len(a) > 100_000 and a == b


def test_deployment_runs_give_the_general_files(tmp_path, taken, monkeypatch):
    """A deployment run: /controller/behaviour as rows, each segment's first sample a switch or
    not against the last one of the segment before (the short path keeps it for the next)."""
    dep = read_deployment(pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "deployment_default.json")
    fast = _job(tmp_path, "fast", 4, dep, seed=78)
    sim.run_job(fast)
    assert taken[True] > 10
    general = sw.write_segment
    monkeypatch.setattr(sim, "write_segment", lambda *a, **k: general(*a, packed=False, **k))
    monkeypatch.setattr(sim, "end_episode", lambda *a, **k: sw.end_episode(*a, chunked=False, **k))
    slow = _job(tmp_path, "slow", 4, dep, seed=78)
    sim.run_job(slow)
    a, b = (open(j.path, "rb").read() for j in (fast, slow))
    assert a == b
    switched = [m.data["switched"] for m in iter_decoded(fast.path, [ch.CONTROLLER_BEHAVIOUR])]
    assert len(switched) > 10 and sum(int(s.sum()) for s in switched) > 0


@pytest.mark.parametrize("deployment", [False, True])
def test_scalars_known_by_identity_in_a_run(tmp_path, taken, monkeypatch, deployment):
    """In a run the batches' scalars are the same tuple objects from segment to segment
    (SegmentChunker.stable / _episode_scalars), so the exact comparison of a carried
    buffer's scalars and the ends' key are made only when they are new (an episode's first
    segments), not for every slot of every segment; the files stay the general path's."""
    dep = None
    if deployment:
        dep = read_deployment(pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "deployment_default.json")
    keys = []
    exact = sc._exact_key
    monkeypatch.setattr(sc, "_exact_key", lambda s: keys.append(1) or exact(s))
    fast = _job(tmp_path, "fast", 4, dep, seed=79)
    sim.run_job(fast)
    assert taken[True] > 10
    assert len(keys) <= 3 * 4  # a few per episode; it was ~11 per segment before
    monkeypatch.setattr(sc, "_exact_key", exact)
    general = sw.write_segment
    monkeypatch.setattr(sim, "write_segment", lambda *a, **k: general(*a, packed=False, **k))
    monkeypatch.setattr(sim, "end_episode", lambda *a, **k: sw.end_episode(*a, chunked=False, **k))
    slow = _job(tmp_path, "slow", 4, dep, seed=79)
    sim.run_job(slow)
    assert open(fast.path, "rb").read() == open(slow.path, "rb").read()


@pytest.fixture
def ended(monkeypatch):
    """Counts the episode ends the short path wrote (True) and declined (False)."""
    got = {True: 0, False: 0}
    end = sc.SegmentChunker.end

    def counted(self, *a, **k):
        ok = end(self, *a, **k)
        got[ok] += 1
        return ok

    monkeypatch.setattr(sc.SegmentChunker, "end", counted)
    return got


def test_episode_ends_write_the_pending_batches_as_the_general_call(tmp_path, taken, ended):
    """SegmentChunker.end (Recorder.episode_end's advance and emit_all in the kernel): an end
    in the flush period of the last samples, one past a flush boundary (the earlier buffers
    first, the chunk closed, then the rest in CHANNELS order), and one many periods later;
    small chunks closed past chunk_size among the end's messages."""
    rng = np.random.default_rng(21)
    plan = [(0, 0, [*warm(rng), segment(1.2, 2.0, rng)], 2.1),
            (1, 2_300_000_000, [segment(0.0, 0.6, rng), segment(0.6, 1.6, rng)], 1.9),
            (2, 5_000_000_000, [segment(0.0, 0.4, rng)], 7.5)]
    for k, opts in enumerate(({}, {"chunk_size": 5000}, {"batch_s": 0.7, "flush_s": 1.3})):
        before = ended[True]
        (tmp_path / str(k)).mkdir()
        same_files(tmp_path / str(k), plan, taken, **opts)
        assert ended[True] - before == 3 and ended[False] == 0


def test_a_refused_episode_end_writes_nothing_first(tmp_path):
    """A bad outcome is refused before any pending batch is written, on both paths, and the
    files written on (the batches by the recorder's close) are the same."""
    rng = np.random.default_rng(22)
    segs = [*warm(rng), segment(1.2, 1.9, rng)]
    got = {}
    for how in ("chunked", "general"):
        path = tmp_path / f"{how}.mcap"
        with Recorder.open(path, RunMetadata(source="sim", seed="5")) as rec:
            rec.episode_start(0, 0, seed=5, pos_m=[0.0, 0.1, 1.0], vel_mps=[0.0, 0.0, 0.5])
            for seg in segs:
                sw.write_segment(rec, 0, 0, seg, TH, "v7", **PATHS[how])
            pending = len(rec._batches._buffers)
            with pytest.raises(RecordingError, match="expected outcome"):
                sw.end_episode(rec, 0, 2_000_000_000, "bogus", chunked=how == "chunked")
            assert pending and len(rec._batches._buffers) == pending
            with pytest.raises(RecordingError, match="never started"):
                sw.end_episode(rec, 3, 2_000_000_000, "success", chunked=how == "chunked")
            sw.end_episode(rec, 0, 2_000_000_000, "success", chunked=how == "chunked")
        got[how] = path.read_bytes()
    assert got["chunked"] == got["general"]


@pytest.mark.parametrize("opts", [{}, {"chunk_size": 5000}, {"batch_s": 0.7, "flush_s": 1.3}])
def test_episode_ends_on_a_flush_boundary_and_without_samples(tmp_path, taken, ended, opts):
    """The ends the other test leaves out: exactly on a flush boundary (and on the next one
    again), an episode with no segment at all, one whose only segment has no stream sample
    and no event, and one that ends at its start with samples after it. Every end takes the
    short path and the files are the general call's."""
    rng = np.random.default_rng(31)
    flush = opts.get("flush_s", 1.0)
    plan = [(0, 0, [*warm(rng), segment(1.2, 2 * flush, rng)], 2 * flush),
            (1, int(round((2 * flush + 0.1) * 1e9)), [], 0.3),
            (2, int(round(3 * flush * 1e9)) - 50_000_000, [segment(0.0, 0.2, rng, streams=False, events=False)], 0.05),
            (3, int(round(4 * flush * 1e9)), [segment(0.0, 0.8, rng)], 0.0),
            (4, int(round(5 * flush * 1e9)), [segment(0.0, flush, rng)], flush)]
    before = ended[True]
    same_files(tmp_path, plan, taken, **opts)
    assert ended[True] - before == len(plan) and ended[False] == 0
