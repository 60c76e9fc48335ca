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

from ingest.recording import channels as ch
from ingest.recording.frames import decode_frame
from ingest.recording.reader import iter_decoded, read_info
from ingest.ros2.export import JOINT_NAMES, export_ros2, typestore
from ingest.stages.simulate import simulate_batch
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
from ingest.stages.estimate import estimate_dataset  # noqa: E402
from ingest.stages.relabel import relabel_dataset  # noqa: E402
from ingest.ros2.topicmap import load_map, parse_map  # noqa: E402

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


def test_a_bags_data_section_crc_mismatch_is_reported(exported, tmp_path):
    """The ROS 2 path reports a data-section CRC mismatch as the native path does
    (review14c: a bag whose data-end CRC was changed was committed without an error). The
    exported bag's CRCs are 0 ("not computed"), so the stored 0 becomes 1."""
    import shutil

    from test_ingest import flip_section_crc

    bag = tmp_path / "bag"
    shutil.copytree(exported, bag)
    (mcap_file,) = bag.glob("*.mcap")
    flip_section_crc(mcap_file, "data")
    s = ingest([str(bag)], str(tmp_path / "ds"), topic_map=load_map(MAP))
    rec = s.inputs[0]
    assert any("data section CRC mismatch" in e for e in rec["errors"]), rec["errors"]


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
    from ingest.stages.fit import fit_dataset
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


# ---------------------------------------------------------------------------------------
# bags written with rosbags directly (an independent writer), as a rig would record them


BASE_NS = 1_765_000_000 * 10**9  # a Unix time (Dec 2025) as the bag's clock origin


def _write_rig_bag(recording: str, bag: pathlib.Path, *, image: str = "mono8", drop: float = 0.0,
                   right_clock_ns: int = 0, latency_ns: tuple[int, int] = (2_000_000, 8_000_000),
                   joint_order=("psi_joint", "wrist_extra", "phi_joint", "theta_joint"), skip=(), tf_chain=True,
                   seed: int = 0, custom_mic: bool = False) -> dict:
    """Write ``recording``'s sensor data as a rig's rosbag2 bag with rosbags' own Writer and
    serialize_cdr (dpp's exporter is not used): images (``image``: mono8 with row padding,
    bgr8, or "jpeg" CompressedImage), CameraInfo, /tf_static world -> rig -> camera optical
    frames, JointState with extra joints in another order, the microphone as std_msgs/Float64
    (no header: log time). Header stamps are sample time + BASE_NS; log times lag by a random
    latency in ``latency_ns``; the right camera's clock runs ``right_clock_ns`` ahead; a
    fraction ``drop`` of frames is left out; topics in ``skip`` are not written. Returns what
    was written (frames per camera, episodes as (start_s, end_s))."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    from ingest.recording.frames import decode_frame as dec
    from ingest.recording.reader import read_info as info_of

    ts = get_typestore(Stores.ROS2_HUMBLE)
    if custom_mic:  # a rig's own message type: the bag carries its definition
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("std_msgs/Header header\nfloat32 peak  # full scale 1\nuint16 channel\n",
                                       "rig_msgs/msg/MicPeak"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    rng = np.random.default_rng(seed)
    info = info_of(recording)
    stereo = json.loads(info.metadata[ch.METADATA_CALIBRATION]["stereo_json"])

    def stamp(t):
        s, n = divmod(int(t) + BASE_NS, 10**9)
        return Time(sec=s, nanosec=n)

    msgs = []  # (log time, topic, type, message)

    def put(topic, typ, t_sample, msg, lag=True):
        lat = int(rng.integers(*latency_ns)) if lag else 0
        msgs.append((int(t_sample) + BASE_NS + lat, topic, typ, msg))

    # extrinsics: world -> rig (a translation and a rotation about z), rig -> camera optical frames
    rz = 0.3
    R_wr = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1.0]])
    t_wr = np.array([0.5, -0.2, 0.1])
    Q, V3, TS, TR = (T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"],
                     T["geometry_msgs/msg/TransformStamped"], T["geometry_msgs/msg/Transform"])

    def quat(R):
        w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
        x = np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2 * np.sign(R[2, 1] - R[1, 2] or 1)
        y = np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2 * np.sign(R[0, 2] - R[2, 0] or 1)
        z = np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2 * np.sign(R[1, 0] - R[0, 1] or 1)
        return Q(x=x, y=y, z=z, w=w)

    tfs = [TS(header=Header(stamp=stamp(0), frame_id="world"), child_frame_id="rig",
              transform=TR(translation=V3(x=t_wr[0], y=t_wr[1], z=t_wr[2]), rotation=quat(R_wr)))]
    for i, name in enumerate(stereo["names"]):
        R_wc = np.asarray(stereo["R"][i]).T  # camera -> world
        c_w = np.asarray(stereo["centers"][i])
        R_rc, t_rc = R_wr.T @ R_wc, R_wr.T @ (c_w - t_wr)  # camera pose in the rig frame
        parent = "rig" if tf_chain else "world"
        if not tf_chain:
            R_rc, t_rc = R_wc, c_w
        tfs.append(TS(header=Header(stamp=stamp(0), frame_id=parent), child_frame_id=f"cam_{name}_optical",
                      transform=TR(translation=V3(x=t_rc[0], y=t_rc[1], z=t_rc[2]), rotation=quat(R_rc))))
    put("/tf_static", "tf2_msgs/msg/TFMessage", 0, T["tf2_msgs/msg/TFMessage"](transforms=tfs), lag=False)
    out = {"frames": {"left": 0, "right": 0}, "episodes": [], "dropped": {"left": 0, "right": 0}}
    W, H = stereo["width"], stereo["height"]
    starts = {}
    for m in iter_decoded(recording):
        t = m.log_time_ns
        if m.topic in (ch.LEFT_CALIBRATION, ch.RIGHT_CALIBRATION):
            cam = "left" if m.topic == ch.LEFT_CALIBRATION else "right"
            c = m.data
            off = right_clock_ns if cam == "right" else 0
            msg = T["sensor_msgs/msg/CameraInfo"](
                header=Header(stamp=stamp(t + off), frame_id=f"cam_{cam}_optical"), height=c.height, width=c.width,
                distortion_model="plumb_bob", d=np.array(list(c.D)), k=np.array(list(c.K)), r=np.eye(3).ravel(),
                p=np.array(list(c.P)), binning_x=0, binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
            put(f"/rig/{cam}/camera_info", "sensor_msgs/msg/CameraInfo", t, msg, lag=False)
        elif m.topic in (ch.LEFT_IMAGE, ch.RIGHT_IMAGE):
            cam = "left" if m.topic == ch.LEFT_IMAGE else "right"
            if rng.random() < drop:
                out["dropped"][cam] += 1
                continue
            out["frames"][cam] += 1
            off = right_clock_ns if cam == "right" else 0
            hdr = Header(stamp=stamp(t + off), frame_id=f"cam_{cam}_optical")
            if image == "jpeg":
                msg = T["sensor_msgs/msg/CompressedImage"](header=hdr, format="jpeg",
                                                          data=np.frombuffer(m.data.data, np.uint8))
                put(f"/rig/{cam}/image/compressed", "sensor_msgs/msg/CompressedImage", t, msg)
                continue
            g = dec(m.data.data, m.data.format, W, H)
            if image == "bgr8":
                data, step = np.repeat(g[:, :, None], 3, axis=2).reshape(-1), 3 * W
            else:  # mono8 with 16 bytes of padding at the end of every row
                step = W + 16
                data = np.zeros((H, step), np.uint8)
                data[:, :W] = g
                data = data.reshape(-1)
            msg = T["sensor_msgs/msg/Image"](header=hdr, height=H, width=W, encoding=image, is_bigendian=0,
                                            step=step, data=data)
            put(f"/rig/{cam}/image", "sensor_msgs/msg/Image", t, msg)
        elif m.topic == ch.ROBOT_JOINTS:
            c = m.data
            for i in range(c["t_ns"].size):
                ti = int(c["t_ns"][i])
                val = {"phi_joint": 0, "theta_joint": 1, "psi_joint": 2}
                q = [c[f"{j}_rad"][i] for j in JOINT_NAMES]
                qd = [c[f"{j}_radps"][i] for j in JOINT_NAMES]
                pos = [q[val[n]] if n in val else 0.25 for n in joint_order]
                vel = [qd[val[n]] if n in val else 0.0 for n in joint_order]
                msg = T["sensor_msgs/msg/JointState"](header=Header(stamp=stamp(ti), frame_id=""), name=list(joint_order),
                                                      position=np.array(pos), velocity=np.array(vel),
                                                      effort=np.zeros(0))
                put("/rig/joint_states", "sensor_msgs/msg/JointState", ti, msg)
        elif m.topic == ch.MIC_IMPACTS:
            ti = int(m.scalars["t_ns"])
            if custom_mic:
                msgs.append((ti + BASE_NS + 1_000_000, "/rig/mic", "rig_msgs/msg/MicPeak",
                             T["rig_msgs/msg/MicPeak"](header=Header(stamp=stamp(ti), frame_id="mic"),
                                                      peak=float(m.scalars["amplitude"]), channel=1)))
            else:
                msgs.append((ti + BASE_NS, "/rig/mic", "std_msgs/msg/Float64",
                             T["std_msgs/msg/Float64"](data=float(m.scalars["amplitude"]))))
        elif m.topic == ch.EPISODE:
            s = m.scalars
            if s["kind"] == ch.EPISODE_MARKER_START:
                starts[s["episode"]] = s["t_ns"] / 1e9
            else:
                out["episodes"].append([starts[s["episode"]], s["t_ns"] / 1e9])
    msgs.sort(key=lambda x: x[0])
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {}
    for log_t, topic, typ, msg in msgs:
        if topic in skip:
            continue
        if topic not in conns:
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        w.write(conns[topic], log_t, ts.serialize_cdr(msg, typ))
    w.close()
    return out


def _rig_map(image_topic: str, episodes: list, *, right_offset_s: float = 0.0, extra: str = "") -> str:
    return f"""
version = 1
[run]
source = "rig"
config = "{ROOT / 'fixtures' / 'sim_example.toml'}"
thresholds = "{ROOT / 'fixtures' / 'thresholds_hand_tuned.json'}"
[time]
default = "header"
[time.topics."/rig/mic"]
source = "log"
[time.topics."{image_topic.replace('left', 'right')}"]
offset_s = {right_offset_s}
[time.topics."/rig/right/camera_info"]
offset_s = {right_offset_s}
[cameras.left]
image = "{image_topic}"
info = "/rig/left/camera_info"
[cameras.right]
image = "{image_topic.replace('left', 'right')}"
info = "/rig/right/camera_info"
[joints]
topic = "/rig/joint_states"
names = ["phi_joint", "theta_joint", "psi_joint"]
[microphone]
topic = "/rig/mic"
field = "data"
[episodes]
source = "times"
times = {json.dumps(episodes)}
{extra}
"""


@pytest.fixture(scope="module")
def native_truth(both):
    native, _ros = both
    return (native.load("truth", columns=["episode", "t_ns", "x_m", "y_m", "z_m"]),
            _position_error(native, native.load("truth", columns=["episode", "t_ns", "x_m", "y_m", "z_m"])))


def _ingest_rig(sim_run, tmp_path, image, **kw):
    bag = tmp_path / f"bag_{image}"
    wrote = _write_rig_bag(sim_run, bag, image=image, **kw)
    topic = "/rig/left/image/compressed" if image == "jpeg" else "/rig/left/image"
    right = -kw.get("right_clock_ns", 0) / 1e9
    (tmp_path / "map.toml").write_text(_rig_map(topic, wrote["episodes"], right_offset_s=right))
    out = tmp_path / f"ds_{image}"
    summary = ingest([str(bag)], str(out), topic_map=load_map(tmp_path / "map.toml"))
    return wrote, summary, Dataset(out)


def test_rig_bag_mono8_drops_clock_offset_joint_order(sim_run, both, native_truth, tmp_path):
    """mono8 with row padding, 2 % dropped frames, header stamps differing from log times,
    the right camera's clock 3 ms ahead (corrected by the map's offset), joint names in
    another order with an extra joint, the microphone as std_msgs/Float64 on log time,
    extrinsics through a /tf_static chain, no online topics.

    The dropped frames cost accuracy (the re-estimate has 2 % fewer measurements per camera,
    4 % of the stereo pairs lose a camera): the median position error was 1.16x the native
    run's on this run (1.01x-1.06x on 30 s runs); the bound is 1.25x. Without drops the
    estimate equals the native one (test_rig_bag_bgr8_and_compressed_images)."""
    native, _ros = both
    wrote, s, ds = _ingest_rig(sim_run, tmp_path, "mono8", drop=0.02, right_clock_ns=3_000_000, seed=1)
    assert s.exit_code == 0 and s.ingested == 1, s.lines()
    assert sum(wrote["dropped"].values()) > 0
    run = ds.run_ids[0]
    nrun = native.run_ids[0]
    # frames: the kept ones, at the native times (the right camera's offset removed)
    for cam in ("left", "right"):
        fi = ds.frame_index(run, cam)
        nf = native.frame_index(nrun, cam)
        assert len(fi) == wrote["frames"][cam] == len(nf) - wrote["dropped"][cam]
        assert set(fi["t_ns"]) <= set(nf["t_ns"])
        assert list(fi["frame_index"]) == list(range(len(fi)))
        t, img = next(iter(ds.iter_frames(run, cam)))
        assert np.array_equal(img, native.read_frame(nrun, cam, t_ns=t))
    # joints by name, microphone on log time, episodes from the map's times
    a = native.load("joints").sort_values("t_ns").reset_index(drop=True)
    b = ds.load("joints").sort_values("t_ns").reset_index(drop=True)
    assert np.array_equal(a["t_ns"], b["t_ns"]) and np.array_equal(a["episode"], b["episode"])
    for c in ("phi_rad", "theta_rad", "psi_rad", "phi_radps", "theta_radps", "psi_radps"):
        assert np.array_equal(a[c], b[c]), c
    assert b["phi_ref_rad"].isna().all()  # no reference topic mapped
    assert np.array_equal(native.load("impacts")["t_ns"], ds.load("impacts")["t_ns"])
    eps = ds.episodes()
    assert len(eps) == len(native.episodes()) and (eps["outcome"].isna()).all()
    # the stereo calibration from CameraInfo and the /tf_static chain equals the recorded one
    cal = json.loads(ds.runs()["calibration_json"][0])
    ref = json.loads(native.runs()["calibration_json"][0])
    for k in ("R", "t", "centers", "K", "D"):
        assert np.allclose(cal[k], ref[k], atol=1e-9), k
    ct, nct = ds.load("camera_transforms"), native.load("camera_transforms")
    assert list(ct["child_frame_id"]) == list(nct["child_frame_id"]) == ["camera_left", "camera_right"]
    cols = ["tx_m", "ty_m", "tz_m", "qx", "qy", "qz", "qw"]
    assert np.allclose(ct[cols].to_numpy(), nct[cols].to_numpy(), atol=1e-9)
    assert not any("backwards" in w["warning"] for w in s.warnings if "camera" in w["warning"])
    assert any("/rig/joint_states: time goes backwards" in w["warning"] for w in s.warnings)  # 5 ms apart, 2-8 ms lag
    # no online topics: the tables stay empty, estimate works from the images
    assert len(ds.load("observer")) == 0 and len(ds.load("modes")) == 0
    est = estimate_dataset(ds.path)
    assert est.exit_code == 0 and est.frames == sum(wrote["frames"].values())
    truth, e_native = native_truth
    e = _position_error(ds, truth)
    assert e <= 1.25 * e_native, (e, e_native)
    # relabel reports what the switching rule would choose (no online mode to compare)
    rel = relabel_dataset(ds.path)
    assert rel.exit_code == 0 and rel.done == 1
    assert any("no online modes" in line and "the rule chooses" in line for line in rel.lines())
    r = ds.load("relabel")
    assert len(r) == len(ds.load("states")) and (r["cause"] == "no_online_mode").all()
    assert (r["relabel_mode"] >= 0).mean() > 0.5
    # ingest is idempotent; the same bag under a changed map is another run (it replaces the first)
    again = ingest([str(tmp_path / "bag_mono8")], ds.path, topic_map=load_map(tmp_path / "map.toml"))
    assert again.skipped == 1 and again.ingested == 0
    text = (tmp_path / "map.toml").read_text().replace('source = "rig"', 'source = "rig"\nseed = "x"')
    (tmp_path / "map2.toml").write_text(text)
    third = ingest([str(tmp_path / "bag_mono8")], ds.path, topic_map=load_map(tmp_path / "map2.toml"))
    assert third.ingested == 1
    ds.refresh()
    assert len(ds.run_ids) == 1 and ds.run_ids[0] != run and ds.runs()["seed"][0] == "x"


@pytest.mark.parametrize("image", ["bgr8", "jpeg"])
def test_rig_bag_bgr8_and_compressed_images(sim_run, both, native_truth, tmp_path, image):
    native, _ros = both
    wrote, s, ds = _ingest_rig(sim_run, tmp_path, image, seed=2)
    assert s.exit_code == 0, s.lines()
    run, nrun = ds.run_ids[0], native.run_ids[0]
    enc = set(ds.frame_index(run, "left")["encoding"])
    assert enc == {"ros2:Image:bgr8" if image == "bgr8" else "ros2:CompressedImage:jpeg"}
    for (t1, i1), (t2, i2) in zip(ds.iter_frames(run, "right"), native.iter_frames(nrun, "right")):
        assert t1 == t2 and np.array_equal(i1, i2)
    assert estimate_dataset(ds.path).exit_code == 0
    truth, e_native = native_truth
    assert abs(_position_error(ds, truth) - e_native) <= 0.05 * e_native  # the same pixels: the same estimate


def test_rig_bag_missing_topic_names_topic_and_map_key(sim_run, tmp_path):
    wrote_bag = tmp_path / "bag"
    wrote = _write_rig_bag(sim_run, wrote_bag, skip=("/rig/joint_states",))
    (tmp_path / "map.toml").write_text(_rig_map("/rig/left/image", wrote["episodes"]))
    s = ingest([str(wrote_bag)], str(tmp_path / "ds"), topic_map=load_map(tmp_path / "map.toml"))
    assert s.exit_code == 1 and s.ingested == 0
    (line,) = [ln for ln in s.lines() if "error" in ln]
    assert "topic /rig/joint_states (map key joints.topic) is not in the bag" in line
    assert "/rig/left/image" in line  # the topics it has are listed


def test_rig_bag_damaged_is_salvaged_and_a_batch_goes_on(sim_run, exported, tmp_path):
    """A bag cut in the middle keeps its complete chunks (status partial); a bad file and a
    dpp recording given to --map fail with a line each; the good bag is ingested."""
    src = next(pathlib.Path(exported).glob("*.mcap"))
    data = src.read_bytes()
    cut = tmp_path / "cut" / "cut.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    s = ingest([str(cut), str(junk), sim_run, exported], str(tmp_path / "ds"), topic_map=load_map(MAP))
    by = {pathlib.Path(r["path"]).name: r for r in s.inputs}
    assert by["cut.mcap"]["status"] == "partial" and by["cut.mcap"]["messages_kept"] > 0
    assert by["junk.mcap"]["status"] == "failed"
    assert by[pathlib.Path(sim_run).name]["status"] == "failed"
    assert "not a ROS 2 bag" in by[pathlib.Path(sim_run).name]["errors"][0]
    assert by[src.name]["status"] == "ingested"
    ds = Dataset(tmp_path / "ds")
    full = [r for r in ds.run_ids if ds.manifest().set_index("run_id").loc[r, "status"] == "ingested"]
    part = [r for r in ds.run_ids if r not in full]
    n_full, n_part = len(ds.load("joints", runs=full)), len(ds.load("joints", runs=part))
    assert 0 < n_part < n_full
    # the kept joints are the first ones of the full bag: an exact prefix
    a = ds.load("joints", runs=full).sort_values("t_ns")["t_ns"].to_numpy()
    b = ds.load("joints", runs=part).sort_values("t_ns")["t_ns"].to_numpy()
    assert np.array_equal(a[:n_part], b)


def test_a_ros2_bag_without_map_says_to_use_one(exported, tmp_path):
    s = ingest([exported], str(tmp_path / "ds"))
    assert s.exit_code == 1
    assert "ROS 2 bag" in s.failed[0]["error"] and "--map" in s.failed[0]["error"]
    from ingest.recording.reader import format_info

    text = format_info(read_info(next(pathlib.Path(exported).glob("*.mcap"))))
    assert "ros2 bag   not a dpp recording: ingest it with a topic map" in text and "missing  " not in text


def test_cli_export_and_ingest_map_errors(sim_run, exported, tmp_path, capsys):
    from dpp.cli import main

    assert main(["export", "ros2", sim_run, "--out", str(tmp_path / "bag"), "--images", "compressed", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["messages"]["/camera/left/image_raw/compressed"] > 0 and "/camera/left/image_raw" not in res["messages"]
    assert main(["export", "ros2", sim_run, "--out", str(tmp_path / "bag")]) == 1  # exists: a run-time error
    assert "exists already" in capsys.readouterr().err
    bad = MAP.read_text().replace('names = ["phi", "theta", "psi"]', 'names = ["phi", "phi", "psi"]')
    (tmp_path / "bad.toml").write_text(bad)
    assert main(["ingest", "--map", str(tmp_path / "bad.toml"), exported, "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: key 'joints.names': expected a list of 3 distinct joint names" in err and "['phi', 'phi'" in err
    assert not (tmp_path / "ds").exists()  # a usage error creates no dataset
    assert main(["ingest", exported, "--thresholds", str(ROOT / "fixtures" / "thresholds_hand_tuned.json"),
                 "--out", str(tmp_path / "ds")]) == 2
    assert "go with --map" in capsys.readouterr().err
    # --images compressed keeps the JPEG bytes: ingested with the example map (image topics renamed)
    m = MAP.read_text().replace('/image_raw"', '/image_raw/compressed"')
    (tmp_path / "jpeg.toml").write_text(m)
    assert main(["ingest", "--map", str(tmp_path / "jpeg.toml"), str(tmp_path / "bag"), "--out",
                 str(tmp_path / "ds"), "--quiet"]) == 0
    ds = Dataset(tmp_path / "ds")
    assert set(ds.load("frames")["encoding"]) == {"ros2:CompressedImage:jpeg"}


def test_rig_bag_episodes_from_gaps_and_extrinsics_from_the_map(sim_run, both, tmp_path):
    native, _ros = both
    bag = tmp_path / "bag"
    wrote = _write_rig_bag(sim_run, bag, image="mono8", seed=3, skip=("/tf_static",))
    stereo = json.loads(native.runs()["calibration_json"][0])
    text = _rig_map("/rig/left/image", wrote["episodes"]).replace(
        '[episodes]\nsource = "times"', '[episodes]\nsource = "gaps"\ngaps_on = "/rig/joint_states"\ngap_s = 0.3\n'
        '# times unused:')
    text = text.replace("\ntimes = ", "\n# times = ")
    text += '\n[extrinsics]\nsource = "map"\n'
    for i, cam in enumerate(("left", "right")):
        R = np.asarray(stereo["R"][i]).ravel().tolist()
        text = text.replace(f'info = "/rig/{cam}/camera_info"',
                            f'info = "/rig/{cam}/camera_info"\nrotation = {R}\ntranslation = {list(stereo["t"][i])}')
    (tmp_path / "map.toml").write_text(text)
    s = ingest([str(bag)], str(tmp_path / "ds"), topic_map=load_map(tmp_path / "map.toml"))
    assert s.exit_code == 0 and s.ingested == 1, s.lines()
    ds = Dataset(tmp_path / "ds")
    cal = json.loads(ds.runs()["calibration_json"][0])
    for k in ("R", "t", "centers"):
        assert np.allclose(cal[k], stereo[k], atol=1e-12), k
    eps, neps = ds.episodes(), native.episodes()
    assert len(eps) == len(neps) == 2
    # an episode from the gaps spans the joint samples: within one servo sample of the markers
    assert np.all(np.abs(eps["start_t_ns"].to_numpy() - neps["start_t_ns"].to_numpy()) <= 10_000_000)
    assert np.all(np.abs(eps["end_t_ns"].to_numpy() - neps["end_t_ns"].to_numpy()) <= 10_000_000)
    assert estimate_dataset(ds.path).exit_code == 0


def test_rig_bag_custom_message_type_from_the_bags_definition(sim_run, both, tmp_path):
    """The microphone on a rig's own type (rig_msgs/msg/MicPeak, unknown to the typestore):
    registered from the bag's ros2msg schema, its field 'peak' read at the header stamps."""
    native, _ros = both
    bag = tmp_path / "bag"
    wrote = _write_rig_bag(sim_run, bag, custom_mic=True, seed=4)
    text = _rig_map("/rig/left/image", wrote["episodes"]).replace('[time.topics."/rig/mic"]\nsource = "log"', "")
    (tmp_path / "map.toml").write_text(text.replace('field = "data"', 'field = "peak"'))
    s = ingest([str(bag)], str(tmp_path / "ds"), topic_map=load_map(tmp_path / "map.toml"))
    assert s.exit_code == 0, s.lines()
    a, b = native.load("impacts"), Dataset(tmp_path / "ds").load("impacts")
    assert np.array_equal(a["t_ns"], b["t_ns"])
    assert np.allclose(a["amplitude"], b["amplitude"], rtol=1e-6, atol=0)  # float32 on the wire
    # a field that is not a number is refused naming the key
    (tmp_path / "bad.toml").write_text(text.replace('field = "data"', 'field = "header.frame_id"'))
    s = ingest([str(bag)], str(tmp_path / "ds2"), topic_map=load_map(tmp_path / "bad.toml"))
    assert s.exit_code == 1 and "map key microphone.field" in s.failed[0]["error"]
