"""dpp view: the .rrd of one run, read back with Rerun's own reader (rerun.chunk.RrdReader)
and checked by ``rerun rrd verify``: entities, row counts against the dataset, frames of
both cameras (JPEG as EncodedImage, raw as Image), the blueprint, episode selection."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dpp.cli import main
from ingest.dataset import Dataset
from reports.rerun_export import export_rrd, load_run_from_file, load_run_from_source
from reports.source import DatasetSource
from test_report_data import add_derived, run_cli

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    run_cli(["simulate", "--episodes", "2", "--seed", "7", "--out", str(root / "jpeg"), "--quiet", "--per-file", "2"])
    (root / "raw.toml").write_text('frame_encoding = "raw"\n')
    run_cli(["simulate", "--episodes", "1", "--seed", "8", "--out", str(root / "raw"), "--quiet",
             "--config", str(root / "raw.toml")])
    run_cli(["ingest", str(root / "jpeg"), str(root / "raw"), "--out", str(root / "ds"), "--quiet"])
    add_derived(root / "ds")
    return root


def read_rrd(path: Path) -> tuple[dict[str, int], dict[str, set[str]], int]:
    """Rows per entity (non-static), components per entity, number of blueprint stores."""
    from rerun.chunk import RrdReader

    r = RrdReader(path)
    rows: dict[str, int] = {}
    comps: dict[str, set[str]] = {}
    for ch in r.store().stream():
        comps.setdefault(ch.entity_path, set()).update(c for c in ch.to_record_batch().schema.names)
        if not ch.is_static:
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    return rows, comps, len(r.blueprints())


def verify(path: Path) -> None:
    p = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]



def test_a_slow_export_has_the_content_of_a_fast_one(runs, tmp_path, monkeypatch):
    """The recording's chunks are cut by the export's own calls, not by Rerun's batcher clock (its default
    flushes every 200 ms): an export whose every ``log`` call returns 0.25 s late (a loaded machine, a cold
    start) has the same content digest as a fast one (with the default batcher an entity's rows then fell
    into other chunks: another digest, so "the same inputs give the same outputs" and "a re-run writes
    nothing" failed now and then for ``dpp view``)."""
    import time

    import rerun as rr

    from reports.rerun_export import rrd_content_digest

    rec = str(sorted((runs / "raw").glob("*.mcap"))[0])
    fast = export_rrd(load_run_from_file(rec), tmp_path / "fast.rrd", frames=False)
    log = rr.RecordingStream.log

    def late(self, *a, **k):
        out = log(self, *a, **k)
        time.sleep(0.25)
        return out

    monkeypatch.setattr(rr.RecordingStream, "log", late)
    slow = export_rrd(load_run_from_file(rec), tmp_path / "slow.rrd", frames=False)
    assert slow.seconds > 1.0, slow.seconds  # (the late calls did happen)
    assert rrd_content_digest(fast.path) == rrd_content_digest(slow.path)

def test_view_of_a_dataset_run_has_every_stream(runs, tmp_path):
    ds = Dataset(runs / "ds")
    src = DatasetSource(runs / "ds")
    runs_df = ds.runs()
    rid = runs_df.loc[runs_df["frame_encoding"] == "jpeg", "run_id"].iloc[0]
    res = export_rrd(load_run_from_source(src, rid[:8]), tmp_path / "run.rrd")
    verify(tmp_path / "run.rrd")
    rows, comps, n_bp = read_rrd(tmp_path / "run.rrd")
    assert n_bp == 1 and res.episodes == [0, 1]
    obs = ds.load("observer", runs=rid)
    ok = obs["valid"] & np.isfinite(obs[["x_m", "y_m", "z_m"]].to_numpy()).all(axis=1)
    assert rows["/world/ball/online"] == int(ok.sum())
    assert rows["/world/ball/truth"] == len(ds.load("truth", runs=rid))
    assert rows["/world/ball/reestimated"] == len(ds.load("states", runs=rid))
    assert rows["/world/paddle"] == len(ds.load("joints", runs=rid))
    assert "Transform3D:quaternion" in comps["/world/paddle"] and "Boxes3D:half_sizes" in comps["/world/paddle/blade"]
    assert rows["/world/impacts/truth"] == int((ds.load("truth_impacts", runs=rid)).shape[0])
    assert rows["/plots/impacts/mic"] == len(ds.load("impacts", runs=rid))
    modes = ds.load("modes", runs=rid)
    assert rows["/plots/mode/online"] == len(modes) and rows["/plots/mode/relabelled"] == len(modes)
    for f, col in (("eta", "eta_jpkg"), ("phi", "phi_m"), ("kappa", "kappa_mps")):
        assert rows[f"/plots/{f}/online"] == int(np.isfinite(modes[col]).sum())
    assert rows["/plots/eta/K1"] == len(modes) and rows["/plots/phi/K2"] == len(modes)
    ep = ds.episodes(runs=rid)
    for cam in ("left", "right"):
        n = int(ep[f"n_frames_{cam}"].sum())
        assert rows[f"/world/cameras/{cam}/image"] == n == res.frames[cam]
        assert "EncodedImage:blob" in comps[f"/world/cameras/{cam}/image"]
        assert "Pinhole:image_from_camera" in comps[f"/world/cameras/{cam}"]
        b = ds.load("blobs", runs=rid)
        assert rows[f"/world/cameras/{cam}/blobs"] == int(((b.camera == cam) & b.found).sum())
    switches = int(sum((g["mode"].diff().fillna(0) != 0).sum() for _, g in modes.groupby("episode")))
    from reports.tables import relabel_audit

    n_spurious = relabel_audit(ds.load("relabel", runs=rid)).n_spurious
    assert rows["/events"] == switches + 2 * len(ep) + n_spurious
    assert res.focus is not None and res.focus_reason.startswith("first spurious switch")
    assert res.rows == {k: v for k, v in rows.items()}


def test_view_straight_from_a_raw_frames_file_and_one_episode(runs, tmp_path):
    raw = sorted((runs / "raw").glob("*.mcap"))[0]
    res = export_rrd(load_run_from_file(str(raw)), tmp_path / "raw.rrd")
    verify(tmp_path / "raw.rrd")
    rows, comps, _ = read_rrd(tmp_path / "raw.rrd")
    assert "Image:buffer" in comps["/world/cameras/left/image"] and "Image:format" in comps["/world/cameras/left/image"]
    assert rows["/world/cameras/left/image"] == res.frames["left"] > 0
    assert "/world/ball/reestimated" not in rows and "/plots/mode/relabelled" not in rows  # no dataset given
    # one episode of the JPEG run, straight from its file, with the dataset's derived tables
    jpeg = sorted((runs / "jpeg").glob("*.mcap"))[0]
    res1 = export_rrd(load_run_from_file(str(jpeg), DatasetSource(runs / "ds")), tmp_path / "ep1.rrd", episodes=[1])
    rows1, _, _ = read_rrd(tmp_path / "ep1.rrd")
    ds = Dataset(runs / "ds")
    e1 = ds.episodes(runs=res1.run_id).set_index("episode").loc[1]
    assert rows1["/world/cameras/right/image"] == e1["n_frames_right"]
    assert rows1["/world/ball/truth"] == len(ds.load("truth", runs=res1.run_id, episodes=[1]))
    assert rows1["/world/ball/reestimated"] == len(ds.load("states", runs=res1.run_id, episodes=[1]))
    # a recording that moved away: everything but the frames, and a note saying so
    import shutil

    moved = tmp_path / "moved" / "run.mcap"
    moved.parent.mkdir()
    shutil.copyfile(jpeg, moved)
    d = load_run_from_file(str(moved))
    moved.unlink()
    gone = export_rrd(d, tmp_path / "gone.rrd")
    assert gone.frames == {} and "cannot open its recording" in gone.notes[0] and gone.rows["/world/paddle"] > 0
    d.owner.close()


def test_cli_view(runs, tmp_path, capsys):
    jpeg = sorted((runs / "jpeg").glob("*.mcap"))[0]
    out = tmp_path / "cli.rrd"
    assert main(["view", str(jpeg), "--out", str(out), "--no-frames", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["path"] == str(out) and res["frames"] == {} and out.exists()
    assert not Path(str(out) + ".partial").exists()
    assert main(["view", str(jpeg), "--out", str(tmp_path / "x.txt")]) == 2
    assert main(["view", "0123abcd", "--out", str(out)]) == 2  # a run id needs --dataset
    assert main(["view", "zzzz", "--dataset", str(runs / "ds"), "--out", str(out)]) == 2
    assert main(["view", str(jpeg), "--out", str(out), "--episodes", "7"]) == 2
    err = capsys.readouterr().err
    assert "ending in .rrd" in err and "--dataset" in err and "no run id starts with" in err and "--episodes 7" in err
