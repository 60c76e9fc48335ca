"""Encode and decode mono8 camera frames for recordings (raw, PNG, JPEG).

A frame is a (height, width) uint8 array, row-major, one byte per pixel (DN). ``raw``
is exactly those bytes (step = width bytes, foxglove.RawImage encoding "mono8");
``png`` and ``jpeg`` are the standard file formats as written by OpenCV (the payload of
a foxglove.CompressedImage with format "png" / "jpeg"). PNG is written with zlib level 1,
strategy HUFFMAN_ONLY and row filter NONE (``PNG_PARAMS``): on our frames (iid sensor
noise around the black level, one small bright disc) string matching and prediction
filters only add cost, so this is both the smallest (~16 kB vs ~27 kB for OpenCV's
defaults at level 1) and the fastest setting measured. Every failure raises
``pipeline.errors.RecordingError`` naming the encoding and what was wrong.
"""

from __future__ import annotations

import cv2
import numpy as np

from ingest.recording.runmeta import FRAME_ENCODINGS as ENCODINGS
from pipeline.errors import RecordingError

#: cv2.imwrite flags for PNG: zlib level 1, Huffman coding only, no row filter (the
#: filter flag exists in OpenCV >= 4.11 only; older builds use their default filter).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
if hasattr(cv2, "IMWRITE_PNG_FILTER"):
    PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def _check_encoding(encoding: str) -> None:
    if encoding not in ENCODINGS:
        raise RecordingError(f"frame encoding {encoding!r} is unknown; allowed: {', '.join(ENCODINGS)}")


def encode_frame(img: np.ndarray, encoding: str, jpeg_quality: int = 90) -> bytes:
    """Encode a (H, W) uint8 mono8 frame as ``encoding`` in {"raw", "png", "jpeg"}.

    jpeg_quality: 1..100 (only used for "jpeg"). Returns the payload bytes.
    """
    _check_encoding(encoding)
    if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint8:
        desc = f"{img.dtype} array of shape {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
        raise RecordingError(f"frame encoding {encoding!r}: expected a 2-D uint8 (mono8) array, got {desc}")
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise RecordingError(f"frame encoding {encoding!r}: empty image of shape {img.shape}")
    if encoding == "raw":
        return np.ascontiguousarray(img).tobytes()
    if encoding == "png":
        ok, buf = cv2.imencode(".png", img, PNG_PARAMS)
    else:
        if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, (int, np.integer)) \
                or not 1 <= jpeg_quality <= 100:
            raise RecordingError(f"frame encoding 'jpeg': quality must be an integer in 1..100, got {jpeg_quality!r}")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not ok:
        raise RecordingError(f"frame encoding {encoding!r}: OpenCV failed to encode a {img.shape} image")
    return buf.tobytes()


def decode_frame(data: bytes | bytearray | memoryview, encoding: str, width: int, height: int) -> np.ndarray:
    """Decode a payload written by ``encode_frame`` into a new writable (height, width) uint8 array.

    width, height: expected image size in pixels; a payload of another size, a
    non-mono8 image or undecodable bytes raise RecordingError.
    """
    _check_encoding(encoding)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise RecordingError(f"frame encoding {encoding!r}: expected bytes, got {type(data).__name__}")
    if width < 1 or height < 1:
        raise RecordingError(f"frame encoding {encoding!r}: invalid image size {width}x{height}")
    buf = np.frombuffer(data, dtype=np.uint8)
    if encoding == "raw":
        if buf.size != width * height:
            raise RecordingError(f"frame encoding 'raw': size mismatch, expected {width}*{height} = "
                                 f"{width * height} bytes, got {buf.size}")
        return buf.reshape(height, width).copy()
    if buf.size == 0:
        raise RecordingError(f"frame encoding {encoding!r}: empty payload")
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"frame encoding {encoding!r}: {buf.size} bytes are not a decodable {encoding} image")
    if img.ndim != 2 or img.dtype != np.uint8:
        raise RecordingError(f"frame encoding {encoding!r}: expected a mono8 image, decoded {img.dtype} "
                             f"of shape {img.shape}")
    if img.shape != (height, width):
        raise RecordingError(f"frame encoding {encoding!r}: expected {width}x{height} pixels, decoded "
                             f"{img.shape[1]}x{img.shape[0]}")
    return img
