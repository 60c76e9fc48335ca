"""The recorder's chunk close of its own (ingest.recording.chunkclose): the same bytes as the
mcap writer's own close for several chunk sizes and both compressions it takes, used, and
the CRC it writes checked: a damaged stored CRC and damaged chunk content are found by the
project's scanner (read_info, the one dpp ingest uses) and by mcap's reader."""

from __future__ import annotations

import dataclasses
import io
import struct

import pytest
import zstandard
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader

from dpp.resources import HAND_TUNED, default_text
from ingest.recording import chunkclose
from ingest.recording.crc import crc32
from ingest.recording.mcapout import McapOut
from ingest.recording.reader import read_info
from ingest.stages import simulate as sim
from ingest.thresholds import ThresholdsFile
from pipeline.params import SimConfig


def _writes(out: McapOut, n: int) -> None:
    """Messages of varied sizes on three channels (one registered half way), a flush every
    50 messages and a metadata record between them."""
    for i in range(n):
        out.write("/truth/state", "dpp.BallStateBatch", 10 + 7 * i, bytes([i % 251]) * (i % 97), 1)
        if i % 3 == 0:
            out.write("/robot/joints", "dpp.JointBatch", 12 + 7 * i, b"xyz" * (i % 13), 2)
        if i > n // 2 and i % 5 == 0:
            out.write("/truth/impacts", "dpp.Impact", 13 + 7 * i, b"\x08\x01" * (i % 5), 1)
        if i % 50 == 7:
            out.flush()
        if i == n // 3:
            out.metadata("probe", {"k": str(i)})


def _file(ours: bool, chunk_size: int, compression: str, n: int = 400) -> tuple[bytes, int]:
    s = io.BytesIO()
    out = McapOut(s, compression, chunk_size)
    assert (out._close is not None) == (compression != "lz4")
    if not ours:  # the mcap writer closes every chunk itself
        out._close = None
        out._fast.close = None
    out.start("x", {"run": "1"}, None)
    _writes(out, n)
    out.metadata("dpp.counts", {"/truth/state": str(n)})
    out.finish()
    return s.getvalue(), out._close.closed if out._close is not None else 0


@pytest.mark.parametrize("compression", ["zstd", "none"])
@pytest.mark.parametrize("chunk_size", [1, 50, 200, 1000, 5000, 1 << 20])
def test_close_writes_the_bytes_of_the_writers_own_close(compression, chunk_size):
    ours, closed = _file(True, chunk_size, compression)
    theirs, _ = _file(False, chunk_size, compression)
    assert closed >= 9  # the close of our own ran (a flush every 50 messages at least)
    assert ours == theirs
    # and the file reads back whole, CRCs checked, by mcap's reader and by the scanner
    n = sum(1 for _ in make_reader(io.BytesIO(ours), validate_crcs=True).iter_messages())
    assert n == 400 + 134 + sum(1 for i in range(201, 400) if i % 5 == 0)
    summary = make_reader(io.BytesIO(ours)).get_summary()
    # every chunk but where the writer closes one itself on registering the third channel's
    # schema and channel (its own check; the chunk then holds one message at chunk_size 1)
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    assert 0 <= summary.statistics.chunk_count - closed <= 2


def test_lz4_is_closed_by_the_writer():
    data, closed = _file(True, 1000, "lz4")
    assert closed == 0 and data == _file(False, 1000, "lz4")[0]


def test_an_untested_mcap_release_is_closed_by_the_writer(monkeypatch):
    """review17b 3: the close feeds the mcap writer's private state, so on a release it was not
    tested against it declines and the writer closes every chunk itself (the same bytes)."""
    ours, closed = _file(True, 1000, "zstd")
    assert closed > 0 and chunkclose.MCAP_VERSION in chunkclose.TESTED_MCAP
    monkeypatch.setattr(chunkclose, "MCAP_VERSION", "1.99.0")
    s = io.BytesIO()
    out = McapOut(s, "zstd", 1000)
    assert out._close is None
    out.start("x", {"run": "1"}, None)
    _writes(out, 400)
    out.metadata("dpp.counts", {"/truth/state": "400"})
    out.finish()
    assert s.getvalue() == ours


def test_a_simulated_recording_is_the_same_with_either_close(tmp_path, monkeypatch):
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    ours_job, = sim.plan_jobs(tmp_path / "ours", 2, 29, 2, cfg, th)
    mcap_job, = sim.plan_jobs(tmp_path / "mcap", 2, 29, 2, cfg, th)
    made = []
    of = chunkclose.ChunkClose.of.__func__

    def spy(cls, writer):
        made.append(of(cls, writer))
        return made[-1]

    monkeypatch.setattr(chunkclose.ChunkClose, "of", classmethod(spy))
    sim.run_job(ours_job)
    assert len(made) == 1 and made[0] is not None and made[0].closed >= 5
    monkeypatch.setattr(chunkclose.ChunkClose, "of", classmethod(lambda cls, writer: None))
    sim.run_job(mcap_job)
    ours, theirs = (open(j.path, "rb").read() for j in (ours_job, mcap_job))
    assert len(ours) > 10_000 and ours == theirs
    info = read_info(ours_job.path)
    assert info.damaged is None and info.truncated is None


def _chunks(data: bytes) -> list:
    return make_reader(io.BytesIO(data)).get_summary().chunk_indexes


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> bytes:
    """A simulated no-frames recording (real messages, so that the scanner decodes them all)."""
    cfg = dataclasses.replace(SimConfig(), frames=False)
    th = ThresholdsFile.from_text(default_text(HAND_TUNED))
    job, = sim.plan_jobs(tmp_path_factory.mktemp("crc"), 2, 31, 2, cfg, th)
    sim.run_job(job)
    data = open(job.path, "rb").read()
    assert len(_chunks(data)) >= 4
    return data


def _check_damaged(tmp_path, data: bytes, third: int) -> None:
    """The scanner (read_info, dpp ingest's) and mcap's reader, CRCs checked, both refuse
    ``data`` at the chunk at ``third``; the undamaged recording passes both."""
    path = tmp_path / "bad.mcap"
    path.write_bytes(data)
    info = read_info(path)
    assert info.damaged is not None and "chunk CRC mismatch" in info.damaged.reason
    assert info.damaged.offset == third
    with open(path, "rb") as f, pytest.raises(CRCValidationError):
        for _ in StreamReader(f, validate_crcs=True).records:
            pass


def test_the_undamaged_recording_passes_both_readers(tmp_path, recording):
    path = tmp_path / "good.mcap"
    path.write_bytes(recording)
    assert read_info(path).damaged is None
    with open(path, "rb") as f:
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > len(_chunks(recording))


def test_a_damaged_stored_chunk_crc_is_found(tmp_path, recording):
    third = _chunks(recording)[2].chunk_start_offset
    bad = bytearray(recording)
    bad[third + 33] ^= 0x40  # Chunk: opcode 1, length 8, start and end time 16, size 8, then the CRC (4)
    _check_damaged(tmp_path, bytes(bad), third)


def test_damaged_chunk_content_is_found_by_its_crc(tmp_path, recording):
    """A byte of a chunk's content changed, the chunk recompressed (so that it decompresses
    cleanly) with its stored CRC kept: only the CRC can tell."""
    c = _chunks(recording)[2]
    third = c.chunk_start_offset
    head_len = c.chunk_length - c.compressed_size
    head = recording[third:third + head_len]
    opcode, _length, t0, t1, size, crc, nlen = struct.unpack_from("<BQQQQII", head)
    assert opcode == 0x06 and recording[third + 41:third + 41 + nlen] == b"zstd"
    content = bytearray(zstandard.ZstdDecompressor().decompress(recording[third + head_len:third + c.chunk_length]))
    assert len(content) == size and crc32(bytes(content)) == crc  # the CRC written is the content's
    content[-1] ^= 0x40  # the last message's last payload byte
    body = zstandard.ZstdCompressor(level=3).compress(bytes(content))
    new_head = struct.pack("<BQQQQII", 0x06, head_len - 9 + len(body), t0, t1, size, crc, nlen) + b"zstd" + struct.pack(
        "<Q", len(body))
    _check_damaged(tmp_path, recording[:third] + new_head + body + recording[third + c.chunk_length:], third)


class _Pipe(io.RawIOBase):
    """A write-only stream that cannot seek (a pipe, say)."""

    def __init__(self) -> None:
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.data += bytes(b)
        return len(b)


def test_a_stream_that_cannot_seek_is_left_to_the_writer():
    out = McapOut(_Pipe(), "zstd", 1000)
    assert out._close is None
    assert McapOut(io.BytesIO(), "zstd", 1000)._close is not None
