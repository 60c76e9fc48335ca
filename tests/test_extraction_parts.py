"""The parts the two extractors share, each against what it must do on its own.

identity (the hash and the run_id rule), Tally (time order, per-episode counts, markers),
classify_stop (why a pass ended early), episodes_table (the one episodes builder) and
TableFiles (the temporary files of one extraction: written, counted, removed on failure).
"""
from __future__ import annotations

import hashlib
import math
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest import tables as tb
from ingest.extraction import Extraction, classify_stop
from ingest.recording import channels as ch
from ingest.recording import identity
from ingest.recording.scan import ScanError
from ingest.rows import TableFiles
from ingest.tally import C_MODES, EpisodeMarks, Tally, episodes_table


def test_file_hash_and_run_id_rule(tmp_path):
    data = bytes(range(256)) * 40_000  # > one 4 MiB read block
    p = tmp_path / "f.bin"
    p.write_bytes(data)
    sha = identity.file_sha256(str(p))
    assert sha == hashlib.sha256(data).hexdigest()
    assert identity.run_id(sha) == sha[:16]
    mapped = identity.run_id(sha, "ab" * 32)
    assert mapped == hashlib.sha256(f"{sha}:{'ab' * 32}".encode()).hexdigest()[:16]
    assert mapped != identity.run_id(sha) and mapped != identity.run_id(sha, "cd" * 32)


def test_order_check_counts_every_step_back_and_keeps_the_first():
    t = Tally()
    t.check_order("/a", np.array([1, 2, 5], np.int64))
    assert t.backwards == {}
    t.check_order("/a", np.array([4, 6, 3, 7], np.int64))  # 4 < 5 (across calls), then 3 < 6
    assert t.backwards["/a"] == [2, (5, 4)]
    t.check_order("/a", 7)
    t.check_order("/a", 6)  # scalar: one more step back; the first pair stays
    assert t.backwards["/a"] == [3, (5, 4)] and t.last_t["/a"] == 7
    t.check_order("/b", np.array([3, 1], np.int64))  # the first pair inside one array
    assert t.backwards["/b"] == [1, (3, 1)]


def test_markers_and_counts_of_an_episode():
    t = Tally()
    start = {"kind": ch.EPISODE_MARKER_START, "seed": 9, "x_m": 1.0, "y_m": 2.0, "z_m": 3.0, "vx_mps": 4.0,
             "vy_mps": 5.0, "vz_mps": 6.0}
    t.marker(2, 100, start)
    assert t.current_episode == 2
    t.count(2, C_MODES, 3)
    t.count(2, C_MODES, 4)
    t.marker(2, 900, {"kind": ch.EPISODE_MARKER_END, "outcome": 1, "time_to_rest_s": 0.5})
    assert t.current_episode == -1
    ep = t.episodes[2]
    assert (ep.start, ep.end, ep.seed, ep.outcome, ep.ttr, ep.init) == (100, 900, 9, 1, 0.5, (1.0, 2.0, 3.0, 4.0,
                                                                                             5.0, 6.0))
    c = t.counts_of(2)
    assert c["n_modes"] == 7 and c["n_observer"] == 0 and "n_truth" not in c
    assert t.counts_of(5)["n_modes"] == 0  # an episode never counted


def test_time_range_starts_at_the_first_time():
    t = Tally()
    for v in (50, 20, 90, 60):
        t.time(v)
    assert (t.t0, t.t_min, t.t_max) == (50, 20, 90)


def test_episodes_table_of_whole_and_broken_episodes():
    zeros = {name: 0 for name in ("n_observer", "n_modes", "n_switches", "n_joints", "n_mic_impacts",
                                  "n_truth_impacts", "n_pokes", "n_frames_left", "n_frames_right")}
    eps = [EpisodeMarks(0, start=0, end=2_000_000_000, outcome=0, ttr=1.5, seed=4),
           EpisodeMarks(1, start=None, end=5, outcome=200),  # end marker only, outcome past the known ones
           EpisodeMarks(3, start=7)]  # start only
    t = episodes_table("r1", eps, [dict(zeros, n_modes=3), zeros, zeros])
    assert t.schema.equals(tb.schema("episodes"), check_metadata=False)
    d = t.to_pydict()
    assert d["run_id"] == ["r1"] * 3 and d["episode"] == [0, 1, 3]
    assert d["duration_s"][0] == 2.0 and math.isnan(d["duration_s"][1]) and math.isnan(d["duration_s"][2])
    assert d["complete"] == [True, False, False]
    assert d["outcome"][0] == ch.OUTCOME_NAMES[0] and d["outcome"][1] == "unknown(200)" and d["outcome"][2] is None
    assert d["outcome_code"] == [0, 127, None]
    assert d["n_modes"] == [3, 0, 0] and d["seed"] == [4, None, None]


def _res() -> Extraction:
    return Extraction(path="x.mcap", size_bytes=10, mtime_ns=0)


def test_classify_stop():
    res = _res()
    assert classify_stop(res, None, None, True) is None and res.stopped is None and not res.warnings
    res = _res()  # cut inside the data section: a partial file, no error
    assert classify_stop(res, ScanError("truncated", 120, "record cut short"), None, False) is None
    assert res.stopped == "truncated: record cut short at byte 120" and not res.errors
    res = _res()  # only the summary cut off: a warning
    assert classify_stop(res, ScanError("truncated", 120, "record cut short"), None, True) is None
    assert res.stopped is None and "summary section is cut off" in res.warnings[0]
    res = _res()  # damage inside the data section
    assert classify_stop(res, ScanError("corrupt", 64, "CRC mismatch"), None, False) == "CRC mismatch at byte 64"
    assert res.stopped == "damaged: CRC mismatch at byte 64"
    res = _res()  # damage in the summary of a complete file: an error, the data kept
    assert classify_stop(res, ScanError("corrupt", 64, "CRC mismatch"), None, True, verified="") is None
    assert res.errors == ["damaged summary section: CRC mismatch at byte 64 (the data section is complete)"]
    res = _res()  # an undecodable message wins over the scan's stop
    assert classify_stop(res, ScanError("corrupt", 1, "CRC"), "bad message", False) == "bad message"
    assert res.stopped == "damaged: bad message"


def test_table_files_write_count_and_discard(tmp_path):
    res = _res()
    files = TableFiles(str(tmp_path), "tok", res)
    files.write_columns("impacts", {"episode": [0, 0], "t_ns": [5, 9], "amplitude": [0.5, 0.25]}, "run1")
    files.write_columns("pokes", {"episode": []}, "run1")  # no rows: no file
    schema = tb.schema("truth_impacts")
    part = schema.empty_table()
    files.append("truth_impacts", part)
    files.append("truth_impacts", part)
    files.finish()
    assert res.rows == {"impacts": 2, "pokes": 0} and set(res.files) == {"impacts"}
    got = pq.read_table(tmp_path / res.files["impacts"])
    assert got.column("run_id").to_pylist() == ["run1", "run1"] and got.column("t_ns").to_pylist() == [5, 9]
    assert res.files["impacts"] == "impacts/.impacts.tok.parquet.tmp"  # hidden from readers of the folder
    streamed = tmp_path / "truth_impacts" / ".truth_impacts.tok.parquet.tmp"
    assert streamed.exists()  # still open: a failure now must remove it too
    files.discard()
    assert res.files == {} and not streamed.exists() and not (tmp_path / "impacts" / ".impacts.tok.parquet.tmp").exists()
    res2 = _res()
    files2 = TableFiles(str(tmp_path), "tok2", res2)
    files2.append("truth_impacts", pa.Table.from_pylist([], schema=schema))
    files2.close("truth_impacts")
    assert res2.rows == {"truth_impacts": 0} and os.path.exists(tmp_path / res2.files["truth_impacts"])
