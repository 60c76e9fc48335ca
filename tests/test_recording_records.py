"""Small pieces of the recording codec checked on their own: the episode table of
``read_info`` from its markers, the typed problems of a damaged recording, the batch
splitting of the recorder, and ``dpp export ros2`` passing over a channel outside the
recording contract. Fast: tiny recordings, no simulation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ingest.recording import channels as ch
from ingest.recording.info import Problem, RecordingInfo, episodes_from_markers, info_dict
from ingest.recording.reader import iter_decoded, read_info
from ingest.recording.recorder import Recorder, RunMetadata
from ingest.ros2.export import export_ros2
from pipeline.errors import RecordingError

MS = 1_000_000


def test_episodes_from_markers_keep_what_each_marker_says():
    start, end = ch.EPISODE_MARKER_START, ch.EPISODE_MARKER_END
    markers = [{"episode": 2, "kind": start, "t_ns": 10},
               {"episode": 0, "kind": end, "t_ns": 50, "outcome": 1, "time_to_rest_s": 0.5},
               {"episode": 2, "kind": end, "t_ns": 90, "outcome": 99, "time_to_rest_s": math.nan},
               {"episode": 5, "kind": start, "t_ns": 95}]
    eps = episodes_from_markers(markers)
    assert [e.episode for e in eps] == [0, 2, 5]
    assert eps[0][:4] == (0, None, 50, "success") and eps[0].time_to_rest_s == 0.5
    assert eps[1][:4] == (2, 10, 90, "unknown(99)")
    assert eps[2][:4] == (5, 95, None, None) and math.isnan(eps[2].time_to_rest_s)


def test_problems_are_typed_and_serialise_as_before():
    info = RecordingInfo(path="x.mcap", size_bytes=10, complete=False, channels=[], schemas=[], start_time_ns=None,
                         end_time_ns=None, duration_s=0.0, metadata={}, episodes=[],
                         damaged=Problem(123, "chunk CRC mismatch"), lost="the last 5 bytes are lost")
    assert info.warning() == "damaged at byte 123: chunk CRC mismatch; the last 5 bytes are lost"
    d = json.loads(json.dumps(info_dict(info)))
    assert d["damaged"] == {"offset": 123, "reason": "chunk CRC mismatch"} and d["truncated"] is None
    counts = RecordingInfo(**{**info.__dict__, "damaged": Problem(None, "counts differ")})
    assert counts.warning() == "damaged: counts differ; the last 5 bytes are lost"


def _session(path, **options) -> Recorder:
    rec = Recorder.open(path, RunMetadata(source="sim", seed="1"), **options)
    rec.episode_start(0, 0, seed=1, pos_m=[0, 0, 1], vel_mps=[0, 0, 0])
    return rec


def test_batches_split_at_windows_and_keep_their_scalars(tmp_path):
    path = tmp_path / "r.mcap"
    rec = _session(path, batch_s=0.5, flush_s=1.0)
    t = np.arange(0, 2_000 * MS, 100 * MS)  # 20 samples over 2 s: four windows of 0.5 s
    modes = dict(thresholds_version="v1", k1_jpkg=1.0, k2_m=0.1, k3_mps=0.2, k4_jpkg=0.3)
    z = np.zeros(t.size)
    rec.add_modes(0, t[:12], np.zeros(12, int), z[:12], z[:12], z[:12], **modes)
    rec.add_modes(0, t[12:], np.ones(8, int), z[12:], z[12:], z[12:], **{**modes, "k1_jpkg": 2.0})
    rec.episode_end(0, 2_000 * MS, "success", 1.0)
    rec.close()
    batches = [(m.log_time_ns, m.scalars["k1_jpkg"], m.data["t_ns"].tolist(), m.data["switched"].tolist())
               for m in iter_decoded(path, ch.CONTROLLER_MODE)]
    # windows [0, 0.5), [0.5, 1), [1, 1.2) with K1 = 1, [1.2, 1.5) with K1 = 2, [1.5, 2)
    assert [(b[0] // MS, b[1], len(b[2])) for b in batches] == [(400, 1.0, 5), (900, 1.0, 5), (1100, 1.0, 2),
                                                                 (1400, 2.0, 3), (1900, 2.0, 5)]
    switched = sum((b[3] for b in batches), [])
    assert switched.count(True) == 1 and switched[12]  # the first sample of mode 1, against the last of mode 0
    assert read_info(path).complete


def test_export_passes_over_a_channel_outside_the_contract(tmp_path):
    path = tmp_path / "r.mcap"
    rec = _session(path)
    rec.add_joints(0, np.arange(3) * 5 * MS, *(np.zeros((3, 3)) for _ in range(4)))
    writer = rec._out._writer  # a foreign channel next to the contract's (as rig code might add)
    sid = writer.register_schema(name="Note", encoding="jsonschema", data=b"{}")
    cid = writer.register_channel(topic="/notes", message_encoding="json", schema_id=sid)
    writer.add_message(cid, log_time=1 * MS, data=b'{"text": "hello"}', publish_time=1 * MS)
    rec.episode_end(0, 20 * MS, "success", 0.1)
    rec.close()
    assert read_info(path).channel("/notes").message_count == 1
    out = export_ros2(path, tmp_path / "bag")
    assert out["messages"]["/joint_states"] == 3 and out["messages"]["/dpp/episode"] == 2
    assert not any("notes" in topic for topic in out["messages"])


@pytest.mark.parametrize("bad, message", [
    (dict(compression="gzip"), "expected compression in"),
    (dict(frame_encoding="bmp"), "expected frame_encoding in"),
    (dict(batch_s=0), "expected batch_s > 0 seconds"),
    (dict(jpeg_quality=0), "expected jpeg_quality in [1, 100]"),
    (dict(camera_poses={"left": ([0, 0, 0],)}), "expected (translation_m, quaternion_xyzw)"),
    (dict(obstacles=[("box", [0, 0, 0], [0, 1, 1])]), "expected finite min_m < max_m"),
])
def test_open_refuses_bad_options_before_creating_the_file(tmp_path, bad, message):
    path = tmp_path / "r.mcap"
    with pytest.raises(RecordingError) as err:
        Recorder.open(path, RunMetadata(source="sim"), **bad)
    assert message in str(err.value) and not path.exists()


def _impacts_two_ways(tmp_path, topic, t, amp, **truth):
    """The bytes of n impacts written one by one (``impact``) and at once (``add_impacts``)."""
    out = []
    for way in ("one", "all"):
        path = tmp_path / f"{topic.strip('/').replace('/', '-')}-{way}.mcap"
        rec = _session(path)
        if way == "one":
            for i in range(t.size):
                rec.impact(topic, 0, int(t[i]), float(amp[i]), **{k: (v[i] if k != "pos_m" else v[i].tolist())
                                                                   for k, v in truth.items()})
        else:
            rec.add_impacts(topic, 0, t, amp, **truth)
        rec.episode_end(0, int(t[-1]) + MS, "success", 1.0)
        rec.close()
        out.append([(m.log_time_ns, m.scalars) for m in iter_decoded(path, topic)])
    return out


def test_add_impacts_writes_what_impact_writes_one_by_one(tmp_path):
    t = np.array([10, 25, 40]) * MS
    amp = np.array([0.5, 0.25, 1.0])
    one, many = _impacts_two_ways(tmp_path, ch.MIC_IMPACTS, t, amp)
    assert len(one) == 3 and one == many
    pos = np.array([[0.6, 0.0, 0.0], [0.61, -0.01, 0.002], [0.59, 0.02, -0.0]])
    one, many = _impacts_two_ways(tmp_path, ch.TRUTH_IMPACTS, t, amp, pos_m=pos,
                                  vn_rel_mps=np.array([1.5, 0.2, 3.0]), kind=np.array([0, 1, 2]))
    assert len(one) == 3 and one == many
    assert [s["kind"] for _, s in many] == [0, 1, 2]


@pytest.mark.parametrize("short", ["vn_rel_mps", "kind", "pos_m"])
def test_add_impacts_refuses_a_column_shorter_than_its_times(tmp_path, short):
    """Before this check a short vn_rel_mps or kind cut the impacts written with no error (review13a 1)."""
    t = np.array([10, 25, 40]) * MS
    cols = dict(pos_m=np.zeros((3, 3)), vn_rel_mps=np.ones(3), kind=np.zeros(3, int))
    cols[short] = cols[short][:1]
    rec = _session(tmp_path / "r.mcap")
    with pytest.raises(RecordingError, match=rf"{short} of shape \(3, 3\)|{short} of shape \(3,\)"):
        rec.add_impacts(ch.TRUTH_IMPACTS, 0, t, np.ones(3), **cols)
    rec.close()
