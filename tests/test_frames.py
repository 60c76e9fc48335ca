"""Frame payload encoding (ingest.recording.frames): round trips and refusals."""

import numpy as np
import pytest

from ingest.recording.frames import decode_frame, encode_frame
from pipeline import imaging
from pipeline.errors import RecordingError
from pipeline.params import Cameras

W, H = 320, 240


def frame(seed=0, u=120.3, v=90.8):
    cams = Cameras()
    rng = np.random.default_rng(seed)
    idx, val = imaging.make_hot_pixels(rng, W, H, cams.hot_pixel_fraction)
    out = np.empty((H, W), np.uint8)
    imaging.render_frame(out, u, v, 2.5, True, cams, idx, val, rng)
    return out


@pytest.mark.parametrize("encoding", ["raw", "png"])
def test_lossless_round_trip(encoding):
    img = frame()
    data = encode_frame(img, encoding)
    assert isinstance(data, bytes)
    back = decode_frame(data, encoding, W, H)
    assert back.dtype == np.uint8 and back.shape == (H, W) and back.flags.writeable
    np.testing.assert_array_equal(back, img)
    if encoding == "raw":
        assert data == img.tobytes() and len(data) == W * H
    else:
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < W * H / 2


def test_raw_decode_accepts_bytearray_and_copies():
    img = frame()
    buf = bytearray(encode_frame(img, "raw"))
    back = decode_frame(buf, "raw", W, H)
    buf[0] ^= 0xFF
    assert back[0, 0] == img[0, 0]
    np.testing.assert_array_equal(decode_frame(memoryview(bytes(buf)), "raw", W, H).reshape(-1)[1:],
                                  img.reshape(-1)[1:])


@pytest.mark.parametrize("quality,tol", [(80, 20), (90, 10), (95, 6)])
def test_jpeg_round_trip_within_tolerance(quality, tol):
    img = frame()
    data = encode_frame(img, "jpeg", jpeg_quality=quality)
    assert data[:2] == b"\xff\xd8"
    back = decode_frame(data, "jpeg", W, H)
    diff = np.abs(back.astype(int) - img.astype(int))
    assert np.mean(diff) < 0.8 and np.percentile(diff, 99.9) <= tol and diff.max() < 4 * tol
    # the ball survives: the window centroid moves by well under a pixel
    a = imaging.window_centroid(img, 120.0, 91.0, 12, 40.0)
    b = imaging.window_centroid(back, 120.0, 91.0, 12, 40.0)
    assert a[0] and b[0] and abs(a[1] - b[1]) < 0.2 and abs(a[2] - b[2]) < 0.2
    # higher quality means more bytes
    assert len(encode_frame(img, "jpeg", jpeg_quality=50)) < len(data)


def test_raw_size_mismatch():
    data = encode_frame(frame(), "raw")
    with pytest.raises(RecordingError, match=r"'raw'.*expected 320\*240 = 76800 bytes, got 76799"):
        decode_frame(data[:-1], "raw", W, H)
    with pytest.raises(RecordingError, match="expected 10\\*10 = 100 bytes"):
        decode_frame(data, "raw", 10, 10)


def test_unknown_encoding_and_bad_inputs():
    img = frame()
    with pytest.raises(RecordingError, match="'bmp' is unknown.*raw, png, jpeg"):
        encode_frame(img, "bmp")
    with pytest.raises(RecordingError, match="'webp' is unknown"):
        decode_frame(b"abc", "webp", W, H)
    with pytest.raises(RecordingError, match="'png'.*2-D uint8.*uint16"):
        encode_frame(img.astype(np.uint16), "png")
    with pytest.raises(RecordingError, match="'raw'.*2-D uint8.*shape \\(240, 320, 3\\)"):
        encode_frame(np.dstack([img] * 3), "raw")
    with pytest.raises(RecordingError, match="quality.*1..100.*0"):
        encode_frame(img, "jpeg", jpeg_quality=0)
    with pytest.raises(RecordingError, match="expected bytes, got str"):
        decode_frame("abc", "raw", W, H)


@pytest.mark.parametrize("encoding", ["png", "jpeg"])
def test_corrupt_or_mismatched_compressed(encoding):
    img = frame()
    data = encode_frame(img, encoding)
    with pytest.raises(RecordingError, match=f"'{encoding}'.*not a decodable"):
        decode_frame(b"\x00" * 100, encoding, W, H)
    with pytest.raises(RecordingError, match=f"'{encoding}': empty payload"):
        decode_frame(b"", encoding, W, H)
    with pytest.raises(RecordingError, match=f"'{encoding}'.*expected 160x120 pixels, decoded 320x240"):
        decode_frame(data, encoding, 160, 120)


def test_png_colour_image_refused():
    import cv2

    ok, buf = cv2.imencode(".png", np.zeros((H, W, 3), np.uint8))
    assert ok
    with pytest.raises(RecordingError, match="'png'.*mono8.*\\(240, 320, 3\\)"):
        decode_frame(buf.tobytes(), "png", W, H)
