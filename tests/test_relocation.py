"""A dataset moves: recording paths are kept relative to the dataset, frames and stages
work after the dataset and its recordings moved together, and `dpp ingest` from a new
place relocates runs (their path updated, marked relocated, no rows re-extracted) instead
of skipping them as duplicates. Idempotent re-runs, an interrupted relocation rolled
forward, absolute paths only where no relative path exists."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil

import numpy as np
import pytest

from dpp.cli import main as dpp_main
from ingest import ingest as ingest_mod
from ingest import places
from ingest.dataset import Dataset, DatasetError
from ingest.ingest import IngestError, ingest
from ingest.stages.simulate import simulate_batch
from ingest.stages.estimate import estimate_dataset
from pipeline.params import SimConfig
from test_compact import _frames

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> pathlib.Path:
    """One recording with JPEG frames and one without (simulated once)."""
    recs = tmp_path_factory.mktemp("made") / "recs"
    simulate_batch(recs / "frames", 1, 5, SimConfig(), THRESHOLDS, per_file=1)
    simulate_batch(recs / "nf", 2, 6, dataclasses.replace(SimConfig(), frames=False), THRESHOLDS, per_file=2)
    return recs


def _lab(recordings: pathlib.Path, where: pathlib.Path, estimate: bool = False) -> pathlib.Path:
    """where/recs (a copy of the recordings, mtimes kept as a move keeps them) and where/ds,
    their dataset (re-estimated when asked)."""
    shutil.copytree(recordings, where / "recs", copy_function=shutil.copy2)
    s = ingest([str(where / "recs")], str(where / "ds"))
    assert s.exit_code == 0 and s.ingested == 2
    if estimate:
        assert estimate_dataset(where / "ds").done == 2
    return where


def _recs(recs: pathlib.Path, prefix: str = "../recs/") -> list[str]:
    """The recordings under ``recs`` as the dataset beside them should name them."""
    return sorted(prefix + str(p.relative_to(recs)) for p in recs.rglob("*.mcap"))


def _snapshot(folder: pathlib.Path) -> dict[str, tuple[int, int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_ino, p.stat().st_mtime_ns, p.stat().st_size)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _json_ingest(capsys, *argv) -> tuple[int, dict]:
    capsys.readouterr()
    rc = dpp_main(["ingest", *argv, "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_relative_path_rule(tmp_path):
    root = tmp_path / "lab" / "ds"
    assert places.relative_path(str(tmp_path / "lab" / "recs" / "a.mcap"), str(root)) == "../recs/a.mcap"
    assert places.relative_path(str(root / "x" / "b.mcap"), str(root)) == "x/b.mcap"
    # nothing in common but the filesystem root: no relative path (the absolute one is kept)
    top = os.path.abspath(os.sep)
    assert os.path.commonpath([str(tmp_path), os.path.join(top, "zz-elsewhere")]) == top
    assert places.relative_path(os.path.join(top, "zz-elsewhere", "c.mcap"), str(root)) is None
    assert places.input_key(os.path.join(top, "zz-elsewhere", "c.mcap"), str(root)) == os.path.join(
        top, "zz-elsewhere", "c.mcap")


def test_the_dataset_stores_relative_paths(recordings, tmp_path):
    made = _lab(recordings, tmp_path / "lab")
    ds = Dataset(made / "ds")
    runs = ds.runs()
    assert sorted(runs.rel_path) == _recs(made / "recs") and len(runs) == 2
    for row in runs.itertuples():
        assert os.path.isabs(row.path) and os.path.samefile(row.path, made / "ds" / row.rel_path)
    man = ds.manifest()
    assert sorted(man.rel_path) == sorted(runs.rel_path)
    info = json.loads((made / "ds" / "dataset.json").read_text())
    assert str(made) not in json.dumps(info)  # the dataset description names no absolute path


def test_moved_together_frames_and_estimate_work_and_reingest_relocates(recordings, tmp_path, capsys):
    lab = _lab(recordings, tmp_path / "first", estimate=True)
    before = Dataset(lab / "ds")
    frames = _frames(before)
    assert len(frames) == 6  # 3 frames per camera of the recording with frames
    states = before.load("states").sort_values(["run_id", "t_ns"]).reset_index(drop=True)
    run_ids = before.run_ids

    moved = lab.parent / "second"
    os.rename(lab, moved)  # the dataset and its recordings move together
    ds = Dataset(moved / "ds")
    assert ds.run_ids == run_ids
    for run_id in run_ids:
        where = ds.recording_path(run_id)
        assert where.startswith(str(moved.resolve())), where
    assert _frames(ds) == frames
    s = estimate_dataset(moved / "ds", force=True)
    assert s.done == 2 and not s.failed, s.failed
    again = Dataset(moved / "ds").load("states").sort_values(["run_id", "t_ns"]).reset_index(drop=True)
    assert again.equals(states)  # bit for bit the states made before the move

    # dpp ingest from the new place: both runs relocated (path updated), no rows re-extracted
    data_files = {k: v for k, v in _snapshot(moved / "ds").items()
                  if not k.startswith(("manifest/", "runs/", "derived/"))}
    rc, out = _json_ingest(capsys, str(moved / "recs"), "--out", str(moved / "ds"))
    assert rc == 0 and out["relocated"] == 2 and out["ingested"] == 0 and out["skipped"] == 0, out
    assert sorted(r["relocated_from"] for r in out["relocations"]) == _recs(moved / "recs", str(lab / "recs") + "/")
    assert all(r["status"] == "relocated" for r in out["inputs"])
    assert {k: v for k, v in _snapshot(moved / "ds").items() if k in data_files} == data_files
    ds = Dataset(moved / "ds")
    runs = ds.runs().set_index("run_id")
    for run_id in run_ids:
        assert runs.loc[run_id, "path"] == ds.recording_path(run_id)
        assert runs.loc[run_id, "path"].startswith(str(moved.resolve()))
    assert _frames(ds) == frames
    assert not [p for p in (moved / "ds").rglob(".*.tmp")]
    # idempotent: a second run changes nothing at all
    snap = _snapshot(moved / "ds")
    rc, out = _json_ingest(capsys, str(moved / "recs"), "--out", str(moved / "ds"))
    assert rc == 0 and out["skipped"] == 2 and out["relocated"] == 0
    assert {r["reason"] for r in out["inputs"]} == {"already ingested"}
    assert _snapshot(moved / "ds") == snap


def test_recordings_moved_elsewhere_relocate_by_hash_and_the_cli_says_so(recordings, tmp_path, capsys):
    lab = _lab(recordings, tmp_path / "lab")
    frames = _frames(Dataset(lab / "ds"))
    (tmp_path / "archive" / "2026").mkdir(parents=True)
    os.rename(lab / "recs", tmp_path / "archive" / "2026" / "recs")  # the recordings move, the dataset stays
    ds = Dataset(lab / "ds")
    run = ds.run_ids[0]
    with pytest.raises(DatasetError, match=r"cannot open its recording .*dpp ingest FOLDER --out"):
        ds.recording_path(run)
    data_files = {k: v for k, v in _snapshot(lab / "ds").items()
                  if not k.startswith(("manifest/", "runs/", "derived/"))}
    capsys.readouterr()
    assert dpp_main(["ingest", str(tmp_path / "archive"), "--out", str(lab / "ds"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "relocated 2" in out and err.count(": relocated: run ") == 2, (out, err)
    assert {k: v for k, v in _snapshot(lab / "ds").items() if k in data_files} == data_files
    ds = Dataset(lab / "ds")
    man = ds.manifest().set_index("path")
    old = _recs(tmp_path / "archive" / "2026" / "recs", str(lab / "recs") + "/")
    assert list(man.loc[old, "status"]) == ["relocated", "relocated"]
    assert sorted(ds.runs().rel_path) == _recs(tmp_path / "archive" / "2026" / "recs", "../../archive/2026/recs/")
    assert _frames(ds) == frames
    # a re-run: nothing to do; a copy of a recording beside the moved one is a duplicate
    shutil.copy2(next((tmp_path / "archive" / "2026" / "recs" / "nf").glob("*.mcap")),
                 tmp_path / "archive" / "copy.mcap")
    rc, out = _json_ingest(capsys, str(tmp_path / "archive"), "--out", str(lab / "ds"))
    by = {os.path.basename(r["path"]) + r["reason"][:9]: r["status"] for r in out["inputs"]}
    assert rc == 0 and out["relocated"] == 0 and out["skipped"] == 3, out
    assert by["copy.mcapduplicate"] == "skipped"


def test_dataset_moved_alone_reads_through_the_absolute_path(recordings, tmp_path):
    lab = _lab(recordings, tmp_path / "lab")
    frames = _frames(Dataset(lab / "ds"))
    os.rename(lab / "ds", tmp_path / "ds_elsewhere")
    ds = Dataset(tmp_path / "ds_elsewhere")
    for run_id in ds.run_ids:
        assert ds.recording_path(run_id).startswith(str((lab / "recs").resolve()))
    assert _frames(ds) == frames


def test_a_relocation_killed_after_its_commit_is_rolled_forward(recordings, tmp_path, monkeypatch):
    lab = _lab(recordings, tmp_path / "a")
    os.rename(lab, tmp_path / "b")
    lab = tmp_path / "b"
    real = os.replace

    def dies(src, dst, *a, **k):
        if os.path.basename(os.path.dirname(dst)) == "runs" and ".runs." in os.path.basename(src):
            raise OSError(5, "simulated crash after the commit point")
        return real(src, dst, *a, **k)

    monkeypatch.setattr(ingest_mod.os, "replace", dies)
    with pytest.raises(IngestError, match="cannot write the dataset"):
        ingest([str(lab / "recs")], str(lab / "ds"))
    monkeypatch.setattr(ingest_mod.os, "replace", real)
    stale = Dataset(lab / "ds").runs()
    assert not any(p.startswith(str(lab.resolve())) for p in stale.path)  # the renames never happened
    s = ingest([str(lab / "recs")], str(lab / "ds"))
    done = s.recovered["rolled_forward"]  # relocations committed before the crash, now completed
    assert done >= 1 and s.exit_code == 0
    assert s.skipped == done and s.relocated == 2 - done  # the rest (after the crash) relocated now
    runs = Dataset(lab / "ds").runs()
    assert all(p.startswith(str(lab.resolve())) for p in runs.path)
    assert not [p for p in (lab / "ds").rglob(".*.tmp")]
    assert np.all(runs.rel_path.str.startswith("../recs/"))
