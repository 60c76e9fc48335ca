"""Camera frames of ROS 2 bags: the CDR bytes of a sensor_msgs/Image or CompressedImage ->
a grey (height, width) uint8 frame, as the dataset serves frames of ingested bags."""

from __future__ import annotations

import numpy as np

from ingest.ros2.msgtypes import T_COMPRESSED, T_IMAGE, typestore
from pipeline.errors import RecordingError


def decode_image_cdr(payload: bytes | memoryview, encoding: str) -> np.ndarray:
    """A (height, width) uint8 grey image from the CDR bytes of a sensor_msgs/Image or
    CompressedImage (``encoding``: the frames table's ``ros2:Image:<enc>`` or
    ``ros2:CompressedImage:<format>``). mono8/8UC1 are taken as they are (row padding
    dropped), bgr8/rgb8/bgra8/rgba8 converted to grey (OpenCV's weights), mono16/16UC1
    scaled by 1/256; compressed images are decoded as grey. RecordingError otherwise."""
    import cv2

    ts = typestore()
    kind = encoding.split(":")[1] if encoding.count(":") >= 2 else ""
    if kind == "Image":
        msg = ts.deserialize_cdr(payload, T_IMAGE)
        w, h, step, enc = int(msg.width), int(msg.height), int(msg.step), msg.encoding
        data = np.asarray(msg.data, np.uint8)
        channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono16": 2, "16UC1": 2}
        c = channels.get(enc)
        if c is None:
            raise RecordingError(f"image encoding {enc!r} is not supported; supported: {', '.join(channels)}")
        if w < 1 or h < 1 or step < w * c or data.size < step * h:
            raise RecordingError(f"sensor_msgs/Image {w}x{h} {enc} with step {step}: {data.size} bytes of data, "
                                 f"expected {step * h}")
        rows = data[:step * h].reshape(h, step)[:, :w * c]
        if c == 1:
            return np.ascontiguousarray(rows)
        if c == 2:
            dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
            return (np.ascontiguousarray(rows).view(dt).reshape(h, w) >> 8).astype(np.uint8)
        img = np.ascontiguousarray(rows).reshape(h, w, c)
        code = {"bgr8": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY,
                "rgba8": cv2.COLOR_RGBA2GRAY}[enc]
        return cv2.cvtColor(img, code)
    if kind == "CompressedImage":
        msg = ts.deserialize_cdr(payload, T_COMPRESSED)
        buf = np.asarray(msg.data, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if img is None:
            raise RecordingError(f"sensor_msgs/CompressedImage format {msg.format!r}: {buf.size} bytes do not decode")
        return img
    raise RecordingError(f"frame encoding {encoding!r} is not a ROS 2 image encoding")
