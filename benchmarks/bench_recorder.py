"""Recorder benchmarks (prints figures, asserts nothing).

1. Encoding one 1,000-sample JointBatch: ingest.recording.wire.encode_batch vs the generated
   protobuf class (building the message from numpy arrays + SerializeToString, and
   SerializeToString alone), and decode_batch vs FromString. Microseconds, median of 7.
2. Recorder throughput for 60 s of simulated no-frames data at the simulator's rates
   (observer 60 Hz, truth 60 Hz, modes 60 Hz, blobs 2 x 60 Hz, joints 200 Hz, paddle
   10 Hz, ~2 mic + 2 truth impacts/s), added in bulk once per simulated second (the
   simulator's way) and, for comparison, in 10 ms slabs: simulated seconds written per
   wall second and bytes per simulated second, for zstd and lz4.
3. Reading it back: batch messages/s and samples/s with ingest.recording.reader.iter_decoded.
4. zstd levels on the chunks of a real no-frames simulator recording (4 default episodes, seed
   5): compress and decompress time per chunk and bytes, medians of 7, levels 3 (zstd's
   default, mcap's, what every recording is written at), 1, -1 and -3 (what a faster level
   would give; mcap's writer takes no other level, README "The recording contract").

Usage: python benchmarks/bench_recorder.py
"""

from __future__ import annotations

import os
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from ingest.recording import channels as ch  # noqa: E402
from ingest.recording import wire  # noqa: E402
from ingest.recording.proto import dpp_pb2  # noqa: E402
from ingest.recording.reader import iter_decoded  # noqa: E402
from ingest.recording.recorder import Recorder, RunMetadata  # noqa: E402

NS = 1_000_000_000


def median_us(fn, number: int, repeat: int = 7) -> float:
    """Median over ``repeat`` runs of the mean time of ``number`` calls, in microseconds."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(runs)


def bench_encoding() -> None:
    rng = np.random.default_rng(0)
    n = 1000
    _, names = wire.message_fields("JointBatch")
    cols = {k: rng.normal(size=n) for k in names if k != "t_ns"}
    cols["t_ns"] = np.arange(n, dtype=np.int64) * 5_000_000

    def build():
        m = dpp_pb2.JointBatch(episode=3)
        for k, v in cols.items():
            getattr(m, k).extend(v.tolist())
        return m

    msg = build()
    data = wire.encode_batch("JointBatch", {"episode": 3}, cols)
    assert data == msg.SerializeToString()
    print("JointBatch, 1,000 samples (13 columns, %d bytes), us per call, median of 7:" % len(data))
    print(f"  wire.encode_batch                      {median_us(lambda: wire.encode_batch('JointBatch', {'episode': 3}, cols), 500):8.1f}")
    print(f"  protobuf build from arrays + serialize {median_us(lambda: build().SerializeToString(), 50):8.1f}")
    print(f"  protobuf SerializeToString only        {median_us(msg.SerializeToString, 500):8.1f}")
    print(f"  wire.decode_batch                      {median_us(lambda: wire.decode_batch('JointBatch', data), 500):8.1f}")
    print(f"  protobuf FromString + to numpy         {median_us(lambda: [np.array(getattr(m, k)) for m in [dpp_pb2.JointBatch.FromString(data)] for k in cols], 50):8.1f}")


def write_60s(path: str, compression: str, slab_ns: int, batch_s: float = 1.0, flush_s: float = 1.0) -> tuple[float, int, int]:
    """Write 60 simulated seconds, adding each channel's samples in bulk once per
    ``slab_ns``; returns (wall s, file bytes, messages)."""
    rng = np.random.default_rng(1)
    seconds = 60
    # pre-generate the data so that only the recorder is timed
    t60 = np.arange(0, seconds * NS, 16_666_667, dtype=np.int64)
    t200 = np.arange(0, seconds * NS, 5_000_000, dtype=np.int64)
    t10 = np.arange(0, seconds * NS, 100_000_000, dtype=np.int64)
    n60, n200 = t60.size, t200.size
    # distinct random arrays per channel (random doubles barely compress: a worst case)
    pos, vel = rng.normal(size=(2, n60, 3)), rng.normal(size=(2, n60, 3))
    var = rng.random((n60, 6))
    flags = rng.random(n60) < 0.5
    modes = rng.integers(0, 3, n60)
    feats = rng.normal(size=(3, n60))
    uv, mass = rng.random((2, n60, 2)) * 320, rng.random((2, n60)) * 100
    q = rng.normal(size=(4, n200, 3))
    quats = rng.normal(size=(t10.size, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    t_imp = np.sort(rng.integers(0, seconds * NS, 2 * seconds))
    kw = dict(thresholds_version="bench", k1_jpkg=1.0, k2_m=0.2, k3_mps=0.5, k4_jpkg=0.1)
    meta = RunMetadata(source="sim", seed="1", created_by="benchmarks/bench_recorder.py")

    t_start = time.perf_counter()
    with Recorder.open(path, meta, compression=compression, batch_s=batch_s, flush_s=flush_s) as rec:
        rec.episode_start(0, 0, seed=1, pos_m=[0, 0, 1], vel_mps=[0, 0, 0])
        i_imp = 0
        for a in range(0, seconds * NS, slab_ns):
            b = a + slab_ns
            i0, i1 = np.searchsorted(t60, [a, b])
            j0, j1 = np.searchsorted(t200, [a, b])
            p0, p1 = np.searchsorted(t10, [a, b])
            s = slice(i0, i1)
            rec.add_ball_states(ch.OBSERVER_STATE, 0, t60[s], pos[0, s], vel[0, s], var[s], flags[s], flags[s])
            rec.add_ball_states(ch.TRUTH_STATE, 0, t60[s], pos[1, s], vel[1, s], var[s] * 0, flags[s], flags[s])
            rec.add_modes(0, t60[s], modes[s], feats[0, s], feats[1, s], feats[2, s], **kw)
            for c, camera in enumerate(ch.CAMERAS):
                rec.add_blobs(camera, 0, t60[s], uv[c, s], mass[c, s], flags[s], uv[c, s], mass[c, s])
            j = slice(j0, j1)
            rec.add_joints(0, t200[j], q[0, j], q[1, j], q[2, j], q[3, j])
            rec.add_paddle_poses(t10[p0:p1], quats[p0:p1])
            while i_imp < t_imp.size and t_imp[i_imp] < b:
                t = int(t_imp[i_imp])
                rec.impact(ch.MIC_IMPACTS, 0, t, 0.5)
                rec.impact(ch.TRUTH_IMPACTS, 0, t, 1.0, pos_m=[0, 0, 0.1], vn_rel_mps=-1.0, kind=0)
                i_imp += 1
        rec.episode_end(0, seconds * NS, "success", 10.0)
    wall = time.perf_counter() - t_start
    messages = sum(1 for _ in iter_decoded(path, log_time_order=False))
    return wall, os.path.getsize(path), messages


def bench_recorder() -> None:
    print("\nRecorder, 60 s simulated, no frames (best of 3):")
    print(f"  {'compression, bulk add period, batch_s/flush_s':<48} {'sim-s/wall-s':>12} {'bytes/sim-s':>12} {'messages':>9}")
    cases = [
        ("zstd", 1000, 1.0, 1.0),
        ("zstd", 100, 1.0, 1.0),
        ("zstd", 10_000, 1.0, 1.0),
        ("zstd", 1000, 10.0, 10.0),
        ("lz4", 1000, 1.0, 1.0),
        ("lz4", 100, 1.0, 1.0),
        ("lz4", 1000, 10.0, 10.0),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for compression, slab_ms, batch_s, flush_s in cases:
            best = None
            for rep in range(3):
                path = os.path.join(tmp, f"{compression}_{slab_ms}_{batch_s}_{rep}.mcap")
                result = write_60s(path, compression, slab_ms * 1_000_000, batch_s, flush_s)
                if best is None or result[0] < best[0]:
                    best = result
            wall, size, messages = best
            label = f"{compression}, every {slab_ms / 1000:g} s, {batch_s:g} s / {flush_s:g} s"
            print(f"  {label:<48} {60 / wall:12.0f} {size / 60:12.0f} {messages:9d}")
        bench_reading(os.path.join(tmp, "zstd_1000_1.0_0.mcap"))


def bench_reading(path: str) -> None:
    for order in (False, True):
        t0 = time.perf_counter()
        msgs = samples = 0
        for topic, _, _, data in iter_decoded(path, log_time_order=order):
            msgs += 1
            if isinstance(data, dict) and data:
                samples += len(data["t_ns"])
            else:
                samples += 1
        dt = time.perf_counter() - t0
        print(f"\nRead back with iter_decoded(log_time_order={order}): {msgs / dt:,.0f} messages/s, "
              f"{samples / dt:,.0f} samples/s, 60 sim-s in {dt * 1e3:.0f} ms")


def bench_zstd_levels() -> None:
    import dataclasses

    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from ingest.stages.simulate import simulate_batch
    from pipeline.params import SimConfig

    text = (pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "thresholds_hand_tuned.json").read_text()
    with tempfile.TemporaryDirectory() as tmp:
        s = simulate_batch(pathlib.Path(tmp) / "r", 4, 5, dataclasses.replace(SimConfig(), frames=False), text,
                           per_file=4)
        with open(s.files[0], "rb") as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    raw = [zstandard.ZstdDecompressor().decompress(c.data) for c in chunks]
    total = sum(map(len, raw))
    print(f"\nzstd levels on the {len(raw)} chunks of a no-frames recording ({s.simulated_s:.0f} simulated s, "
          f"{total / len(raw) / 1e3:.0f} kB a chunk uncompressed), us per chunk, median of 7:")
    sizes, comp, dec = {}, {}, {}
    levels = (3, 1, -1, -3)
    runs: dict[int, list[float]] = {lv: [] for lv in levels}
    cs = {lv: zstandard.ZstdCompressor(level=lv) for lv in levels}
    for _ in range(7):
        for lv in levels:
            t0 = time.perf_counter()
            out = [cs[lv].compress(r) for r in raw]
            runs[lv].append((time.perf_counter() - t0) / len(raw) * 1e6)
            sizes[lv] = sum(map(len, out))
            comp[lv] = out
    for lv in levels:
        d = zstandard.ZstdDecompressor()
        t0 = time.perf_counter()
        for _ in range(7):
            for c in comp[lv]:
                d.decompress(c)
        dec[lv] = (time.perf_counter() - t0) / 7 / len(raw) * 1e6
        print(f"  level {lv:3d}: compress {statistics.median(runs[lv]):6.0f}  decompress {dec[lv]:6.0f}  "
              f"bytes {sizes[lv] / sizes[3]:.3f} of level 3 ({sizes[lv] / total:.3f} of uncompressed)")


if __name__ == "__main__":
    bench_encoding()
    bench_recorder()
    bench_zstd_levels()
