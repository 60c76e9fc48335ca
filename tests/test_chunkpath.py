"""The compiled chunk path of dpp ingest (ingest.chunkpath, ingest.recording.chunkkernel)
gives the same dataset as the message-by-message Python path, byte for byte.

Every recording is ingested twice: as shipped (chunks of message records indexed and
decoded by the kernels) and with the extractor's ``index_chunks`` off (every chunk through
the Python path that was the only one before). Table files, row counts, errors and
warnings must be equal, on simulator recordings (frames on and off, pokes, a deployment
run's behaviours), on damaged ones (cut short, a chunk CRC broken, an undecodable batch
message), on a batch message in a valid layout other than the recorder's (its chunk goes the
Python way after chunks taken by the kernels), on batch messages with a string field twice
(the first copy not UTF-8, or both text), on topics alternating between two channel ids
(valid MCAP the recorder never writes) and with tiny row groups (the flush points inside a
chunk's batches). The behaviour rows of a recording whose names change mid-file (a
second dpp.run record) carry the names in force when they were read, checked against the
mcap library's own reading, whichever row group they share. The kernel's decoding is also checked against the Python path's
(``ingest.recording.decoding.decode``) on byte and structural mutations of every batch and
event kind: where it takes a message it must agree on every value and type, and it must
refuse everything the Python path refuses or reads in another layout.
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
from ingest.recording.fastdecode import _S_STRING, fast_decode_batch
from pipeline.params import SimConfig
from test_deployment import _ferry
from test_ingest import _chunk_offsets, _sim, synth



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
    _string_twice(bad, t)
    base = d / "base.mcap"
    synth(base, seed=7, frames=True, chunk_size=1 << 14)
    _rewrite(base, bad / "two_ids.mcap", {ch.OBSERVER_STATE, ch.LEFT_IMAGE}, 0)
    _rewrite(base, bad / "two_ids_late.mcap", {ch.OBSERVER_STATE, ch.LEFT_IMAGE}, 2_000_000_000)
    _names_change(pathlib.Path(next(p for p in files if "ferry" in p)), bad / "names_change.mcap")
    return files + sorted(str(p) for p in bad.glob("*.mcap"))


def _string_key(schema: str, field: str) -> int:
    from ingest.recording.fastdecode import layout

    return next(k for k, (name, _kind) in layout(schema).by_key.items() if name == field)


def _string_twice(bad: pathlib.Path, t: np.ndarray) -> None:
    """Recordings with one batch message whose string field comes twice, the first copy not
    UTF-8 (ModeBatch.thresholds_version, BlobBatch.camera: the Python path refuses it, the
    file is partial) or both UTF-8 (the last copy counts: ingested)."""
    mode = wire.encode_batch(ch.MODE_BATCH, {"episode": 0, "thresholds_version": "test", "k1_jpkg": 1.0},
                             {"t_ns": t, "mode": np.array([1, 2, 3]), "eta_jpkg": np.ones(3), "phi_m": np.ones(3),
                              "kappa_mps": np.ones(3), "switched": np.ones(3, bool)})
    one = np.ones(3, np.float32)
    blob = wire.encode_batch(ch.BLOB_BATCH, {"episode": 0, "camera": "left"},
                             {"t_ns": t, "u_px": one, "v_px": one, "mass": one, "found": np.ones(3, bool),
                              "window_u_px": one, "window_v_px": one, "window_half_px": one})
    mk, bk = _string_key(ch.MODE_BATCH, "thresholds_version"), _string_key(ch.BLOB_BATCH, "camera")
    for name, topic, schema, data in [
            ("utf8_mode", ch.CONTROLLER_MODE, ch.MODE_BATCH, bytes([mk, 1, 0xFF]) + mode),
            ("utf8_blob", ch.LEFT_BLOBS, ch.BLOB_BATCH, bytes([bk, 2, 0xC3, 0x28]) + blob),
            ("string_twice", ch.CONTROLLER_MODE, ch.MODE_BATCH, mode + bytes([mk, 2]) + b"v2")]:
        rec = synth(bad / f"{name}.mcap", seed=8, chunk_size=1 << 14, close=False)
        rec._write(topic, schema, int(t[0]), data, 3)
        rec.episode_end(0, 4_000_000_000, "success", 1.0)
        rec.close()


def _names_change(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Copy a deployment recording with, between two chunks at its middle, a second dpp.run
    metadata record whose behaviour names differ (the first two swapped) and a channel record
    registering /controller/behaviour on a new channel id (no messages on it): valid MCAP the
    recorder never writes. The behaviour rows before it keep the first names; the data
    section's CRC is written as not stored (0), the splice changed it."""
    import struct

    from ingest.recording.scan import ChannelRec, ChunkUnit, DataEnd, McapScan, MetadataRec

    raw = src.read_bytes()
    chunks, run_meta, beh, data_end, max_id = [], None, None, None, 0
    with open(src, "rb") as f:
        scanner = McapScan(f, len(raw))
        for u in scanner:
            if isinstance(u, ChunkUnit):
                chunks.append(u.offset)
            for r in (u.records if isinstance(u, ChunkUnit) else [u]):
                if isinstance(r, ChannelRec):
                    max_id = max(max_id, r.id)
                    beh = r if r.topic == ch.CONTROLLER_BEHAVIOUR else beh
                elif isinstance(r, MetadataRec) and r.name == ch.METADATA_RUN:
                    run_meta = dict(r.metadata)
            if isinstance(u, DataEnd):
                data_end = u.offset
        scanner.drain()

    def text(x: str) -> bytes:
        return struct.pack("<I", len(x.encode())) + x.encode()

    def mapping(d: dict) -> bytes:
        body = b"".join(text(k) + text(v) for k, v in d.items())
        return struct.pack("<I", len(body)) + body

    def record(op: int, body: bytes) -> bytes:
        return struct.pack("<BQ", op, len(body)) + body

    names = json.loads(run_meta["behaviour_names"])
    names[0], names[1] = names[1], names[0]
    spliced = record(0x0C, text(ch.METADATA_RUN) + mapping(dict(run_meta, behaviour_names=json.dumps(names)))) + \
        record(0x04, struct.pack("<HH", max_id + 1, beh.schema_id) + text(beh.topic) + text(beh.message_encoding)
               + mapping(beh.metadata))
    at = chunks[len(chunks) // 2]
    out = bytearray(raw[:at] + spliced + raw[at:])
    end = data_end + len(spliced)
    assert out[end] == 0x0F  # the data end record
    out[end + 9:end + 13] = bytes(4)
    dst.write_bytes(bytes(out))


def _rewrite(src: pathlib.Path, dst: pathlib.Path, topics: set[str], from_ns: int) -> None:
    """Copy a recording with the mcap writer, each of ``topics`` on two channel ids: from
    log time ``from_ns`` on (the second id registered then) its messages alternate between
    them (valid MCAP; the dpp recorder writes one id a topic)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f:
        r = make_reader(f)
        header, meta = r.get_header(), list(r.iter_metadata())
        msgs = list(r.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        w = Writer(out, chunk_size=1 << 14, compression=CompressionType.ZSTD)
        w.start(header.profile, header.library)
        for m in meta:
            w.add_metadata(m.name, m.metadata)
        sids, cids, second, k = {}, {}, {}, 0
        for schema, channel, message in msgs:
            if schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in cids:
                cids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sids[schema.id],
                                                      channel.metadata)
            cid = cids[channel.id]
            if channel.topic in topics and message.log_time >= from_ns:
                if channel.id not in second:
                    second[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sids[schema.id],
                                                            channel.metadata)
                k += 1
                cid = second[channel.id] if k % 2 else cid
            w.add_message(cid, message.log_time, message.data, message.publish_time, message.sequence)
        w.finish()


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


@pytest.mark.parametrize("flush_rows", [batches.FLUSH_ROWS, 97, "97 in the tables only"])
def test_compiled_chunks_give_the_same_dataset(recordings, tmp_path, monkeypatch, flush_rows):
    if flush_rows == "97 in the tables only":  # the compiled path's pending bound as shipped: a
        import types  # long recording's table buffers fill up inside a group of chunks held pending

        monkeypatch.setattr(chunkpath, "batches", types.SimpleNamespace(FLUSH_ROWS=batches.FLUSH_ROWS))
        flush_rows = 97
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
    for name in ("utf8_mode.mcap", "utf8_blob.mcap"):  # a string field twice, the first copy not UTF-8
        assert status[name] == "partial" and any("UTF-8" in e for e in slow_files[name][2]), slow_files[name]
    assert status["string_twice.mcap"] == "ingested"
    assert status["names_change.mcap"] == "ingested" and slow_files["names_change.mcap"][1]["behaviours"] > 97
    for name in ("two_ids.mcap", "two_ids_late.mcap"):  # a topic on two channel ids
        assert status[name] == "ingested" and slow_files[name][1]["frames"] > 100
    if flush_rows == 97:
        import pyarrow.parquet as pq

        groups = [pq.ParquetFile(tmp_path / "fast" / k).num_row_groups for k in fast if k.startswith("control_inputs/")]
        assert max(groups) >= 3



def _behaviour_labels(path: str) -> list[tuple[int, str]]:
    """(index, name) of every behaviour sample of a recording in file order, each named by
    the dpp.run record read last before its message: read with the mcap library's stream
    reader and its protobuf decoder (not dpp's scanner or decoders)."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory

    schemas, channels, names, out = {}, {}, None, []
    decoders = DecoderFactory()
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec, decoders.decoder_for(rec.message_encoding, schemas[rec.schema_id]))
            elif isinstance(rec, Metadata) and rec.name == ch.METADATA_RUN:
                names = json.loads(rec.metadata["behaviour_names"])
            elif isinstance(rec, Message) and channels[rec.channel_id][0].topic == ch.CONTROLLER_BEHAVIOUR:
                out += [(int(m), names[m]) for m in channels[rec.channel_id][1](rec.data).mode]
    return out


@pytest.mark.parametrize("flush_rows", [batches.FLUSH_ROWS, 97, "97 in the tables only"])
def test_behaviour_names_change_inside_a_row_group(recordings, tmp_path, monkeypatch, flush_rows):
    """names_change.mcap's behaviour rows after the second dpp.run record carry its names
    (palm and catch swapped), those before it the first names, whichever row group they are
    in and on both paths; the behaviours file byte-identical between the paths."""
    import pyarrow.parquet as pq

    shipped = flush_rows == batches.FLUSH_ROWS
    if flush_rows == "97 in the tables only":
        import types

        monkeypatch.setattr(chunkpath, "batches", types.SimpleNamespace(FLUSH_ROWS=batches.FLUSH_ROWS))
        flush_rows = 97
    monkeypatch.setattr(batches, "FLUSH_ROWS", flush_rows)
    path = next(p for p in recordings if p.endswith("names_change.mcap"))
    truth = _behaviour_labels(path)
    assert len({n for _, n in truth}) > 1 and len({(i, n) for i, n in truth}) > len({i for i, _ in truth})
    files = {}
    for compiled in (True, False):
        out = tmp_path / ("fast" if compiled else "slow")
        _ingest([path], out, compiled, monkeypatch)
        (beh,) = [p for p in (out / "behaviours").glob("*.parquet") if p.name != "empty.parquet"]
        pf = pq.ParquetFile(beh)
        if shipped:
            assert pf.num_row_groups == 1  # one row group holds rows of both names
        table = pf.read(columns=["behaviour", "behaviour_name"])
        got = list(zip(table.column("behaviour").to_pylist(), table.column("behaviour_name").to_pylist()))
        bad = [k for k, (g, t) in enumerate(zip(got, truth)) if g != t]
        assert len(got) == len(truth) and bad == [], (compiled, len(bad), bad[:3])
        files[compiled] = beh.read_bytes()
    assert files[True] == files[False]



def test_a_chunk_crc_checked_while_the_chunk_is_decoded_gives_the_same_results(tmp_path, monkeypatch):
    """The extractor's chunk CRCs are computed on a helper thread while the chunk is decoded
    (McapScan(defer_chunk_crc=True)) and verified before anything of it is kept: on a chunk
    damaged anywhere (a record's opcode, its length, a log time, a payload byte, the last
    byte) every file is "partial" with the chunk CRC mismatch as its error, and the tables,
    rows, errors and warnings equal those of the CRC checked at once by the scanner."""
    src = tmp_path / "src.mcap"
    synth(src, seed=9, compression="none", frames=True, chunk_size=1 << 14)
    raw = src.read_bytes()
    chunk = _chunk_offsets(src)[4]
    data = chunk + 9 + 8 * 3 + 4 + 4 + 8  # record header, start/end/size, CRC, compression "", data length
    (length,) = np.frombuffer(raw[chunk + 1:chunk + 9], "<u8")
    end = chunk + 9 + int(length)
    bad = tmp_path / "bad"
    bad.mkdir()
    for name, at in [("opcode", data), ("length", data + 3), ("log_time", data + 9 + 12), ("payload", data + 40),
                     ("middle", (data + end) // 2), ("last", end - 1)]:
        b = bytearray(raw)
        b[at] ^= 0x5A
        (bad / f"{name}.mcap").write_bytes(bytes(b))
    files = sorted(str(p) for p in bad.glob("*.mcap"))
    runs = {}
    for defer in (True, False):
        with monkeypatch.context() as m:
            m.setattr(_Extractor, "defer_chunk_crc", defer)
            runs[defer] = _ingest(files, tmp_path / f"defer{defer}", True, monkeypatch)
    (tables, per_file), (tables_at_once, per_file_at_once) = runs[True], runs[False]
    assert per_file == per_file_at_once
    assert tables.keys() == tables_at_once.keys() and [k for k in tables if tables[k] != tables_at_once[k]] == []
    for name, (status, _rows, errors, _warnings) in per_file.items():
        assert status == "partial" and any(f"chunk CRC mismatch" in e and f"at byte {chunk}" in e for e in errors), \
            (name, errors)


_TOPICS = {ch.OBSERVER_STATE: ch.BALL_STATE_BATCH, ch.CONTROLLER_MODE: ch.MODE_BATCH, ch.LEFT_BLOBS: ch.BLOB_BATCH,
           ch.ROBOT_JOINTS: ch.JOINT_BATCH, ch.CONTROL_INPUT: ch.CONTROL_INPUT_BATCH, ch.MIC_IMPACTS: ch.IMPACT,
           ch.TRUTH_POKES: ch.POKE, ch.CONTROLLER_BEHAVIOUR: ch.MODE_BATCH}
_VMAX = 3  # the behaviour index bound of the behaviour messages below (the run's names: 4)


def _fields(schema: str, data: bytes) -> list[tuple[int, int, int]]:
    """(key, start, end) of each field of a message ``fast_decode_batch`` accepted (so: one-
    byte keys, lengths that fit); the test's own walk of the wire format."""
    from ingest.recording.fastdecode import layout

    out, pos = [], 0
    keys = layout(schema).by_key
    while pos < len(data):
        key, start = data[pos], pos
        assert key in keys
        pos += 1
        wt = key & 7
        if wt in (0, 2):
            v, shift = 0, 0
            while True:
                v |= (data[pos] & 0x7F) << shift
                shift += 7
                pos += 1
                if data[pos - 1] < 0x80:
                    break
            pos += v if wt == 2 else 0
        else:
            pos += 8 if wt == 1 else 4
        out.append((key, start, pos))
    return out


def _python(schema: str, topic: str, data: bytes):
    """What the Python path makes of one message: ingest.recording.decoding.decode (the
    canonical decoder, the general one as fallback, the column checks) and the extractor's
    behaviour-index check; None where it refuses (Undecodable)."""
    from ingest.recording.decoding import Undecodable, decode, register

    try:
        item = decode(register(topic, schema, "protobuf", {}), data, 0)
    except Undecodable:
        return None
    cols = item.cols or {}
    if topic == ch.CONTROLLER_BEHAVIOUR and cols["mode"].size and int(cols["mode"].max()) > _VMAX:
        return None
    return item.value, cols


def _canonical(schema: str, data: bytes) -> bool:
    """In the layout the kernel takes: fast_decode_batch reads it and no string field twice."""
    from ingest.recording.fastdecode import layout

    if fast_decode_batch(schema, data) is None:
        return False
    strings = [k for k, (_name, kind) in layout(schema).by_key.items() if kind == _S_STRING]
    keys = [k for k, _a, _b in _fields(schema, data)]
    return all(keys.count(k) <= 1 for k in strings)


def _mutate(schema: str, data: bytes, rng) -> bytes:
    """A structural or byte mutation of a canonical message: bytes replaced, a cut, a slice
    copied elsewhere, a field copied (a column, scalar or string twice), a field removed, a
    string field with random bytes (often not UTF-8) put in front."""
    from ingest.recording.fastdecode import layout

    raw = bytearray(data)
    fields = _fields(schema, data)
    op = int(rng.integers(0, 6))
    if op == 0 or not fields:
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, max(len(raw), 1)))
            if raw:
                raw[i] = int(rng.integers(0, 256)) if rng.random() < 0.7 else raw[i] ^ 0x80
    elif op == 1:
        raw = raw[: int(rng.integers(0, len(raw) + 1))]
    elif op == 2:
        a = int(rng.integers(0, len(raw)))
        b = int(rng.integers(a, min(len(raw), a + 12) + 1))
        i = int(rng.integers(0, len(raw) + 1))
        raw[i:i] = raw[a:b]
    elif op in (3, 4):
        _k, a, b = fields[int(rng.integers(0, len(fields)))]
        piece = raw[a:b]
        if op == 4:
            del raw[a:b]
        else:
            at = [f[1] for f in fields] + [len(raw)]
            i = at[int(rng.integers(0, len(at)))]
            raw[i:i] = piece
    else:
        strings = [k for k, (_name, kind) in layout(schema).by_key.items() if kind == _S_STRING]
        if strings:
            n = int(rng.integers(0, 4))
            raw[0:0] = bytes([strings[int(rng.integers(0, len(strings)))], n]) + rng.integers(0, 256, n, np.uint8).tobytes()
    return bytes(raw)


def test_kernel_refuses_what_python_refuses_and_agrees_on_the_rest(recordings):
    msgs = []
    for path, topics in [(recordings[1], _TOPICS), (next(r for r in recordings if "ferry" in r), _TOPICS),
                         (next(r for r in recordings if r.endswith("odd_layout.mcap")), [ch.LEFT_BLOBS])]:
        for topic in topics:
            msgs += [(_TOPICS[topic], topic, p) for p in _payloads(path, topic)[:12]]
    assert {t for _s, t, _p in msgs} == set(_TOPICS)
    rng = np.random.default_rng(13)
    dec = ChunkDecoder()
    verdicts = {"refused": 0, "agreed": 0, "not canonical": 0}
    for trial in range(3000):
        schema, topic, data = msgs[trial % len(msgs)]
        raw = data if trial < len(msgs) else _mutate(schema, data, rng)  # first every message as recorded
        buf = b"\x00" * 5 + raw  # at an offset, as inside a chunk
        counts = {c: 6 if c == "var_diag" else 1 for c in BATCH_COLUMNS.get(schema, ())}
        vmax = {"mode": _VMAX} if topic == ch.CONTROLLER_BEHAVIOUR else {}
        g = dec.group((topic,), schema, counts, vmax)
        part = dec.decode(np.frombuffer(buf, np.uint8), np.array([5]), np.array([len(raw)]), np.array([g]))
        want = _python(schema, topic, raw)
        if want is None or not _canonical(schema, raw):
            assert part is None, (trial, topic, raw)  # refused: the Python path decodes it or says why not
            verdicts["refused" if want is None else "not canonical"] += 1
            continue
        assert part is not None, (trial, topic)
        got = dec.gather([part])[g]
        scalars, cols = want
        for k, v in scalars.items():
            x = got.scalars[k][0]
            x = x.item() if hasattr(x, "item") else x
            assert type(x) is type(v) and (x == v or (x != x and v != v)), (trial, k)
        for k, v in cols.items():
            assert got.columns[k].dtype == v.dtype and np.array_equal(got.columns[k], v, equal_nan=v.dtype.kind == "f")
        verdicts["agreed"] += 1
    assert min(verdicts.values()) > 100, verdicts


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


def test_split_kernel_equals_the_numpy_expressions_it_replaced():
    """``chunksplit.split_chunk`` against the numpy glue ChunkPath.take used before it (kind
    masks, np.flatnonzero, fancy indexing, np.searchsorted) on random chunks: every kind,
    channels of unknown kind (-1), empty classes."""
    from ingest.recording.chunksplit import split_chunk
    from ingest.recording.decoding import K_EPISODE, K_FRAME, K_JOINT, K_PADDLE

    rng = np.random.default_rng(1313)
    kinds = np.arange(-1, max(K_EPISODE, K_FRAME, K_PADDLE, K_JOINT) + 3)
    for trial in range(400):
        n_ch = int(rng.integers(1, 12))
        chans = rng.choice(1 << 16, n_ch, replace=False)
        kind_of = np.full(1 << 16, -1, np.int16)
        group_of = np.full(1 << 16, -1, np.int64)
        pool = kinds if trial % 4 == 0 else kinds[1:]  # a quarter may hold a channel of unknown kind
        kind_of[chans] = rng.choice(pool, n_ch)
        group_of[chans] = rng.integers(0, 5, n_ch)
        n = int(rng.integers(0, 300))
        cid = rng.choice(chans, n).astype(np.int64)
        times, offs, sizes = (rng.integers(0, 1 << 40, n) for _ in range(3))
        got = split_chunk(cid, times, offs, sizes, kind_of, group_of, K_EPISODE, K_JOINT, K_FRAME, K_PADDLE)
        kind = kind_of[cid]
        if n and kind.min() < 0:
            assert got[0] is False or not got[0]
            continue
        assert got[0]
        ok, batch_, event, n_events, frames, paddles, single = got
        batch = np.flatnonzero(kind < K_EPISODE)
        fr = np.flatnonzero(kind == K_FRAME)
        pa_ = np.flatnonzero(kind == K_PADDLE)
        sg = np.flatnonzero((kind >= K_EPISODE) & (kind != K_FRAME) & (kind != K_PADDLE))
        want = ((batch_, (offs[batch], sizes[batch], group_of[cid[batch]], cid[batch], times[batch])),
                (frames, (cid[fr], times[fr], offs[fr], sizes[fr])),
                (paddles, (cid[pa_], times[pa_], offs[pa_], sizes[pa_])),
                (single, (sg, np.searchsorted(fr, sg), np.searchsorted(pa_, sg))))
        for rows, columns in want:
            assert rows.dtype == np.int64 and rows.shape == (len(columns), columns[0].size)
            for a, b in zip(rows, columns):
                assert np.array_equal(a, b) and a.flags.c_contiguous
        assert event.dtype == np.bool_ and np.array_equal(event, kind[batch] > K_JOINT)
        assert n_events == int(np.count_nonzero(kind[batch] > K_JOINT))
