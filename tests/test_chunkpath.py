"""The compiled chunk path of dpp ingest (ingest.chunkpath, ingest.recording.chunkkernel)
gives the same dataset as the message-by-message Python path, byte for byte.

Every recording is ingested twice: as shipped (chunks of message records indexed and
decoded by the kernels) and with the extractor's ``index_chunks`` off (every chunk through
the Python path that was the only one before). Table files, row counts, errors and
warnings must be equal, on simulator recordings (frames on and off, pokes, a deployment
run's behaviours), on damaged ones (cut short, a chunk CRC broken, an undecodable batch
message), on a batch message in a valid layout other than the recorder's (its chunk goes the
Python way after chunks taken by the kernels) and with tiny row groups (the flush points
inside a chunk's batches). The kernel's decoding is also checked against ``fastdecode.fast_decode_batch`` on mutated messages: it
must refuse exactly what the Python decoder refuses and agree on everything else.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np
import pytest

from ingest import batches, chunkpath
from ingest.extract import _Extractor
from ingest.ingest import ingest
from ingest.recording import channels as ch
from ingest.recording import wire
from ingest.recording.chunkdecode import ChunkDecoder
from ingest.recording.decoding import BATCH_COLUMNS
from ingest.recording.fastdecode import fast_decode_batch
from pipeline.params import SimConfig
from test_deployment import _ferry
from test_ingest import _chunk_offsets, _sim, _wire_items, synth

EVENTS = {"dpp.Impact", "dpp.Poke"}  # one-sample messages the kernel decodes too


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[str]:
    d = tmp_path_factory.mktemp("chunkpath")
    files = _sim(d / "frames", 2, 21, 2)  # JPEG frames, two episodes in one file
    files += _sim(d / "nf", 2, 22, 1, frames=False, pokes=SimConfig().pokes._replace(rate_hz=0.7))
    ferry = d / "ferry.json"
    ferry.write_text(json.dumps(_ferry(), indent=1))
    from dpp.cli import main

    assert main(["simulate", "--episodes", "2", "--per-file", "2", "--seed", "3", "--no-frames", "--deployment",
                 str(ferry), "--out", str(d / "ferry"), "--quiet"]) == 0
    files += sorted(str(p) for p in (d / "ferry").glob("*.mcap"))
    bad = d / "bad"
    bad.mkdir()
    raw = pathlib.Path(files[0]).read_bytes()
    (bad / "cut.mcap").write_bytes(raw[: int(len(raw) * 0.55)])  # truncated mid-file: a prefix is salvaged
    crc = bad / "crc.mcap"
    synth(crc, seed=2, compression="none", chunk_size=1 << 14)
    flipped = bytearray(crc.read_bytes())
    flipped[_chunk_offsets(crc)[3] + 200] ^= 0x5A
    crc.write_bytes(bytes(flipped))
    synth(bad / "garbage.mcap", seed=4, garbage=True, chunk_size=1 << 14)
    synth(bad / "nan_backwards.mcap", seed=5, nan=True, backwards=True, frames=True, chunk_size=1 << 14)
    rec = synth(bad / "odd_layout.mcap", seed=6, chunk_size=1 << 14, close=False)
    t = np.array([3_990, 3_995, 3_999], np.int64) * 1_000_000
    odd = wire.encode_batch(ch.MODE_BATCH, {"episode": 0, "thresholds_version": "test", "k1_jpkg": 1.0},
                            {"t_ns": t, "mode": np.array([1, 200, 3]), "eta_jpkg": np.ones(3), "phi_m": np.ones(3),
                             "kappa_mps": np.ones(3), "switched": np.ones(3, bool)})
    rec._write(ch.CONTROLLER_MODE, ch.MODE_BATCH, int(t[0]), odd, 3)  # valid, not the canonical layout
    rec.episode_end(0, 4_000_000_000, "success", 1.0)
    rec.close()
    return files + sorted(str(p) for p in bad.glob("*.mcap"))


def _ingest(files: list[str], out: pathlib.Path, compiled: bool, monkeypatch) -> tuple[dict, dict]:
    """({relative table file: bytes}, {file name: (status, rows, errors, warnings)})."""
    taken = []
    take = chunkpath.ChunkPath.take

    def counting(self, unit):
        ok = take(self, unit)
        taken.append(ok)
        return ok

    with monkeypatch.context() as m:
        m.setattr(_Extractor, "index_chunks", compiled)
        m.setattr(chunkpath.ChunkPath, "take", counting)
        s = ingest(files, str(out))
    assert (sum(taken) > 0) == compiled  # the compiled path really ran (or really did not)
    assert s.exit_code in (0, 1)
    tables = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.parquet"))
              if p.parent.name != "manifest"}
    per_file = {os.path.basename(r["path"]): (r["status"], r["rows"], r["errors"], r["warnings"])
                for r in _manifest_rows(out)}
    return tables, per_file


def _manifest_rows(out: pathlib.Path) -> list[dict]:
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "manifest" / "manifest.parquet").to_pylist()
    return [json.loads(r["entry_json"]) for r in rows]


@pytest.mark.parametrize("flush_rows", [batches.FLUSH_ROWS, 97])
def test_compiled_chunks_give_the_same_dataset(recordings, tmp_path, monkeypatch, flush_rows):
    monkeypatch.setattr(batches, "FLUSH_ROWS", flush_rows)
    fast, fast_files = _ingest(recordings, tmp_path / "fast", True, monkeypatch)
    slow, slow_files = _ingest(recordings, tmp_path / "slow", False, monkeypatch)
    assert fast.keys() == slow.keys()
    assert [k for k in fast if fast[k] != slow[k]] == []
    assert fast_files == slow_files
    status = {k: v[0] for k, v in slow_files.items()}
    assert status["cut.mcap"] == "partial" and status["crc.mcap"] == "partial" and status["garbage.mcap"] == "partial"
    assert any("undecodable dpp.BallStateBatch" in e for e in slow_files["garbage.mcap"][2])
    assert any("chunk CRC mismatch" in e for e in slow_files["crc.mcap"][2])
    assert any("NaN/inf" in w for w in slow_files["nan_backwards.mcap"][3])
    assert status["odd_layout.mcap"] == "ingested" and slow_files["odd_layout.mcap"][1]["modes"] > 3
    assert any(v[1].get("behaviours") for v in slow_files.values())  # the deployment run's behaviours table
    if flush_rows == 97:
        import pyarrow.parquet as pq

        groups = [pq.ParquetFile(tmp_path / "fast" / k).num_row_groups for k in fast if k.startswith("control_inputs/")]
        assert max(groups) >= 3


def _batches(path: str) -> list[tuple[str, bytes]]:
    return [(name, data) for name, data in _wire_items(path) if name in BATCH_COLUMNS or name in EVENTS]


def _python(name: str, data: bytes):
    """fast_decode_batch plus the column-length check of ingest.recording.decoding.decode."""
    got = fast_decode_batch(name, data)
    if got is None:
        return None
    n = got[1]["t_ns"].size if name in BATCH_COLUMNS else 0
    if name in BATCH_COLUMNS and any(got[1][c].size != (6 * n if c == "var_diag" else n) for c in BATCH_COLUMNS[name]):
        return None
    return got


def test_kernel_refuses_what_python_refuses_and_agrees_on_the_rest(recordings):
    found = _batches(recordings[1])
    msgs = found[:60] + [m for m in found if m[0] in EVENTS][:30] + _batches(recordings[-1])[:20]
    assert {name for name, _ in msgs} >= {ch.BALL_STATE_BATCH, ch.MODE_BATCH, ch.BLOB_BATCH, ch.JOINT_BATCH} | EVENTS
    rng = np.random.default_rng(13)
    dec = ChunkDecoder()
    refused = agreed = 0
    for trial in range(800):
        name, data = msgs[trial % len(msgs)]
        raw = bytearray(data)
        if trial >= len(msgs):  # first every message as recorded, then mutated
            for _ in range(rng.integers(1, 4)):
                i = int(rng.integers(0, len(raw)))
                raw[i] = int(rng.integers(0, 256)) if rng.random() < 0.7 else raw[i] ^ 0x80
            if rng.random() < 0.2:
                raw = raw[: int(rng.integers(0, len(raw)))]
        buf = b"\x00" * 5 + bytes(raw)  # at an offset, as inside a chunk
        counts = {c: 6 if c == "var_diag" else 1 for c in BATCH_COLUMNS.get(name, ())}
        g = dec.group((name,), name, counts, {})
        part = dec.decode(np.frombuffer(buf, np.uint8), np.array([5]), np.array([len(raw)]), np.array([g]))
        want = _python(name, bytes(raw))
        if want is None:
            assert part is None, (trial, name)
            refused += 1
            continue
        assert part is not None, (trial, name)
        got = dec.gather([part])[g]
        scalars, cols = want
        for k, v in scalars.items():
            x = got.scalars[k][0]
            x = x.item() if hasattr(x, "item") else x
            assert type(x) is type(v) and (x == v or (x != x and v != v)), (trial, k)
        for k, v in cols.items():
            assert got.columns[k].dtype == v.dtype and np.array_equal(got.columns[k], v, equal_nan=v.dtype.kind == "f")
        agreed += 1
    assert refused > 50 and agreed > 100


def _payloads(path: str, topic: str) -> list[bytes]:
    from ingest.recording.scan import ChannelRec, ChunkUnit, McapScan

    out, ids = [], set()
    with open(path, "rb") as f:
        for u in McapScan(f, os.path.getsize(path)):
            recs = u.records if isinstance(u, ChunkUnit) else [u]
            for r in recs:
                if isinstance(r, ChannelRec) and r.topic == topic:
                    ids.add(r.id)
                elif type(r) is tuple and r[0] in ids:
                    out.append(u.data[r[2]:r[2] + r[3]])
    return out


def test_paddle_kernel_reads_exactly_the_recorders_layout(recordings):
    from ingest.recording.fastdecode import paddle_pose, paddle_poses

    poses = _payloads(recordings[0], ch.ROBOT_PADDLE)[:200]
    assert len(poses) == 200
    rng = np.random.default_rng(5)
    cases = list(poses)
    for p in poses:  # mutated: a byte changed, or cut
        raw = bytearray(p)
        raw[int(rng.integers(0, len(raw)))] = int(rng.integers(0, 256))
        cases.append(bytes(raw) if rng.random() < 0.8 else bytes(raw[: int(rng.integers(0, len(raw)))]))
    buf = b"".join(cases)
    sizes = np.array([len(c) for c in cases], np.int64)
    got, ok = paddle_poses(buf, np.cumsum(sizes) - sizes, sizes)
    want = [paddle_pose(c) for c in cases]
    assert ok.tolist() == [w is not None for w in want]
    assert 200 <= int(ok.sum()) < len(cases)
    for i in np.flatnonzero(ok).tolist():
        assert got[i].tolist() == list(want[i])


def _scan(raw: bytes, buffered: bool) -> tuple[list, tuple | None, str, bool | None]:
    """(units, error (kind, offset, message) or None, SHA-256, data-section CRC ok) of a scan
    of ``raw`` through a buffered reader (runs of message indexes read at once) or not."""
    import io

    from ingest.recording.scan import DataEnd, McapScan, ScanError

    f = io.BufferedReader(io.BytesIO(raw), 1 << 16) if buffered else io.BytesIO(raw)
    scanner = McapScan(f, len(raw))
    units, error = [], None
    try:
        for u in scanner:
            units.append(u)
    except ScanError as exc:
        error = (exc.kind, exc.offset, str(exc))
    scanner.drain()
    crc = next((u.crc_ok for u in units if isinstance(u, DataEnd)), None)
    return units, error, scanner.sha256_hex(), crc


def test_message_indexes_read_in_runs_change_nothing(recordings):
    raw = pathlib.Path(recordings[1]).read_bytes()
    rng = np.random.default_rng(17)
    cases = [raw] + [raw[: int(rng.integers(0, len(raw)))] for _ in range(12)]
    for _ in range(12):  # a flipped byte, often inside the message indexes that follow each chunk
        b = bytearray(raw)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        cases.append(bytes(b))
    errors = set()
    for case in cases:
        got = _scan(case, True)
        assert got == _scan(case, False)
        errors.add(got[1][0] if got[1] else None)
    assert None in errors and "truncated" in errors
