"""The dataset and recording contracts a viewer or a SQL user meets: static world->camera
transforms (foxglove.FrameTransform) at the start of every new recording, checked against
the stereo calibration by projecting points with independent code; recordings without them
(made before) still ingest; every table listed in dataset.json exists, empty ones too, and
DuckDB reads `<table>/*.parquet` for each; dataset.json gives each table's columns with the
dtype and the unit of ingest.tables."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ingest.recording import channels as ch
from ingest import tables as tb
from ingest.dataset import Dataset
from ingest.folder import EMPTY_FILE
from ingest.ingest import ingest
from ingest.recording.reader import iter_decoded
from ingest.stages.simulate import simulate_batch
from pipeline.camera import StereoCalibration
from pipeline.params import SimConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
TRANSFORMS = (ch.LEFT_TRANSFORM, ch.RIGHT_TRANSFORM)


def _matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (Hamilton convention, x y z w)."""
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _without_transforms(src: pathlib.Path, dst: pathlib.Path) -> None:
    """A copy of ``src`` as dpp wrote recordings before the camera transforms existed: every
    record but the transform channels and their counts."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        summary = r.get_summary()
        w = McapWriter(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="test: a recording from before the camera transforms")
        for m in r.iter_metadata():
            data = dict(m.metadata)
            if m.name == ch.METADATA_COUNTS:
                data = {k: v for k, v in data.items() if k not in TRANSFORMS}
            w.add_metadata(m.name, data)
        schemas = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        chans = {c.id: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
                 for c in summary.channels.values() if c.topic not in TRANSFORMS}
        for _schema, channel, msg in r.iter_messages(log_time_order=True):
            if channel.id in chans:
                w.add_message(chans[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> dict:
    """A recording with JPEG frames (new: with transforms), a --no-frames one without pokes,
    and an old-style copy of the latter without transforms; one dataset of all three."""
    d = tmp_path_factory.mktemp("contract")
    frames = simulate_batch(d / "recs" / "frames", 1, 21, SimConfig(), THRESHOLDS, per_file=1).files[0]
    cfg = dataclasses.replace(SimConfig(), frames=False, pokes=SimConfig().pokes._replace(rate_hz=0.0))
    nf = simulate_batch(d / "recs" / "nf", 1, 22, cfg, THRESHOLDS, per_file=1).files[0]
    (d / "recs" / "old").mkdir()
    old = d / "recs" / "old" / "before_transforms.mcap"
    _without_transforms(pathlib.Path(nf), old)
    s = ingest([str(d / "recs")], str(d / "ds"))
    assert s.exit_code == 0 and s.ingested == 3, s.failed
    assert not [w for w in s.warnings if "transform" in w["warning"]], s.warnings
    return {"frames": frames, "nf": nf, "old": str(old), "ds": d / "ds", "root": d}


def test_new_recordings_start_with_both_camera_transforms(made):
    for path in (made["frames"], made["nf"]):
        msgs = list(iter_decoded(path, log_time_order=True))
        t_first = msgs[0].log_time_ns
        tf = [m for m in msgs if m.topic in TRANSFORMS]
        assert sorted(m.topic for m in tf) == sorted(TRANSFORMS)
        assert all(m.log_time_ns == t_first for m in tf)  # at the start, with the calibrations
        calib = {m.topic: m.data for m in msgs if m.topic in (ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION)}
        for m in tf:
            cam = m.topic.split("/")[2]
            assert m.data.parent_frame_id == "world"
            assert m.data.child_frame_id == f"camera_{cam}" == calib[ch.calibration_topic(cam)].frame_id
            assert m.data.timestamp.seconds * 10**9 + m.data.timestamp.nanos == m.log_time_ns
        images = [m for m in msgs if m.topic in (ch.LEFT_IMAGE, ch.RIGHT_IMAGE)]
        assert all(m.data.frame_id == f"camera_{m.topic.split('/')[2]}" for m in images)
        assert bool(images) == (path == made["frames"])


def test_the_transforms_place_the_cameras_of_the_calibration(made):
    """A viewer maps a point from camera_<c> to the world with the transform; projecting
    world points through that inverse must give the pixels of the stereo calibration's
    x_cam = R x_world + t (computed here with its own matrices)."""
    ds = Dataset(made["ds"])
    rng = np.random.default_rng(4)
    worst = 0.0
    for run_id in ds.run_ids:
        row = ds.runs().set_index("run_id").loc[run_id]
        stereo = StereoCalibration.from_dict(json.loads(row.calibration_json))
        tf = ds.load("camera_transforms", runs=run_id).set_index("camera")
        if row.path == made["old"]:
            assert len(tf) == 0  # an old recording: no rows, the extrinsics stay in calibration_json
            continue
        assert sorted(tf.index) == ["left", "right"] and set(tf.parent_frame_id) == {"world"}
        for i, cam in enumerate(stereo.names):
            r = tf.loc[cam]
            q = np.array([r.qx, r.qy, r.qz, r.qw])
            assert abs(np.linalg.norm(q) - 1) < 1e-12
            Rwc = _matrix(*q)  # camera axes in the world
            centre = np.array([r.tx_m, r.ty_m, r.tz_m])
            X = rng.uniform([-0.5, -1.0, 0.0], [1.5, 1.0, 2.0], size=(50, 3))
            cam_tf = (X - centre) @ Rwc  # Rwc.T @ (X - centre), row by row
            cam_cal = X @ stereo.R[i].T + stereo.t[i]
            worst = max(worst, float(np.abs(cam_tf - cam_cal).max()))
            K = stereo.K[i]
            uv_tf = (cam_tf @ K.T)[:, :2] / cam_tf[:, 2:]
            uv_cal = (cam_cal @ K.T)[:, :2] / cam_cal[:, 2:]
            assert np.abs(uv_tf - uv_cal).max() < 1e-6  # px
            # the optical axis (z of camera_<c>) points from the camera towards the workspace
            assert Rwc[:, 2] @ (np.array([0.5, 0.0, 0.8]) - centre) > 0
    assert worst < 1e-9, worst


def test_every_listed_table_exists_and_duckdb_reads_it(made):
    ds_dir = made["ds"]
    info = json.loads((ds_dir / "dataset.json").read_text())
    assert info["tables"] == list(tb.TABLES) and "pokes" in info["tables"]
    con = duckdb.connect()
    for table in info["tables"]:
        files = sorted((ds_dir / table).glob("*.parquet"))
        assert ds_dir.joinpath(table, EMPTY_FILE) in files, table
        rel = con.sql(f"select * from '{ds_dir / table}/*.parquet'")
        assert rel.columns == [c["name"] for c in info["columns"][table]], table
        n = con.sql(f"select count(*) from '{ds_dir / table}/*.parquet'").fetchall()[0][0]
        assert n == len(Dataset(ds_dir).load(table)), table
        assert pq.read_schema(ds_dir / table / EMPTY_FILE).equals(tb.schema(table), check_metadata=False)
    # no pokes in any of these runs: an empty table with its columns
    assert con.sql(f"select count(*) from '{ds_dir}/pokes/*.parquet'").fetchall()[0][0] == 0
    assert con.sql(f"select dvz_mps from '{ds_dir}/pokes/*.parquet'").fetchall() == []
    # the new table answers a viewer's question in SQL: both cameras of two new runs
    rows = con.sql(f"select camera, count(*) from '{ds_dir}/camera_transforms/*.parquet' group by camera "
                   "order by camera").fetchall()
    assert rows == [("left", 2), ("right", 2)]


def test_dataset_json_gives_dtype_and_unit_of_every_column(made):
    info = json.loads((made["ds"] / "dataset.json").read_text())
    for table in tb.TABLES:
        schema = tb.schema(table)
        cols = info["columns"][table]
        assert [c["name"] for c in cols] == schema.names
        assert [c["dtype"] for c in cols] == [str(f.type) for f in schema]
        for c in cols:
            numeric = c["dtype"] not in ("string", "bool")
            unitless_ids = {"episode", "seed", "mode", "behaviour", "kind", "outcome_code", "epoch"}
            if numeric and c["name"] not in unitless_ids:
                assert c["unit"], (table, c)  # every measured quantity says its unit
            if not numeric:
                assert c["unit"] is None, (table, c)
    by = {(t, c["name"]): c["unit"] for t in tb.TABLES for c in info["columns"][t]}
    expected = {("observer", "t_ns"): "ns", ("observer", "x_m"): "m", ("observer", "vz_mps"): "m/s",
                ("observer", "var_x_m2"): "m^2", ("observer", "var_vx_m2ps2"): "(m/s)^2",
                ("joints", "phi_rad"): "rad", ("joints", "psi_ref_radps"): "rad/s", ("blobs", "u_px"): "px",
                ("modes", "eta_jpkg"): "J/kg", ("episodes", "time_to_rest_s"): "s", ("runs", "size_bytes"): "bytes",
                ("camera_transforms", "qw"): "1", ("camera_transforms", "tz_m"): "m", ("impacts", "amplitude"): "1",
                ("frames", "chunk_offset"): "bytes", ("episodes", "n_modes"): "count"}
    assert {k: by[k] for k in expected} == expected
    assert info["topics"]["camera_transforms"] == sorted(TRANSFORMS)
    assert info["units"] == tb.UNITS


def test_an_older_dataset_is_brought_up_to_the_contract_once(made, tmp_path):
    """A dataset made before: dataset.json without columns, no empty files. The next ingest
    writes both; the one after writes nothing."""
    out = tmp_path / "ds"
    assert ingest([made["old"]], str(out)).ingested == 1
    info = json.loads((out / "dataset.json").read_text())
    old_info = {k: info[k] for k in ("format", "schema_version", "tables", "created_by", "recording_schema_version")}
    (out / "dataset.json").write_text(json.dumps(old_info))
    for table in tb.TABLES:
        os.remove(out / table / EMPTY_FILE)
    ingest([made["old"]], str(out))
    assert json.loads((out / "dataset.json").read_text()) == info
    assert all((out / t / EMPTY_FILE).exists() for t in tb.TABLES)
    snap = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    s = ingest([made["old"]], str(out))
    assert s.skipped == 1 and {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == snap
    assert math.isfinite(Dataset(out).runs().duration_s.iloc[0])
