"""dpp compact (ingest.compact): per-run Parquet files merged into few compacted files.

Every ``Dataset.load`` answer (every table whole, and with runs, episodes, t_range,
columns and filter selections) is the same object before and after, row for row and in
the same order; frames read the same pixels; a glob over a table folder (what DuckDB or
pandas read without dpp) reads exactly the visible rows after a compaction; re-runs are
idempotent; a re-ingest of a changed file and a relocation work on a compacted dataset;
a kill -9 at any stage of a compaction leaves the same answers and a re-run finishes it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys

import pandas as pd
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest

from dpp.cli import main as dpp_main
from ingest import compact as cp
from ingest.lock import DatasetLock
from ingest import tables as tb
from ingest.dataset import Dataset
from ingest.ingest import ingest
from ingest.stages.simulate import simulate_batch
from pipeline.params import SimConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> pathlib.Path:
    """Four no-frames recordings (2, 1, 1, 1 episodes, pokes on) and one with JPEG frames."""
    recs = tmp_path_factory.mktemp("made") / "recs"
    cfg = dataclasses.replace(SimConfig(), frames=False)
    cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=0.7))
    simulate_batch(recs / "nf", 5, 21, cfg, THRESHOLDS, per_file=2)
    simulate_batch(recs / "nf1", 1, 22, cfg, THRESHOLDS, per_file=1)
    simulate_batch(recs / "frames", 1, 5, SimConfig(), THRESHOLDS, per_file=1)
    simulate_batch(recs.parent / "other", 1, 23, cfg, THRESHOLDS, per_file=1)  # new content for a re-ingest
    return recs


def _copy(recordings: pathlib.Path, where: pathlib.Path) -> pathlib.Path:
    shutil.copytree(recordings, where / "recs", copy_function=shutil.copy2)
    s = ingest([str(where / "recs")], str(where / "ds"))
    assert s.exit_code == 0 and s.ingested == 5
    return where


def _answers(ds: Dataset) -> dict[str, pd.DataFrame]:
    """Every table whole, plus selections pushed down to pyarrow, exactly as load returns them."""
    out = {t: ds.load(t) for t in tb.TABLES}
    runs = ds.run_ids
    out["obs_two_runs"] = ds.load("observer", runs=[runs[2], runs[0]])
    out["joints_one_run"] = ds.load("joints", runs=runs[1], columns=["t_ns", "phi_rad"])
    out["modes_episode_0"] = ds.load("modes", episodes=0)
    out["blobs_pairs"] = ds.load("blobs", episodes=[(runs[0], 1), (runs[3], 0)])
    out["truth_t_range"] = ds.load("truth", t_range=(200_000_000, 900_000_000), columns=["run_id", "t_ns", "z_m"])
    out["joints_filter"] = ds.load("joints", filter=pc.field("phi_rad") > 0.0, columns=["episode", "phi_rad"])
    out["episodes_run"] = ds.episodes(runs=runs[-1])
    return out


def _assert_same(a: dict[str, pd.DataFrame], b: dict[str, pd.DataFrame]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        pd.testing.assert_frame_equal(a[k], b[k], check_exact=True, obj=k)


def _frames(ds: Dataset) -> dict:
    out = {}
    for run_id in ds.run_ids:
        for camera in ("left", "right"):
            n = len(ds.frame_index(run_id, camera))
            for i in sorted({0, n // 2, n - 1} if n else set()):
                out[run_id, camera, i] = ds.read_frame(run_id, camera, index=i).tobytes()
    return out


def _glob_rows(root: pathlib.Path, table: str) -> int:
    return pads.dataset(str(root / table), format="parquet").count_rows()


def _data_files(root: pathlib.Path) -> dict[str, list[str]]:
    return {t: cp.table_files(str(root), t) for t in tb.TABLES}


def _snapshot(folder: pathlib.Path) -> dict[str, tuple[int, int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_mtime_ns, p.stat().st_size)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_compaction_keeps_every_row_and_every_answer(recordings, tmp_path):
    lab = _copy(recordings, tmp_path)
    ds_dir = lab / "ds"
    ds = Dataset(ds_dir)
    before, frames = _answers(ds), _frames(ds)
    assert max(len(f) for f in _data_files(ds_dir).values()) == 5  # one file per run and table today
    s = cp.compact(str(ds_dir), row_group_rows=500)
    assert s.runs == 5 and s.compaction and s.files_after < s.files_before
    files = _data_files(ds_dir)
    for table, names in files.items():
        assert len(names) <= 1 and all(n.startswith("c-") for n in names), (table, names)
        # the folder holds exactly the visible rows (what DuckDB or pandas read without dpp)
        assert _glob_rows(ds_dir, table) == len(before[table])
    for table in ("joints", "observer", "control_inputs"):  # row groups: whole runs, sorted, with statistics
        pf = pq.ParquetFile(ds_dir / table / files[table][0])
        assert pf.metadata.num_row_groups >= 2
        assert pf.metadata.row_group(0).sorting_columns[0].column_index == 0
        ids = pf.read(columns=["run_id"]).column("run_id").to_pylist()
        assert ids == sorted(ids)
        seen = set()
        for i in range(pf.metadata.num_row_groups):
            st = pf.metadata.row_group(i).column(0).statistics
            assert st.has_min_max
            in_group = set(pf.read_row_group(i, columns=["run_id"]).column("run_id").to_pylist())
            assert {st.min, st.max} <= in_group
            seen_before = seen & in_group
            assert len(seen_before) <= 1  # a run continues only from the previous group (when long)
            seen |= in_group
    ds2 = Dataset(ds_dir)
    _assert_same(before, _answers(ds2))
    assert _frames(ds2) == frames
    _assert_same(before, _answers(ds))  # a Dataset opened before the compaction re-reads the manifest
    # idempotent: a second compaction writes nothing
    snap = _snapshot(ds_dir)
    again = cp.compact(str(ds_dir))
    assert again.compaction is None and _snapshot(ds_dir) == snap
    # a re-ingest of the same recordings: all skipped, nothing written but nothing either
    s2 = ingest([str(lab / "recs")], str(ds_dir))
    assert s2.skipped == 5 and s2.ingested == 0 and _snapshot(ds_dir) == snap


def test_reingest_after_compaction_replaces_the_run_and_the_next_compaction_drops_its_rows(recordings, tmp_path):
    lab = _copy(recordings, tmp_path)
    ds_dir = lab / "ds"
    cp.compact(str(ds_dir))
    ds = Dataset(ds_dir)
    nf = sorted((lab / "recs" / "nf").glob("*.mcap"))
    changed = nf[0]
    old = ds.runs().set_index("path").loc[str(changed.resolve()), "run_id"]
    shutil.copy(next((recordings.parent / "other").glob("*.mcap")), changed)  # new content, same path
    s = ingest([str(lab / "recs")], str(ds_dir))
    assert s.ingested == 1 and s.skipped == 4, s.inputs
    ds = Dataset(ds_dir)
    assert old not in ds.run_ids and len(ds.run_ids) == 5
    # the same answers as a fresh dataset of the current recordings (the old rows, still in the
    # compacted files, are not visible)
    fresh = ingest([str(lab / "recs")], str(tmp_path / "fresh"))
    assert fresh.exit_code == 0
    want = _answers(Dataset(tmp_path / "fresh"))
    got = _answers(ds)
    _assert_same({k: v.drop(columns=["path", "rel_path"]) if k == "runs" else v for k, v in want.items()},
                 {k: v.drop(columns=["path", "rel_path"]) if k == "runs" else v for k, v in got.items()})
    assert _glob_rows(ds_dir, "joints") > len(got["joints"])  # superseded rows until the next compaction
    s = cp.compact(str(ds_dir))
    assert s.compaction and s.runs == 5
    for table in tb.TABLES:
        assert _glob_rows(ds_dir, table) == len(got[table]), table
        assert len(_data_files(ds_dir)[table]) <= 1
    _assert_same(got, _answers(Dataset(ds_dir)))


def test_relocation_after_compaction_rewrites_only_the_run_row(recordings, tmp_path):
    lab = _copy(recordings, tmp_path / "lab")
    ds_dir = lab / "ds"
    cp.compact(str(ds_dir))
    ds = Dataset(ds_dir)
    before, frames = _answers(ds), _frames(ds)
    (tmp_path / "archive").mkdir()
    os.rename(lab / "recs", tmp_path / "archive" / "recs")
    s = ingest([str(tmp_path / "archive")], str(ds_dir))
    assert s.exit_code == 0 and s.relocated == 5, s.inputs
    ds = Dataset(ds_dir)
    assert all(p.startswith(str((tmp_path / "archive").resolve())) for p in ds.runs().path)
    after = _answers(ds)
    before["runs"] = before["runs"].drop(columns=["path", "rel_path"])
    after["runs"] = after["runs"].drop(columns=["path", "rel_path"])
    _assert_same(before, after)
    assert _frames(ds) == frames
    s = cp.compact(str(ds_dir))  # the runs rows moved back into one file, the stale runs file rewritten
    assert s.compaction and _data_files(ds_dir)["runs"] and len(_data_files(ds_dir)["runs"]) == 1
    assert _glob_rows(ds_dir, "runs") == 5
    assert sorted(Dataset(ds_dir).runs().path) == sorted(ds.runs().path)


_CHILD = r"""
import os, signal, sys
from ingest import compact as cp
from ingest import manifest as mf
phase = sys.argv[2]
def die(*_a, **_k):
    os.kill(os.getpid(), signal.SIGKILL)
if phase == "write":          # after the first row group of the first compacted file
    cp._test_hook = die
else:
    real_write = mf.LogWriter.write
    def write(self, entries):
        real_write(self, entries)
        if phase == "commit":     # right after the commit point, nothing renamed
            die()
        real = {"rename": os, "cleanup": os}[phase]
        name = "replace" if phase == "rename" else "remove"
        orig = getattr(os, name)
        state = {"n": 0}
        def once(*a, **k):
            orig(*a, **k)
            state["n"] += 1
            if state["n"] == 2:  # some files renamed (removed), the others not yet
                die()
        setattr(os, name, once)
    mf.LogWriter.write = write
cp.compact(sys.argv[1], row_group_rows=500)
print("finished")
"""


@pytest.mark.parametrize("phase", ["write", "commit", "rename", "cleanup"])
def test_kill_9_during_compaction_then_rerun(recordings, tmp_path, phase):
    lab = _copy(recordings, tmp_path)
    ds_dir = lab / "ds"
    before = _answers(Dataset(ds_dir))
    r = subprocess.run([sys.executable, "-c", _CHILD, str(ds_dir), phase], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == -signal.SIGKILL, (r.returncode, r.stdout, r.stderr)
    _assert_same(before, _answers(Dataset(ds_dir)))  # killed: the same answers
    if phase in ("rename", "cleanup"):
        assert any(n.startswith("c-") for f in _data_files(ds_dir).values() for n in f)
    s = cp.compact(str(ds_dir))
    if phase == "write":
        assert s.compaction and s.runs == 5  # nothing was committed: the whole job done now
    assert not list(ds_dir.rglob(".*.tmp"))
    for table in tb.TABLES:
        assert len(_data_files(ds_dir)[table]) <= 1, _data_files(ds_dir)[table]
        assert _glob_rows(ds_dir, table) == len(before[table]), table
    _assert_same(before, _answers(Dataset(ds_dir)))
    assert cp.compact(str(ds_dir)).compaction is None  # and it is finished


def test_cli_ingest_compact_and_the_lock(recordings, tmp_path, capsys):
    ds_dir = tmp_path / "ds"
    assert dpp_main(["ingest", str(recordings), "--out", str(ds_dir), "--quiet", "--compact"]) == 0
    out = capsys.readouterr().out
    assert "compacted 5 runs" in out, out
    assert all(len(f) <= 1 for f in _data_files(ds_dir).values())
    assert dpp_main(["compact", str(ds_dir), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["compaction"] is None and s["files_before"] == s["files_after"]
    # while an ingest session holds the dataset, compact --no-wait does nothing
    lock = DatasetLock(str(ds_dir), exclusive=False)
    assert lock.acquire()
    try:
        assert dpp_main(["compact", str(ds_dir), "--no-wait"]) == 0
        assert "another session" in capsys.readouterr().out
    finally:
        lock.release()
    assert dpp_main(["compact", str(tmp_path / "nothing")]) == 1
    assert "not a dpp dataset" in capsys.readouterr().err
