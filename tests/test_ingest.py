"""dpp ingest and ingest.dataset: simulator -> MCAP -> Parquet dataset, value by value.

Simulated batches (mostly --no-frames, one small JPEG and one raw frames recording) are
ingested and compared field by field with ingest.recording.reader.iter_decoded and with the
simulator's own Segment arrays; every kind of bad input gives its one-line error while
the rest of the batch is ingested; re-runs write nothing; a changed file replaces its
run; shards merge; the Ray executor gives the same dataset as the local one; a kill -9
in the middle of an ingest followed by a re-run gives the complete dataset.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from mcap.writer import Writer as McapWriter

from dpp.cli import main as dpp_main
from ingest.recording import channels as ch
from ingest import batches
from ingest.recording import fastdecode
from ingest import tables as tb
from ingest.dataset import Dataset, DatasetError
from ingest.recording.frames import decode_frame
from ingest.ingest import ingest
from ingest.recording.reader import iter_decoded, read_info
from ingest.recording.recorder import Recorder, RunMetadata
from ingest.recording.scan import ChunkUnit, McapScan
from ingest.stages.simulate import config_from_json, hot_pixels, simulate_batch
from pipeline import camera as cam
from pipeline.controller import load_thresholds
from pipeline.params import SimConfig
from pipeline.simulator import EpisodeRunner

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()
MS = 1_000_000
SEED = 11


def _sim(out: pathlib.Path, episodes: int, seed: int, per_file: int, **cfg_changes) -> list[str]:
    cfg = dataclasses.replace(SimConfig(), **cfg_changes)
    summary = simulate_batch(out, episodes, seed, cfg, THRESHOLDS, per_file=per_file)
    return summary.files


@pytest.fixture(scope="session")
def nf_files(tmp_path_factory) -> list[str]:
    """Three --no-frames recordings of two episodes each, with pokes (truth tables filled)."""
    out = tmp_path_factory.mktemp("nf")
    cfg = SimConfig()
    return _sim(out, 6, SEED, 2, frames=False, pokes=cfg.pokes._replace(rate_hz=0.7))


@pytest.fixture(scope="session")
def frames_files(tmp_path_factory) -> dict[str, str]:
    """One single-episode recording with JPEG frames (the default) and one with raw frames."""
    out = {}
    for enc in ("jpeg", "raw"):
        d = tmp_path_factory.mktemp(f"frames_{enc}")
        out[enc] = _sim(d, 1, 5, 1, frame_encoding=enc)[0]
    return out


@pytest.fixture(scope="session")
def dataset(tmp_path_factory, nf_files, frames_files) -> Dataset:
    out = tmp_path_factory.mktemp("ds") / "dataset"
    summary = ingest(nf_files + list(frames_files.values()), str(out))
    assert summary.exit_code == 0, summary.failed
    assert summary.ingested == len(nf_files) + 2
    return Dataset(out)


def _run_of(ds: Dataset, path: str) -> str:
    runs = ds.runs()
    return runs.loc[runs.path == os.path.realpath(path), "run_id"].item()


def _snapshot(folder: pathlib.Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in sorted(folder.rglob("*"))}


def _tables(ds: Dataset) -> dict[str, pd.DataFrame]:
    out = {}
    for t in tb.TABLES:
        df = ds.load(t)
        if t == "runs":
            df = df.drop(columns=["path", "rel_path"])  # where the dataset and recordings are
        keys = [c for c in ("run_id", "episode", "camera", "t_ns", "frame_index") if c in df.columns]
        out[t] = df.sort_values(keys, kind="stable").reset_index(drop=True)
    return out


def _assert_same_tables(a: Dataset, b: Dataset) -> None:
    ta, tb_ = _tables(a), _tables(b)
    for t in tb.TABLES:
        pd.testing.assert_frame_equal(ta[t], tb_[t], check_exact=True, obj=t)


# ---------------------------------------------------------------------------------------
# sim -> MCAP -> dataset, field by field


def _expected_from_reader(path: str) -> dict[str, dict[str, np.ndarray]]:
    """Per-table (and per-camera for blobs/frames) columns straight from iter_decoded."""
    exp: dict[str, dict[str, list]] = {}

    def add(key, **cols):
        d = exp.setdefault(key, {})
        for k, v in cols.items():
            d.setdefault(k, []).append(np.atleast_1d(v))

    for m in iter_decoded(path):
        if m.topic in (ch.OBSERVER_STATE, ch.TRUTH_STATE):
            c = m.data
            n = c["t_ns"].size
            add("observer" if m.topic == ch.OBSERVER_STATE else "truth", episode=np.full(n, m.scalars["episode"]),
                t_ns=c["t_ns"], x_m=c["x_m"], y_m=c["y_m"], z_m=c["z_m"], vx_mps=c["vx_mps"],
                vy_mps=c["vy_mps"], vz_mps=c["vz_mps"], var_x_m2=c["var_diag"][:, 0],
                var_vz_m2ps2=c["var_diag"][:, 5], valid=c["valid"], contact=c["contact"])
        elif m.topic == ch.CONTROLLER_MODE:
            c = m.data
            n = c["t_ns"].size
            add("modes", episode=np.full(n, m.scalars["episode"]), t_ns=c["t_ns"], mode=c["mode"],
                eta_jpkg=c["eta_jpkg"], phi_m=c["phi_m"], kappa_mps=c["kappa_mps"], switched=c["switched"],
                k2_m=np.full(n, m.scalars["k2_m"]), thresholds_version=np.full(n, m.scalars["thresholds_version"]))
        elif m.topic == ch.CONTROL_INPUT:
            add("control_inputs", episode=np.full(m.data["t_ns"].size, m.scalars["episode"]),
                **{k: m.data[k] for k in tb.columns("control_inputs")[2:]})
        elif m.topic in (ch.LEFT_BLOBS, ch.RIGHT_BLOBS):
            c = m.data
            add(("blobs", m.scalars["camera"]), episode=np.full(c["t_ns"].size, m.scalars["episode"]),
                **{k: c[k] for k in ("t_ns", "u_px", "v_px", "mass", "found", "window_u_px", "window_v_px",
                                     "window_half_px")})
        elif m.topic == ch.ROBOT_JOINTS:
            add("joints", episode=np.full(m.data["t_ns"].size, m.scalars["episode"]),
                **{k: m.data[k] for k in tb.columns("joints")[2:]})
        elif m.topic == ch.MIC_IMPACTS:
            add("impacts", episode=m.scalars["episode"], t_ns=m.scalars["t_ns"], amplitude=m.scalars["amplitude"])
        elif m.topic == ch.TRUTH_IMPACTS:
            s = m.scalars
            add("truth_impacts", episode=s["episode"], t_ns=s["t_ns"], impulse_mps=s["amplitude"], x_m=s["x_m"],
                vn_rel_mps=s["vn_rel_mps"], kind=s["kind"])
        elif m.topic == ch.TRUTH_POKES:
            s = m.scalars
            add("pokes", episode=s["episode"], t_ns=s["t_ns"], dvx_mps=s["dvx_mps"], dvz_mps=s["dvz_mps"])
        elif m.topic == ch.ROBOT_PADDLE:
            add("paddle", t_ns=m.log_time_ns, qx=m.data.rotation.x, qw=m.data.rotation.w,
                tx_m=m.data.translation.x)
        elif m.topic in (ch.LEFT_IMAGE, ch.RIGHT_IMAGE):
            add(("frames", m.topic.split("/")[2]), t_ns=m.log_time_ns)
        elif m.topic in (ch.LEFT_TRANSFORM, ch.RIGHT_TRANSFORM):
            tr, q = m.data.translation, m.data.rotation
            add(("camera_transforms", m.topic.split("/")[2]), t_ns=m.log_time_ns, tx_m=tr.x, ty_m=tr.y, tz_m=tr.z,
                qx=q.x, qy=q.y, qz=q.z, qw=q.w)
        elif m.topic in (ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION):
            k = np.empty(1, dtype=object)
            k[0] = list(m.data.K)
            add(("calibrations", m.topic.split("/")[2]), K_px=k, width_px=m.data.width)
    return {k: {c: np.concatenate(v) for c, v in d.items()} for k, d in exp.items()}


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """``a`` (dataset) equals ``b`` (reader, simulator) exactly; a float32 column of the
    contract (ingest.tables.FLOAT32_COLUMNS) equals the float64 value rounded to nearest."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == np.float32 and b.dtype == np.float64:
        b = b.astype(np.float32)
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        return a.shape == b.shape and np.array_equal(a.astype(np.float64), b.astype(np.float64), equal_nan=True)
    if a.dtype == object or b.dtype == object:
        return a.shape == b.shape and all(list(x) == list(y) for x, y in zip(a, b))
    return a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("which", ["nf0", "nf2", "jpeg", "raw"])
def test_dataset_equals_reader_field_by_field(dataset, nf_files, frames_files, which):
    path = {"nf0": nf_files[0], "nf2": nf_files[2], "jpeg": frames_files["jpeg"], "raw": frames_files["raw"]}[which]
    run = _run_of(dataset, path)
    assert dataset.runs().set_index("run_id").loc[run, "start_log_time_ns"] == 0  # sim: t_ns == log time
    exp = _expected_from_reader(path)
    checked = 0
    for key, cols in exp.items():
        table, camera = (key, None) if isinstance(key, str) else key
        df = dataset.load(table, runs=run)
        if camera is not None:
            df = df[df.camera == camera]
        assert len(df) == len(next(iter(cols.values()))), (key, len(df))
        for col, want in cols.items():
            got = df[col].to_numpy()
            assert _same(got, want), (key, col)
            checked += 1
        assert (df.run_id == run).all()
    assert checked > 60
    assert ("frames", "left") in exp if which in ("jpeg", "raw") else ("frames", "left") not in exp
    if which == "nf0":
        assert len(exp["pokes"]["t_ns"]) > 0  # pokes were simulated and ingested
    assert len(exp["control_inputs"]["t_ns"]) > 1000  # the control step's input, every servo tick
    assert len(exp[("camera_transforms", "right")]["t_ns"]) == 1  # each camera's static pose, once
    # the episodes table matches the markers; counts match the sample tables
    eps = dataset.episodes(runs=run)
    obs = dataset.load("observer", runs=run)
    for _, e in eps.iterrows():
        assert e.n_observer == (obs.episode == e.episode).sum()
        assert e.complete and e.outcome in ch.OUTCOME_NAMES
        assert e.start_t_ns <= obs[obs.episode == e.episode].t_ns.min()
    assert dataset.load("observer", runs=run).finite.all()


def _segments(path: str, episode: int):
    """Re-run the simulator for ``episode`` exactly as ingest.stages.simulate.run_job does."""
    from ingest.recording.reader import read_info

    info = read_info(path)
    meta = info.metadata[ch.METADATA_RUN]
    cfg = config_from_json(meta["config_json"])
    th, version, _ = load_thresholds(meta["thresholds_json"])
    calib = cam.default_stereo(cfg.cameras)
    seed = int(meta["seed"])
    runner = EpisodeRunner(cfg, calib, th, np.random.default_rng([seed, episode]), episode=episode,
                           hot_pixels=hot_pixels(cfg, seed))
    segs = {"observer": [], "truth": [], "modes": [], "joints": [], "left": [], "right": [], "mic": []}
    for seg in runner.segments():
        for name in ("observer", "truth", "modes", "joints"):
            a = getattr(seg, name)
            if len(a):
                segs[name].append(np.array(a, copy=True))
        for c, name in enumerate(ch.CAMERAS):
            if len(seg.blobs[c]):
                segs[name].append(np.array(seg.blobs[c], copy=True))
        if len(seg.mic):
            segs["mic"].append(np.array(seg.mic, copy=True))
    return {k: np.concatenate(v) for k, v in segs.items() if v}, runner.result()


def _ns(t_s):
    return np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def test_dataset_equals_simulator_segments(dataset, nf_files):
    path = nf_files[1]  # episodes 2 and 3: episode 2 starts the file at t0 = 0
    run = _run_of(dataset, path)
    segs, result = _segments(path, 2)
    ob = dataset.load("observer", runs=run, episodes=2)
    o = segs["observer"]
    assert np.array_equal(ob.t_ns, _ns(o["t_s"]))
    state = np.hstack((o["pos_m"], o["vel_mps"]))
    for j, col in enumerate(("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps")):
        assert np.array_equal(ob[col], state[:, j]), col
    for j, col in enumerate(("var_x_m2", "var_y_m2", "var_z_m2", "var_vx_m2ps2", "var_vy_m2ps2", "var_vz_m2ps2")):
        assert np.array_equal(ob[col], o["var_diag"][:, j].astype(np.float32)), col
    assert np.array_equal(ob.valid, o["valid"])
    tr = dataset.load("truth", runs=run, episodes=2)
    t = segs["truth"]
    assert np.array_equal(tr.t_ns, _ns(t["t_s"])) and np.array_equal(tr.z_m, t["pos_m"][:, 2])
    assert np.array_equal(tr.vx_mps, t["vel_mps"][:, 0]) and np.array_equal(tr.contact, t["contact"])
    md = dataset.load("modes", runs=run, episodes=2)
    m = segs["modes"]
    assert np.array_equal(md.t_ns, _ns(m["t_s"])) and np.array_equal(md["mode"], m["mode"].astype(np.int8))
    assert np.array_equal(md.eta_jpkg, m["eta_jpkg"], equal_nan=True)
    assert np.array_equal(md.kappa_mps, m["kappa_mps"], equal_nan=True)
    assert np.array_equal(md.switched, m["switched"])
    jt = dataset.load("joints", runs=run, episodes=2)
    j = segs["joints"]
    assert np.array_equal(jt.t_ns, _ns(j["t_s"]))
    jq = np.hstack([j[f] for f in ("q_ref_rad", "q_rad", "qd_ref_radps", "qd_radps")])
    for k, col in enumerate(tb.columns("joints")[3:]):  # float32 in the dataset (tables.FLOAT32_COLUMNS)
        assert jt[col].dtype == np.float32 and np.array_equal(jt[col], jq[:, k].astype(np.float32)), col
    bl = dataset.load("blobs", runs=run, episodes=2)
    for name in ch.CAMERAS:
        b, s = bl[bl.camera == name], segs[name]
        assert np.array_equal(b.t_ns, _ns(s["t_s"]))
        assert np.array_equal(b.u_px, s["uv_px"][:, 0].astype(np.float32), equal_nan=True)
        assert np.array_equal(b.found, s["found"])
        assert np.array_equal(b.window_half_px, s["window_half_px"].astype(np.float32))
    mic = dataset.load("impacts", runs=run, episodes=2)
    s = segs["mic"][np.argsort(segs["mic"]["t_s"], kind="stable")]
    assert np.array_equal(mic.t_ns, _ns(np.maximum(s["t_s"], 0.0)))
    assert np.array_equal(mic.amplitude, np.clip(s["amplitude"], 0.0, None))
    e = dataset.episodes(runs=run).set_index("episode").loc[2]
    assert e.outcome == result.outcome and e.end_t_ns == int(round(result.duration_s * 1e9))
    assert e.n_switches == result.n_switches
    assert np.allclose([e.x0_m, e.y0_m, e.z0_m, e.vx0_mps, e.vy0_mps, e.vz0_mps], result.initial_state, rtol=0, atol=0)


# ---------------------------------------------------------------------------------------
# dataset API


def test_dataset_api_filters_frames_and_derived(dataset, frames_files, nf_files, tmp_path):
    ds = dataset
    assert ds.run_ids == list(ds.runs().run_id)  # ordered by recording path
    run = _run_of(ds, nf_files[0])
    obs = ds.load("observer", runs=run, episodes=[1], t_range=(None, 3_000 * MS), columns=["episode", "t_ns"])
    assert list(obs.columns) == ["episode", "t_ns"] and (obs.episode == 1).all() and (obs.t_ns < 3_000 * MS).all()
    full = ds.load("observer", runs=run)
    assert len(obs) == ((full.episode == 1) & (full.t_ns < 3_000 * MS)).sum() > 0
    pairs = ds.load("modes", episodes=[(run, 0), (_run_of(ds, nf_files[2]), 5)], as_="arrow")
    assert set(pairs.column("episode").to_pylist()) == {0, 5}
    empty = ds.load("pokes", runs=_run_of(ds, frames_files["raw"]))
    assert list(empty.columns) == list(tb.columns("pokes")) and len(empty) == 0
    with pytest.raises(DatasetError, match="unknown run"):
        ds.load("observer", runs="0123456789abcdef")
    with pytest.raises(DatasetError, match="unknown table 'nope'"):
        ds.load("nope")
    # frames: lazily from the recording, equal to decoding the message ourselves
    for enc, path in frames_files.items():
        run = _run_of(ds, path)
        ref = [m for m in iter_decoded(path, [ch.RIGHT_IMAGE])]
        idx = ds.frame_index(run, "right")
        assert list(idx.t_ns) == [m.log_time_ns for m in ref] and set(idx.encoding) == {enc}
        for k in (0, len(ref) // 2, len(ref) - 1):
            m = ref[k]
            want = (decode_frame(m.data.data, "raw", m.data.width, m.data.height) if enc == "raw"
                    else decode_frame(m.data.data, m.data.format, 320, 240))
            assert np.array_equal(ds.read_frame(run, "right", t_ns=m.log_time_ns), want)
            assert np.array_equal(ds.read_frame(run, "right", index=k), want)
        frames = list(ds.iter_frames(run, "right", t_range=(ref[3].log_time_ns, ref[9].log_time_ns)))
        assert [t for t, _ in frames] == [m.log_time_ns for m in ref[3:9]]
        assert frames[0][1].shape == (240, 320) and frames[0][1].dtype == np.uint8
        with pytest.raises(DatasetError, match="no frame at t_ns 1"):
            ds.read_frame(run, "right", t_ns=1)
        assert ds.calibration(run, "left")["width_px"] == 320
    # derived tables: atomic write with provenance, loadable by run
    copy = Dataset(ds.path)
    est = ds.load("observer", runs=run, columns=["run_id", "episode", "t_ns", "x_m"])
    p = copy.write_derived("test_estimates", est, {"inputs": {"runs": [run]}, "parameters": {"window": 5}}, part=run)
    assert os.path.basename(p) == f"{run}.parquet" and not any(n.startswith(".") for n in os.listdir(os.path.dirname(p)))
    back = copy.load("test_estimates", runs=run)
    pd.testing.assert_frame_equal(back, est)
    prov = copy.provenance("test_estimates", run)
    assert prov["parameters"] == {"window": 5} and prov["dpp_version"] and prov["rows"] == len(est)
    assert "test_estimates" in copy.tables()
    # a part named after a run holds that run's rows only, so loading one run opens only its
    # own part and parts not named after a run (here "extra", rows of this run too)
    others = [r for r in copy.run_ids if r != run]
    assert others
    with pytest.raises(DatasetError, match="must all have run_id"):
        copy.write_derived("test_estimates", est, {"inputs": {}, "parameters": {}}, part=others[0])
    copy.write_derived("test_estimates", est.iloc[:3], {"inputs": {}, "parameters": {}}, part="extra")
    both = copy.load("test_estimates", runs=run)
    assert len(both) == len(est) + 3 and set(both["run_id"]) == {run}
    os.remove(os.path.join(os.path.dirname(p), "extra.parquet"))
    with pytest.raises(DatasetError, match="provenance"):
        copy.write_derived("test_estimates", est, {"inputs": {}})
    with pytest.raises(DatasetError, match="ingest table"):
        copy.write_derived("observer", est, {"inputs": {}, "parameters": {}})
    shutil.rmtree(os.path.join(ds.path, "derived"))
    # readable without dpp: pyarrow.dataset on the table folders, schema metadata present
    t = pads.dataset(os.path.join(ds.path, "observer"), format="parquet").to_table()
    assert t.num_rows == len(ds.load("observer"))
    meta = pq.read_schema(ds.files("joints")[0]).metadata
    assert meta[b"dpp.schema_version"] == tb.SCHEMA_VERSION.encode() and meta[b"dpp.table"] == b"joints"
    man = pd.read_parquet(os.path.join(ds.path, "manifest", "manifest.parquet"))
    assert set(man.status) == {"ingested"} and len(man) == len(ds.run_ids)
    chans = json.loads(man.channels_json[0])
    assert all(c["messages"] == c["declared_messages"] for c in chans.values())
    assert all(c["samples"] == c["declared_samples"] for c in chans.values() if c["declared_samples"] is not None)


def test_small_row_groups_give_the_same_tables(dataset, nf_files, frames_files, tmp_path, monkeypatch):
    """Flushing row groups early (long recordings) changes nothing but the file layout."""
    monkeypatch.setattr(batches, "FLUSH_ROWS", 97)
    out = tmp_path / "ds"
    s = ingest(nf_files + list(frames_files.values()), str(out))
    assert s.exit_code == 0
    small = Dataset(out)
    _assert_same_tables(small, dataset)
    assert min(pq.ParquetFile(p).num_row_groups for p in small.files("joints")) >= 3


# ---------------------------------------------------------------------------------------
# bad input


def _calibration() -> dict:
    return {"width": 320, "height": 240, "K": [300.0, 0, 160, 0, 300.0, 120, 0, 0, 1],
            "P": [300.0, 0, 160, 0, 0, 300.0, 120, 0, 0, 0, 1, 0]}


def synth(path, *, seconds: float = 4.0, seed: int = 0, nan: bool = False, backwards: bool = False,
          garbage: bool = False, schema_version: str = ch.SCHEMA_VERSION, compression: str = "zstd",
          close: bool = True, frames: bool = False, chunk_size: int = 1 << 20):
    """A small dpp recording made with the Recorder (no simulation): one episode, 60 Hz
    states/modes/blobs, 200 Hz joints, three microphone impacts. ``nan``: two observer
    samples with NaN/inf; ``backwards``: microphone impacts out of time order;
    ``garbage``: one undecodable /observer/state message at 2 s; ``frames``: 64x48 raw
    frames at 15 Hz on both cameras. Returns the open recorder if ``close`` is False."""
    rng = np.random.default_rng(seed)
    meta = RunMetadata(source="rig", seed=str(seed), schema_version=schema_version, created_by="tests/test_ingest.py")
    rec = Recorder.open(path, meta, {c: _calibration() for c in ch.CAMERAS}, compression=compression,
                        chunk_size=chunk_size)
    rec.episode_start(0, 0, seed=seed, pos_m=[0.5, 0.0, 1.0], vel_mps=[0.0, 0.0, 0.0])
    mic = [(0.5, 0.5), (2.5, 2.5), (2.5, 1.5)] if backwards else [(0.5, 0.5), (1.5, 1.5), (2.5, 2.5)]  # (written at, t) s
    slab = 250 * MS
    for a in range(0, int(seconds * 1000) * MS, slab):
        t = np.arange(a, a + slab, 16_666_667, dtype=np.int64)
        t = t[t % 16_666_667 == 0] if a == 0 else t
        n = t.size
        pos = rng.normal(size=(n, 3))
        if nan and a == slab:
            pos[1, 0] = np.nan
            pos[2, 2] = np.inf
        rec.add_ball_states(ch.OBSERVER_STATE, 0, t, pos, rng.normal(size=(n, 3)), np.abs(rng.normal(size=(n, 6))),
                            np.ones(n, bool), np.zeros(n, bool))
        rec.add_modes(0, t, rng.integers(0, 3, n), rng.normal(size=n), rng.normal(size=n), rng.normal(size=n),
                      thresholds_version="test", k1_jpkg=1.0, k2_m=0.1, k3_mps=1.0, k4_jpkg=2.0)
        for c in ch.CAMERAS:
            rec.add_blobs(c, 0, t, rng.normal(size=(n, 2)), np.ones(n), np.ones(n, bool), rng.normal(size=(n, 2)),
                          np.full(n, 12.0))
        tj = np.arange(a, a + slab, 5 * MS, dtype=np.int64)
        q = rng.normal(size=(tj.size, 3))
        rec.add_joints(0, tj, q, q, q, q)
        if frames:
            for tf in t[::4]:
                for c in ch.CAMERAS:
                    rec.write_frame(c, int(tf), rng.integers(0, 255, (48, 64), dtype=np.uint8))
        for at, tm in mic:
            if a <= at * 1e9 < a + slab:
                rec.impact(ch.MIC_IMPACTS, 0, int(tm * 1e9), 0.5)
        if garbage and a == 2000 * MS:
            # a CRC-valid but undecodable batch (a packed field longer than the message)
            rec._write(ch.OBSERVER_STATE, ch.BALL_STATE_BATCH, a, b"\x12\x7f\x00\x01", 1)
    if not close:
        return rec
    rec.episode_end(0, int(seconds * 1e9), "success", 1.0)
    rec.close()
    return None


def _chunk_offsets(path) -> list[int]:
    with open(path, "rb") as f:
        return [u.offset for u in McapScan(f, os.path.getsize(path)) if isinstance(u, ChunkUnit)]


@pytest.fixture(scope="session")
def bad_batch(tmp_path_factory, nf_files) -> dict[str, pathlib.Path]:
    d = tmp_path_factory.mktemp("bad")
    files = {}

    def name(key, fname):
        files[key] = d / fname
        return files[key]

    shutil.copy(nf_files[0], name("good", "a_good.mcap"))
    shutil.copy(nf_files[0], name("copy", "b_same_content.mcap"))  # the same file under another name
    name("text", "c_notes.mcap").write_text("these are notes, not a recording\n")
    name("empty", "d_empty.mcap").write_bytes(b"")
    data = pathlib.Path(nf_files[1]).read_bytes()
    name("cut", "e_truncated.mcap").write_bytes(data[: int(len(data) * 0.6)])
    rec = synth(name("open", "f_unfinished.mcap"), seed=1, close=False)
    shutil.copy(files["open"], d / "f_copy")  # the writer "crashes" here: no summary, no footer
    rec.close()
    os.replace(d / "f_copy", files["open"])
    crc = name("crc", "g_crc.mcap")
    synth(crc, seed=2, compression="none")
    raw = bytearray(crc.read_bytes())
    third = _chunk_offsets(crc)[2]
    raw[third + 200] ^= 0x5A  # inside the third chunk's records
    crc.write_bytes(bytes(raw))
    with open(name("foreign", "h_foreign.mcap"), "wb") as f:
        w = McapWriter(f)
        w.start()
        sid = w.register_schema(name="Point", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/points", message_encoding="json", schema_id=sid)
        for i in range(10):
            w.add_message(cid, log_time=i * MS, data=b'{"x": 1}', publish_time=i * MS)
        w.finish()
    synth(name("version", "i_version.mcap"), seed=3, schema_version="99")
    synth(name("garbage", "j_undecodable.mcap"), seed=4, garbage=True)
    synth(name("nan", "k_nan.mcap"), seed=5, nan=True)
    synth(name("backwards", "l_backwards.mcap"), seed=6, backwards=True)
    rec = synth(name("counts", "m_counts.mcap"), seed=7, close=False)
    rec._samples[ch.OBSERVER_STATE] += 1  # dpp.counts will claim one sample more than was written
    rec.episode_end(0, 4_000 * MS, "success", 1.0)
    rec.close()
    return files


EXPECTED = {  # input -> (status, error pattern or None, warning pattern or None)
    "good": ("ingested", None, None),
    "copy": ("skipped", None, None),
    "text": ("failed", "not an MCAP file", None),
    "empty": ("failed", r"empty file \(0 bytes\)", None),
    "cut": ("partial", None, None),
    "open": ("partial", None, None),
    "crc": ("partial", r"chunk CRC mismatch .*kept the \d+ messages before it", None),
    "foreign": ("failed", r"not a dpp recording: no dpp.run metadata record; missing required channels "
                r"/camera/left/calibration.*/episode", None),
    "version": ("failed", r"unknown schema version '99' in the dpp.run metadata", None),
    "garbage": ("partial", r"undecodable dpp.BallStateBatch message on /observer/state at log time 2000000000 ns",
                None),
    "nan": ("ingested", None, r"/observer/state: 2 samples with NaN/inf state values \(kept, flagged finite=False\)"),
    "backwards": ("ingested", None, r"/mic/impacts: time goes backwards 1 time\(s\) \(first: t_ns 1500000000 "
                  r"after 2500000000\)"),
    "counts": ("failed", r"reconciliation failed: /observer/state (\d+) samples read, dpp.counts says \d+", None),
}


def test_bad_inputs_each_give_their_error_and_the_rest_is_ingested(bad_batch, tmp_path, capsys, nf_files):
    out = tmp_path / "ds"
    folder = str(bad_batch["good"].parent)
    rc = dpp_main(["ingest", folder, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("dpp ingest: ")]
    rc = dpp_main(["ingest", folder, "--out", str(tmp_path / "ds2"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert summary["files"] == len(EXPECTED)
    by_path = {r["path"]: r for r in summary["inputs"]}
    failed = {f["path"]: f["error"] for f in summary["failed"]}
    import re

    for key, (status, error, warning) in EXPECTED.items():
        path = str(bad_batch[key].resolve())
        rec = by_path[path]
        assert rec["status"] == status, (key, rec)
        if error is None:
            assert path not in failed, (key, failed.get(path))
        else:
            assert re.search(error, failed[path]), (key, failed[path])
            mine = [ln for ln in lines if ln.startswith(f"dpp ingest: {path}: error: ")]
            assert len(mine) == 1 and re.search(error, mine[0]), (key, mine)  # one line naming the file
        if warning is not None:
            assert any(re.search(warning, w["warning"]) for w in summary["warnings"] if w["path"] == path), key
    assert summary["ingested"] == 3 and summary["skipped"] == 1 and summary["partial"] == 4
    assert by_path[str(bad_batch["copy"].resolve())]["duplicate_of"] == str(bad_batch["good"].resolve())
    assert {p["path"] for p in summary["partials"]} == {str(bad_batch[k].resolve()) for k in ("cut", "open", "crc",
                                                                                                "garbage")}
    partial_lines = [ln for ln in lines if ": partial: " in ln]
    assert len(partial_lines) == 2 and all("kept" in ln for ln in partial_lines)  # cut and unfinished
    # what was kept from damaged files is an exact prefix of what the intact data holds
    ds = Dataset(out)
    assert len(ds.run_ids) == 1 + 4 + 2  # good (its copy shares the run), 4 partial, nan, backwards
    full = ds.load("joints", runs=_run_of(ds, str(bad_batch["good"])))
    cut = ds.load("joints", runs=_run_of(ds, str(bad_batch["cut"])))
    ref = _expected_from_reader(nf_files[1])["joints"]
    assert 0 < len(cut) < len(ref["t_ns"]) and np.array_equal(cut.t_ns, ref["t_ns"][: len(cut)])
    assert len(full) > 0
    nan_run = _run_of(ds, str(bad_batch["nan"]))
    obs = ds.load("observer", runs=nan_run)
    assert (~obs.finite).sum() == 2 and np.isnan(obs.x_m).sum() == 1
    for key in ("crc", "garbage", "open"):
        kept = ds.load("observer", runs=_run_of(ds, str(bad_batch[key])))
        assert len(kept) > 0 and np.all(np.diff(kept.t_ns) > 0), key
    garbage = ds.load("observer", runs=_run_of(ds, str(bad_batch["garbage"])))
    assert garbage.t_ns.max() < 2000 * MS  # the prefix before the undecodable chunk
    entry = ds.manifest().set_index("path").loc[str(bad_batch["version"].resolve())]
    assert entry.status == "failed" and "unknown schema version" in entry.error


def test_rerun_is_idempotent_and_a_changed_file_replaces_its_run(bad_batch, nf_files, tmp_path, capsys):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for k in ("good", "copy", "text", "cut"):
        shutil.copy(bad_batch[k], inputs / bad_batch[k].name)
    out = tmp_path / "ds"
    assert dpp_main(["ingest", str(inputs), "--out", str(out), "--quiet"]) == 1
    before = _snapshot(out)
    capsys.readouterr()
    rc = dpp_main(["ingest", str(inputs), "--out", str(out), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 1 and s["ingested"] == 0 and s["skipped"] == 3 and len(s["failed"]) == 1
    assert _snapshot(out) == before  # nothing written, not even the manifest
    # the same content under a new name, touched files: skipped, only the manifest learns
    shutil.copy(bad_batch["good"], inputs / "z_third_name.mcap")
    assert dpp_main(["ingest", str(inputs), "--out", str(out), "--quiet"]) == 1
    after = _snapshot(out)
    changed = {k for k in after if before.get(k) != after[k] and (out / k).is_file()}
    assert changed and all(k.startswith("manifest/") for k in changed), changed  # no table file rewritten
    # a changed file at the same path replaces its run's rows
    ds = Dataset(out)
    old = _run_of(ds, str(inputs / "e_truncated.mcap"))
    shutil.copy(nf_files[2], inputs / "e_truncated.mcap")
    assert dpp_main(["ingest", str(inputs), "--out", str(out), "--quiet"]) == 1  # the text file still fails
    ds = Dataset(out)
    new = _run_of(ds, str(inputs / "e_truncated.mcap"))
    assert new != old and old not in ds.run_ids
    assert not any(old in p.name for p in out.rglob("*.parquet"))
    assert ds.runs().set_index("run_id").loc[new, "status"] == "ingested"
    assert len(ds.load("observer", runs=new)) == len(_expected_from_reader(nf_files[2])["observer"]["t_ns"])
    # the file that failed now holds a recording: ingested, the failure is history
    shutil.copy(nf_files[1], inputs / "c_notes.mcap")
    assert dpp_main(["ingest", str(inputs), "--out", str(out), "--quiet"]) == 0


def test_cli_usage_errors_exit_2(tmp_path, capsys, nf_files):
    (tmp_path / "empty").mkdir()
    assert dpp_main(["ingest", str(tmp_path / "empty"), "--out", str(tmp_path / "ds")]) == 2
    assert "no MCAP recordings found" in capsys.readouterr().err
    assert dpp_main(["ingest", nf_files[0], "--out", str(tmp_path / "ds"), "--shard-index", "2",
                     "--num-shards", "2"]) == 2
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    assert dpp_main(["ingest", nf_files[0], "--out", str(tmp_path / "other")]) == 2
    assert "not a dpp dataset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        dpp_main(["ingest", "--out", str(tmp_path / "ds")])
    assert exc.value.code == 2
    # a path that does not exist is a failed input, not a usage error
    assert dpp_main(["ingest", nf_files[0], str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "ds3")]) == 1
    assert "missing.mcap: error: no such file or directory" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# executors, shards, crashes


def test_shards_merge_into_one_dataset(dataset, nf_files, frames_files, tmp_path):
    inputs = nf_files + list(frames_files.values())
    out = tmp_path / "ds"
    for i in range(3):
        s = ingest(inputs, str(out), shard_index=i, num_shards=3)
        assert s.exit_code == 0 and s.files == len(sorted(map(os.path.realpath, inputs))[i::3])
    merged = Dataset(out)
    _assert_same_tables(merged, dataset)
    assert len(merged.manifest()) == len(inputs)
    logs = [n for n in os.listdir(out / "manifest") if n.endswith(".jsonl")]
    assert len(logs) == 3 and all("-s" in n and "of3" in n for n in logs)
    man = pd.read_parquet(out / "manifest" / "manifest.parquet")
    assert len(man) == len(inputs)  # the last shard's consolidation holds every shard's entries


def test_ray_executor_gives_the_same_dataset(dataset, nf_files, frames_files, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ds_ray"
    s = ingest(nf_files + list(frames_files.values()), str(out), workers=2, executor="ray")
    assert s.exit_code == 0 and s.ingested == len(nf_files) + 2
    _assert_same_tables(Dataset(out), dataset)
    local = ingest(nf_files + list(frames_files.values()), str(tmp_path / "ds_local"), workers=2)
    assert local.exit_code == 0
    _assert_same_tables(Dataset(tmp_path / "ds_local"), dataset)


@pytest.fixture(scope="session")
def many_files(tmp_path_factory) -> list[str]:
    out = tmp_path_factory.mktemp("many")
    return _sim(out, 16, 23, 1, frames=False)


def _visible_files_are_whole(out: pathlib.Path) -> None:
    for t in tb.TABLES:
        folder = out / t
        if folder.is_dir():
            pads.dataset(str(folder), format="parquet").to_table()  # every visible file reads completely


_KILL_AT = r"""
import os, signal, sys

from ingest import commit

k, phase = int(sys.argv[1]), sys.argv[2]
group = commit.Committer.commit_group
seen = 0


def die(*_):
    os.killpg(0, signal.SIGKILL)  # the dpp ingest process and its pool workers, as a crash of the machine would


def commit_group(self, results):
    global seen
    if seen + len(results) < k:
        seen += len(results)
        return group(self, results)
    if k - 1 > seen:  # the files before the k-th: a group of their own (a group is whatever is ready)
        group(self, results[:k - 1 - seen])
    if phase == "before the commit point":  # the k-th file's temporary files fsynced, its entry not written
        self.log.write = die
    elif phase == "before the renames":  # its entry written (committed), its files not yet renamed into place
        write = self.log.write
        self.log.write = lambda entries: (write(entries), die())
    group(self, results[k - 1 - seen:k - seen])
    die()  # "after the commit": the k-th file committed and in place


commit.Committer.commit_group = commit_group
from dpp.cli import main

sys.exit(main(sys.argv[3:]))
"""
_PHASES = {"before the commit point": 2, "before the renames": 3, "after the commit": 3}  # -> entries in the log


def test_kill_9_mid_ingest_then_rerun_completes(many_files, tmp_path):
    """``dpp ingest --workers 2`` SIGKILLed with its workers (the whole process group) at the
    3rd file's commit: before its commit point, between the commit point and the renames,
    after the commit; each time every visible file reads whole, the committed runs are
    complete, and a re-run completes the dataset (the tables equal to a clean ingest's,
    no temporary file left). The kill is placed by a hook in the commit thread (_KILL_AT),
    not by timing."""
    ref_out = tmp_path / "ref"
    assert ingest(many_files, str(ref_out)).exit_code == 0
    ref = Dataset(ref_out)
    inputs = tmp_path / "in"
    inputs.mkdir()
    for p in many_files:
        os.symlink(p, inputs / os.path.basename(p))
    env = dict(os.environ)  # the same numba cache as this process (see dpp.firstrun)
    for attempt, (phase, entries) in enumerate(_PHASES.items()):
        out = tmp_path / f"ds{attempt}"
        proc = subprocess.Popen([sys.executable, "-c", _KILL_AT, "3", phase, "ingest", str(inputs), "--out", str(out),
                                 "--quiet", "--workers", "2"], cwd=ROOT, env=env, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == -signal.SIGKILL, (phase, proc.returncode, err[-2000:])
        # the killed workers may not be reaped yet: wait until the whole process group is
        # gone, as after a real crash, before the re-run judges their temporary files
        deadline = time.time() + 20
        while time.time() < deadline:
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.02)
        (log,) = (out / "manifest").glob("log-*.jsonl")
        committed = [json.loads(line) for line in log.read_text().splitlines()]
        assert len(committed) == entries, (phase, [e["rel_path"] for e in committed])  # killed where meant, mid-batch
        visible = {str(p.relative_to(out)) for p in out.rglob("*.parquet")
                   if p.relative_to(out).parts[0] != "manifest" and p.name != "empty.parquet"}
        assert visible and visible <= {rel for e in committed for rel in e["files"].values()}, phase  # no file
        _visible_files_are_whole(out)  # of an uncommitted run is in place
        visible = Dataset(out).run_ids if (out / "dataset.json").exists() else []
        assert set(visible) <= set(ref.run_ids)
        for run in visible:  # committed runs are complete
            pd.testing.assert_frame_equal(Dataset(out).load("joints", runs=run), ref.load("joints", runs=run))
        s = ingest([str(inputs)], str(out))
        assert s.exit_code == 0 and s.ingested + s.skipped == len(many_files)
        assert s.skipped == entries, (phase, s.skipped)  # every committed file is kept, nothing else
        again = Dataset(out)
        _assert_same_tables(again, ref)
        leftovers = [p for p in out.rglob("*.tmp")]
        assert not leftovers, leftovers


def _kill_on(item):
    """(task, name): the pool worker that gets the file ``name`` SIGKILLs itself; any other
    file is ingested as usual."""
    from ingest.filetask import ingest_task

    task, name = item
    if os.path.basename(task.path) == name:
        os.kill(os.getpid(), signal.SIGKILL)
    return ingest_task(task)


def _table_files(root: pathlib.Path) -> dict[str, str]:
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] != "manifest"}


def test_a_worker_killed_on_one_file_fails_that_file_only_and_the_batch_goes_on(many_files, tmp_path):
    from ingest.executors import LocalExecutor

    class Killing(LocalExecutor):
        def __init__(self, name: str) -> None:
            super().__init__(2, window=4)  # 16 files, 4 in flight: the pool is refilled after the death
            self.name = name

        def run(self, fn, items):
            return super().run(_kill_on, [(item, self.name) for item in items])

    bad = many_files[5]
    ex = Killing(os.path.basename(bad))
    try:
        s = ingest(many_files, str(tmp_path / "ds"), executor=ex)
    finally:
        ex.close()
    assert s.ingested == len(many_files) - 1 and [f["path"] for f in s.failed] == [bad]
    assert "worker" in s.failed[0]["error"] and "died" in s.failed[0]["error"], s.failed[0]
    assert ex.retried >= 1
    ref_out = tmp_path / "ref"  # the same files, one process
    assert ingest(many_files, str(ref_out)).exit_code == 0
    again = ingest(many_files, str(tmp_path / "ds"), workers=2)  # the re-run takes the one file left
    assert again.exit_code == 0 and again.ingested == 1 and again.skipped == len(many_files) - 1
    assert _table_files(tmp_path / "ds") == _table_files(ref_out)  # byte for byte
    assert not list((tmp_path / "ds").rglob("*.tmp"))  # the dead workers' temporary files, cleared by the re-run


def test_an_executor_that_fails_to_close_still_leaves_the_lock_free_and_the_manifest_written(nf_files, tmp_path,
                                                                                              monkeypatch):
    import ingest.ingest as ingest_mod
    from ingest.executors import InlineExecutor
    from ingest.lock import DatasetLock

    class BadClose(InlineExecutor):
        def close(self) -> None:
            raise RuntimeError("close failed")

    monkeypatch.setattr(ingest_mod, "make_executor", lambda *a, **k: BadClose())
    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="close failed"):
        ingest(nf_files, str(out))
    assert (out / "manifest" / "manifest.parquet").is_file()
    assert len(pq.read_table(out / "manifest" / "manifest.parquet")) == len(nf_files)
    lock = DatasetLock(str(out), exclusive=True)
    assert lock.acquire(block=False)
    lock.release()


# ---------------------------------------------------------------------------------------
# damaged files: never a crash or a hang, and what is kept is a prefix


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_PREFIX_TABLES = {  # table -> the column that tells channels apart (None: one channel)
    "observer": None, "modes": None, "joints": None, "impacts": None, "paddle": None,
    "blobs": "camera", "frames": "camera", "calibrations": "camera",
}


@pytest.fixture(scope="module")
def fuzz_base(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    path = d / "base.mcap"
    synth(path, seconds=3.0, seed=9, frames=True, chunk_size=24 << 10)  # many small chunks
    s = ingest([str(path)], str(d / "ds"))
    assert s.exit_code == 0 and s.ingested == 1
    ds = Dataset(d / "ds")
    truth = {t: ds.load(t).drop(columns=["run_id"]) for t in _PREFIX_TABLES}
    return path.read_bytes(), truth


@settings(max_examples=70, deadline=10_000, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_cut_and_flipped_files_keep_a_prefix(fuzz_base, tmp_path_factory, data):
    raw, truth = fuzz_base
    cut = data.draw(st.one_of(st.just(len(raw)), st.integers(0, len(raw))), label="cut")
    flips = data.draw(st.lists(st.tuples(st.integers(0, max(len(raw) - 1, 0)), st.integers(1, 255)), max_size=3),
                      label="flips")
    b = _damaged(raw, cut, flips)
    d = tmp_path_factory.mktemp("case")
    path = d / "case.mcap"
    path.write_bytes(bytes(b))
    t0 = time.perf_counter()
    s = ingest([str(path)], str(d / "ds"))  # must not raise
    assert time.perf_counter() - t0 < 60  # a hang guard, not a speed goal (loaded machines)
    assert s.files == 1
    rec = s.inputs[0]
    assert rec["status"] in ("ingested", "partial", "failed")
    if not flips and cut == len(raw):
        assert rec["status"] == "ingested" and not rec["errors"]
    ds = Dataset(d / "ds")
    if rec["status"] == "failed":
        assert not ds.run_ids and rec["errors"]
        return
    assert len(ds.run_ids) == 1
    for table, key in _PREFIX_TABLES.items():
        got = ds.load(table).drop(columns=["run_id"])
        want = truth[table]
        groups = [(None, got, want)] if key is None else [
            (k, got[got[key] == k], want[want[key] == k]) for k in sorted(set(want[key]) | set(got[key]))]
        for k, g, w in groups:
            n = len(g)
            assert n <= len(w), (table, k)
            pd.testing.assert_frame_equal(g.reset_index(drop=True), w.iloc[:n].reset_index(drop=True),
                                          check_exact=True, obj=f"{table} {k}")


def _damaged(raw: bytes, cut: int, flips: list[tuple[int, int]]) -> bytes:
    """The first ``cut`` bytes of ``raw`` with the bits of ``mask`` flipped at each (offset, mask)."""
    b = bytearray(raw[:cut])
    for off, mask in flips:
        if off < len(b):
            b[off] ^= mask
    return bytes(b)


def _scan_all(raw: bytes) -> tuple[list, tuple | None]:
    """Every unit the scanner yields for these bytes, and (kind, offset, message) of the
    error that ended it (None: it ran to the footer)."""
    from ingest.recording.scan import ScanError

    units, error = [], None
    scanner = McapScan(io.BytesIO(raw), len(raw))
    try:
        for u in scanner:
            units.append(u)
    except ScanError as exc:
        error = (exc.kind, exc.offset, str(exc))
    finally:
        scanner.drain()
    return units, error


def test_a_chunk_as_the_first_record_is_refused(fuzz_base):
    raw, _ = fuzz_base
    units, _ = _scan_all(raw)
    first = next(u.offset for u in units if isinstance(u, ChunkUnit))
    got, error = _scan_all(raw[:8] + raw[first:])  # the magic, then a chunk: no header record
    assert got == [] and error[:2] == ("corrupt", 8) and "header record first" in error[2]


def test_a_bad_chunk_crc_ends_the_scan_after_every_chunk_before_it(fuzz_base):
    raw, _ = fuzz_base
    units, error = _scan_all(raw)
    assert error is None
    chunks = [u.offset for u in units if isinstance(u, ChunkUnit)]
    assert len(chunks) > 6
    bad = chunks[4]
    b = bytearray(raw)
    b[bad + 9 + 24] ^= 0xFF  # a byte of the stored CRC (record header 9, then start, end, size: 24)
    got, error = _scan_all(bytes(b))
    assert error is not None and error[0] == "corrupt" and error[1] == bad and "CRC" in error[2]
    assert [u.offset for u in got if isinstance(u, ChunkUnit)] == chunks[:4]
    assert got == units[:len(got)]


# ---------------------------------------------------------------------------------------
# the canonical-encoding fast path decodes exactly like ingest.recording.wire


def _wire_items(path: str):
    with open(path, "rb") as f:
        schemas, chans = {}, {}
        for u in McapScan(f, os.path.getsize(path)):
            if not isinstance(u, ChunkUnit):
                continue
            for r in u.records:
                if type(r) is tuple:
                    name = chans[r[0]]
                    if name.startswith("dpp."):
                        yield name, u.data[r[2]:r[2] + r[3]]
                elif hasattr(r, "encoding") and not hasattr(r, "topic"):
                    schemas[r.id] = r.name
                else:
                    chans[r.id] = schemas[r.schema_id]


def _same_decoding(a, b) -> bool:
    (sa, ca), (sb, cb) = a, b
    if sa.keys() != sb.keys() or ca.keys() != cb.keys():
        return False
    for k in sa:
        x, y = sa[k], sb[k]
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))) or type(x) is not type(y):
            return False
    return all(ca[k].dtype == cb[k].dtype and np.array_equal(ca[k], cb[k], equal_nan=ca[k].dtype.kind == "f")
               for k in ca)


def test_fast_decoding_equals_wire(nf_files, frames_files):
    from ingest.recording import wire

    n = 0
    for path in nf_files[:1] + [frames_files["raw"]]:
        for name, data in _wire_items(path):
            fast = fastdecode.fast_decode_batch(name, data)
            assert fast is not None and _same_decoding(fast, wire.decode_batch(name, data)), name
            n += 1
    assert n > 100
    # anything but the canonical layout falls back to wire.decode_batch
    t = np.arange(3, dtype=np.uint64)
    unpacked = b"".join(b"\x11" + int(v).to_bytes(8, "little") for v in t)  # JointBatch.t_ns unpacked
    assert fastdecode.fast_decode_batch(ch.JOINT_BATCH, unpacked) is None
    cols = wire.decode_batch(ch.JOINT_BATCH, unpacked)[1]
    assert np.array_equal(cols["t_ns"], t.astype(np.int64))
    twice = wire.encode_batch(ch.JOINT_BATCH, {}, {"t_ns": t}) * 2  # a repeated field occurring twice
    assert fastdecode.fast_decode_batch(ch.JOINT_BATCH, twice) is None
    big_mode = wire.encode_batch(ch.MODE_BATCH, {}, {"t_ns": t, "mode": np.array([1, 200, 3])})  # 2-byte varint
    assert fastdecode.fast_decode_batch(ch.MODE_BATCH, big_mode) is None
    assert fastdecode.fast_decode_batch(ch.MODE_BATCH, b"\x1a\x05\x01") is None  # runs past the end


def flip_section_crc(path, section: str) -> None:
    """Change the stored CRC of an MCAP file's data section (``section`` "data": the
    DataEnd record's) or summary section ("summary": the footer's) and nothing else, so
    that only that CRC mismatches (a stored 0, "not computed", becomes 1)."""
    b = bytearray(pathlib.Path(path).read_bytes())
    footer = len(b) - 8 - 29  # opcode, length, summary_start, summary_offset_start, summary_crc; magic
    assert b[footer] == 0x02, "no footer record"
    if section == "summary":
        at = len(b) - 8 - 4
    else:
        start = int.from_bytes(b[footer + 9:footer + 17], "little") or footer
        assert b[start - 13] == 0x0F, "no data-end record before the summary"
        at = start - 4
    old = int.from_bytes(b[at:at + 4], "little")
    b[at:at + 4] = (old ^ 1 if old else 1).to_bytes(4, "little")
    pathlib.Path(path).write_bytes(bytes(b))


@pytest.mark.parametrize("section", ["data", "summary"])
def test_a_section_crc_mismatch_is_reported_and_the_rows_kept(tmp_path, section):
    """Only the data section's (or the summary's) stored CRC differs: every chunk's own CRC
    matches, so the rows are kept, and the file's record says which section's CRC failed
    (review14c: no test failed when ingest ignored the data section's CRC)."""
    path = tmp_path / "rec.mcap"
    synth(path, seconds=1.0, seed=4)
    flip_section_crc(path, section)
    s = ingest([str(path)], str(tmp_path / "ds"))
    rec = s.inputs[0]
    assert rec["status"] == "ingested", rec
    line = next(e for e in rec["errors"] if f"{section} section CRC mismatch" in e)
    stored, computed = (int(x, 16) for x in re.findall(r"(?:stored|computed) 0x([0-9a-f]{8})", line))
    assert stored == computed ^ 1 if computed else stored == 1, line  # flip_section_crc's change, both values
    if section == "data":
        assert "every chunk's own CRC verified" in line, line
    assert len(Dataset(tmp_path / "ds").run_ids) == 1


def zero_chunk_crcs(path, data_crc: bool) -> int:
    """Write 0 ("not computed", allowed by MCAP) into the CRC of every chunk of an MCAP file,
    and (``data_crc``) into its data-end record's; returns the number of chunks. The data
    section's bytes change, so a data CRC left in place no longer matches them."""
    b = bytearray(pathlib.Path(path).read_bytes())
    p, chunks = 8, 0
    while True:
        op, length = b[p], int.from_bytes(b[p + 1:p + 9], "little")
        if op == 0x06:  # chunk: start u64, end u64, uncompressed size u64, uncompressed CRC u32, ...
            b[p + 9 + 24:p + 9 + 28] = bytes(4)
            chunks += 1
        if op == 0x0F:  # data end: its CRC u32
            if data_crc:
                b[p + 9:p + 13] = bytes(4)
            break
        p += 9 + length
    pathlib.Path(path).write_bytes(bytes(b))
    return chunks


def test_chunks_without_crcs_are_named_when_the_data_crc_fails(tmp_path):
    """Chunks written without a CRC are not verified by their own; when the data section's
    CRC then fails, the error says the damage may be in them (review14c 5: it said every
    chunk was verified)."""
    path = tmp_path / "rec.mcap"
    synth(path, seconds=1.0, seed=4)
    n = zero_chunk_crcs(path, data_crc=False)
    rec = ingest([str(path)], str(tmp_path / "ds")).inputs[0]
    line = next(e for e in rec["errors"] if "data section CRC mismatch" in e)
    assert f"{n} of the {n} chunks were written without a CRC" in line, line
    assert "every chunk's own CRC verified" not in line


def test_a_recording_without_any_crc_is_ingested_with_a_warning(tmp_path):
    """No CRC in the chunks nor in the data section (allowed by MCAP): ingested, and the
    file's warnings say nothing in it was verified (review14c 5)."""
    path = tmp_path / "rec.mcap"
    synth(path, seconds=1.0, seed=4)
    n = zero_chunk_crcs(path, data_crc=True)
    rec = ingest([str(path)], str(tmp_path / "ds")).inputs[0]
    assert rec["status"] == "ingested" and not rec["errors"], rec
    assert any(f"nor in any of its {n} chunks: nothing in it was verified" in w for w in rec["warnings"]), rec
    info = read_info(path)  # dpp info says so too, instead of "every CRC verified"
    assert info.complete and "nothing in it was verified" in (info.unverified or ""), info.unverified
