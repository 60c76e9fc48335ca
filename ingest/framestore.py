"""Frames of a dataset's runs, read lazily from the recordings (part of ``ingest.dataset.Dataset``).

The ``frames`` table is an index (camera, t_ns, frame_index, encoding, where the payload
lives: chunk offset, message offset, size); ``FrameAccess`` finds a run's recording
(``recording_path``: relative to the dataset first, then the absolute path as ingested),
reads only the chunks that hold the wanted frames (one chunk cached) and decodes the
images (foxglove CompressedImage/RawImage, or a ROS 2 bag's CDR image) to grey levels.
"""

from __future__ import annotations

import os
from typing import Any, Iterator

import numpy as np
import pyarrow.compute as pc
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from ingest import places
from ingest.readerrors import DatasetError
from ingest.recording.frames import decode_frame
from ingest.recording.scan import ScanError, read_chunk_data
from pipeline.errors import RecordingError


class FrameAccess:
    """The frame methods of ``ingest.dataset.Dataset`` (which gives ``path``, ``load``,
    the manifest state ``_state`` and the caches ``_frame_cache``, ``_chunk_cache``)."""

    def _run_entry(self, run_id: str) -> dict:
        if run_id not in self._state.active:
            raise DatasetError(f"{self.path}: unknown run {run_id!r}")
        return self._state.ingest_entry[run_id]

    def _frames_of(self, run_id: str, camera: str) -> dict[str, np.ndarray]:
        key = (run_id, camera)
        idx = self._frame_cache.get(key)
        if idx is None:
            t = self.load("frames", runs=run_id, filter=pc.field("camera") == camera, as_="arrow",
                          columns=["t_ns", "frame_index", "encoding", "chunk_offset", "message_offset", "size_bytes"])
            idx = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
            order = np.argsort(idx["frame_index"], kind="stable")
            idx = {c: v[order] for c, v in idx.items()}
            if len(self._frame_cache) > 64:
                self._frame_cache.clear()
            self._frame_cache[key] = idx
        return idx

    def frame_index(self, run_id: str, camera: str, as_: str = "pandas"):
        """The frame index of one camera of one run (t_ns, frame_index, where it lives)."""
        return self.load("frames", runs=run_id, filter=pc.field("camera") == camera, as_=as_)

    def calibration(self, run_id: str, camera: str) -> dict[str, Any]:
        """The camera's calibration row as a dict (width_px, height_px, K_px, P_px, ...)."""
        t = self.load("calibrations", runs=run_id, filter=pc.field("camera") == camera, as_="arrow")
        if t.num_rows == 0:
            raise DatasetError(f"{self.path}: run {run_id} has no calibration for camera {camera!r}")
        return {k: v[0] for k, v in t.slice(0, 1).to_pydict().items()}

    def recording_path(self, run_id: str) -> str:
        """Where the recording of ``run_id`` is now: its path relative to the dataset folder
        (the dataset and its recordings moved together), else its absolute path as ingested
        (the dataset moved alone). Raises DatasetError naming the places looked at."""
        return self._recording(run_id)

    def _recording(self, run_id: str) -> str:
        e = self._run_entry(run_id)
        path, tried = places.locate(e, self.path)
        if path is not None:
            return path
        notes = []
        for p in tried:
            try:
                notes.append(f"{p} has {os.path.getsize(p)} bytes, ingested {e.get('size_bytes')}")
            except OSError as exc:
                notes.append(f"{p}: {exc.strerror}")
        changed = any("bytes, ingested" in n for n in notes)
        hint = ("the recording changed since it was ingested; re-run dpp ingest on it" if changed else
                f"if the recordings moved, run dpp ingest FOLDER --out {self.path} on their new place to "
                "update the paths")
        raise DatasetError(f"run {run_id}: cannot open its recording ({'; '.join(notes)}); {hint}")

    def _payload(self, path: str, f, chunk_offset: int, message_offset: int, size: int) -> bytes:
        if chunk_offset < 0:
            f.seek(message_offset)
            return f.read(size)
        key = (path, chunk_offset)
        if self._chunk_cache is not None and self._chunk_cache[0] == key:
            data = self._chunk_cache[1]
        else:
            try:
                data = read_chunk_data(f, chunk_offset)
            except ScanError as exc:
                raise DatasetError(f"{path}: cannot read the chunk at byte {chunk_offset}: {exc}") from None
            self._chunk_cache = (key, data)
        return data[message_offset:message_offset + size]

    def _decode(self, run_id: str, camera: str, payload: bytes, encoding: str, where: str) -> np.ndarray:
        try:
            if encoding.startswith("ros2:"):  # a frame of a ROS 2 bag (dpp ingest --map): CDR Image/CompressedImage
                from ingest.ros2.export import decode_image_cdr

                return decode_image_cdr(payload, encoding)
            if encoding == "raw":
                msg = RawImage.FromString(payload)
                if msg.encoding != "mono8" or msg.step != msg.width:
                    raise DatasetError(f"{where}: RawImage encoding {msg.encoding!r} step {msg.step} width "
                                       f"{msg.width}: only mono8 without padding is supported")
                return decode_frame(msg.data, "raw", msg.width, msg.height)
            msg = CompressedImage.FromString(payload)
            cal = self._calibration_size(run_id, camera)
            return decode_frame(msg.data, msg.format or encoding, cal[0], cal[1])
        except RecordingError as exc:
            raise DatasetError(f"{where}: {exc}") from None
        except DatasetError:
            raise
        except Exception as exc:  # protobuf DecodeError
            raise DatasetError(f"{where}: cannot parse the image message ({exc})") from None

    def _calibration_size(self, run_id: str, camera: str) -> tuple[int, int]:
        key = (run_id, "calibration:" + camera)
        cached = self._frame_cache.get(key)
        if cached is None:
            c = self.calibration(run_id, camera)
            cached = {"wh": np.array([c["width_px"], c["height_px"]])}
            self._frame_cache[key] = cached
        return int(cached["wh"][0]), int(cached["wh"][1])

    def read_frame(self, run_id: str, camera: str, t_ns: int | None = None, *, index: int | None = None) -> np.ndarray:
        """One frame of ``camera`` ("left"/"right") of run ``run_id`` as a (height, width)
        uint8 array (grey levels), chosen by its exact time ``t_ns`` (ns since the
        recording start) or by ``index`` (the camera's frame number, from 0). Reads only
        the chunk that holds it from the recording."""
        if (t_ns is None) == (index is None):
            raise DatasetError("read_frame: give exactly one of t_ns and index")
        idx = self._frames_of(run_id, camera)
        if index is not None:
            hits = np.flatnonzero(idx["frame_index"] == int(index))
            what = f"index {index}"
        else:
            hits = np.flatnonzero(idx["t_ns"] == int(t_ns))
            what = f"t_ns {t_ns}"
        if hits.size == 0:
            n = idx["t_ns"].size
            span = f" (t_ns {idx['t_ns'].min()}..{idx['t_ns'].max()})" if n else ""
            raise DatasetError(f"run {run_id} camera {camera!r}: no frame at {what}; it has {n} frames{span}")
        i = int(hits[0])
        path = self._recording(run_id)
        with open(path, "rb") as f:
            payload = self._payload(path, f, int(idx["chunk_offset"][i]), int(idx["message_offset"][i]),
                                    int(idx["size_bytes"][i]))
        return self._decode(run_id, camera, payload, str(idx["encoding"][i]),
                            f"{path} {camera} frame {int(idx['frame_index'][i])}")

    def iter_frames(self, run_id: str, camera: str, *, t_range: tuple[int | None, int | None] | None = None
                    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (t_ns, image) for every frame of ``camera`` of ``run_id`` in order
        (optionally within the half-open ``t_range`` in ns); each chunk of the recording
        is read and decompressed once."""
        for t, payload, encoding, where in self._iter_payloads(run_id, camera, t_range):
            yield t, self._decode(run_id, camera, payload, encoding, where)

    def iter_frame_messages(self, run_id: str, camera: str, *,
                            t_range: tuple[int | None, int | None] | None = None) -> Iterator[tuple[int, Any]]:
        """Yield (t_ns, message) for every frame of ``camera`` of ``run_id`` in order, the
        message as recorded (a foxglove ``CompressedImage`` or ``RawImage``, pixels not
        decoded): what a viewer that decodes images itself needs. Chunks are read, CRC-checked
        and decompressed once each."""
        for t, payload, encoding, where in self._iter_payloads(run_id, camera, t_range):
            if encoding.startswith("ros2:"):  # a ROS 2 frame: decoded to grey and handed over as a mono8 RawImage
                img = self._decode(run_id, camera, payload, encoding, where)
                h, w = img.shape
                yield t, RawImage(width=w, height=h, encoding="mono8", step=w, data=img.tobytes())
                continue
            try:
                msg = (RawImage if encoding == "raw" else CompressedImage).FromString(payload)
            except Exception as exc:  # protobuf DecodeError
                raise DatasetError(f"{where}: cannot parse the image message ({exc})") from None
            yield t, msg

    def _iter_payloads(self, run_id: str, camera: str, t_range) -> Iterator[tuple[int, bytes, str, str]]:
        idx = self._frames_of(run_id, camera)
        sel = np.ones(idx["t_ns"].size, bool)
        if t_range is not None:
            if t_range[0] is not None:
                sel &= idx["t_ns"] >= int(t_range[0])
            if t_range[1] is not None:
                sel &= idx["t_ns"] < int(t_range[1])
        rows = np.flatnonzero(sel)
        if rows.size == 0:
            return
        path = self._recording(run_id)
        with open(path, "rb") as f:
            for i in rows:
                payload = self._payload(path, f, int(idx["chunk_offset"][i]), int(idx["message_offset"][i]),
                                        int(idx["size_bytes"][i]))
                yield (int(idx["t_ns"][i]), payload, str(idx["encoding"][i]),
                       f"{path} {camera} frame {int(idx['frame_index'][i])}")


__all__ = ["FrameAccess"]
