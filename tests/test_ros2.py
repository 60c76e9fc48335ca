"""ROS 2 bags: ``dpp export ros2`` (a dpp recording -> rosbag2), and ``dpp ingest --map``
(rosbag2 bags -> the same dataset tables as a dpp recording).

The bags of the independent-writer tests are written here with rosbags directly (its
Writer, typestore and serialize_cdr), not through dpp's exporter; what they hold is checked
against values computed in the test."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import pytest

from ingest import channels as ch
from ingest.frames import decode_frame
from ingest.reader import iter_decoded, read_info
from ingest.ros2 import JOINT_NAMES, export_ros2, typestore
from ingest.simulate import simulate_batch
from pipeline.params import SimConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
THRESHOLDS = (ROOT / "fixtures" / "thresholds_hand_tuned.json").read_text()


def _read_bag(path):
    from rosbags.rosbag2 import Reader

    ts = typestore()
    out: dict[str, list] = {}
    with Reader(path) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> str:
    """One recording of two short episodes with JPEG frames (the simulator's default)."""
    out = tmp_path_factory.mktemp("ros2_sim")
    cfg = dataclasses.replace(SimConfig(), episode=SimConfig().episode._replace(timeout_s=4.0))
    return simulate_batch(out, 2, 3, cfg, THRESHOLDS, per_file=2).files[0]


@pytest.fixture(scope="module")
def exported(sim_run, tmp_path_factory) -> str:
    bag = tmp_path_factory.mktemp("ros2_export") / "bag"
    export_ros2(sim_run, bag)
    return str(bag)


def test_export_writes_a_rosbag2_bag_with_every_sample(sim_run, exported):
    info = read_info(sim_run)
    bag = _read_bag(exported)
    native = {c.topic: c.sample_count for c in info.channels}
    pairs = {ch.OBSERVER_STATE: "/dpp/observer/state", ch.TRUTH_STATE: "/dpp/truth/state",
             ch.CONTROLLER_MODE: "/dpp/controller/mode", ch.CONTROL_INPUT: "/dpp/controller/input",
             ch.ROBOT_JOINTS: "/joint_states", ch.MIC_IMPACTS: "/dpp/mic/impacts", ch.EPISODE: "/dpp/episode",
             ch.LEFT_IMAGE: "/camera/left/image_raw", ch.RIGHT_IMAGE: "/camera/right/image_raw",
             ch.LEFT_BLOBS: "/dpp/camera/left/blobs", ch.ROBOT_PADDLE: "/tf",
             ch.LEFT_CALIBRATION: "/camera/left/camera_info", ch.TRUTH_IMPACTS: "/dpp/truth/impacts"}
    for dpp_topic, ros_topic in pairs.items():
        assert len(bag.get(ros_topic, [])) == native[dpp_topic], ros_topic
    assert len(bag["/dpp/joint_reference"]) == native[ch.ROBOT_JOINTS]
    assert len(bag["/tf_static"]) == 1
    # time order, and header stamps equal log times (base_time_ns 0)
    for topic, msgs in bag.items():
        times = [t for t, _m in msgs]
        assert times == sorted(times), topic
        if hasattr(msgs[0][1], "header"):
            assert all(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t for t, m in msgs), topic
    # sample values: observer states and joints exactly, frames as decoded pixels
    obs = [(m.data, m.scalars) for m in iter_decoded(sim_run, ch.OBSERVER_STATE)]
    x = np.concatenate([c["x_m"] for c, _s in obs])
    var = np.concatenate([c["var_diag"] for c, _s in obs])
    assert np.array_equal(x, [m.position.x for _t, m in bag["/dpp/observer/state"]])
    assert np.array_equal(var, np.stack([m.variance for _t, m in bag["/dpp/observer/state"]]))
    jt = np.concatenate([m.data["theta_ref_rad"] for m in iter_decoded(sim_run, ch.ROBOT_JOINTS)])
    assert np.array_equal(jt, [m.position[1] for _t, m in bag["/dpp/joint_reference"]])
    assert [m.name for _t, m in bag["/joint_states"][:1]] == [list(JOINT_NAMES)]
    first = next(iter_decoded(sim_run, ch.LEFT_IMAGE))
    img = decode_frame(first.data.data, first.data.format, 320, 240)
    t0, m0 = bag["/camera/left/image_raw"][0]
    assert (t0, m0.encoding, m0.width, m0.height, m0.step) == (first.log_time_ns, "mono8", 320, 240, 320)
    assert np.array_equal(m0.data.reshape(240, 320), img)
    # the camera extrinsics: /tf_static world -> camera_<c> is the inverse of the recorded R, t
    stereo = json.loads(info.metadata[ch.METADATA_CALIBRATION]["stereo_json"])
    tfs = {tf.child_frame_id: tf.transform for tf in bag["/tf_static"][0][1].transforms}
    for i, name in enumerate(stereo["names"]):
        tr = tfs[f"camera_{name}"].translation
        assert np.allclose([tr.x, tr.y, tr.z], stereo["centers"][i], atol=1e-12)


def test_export_refuses_an_existing_folder_and_a_non_dpp_file(sim_run, exported, tmp_path):
    from pipeline.errors import RecordingError

    with pytest.raises(RecordingError, match="exists already"):
        export_ros2(sim_run, exported)
    bag_mcap = next(pathlib.Path(exported).glob("*.mcap"))
    with pytest.raises(RecordingError, match="not a dpp recording"):
        export_ros2(bag_mcap, tmp_path / "again")
    assert not (tmp_path / "again").exists()


# ---------------------------------------------------------------------------------------
# round trip: simulate -> export ros2 -> ingest --map -> estimate, relabel, fit


from ingest import tables as tb  # noqa: E402
from ingest.dataset import Dataset  # noqa: E402
from ingest.ingest import ingest  # noqa: E402
from ingest.stages import estimate_dataset, relabel_dataset  # noqa: E402
from ingest.topicmap import load_map, parse_map  # noqa: E402

MAP = ROOT / "fixtures" / "ros2_map.toml"
_WHERE = ("encoding", "chunk_offset", "message_offset", "size_bytes")  # where a frame lives: differs by design
_RUN_DIFFER = ("run_id", "path", "rel_path", "size_bytes", "sha256", "frame_encoding", "created_by", "metadata_json", "n_messages")


def _sorted(df):
    keys = [c for c in ("episode", "camera", "t_ns") if c in df.columns]
    return df.sort_values(keys, kind="stable").reset_index(drop=True) if keys else df.reset_index(drop=True)


def _position_error(ds: Dataset, truth: "pd.DataFrame") -> float:
    """Median 3-D distance (m) between the measured re-estimated states and the truth at the same times."""
    st = ds.load("states")
    st = st[st["support"] == "measured"]
    m = st.merge(truth, on=["episode", "t_ns"], suffixes=("", "_true"))
    assert len(m) > 0.8 * len(st), "re-estimated states without a truth sample at their time"
    d = np.sqrt((m["x_m"] - m["x_m_true"]) ** 2 + (m["y_m"] - m["y_m_true"]) ** 2 + (m["z_m"] - m["z_m_true"]) ** 2)
    return float(np.median(d))


@pytest.fixture(scope="module")
def both(sim_run, exported, tmp_path_factory):
    """The native dataset of the recording and the dataset of its exported bag, each estimated and relabelled."""
    root = tmp_path_factory.mktemp("ros2_ds")
    native, ros = root / "native", root / "ros"
    assert ingest([sim_run], str(native)).exit_code == 0
    s = ingest([exported], str(ros), topic_map=load_map(MAP))
    assert s.exit_code == 0 and s.ingested == 1, s.lines()
    for d in (native, ros):
        assert estimate_dataset(d).exit_code == 0
        assert relabel_dataset(d).exit_code == 0
    return Dataset(native), Dataset(ros)


def test_round_trip_tables_equal_the_native_path(both):
    import pandas as pd

    native, ros = both
    for table in tb.TABLES:
        a, b = native.load(table), ros.load(table)
        assert len(a) == len(b), table
        if table == "runs":
            same = [c for c in a.columns if c not in _RUN_DIFFER]
            pd.testing.assert_frame_equal(a[same], b[same])
            continue
        drop = ["run_id"] + (list(_WHERE) if table == "frames" else [])
        pd.testing.assert_frame_equal(_sorted(a.drop(columns=drop)), _sorted(b.drop(columns=drop)), obj=table)
    # frames decode to the same pixels
    ra, rb = native.run_ids[0], ros.run_ids[0]
    for cam in ("left", "right"):
        n = 0
        for (t1, i1), (t2, i2) in zip(native.iter_frames(ra, cam), ros.iter_frames(rb, cam)):
            assert t1 == t2 and np.array_equal(i1, i2)
            n += 1
        assert n == len(native.frame_index(ra, cam))
    # the derived tables of estimate and relabel too
    for table in ("states", "impacts_reestimated", "relabel", "relabel_episodes"):
        a, b = native.load(table).drop(columns=["run_id"]), ros.load(table).drop(columns=["run_id"])
        pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True), obj=table)


def test_round_trip_estimate_accuracy_and_fit_evidence(both):
    """Accuracy against the truth within 5 % of the native run's; the fit's evidence (the
    labelled invocations) identical; dpp fit gives the same result on both."""
    from ingest.fitstage import fit_dataset
    from pipeline.fit import FitConfig, FitError
    from pipeline.invocations import label_invocations
    from pipeline.params import Thresholds

    native, ros = both
    truth = native.load("truth", columns=["episode", "t_ns", "x_m", "y_m", "z_m"])
    e_native, e_ros = _position_error(native, truth), _position_error(ros, truth)
    assert e_native < 0.02
    assert abs(e_ros - e_native) <= 0.05 * e_native
    inv = []
    for ds in (native, ros):
        modes = ds.load("modes", columns=["run_id", "episode", "t_ns", "mode"]).assign(run_id="r")
        states = ds.load("states").assign(run_id="r")
        eps = ds.episodes().assign(run_id="r")
        inv.append(label_invocations(modes, states, eps, Thresholds()))
    assert len(inv[0]) > 0
    import pandas as pd

    pd.testing.assert_frame_equal(inv[0], inv[1])
    outcome = []
    for ds in (native, ros):
        try:
            res = fit_dataset(ds.path, pathlib.Path(ds.path) / "th.json", FitConfig(target=0.5, bootstrap=10))
            outcome.append(("fitted", res["thresholds"], res["evidence"]["palm"]))
        except FitError as exc:
            outcome.append(("refused", str(exc).replace(ds.path, "DS")))
    assert outcome[0] == outcome[1]
