"""Benchmark of camera frames: rendering, encodings, MCAP size and detection speed.

Renders a ball bouncing through the workspace seen by both default cameras (60 Hz
stereo, default ``Cameras`` parameters), then for each frame encoding reports bytes per
frame, MB (1e6 bytes) per simulated second inside an in-memory MCAP (zstd chunks of
1 MiB, one foxglove.RawImage / foxglove.CompressedImage protobuf message per frame),
encode frames/s and "decode + full_search + window_centroid" frames/s on one core
(medians of 5 repeats). Also prints render_frame and window_centroid microseconds per
call, and, when raw+zstd exceeds 2 MB/s, how sizes depend on read_noise_dn.

Usage: python benchmarks/bench_frames.py [--seconds 4] [--repeats 5]
A script, not a test: it prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import statistics
import sys
import time

import cv2
import numpy as np
import zstandard
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import Writer
from mcap_protobuf.writer import register_schema

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from ingest.recording.frames import decode_frame, encode_frame  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline import imaging  # noqa: E402
from pipeline.params import Cameras, Observer, Physics  # noqa: E402

ENCODINGS = [("raw", None), ("png", None), ("jpeg", 80), ("jpeg", 90), ("jpeg", 95)]


def trajectory(seconds: float, rate_hz: float) -> np.ndarray:
    """Ball centres (n, 3) in m: bounces between z = 0 and 1.4 m while drifting in x and y."""
    g = Physics().gravity_mps2
    apex = 1.4
    period = 2.0 * math.sqrt(2.0 * apex / g)
    t = np.arange(int(round(seconds * rate_hz))) / rate_hz
    tau = np.mod(t, period) - period / 2.0
    z = apex - 0.5 * g * tau ** 2
    x = 0.675 + 0.3 * np.sin(0.9 * t)
    y = 0.4 * np.sin(1.3 * t + 0.5)
    return np.column_stack([x, y, z])


def render_all(cams: Cameras, pts: np.ndarray, seed: int = 1) -> tuple[list[np.ndarray], list[tuple[float, float]]]:
    """Render both cameras for every point; returns frames (left, right interleaved) and true (u, v)."""
    cal = cam.default_stereo(cams)
    rng = np.random.default_rng(seed)
    w, h = cal.width, cal.height
    hot = [imaging.make_hot_pixels(rng, w, h, cams.hot_pixel_fraction) for _ in range(2)]
    frames, truth = [], []
    r_m = Physics().ball_radius_m
    for X in pts:
        for i in range(2):
            u, v, depth = cam.project_point(cal.K[i], cal.D[i], cal.R[i], cal.t[i], X)
            radius = cam.ball_radius_px(cal.K[i], depth, r_m)
            uj = u + cams.centroid_jitter_px * rng.standard_normal()
            vj = v + cams.centroid_jitter_px * rng.standard_normal()
            out = np.empty((h, w), np.uint8)
            imaging.render_frame(out, uj, vj, radius, True, cams, hot[i][0], hot[i][1], rng)
            frames.append(out)
            truth.append((uj, vj))
    return frames, truth


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def mcap_size(payloads: list[bytes], encoding: str, width: int, height: int, rate_hz: float) -> int:
    """Size in bytes of an MCAP (default zstd, 1 MiB chunks) holding the payloads as foxglove images."""
    buf = io.BytesIO()
    writer = Writer(buf, chunk_size=1024 * 1024)
    writer.start()
    cls = RawImage if encoding == "raw" else CompressedImage
    schema = register_schema(writer, cls)
    channels = [writer.register_channel(f"/camera_{n}/image", "protobuf", schema) for n in ("left", "right")]
    for k, data in enumerate(payloads):
        stamp_ns = int(round((k // 2) * 1e9 / rate_hz))
        if encoding == "raw":
            msg = RawImage(width=width, height=height, encoding="mono8", step=width, data=data,
                           frame_id=f"camera_{('left', 'right')[k % 2]}")
        else:
            msg = CompressedImage(data=data, format=encoding, frame_id=f"camera_{('left', 'right')[k % 2]}")
        msg.timestamp.FromNanoseconds(stamp_ns)
        writer.add_message(channels[k % 2], log_time=stamp_ns, data=msg.SerializeToString(), publish_time=stamp_ns,
                           sequence=k)
    writer.finish()
    return buf.tell()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds of 60 Hz stereo (default 4)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cams = Cameras()
    obs = Observer()
    half, thr = int(obs.window_half_px), obs.threshold_dn
    pts = trajectory(args.seconds, cams.rate_hz)
    sim_s = len(pts) / cams.rate_hz

    # warm-up (numba compile or cache load), then timed rendering
    render_all(cams, pts[:2])
    t0 = time.perf_counter()
    frames, truth = render_all(cams, pts)
    n = len(frames)
    w, h = frames[0].shape[1], frames[0].shape[0]
    cal = cam.default_stereo(cams)
    rng = np.random.default_rng(2)
    hot = imaging.make_hot_pixels(rng, w, h, cams.hot_pixel_fraction)
    out = np.empty((h, w), np.uint8)
    imaging.render_frame(out, 100.5, 80.5, 2.5, True, cams, hot[0], hot[1], rng)
    reps = 2000
    render_us = 1e6 * median_time(lambda: [imaging.render_frame(out, 100.5, 80.5, 2.5, True, cams, hot[0], hot[1], rng)
                                           for _ in range(reps)], args.repeats) / reps
    imaging.window_centroid(out, 101.0, 80.0, half, thr)
    win_us = 1e6 * median_time(lambda: [imaging.window_centroid(out, 101.0, 80.0, half, thr) for _ in range(reps * 5)],
                               args.repeats) / (reps * 5)
    imaging.full_search(out, thr, 3)
    search_us = 1e6 * median_time(lambda: [imaging.full_search(out, thr, 3) for _ in range(reps)], args.repeats) / reps
    print(f"# {n} frames ({sim_s:.1f} simulated s, 60 Hz stereo, {w}x{h} mono8, f = {cal.K[0][0, 0]:.0f} px), "
          f"rendered in {time.perf_counter() - t0:.2f} s")
    print(f"render_frame: {render_us:.1f} us/call   window_centroid (half {half}): {win_us:.2f} us/call   "
          f"full_search: {search_us:.1f} us/call")

    def detect_all(payloads, encoding):
        found = 0
        for data in payloads:
            img = decode_frame(data, encoding, w, h)
            ok, u, v = imaging.full_search(img, thr, 3)
            if ok:
                ok2, u, v, _ = imaging.window_centroid(img, u, v, half, thr)
                found += ok2
        return found

    rows = []
    raw_payloads = None
    for enc, q in ENCODINGS:
        quality = q or 90
        payloads = [encode_frame(f, enc, quality) for f in frames]
        if enc == "raw":
            raw_payloads = payloads
        t_enc = median_time(lambda: [encode_frame(f, enc, quality) for f in frames], args.repeats)
        found = detect_all(payloads, enc)
        t_det = median_time(lambda: detect_all(payloads, enc), args.repeats)
        size = mcap_size(payloads, enc, w, h, cams.rate_hz)
        errs = []
        for data, (u, v) in zip(payloads, truth):
            img = decode_frame(data, enc, w, h)
            ok, cu, cv = imaging.full_search(img, thr, 3)
            ok, cu, cv, _ = imaging.window_centroid(img, cu, cv, half, thr)
            if ok:
                errs.append(math.hypot(cu - u, cv - v))
        rows.append((f"{enc}" + (f" q{q}" if q else ""), sum(map(len, payloads)) / n, size / n, size / sim_s / 1e6,
                     n / t_enc, n / t_det, found / n, float(np.sqrt(np.mean(np.square(errs))))))
    print()
    print(f"{'encoding':<10}{'B/frame':>9}{'MCAP B/fr':>11}{'MCAP MB/s':>11}{'enc fr/s':>10}{'dec+det fr/s':>14}"
          f"{'found':>7}{'rms err px':>12}")
    for r in rows:
        print(f"{r[0]:<10}{r[1]:>9.0f}{r[2]:>11.0f}{r[3]:>11.2f}{r[4]:>10.0f}{r[5]:>14.0f}{r[6]:>7.3f}{r[7]:>12.3f}")
    zc = zstandard.ZstdCompressor()
    zraw = sum(len(zc.compress(p)) for p in raw_payloads) / n
    zraw_mbs = zraw * n / sim_s / 1e6
    print(f"raw + zstandard.compress (level 3, per frame): {zraw:.0f} B/frame, {zraw_mbs:.2f} MB/s")
    print("(MB/s = 1e6 bytes per simulated second, both cameras; 'found'/'rms err' = detection rate and "
          "error vs the jittered true centre)")

    raw_mcap_mbs = rows[0][3]
    if raw_mcap_mbs > 2.0 or zraw_mbs > 2.0:
        print()
        print("size vs read_noise_dn (MCAP MB/s; B/frame for raw+zstd):")
        print(f"{'read_noise':<12}" + "".join(f"{r[0]:>10}" for r in rows) + f"{'raw+zstd B/fr':>15}")
        for noise in (0.4, 0.6, 0.8, 1.0):
            c2 = cams._replace(read_noise_dn=noise)
            fr2, _ = render_all(c2, pts)
            line = f"{noise:<12.1f}"
            raw2 = None
            for enc, q in ENCODINGS:
                p2 = [encode_frame(f, enc, q or 90) for f in fr2]
                raw2 = p2 if enc == "raw" else raw2
                line += f"{mcap_size(p2, enc, w, h, cams.rate_hz) / sim_s / 1e6:>10.2f}"
            line += f"{sum(len(zc.compress(p)) for p in raw2) / len(raw2):>15.0f}"
            print(line)


if __name__ == "__main__":
    main()
