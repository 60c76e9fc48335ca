"""A complete recording with no message on a required channel is still a dpp recording."""

import numpy as np

from dpp.cli import main
from ingest.recording import channels as ch
from ingest.dataset import Dataset
from ingest.recording.reader import read_info
from ingest.recording.recorder import Recorder, RunMetadata


def test_required_channels_exist_without_messages(tmp_path):
    path = tmp_path / "quiet.mcap"
    with Recorder.open(path, RunMetadata(source="rig", seed="0")) as rec:
        rec.episode_start(0, 0, seed=0, pos_m=[0.6, 0, 0.5], vel_mps=[0, 0, 0])
        t = np.arange(10) * 10_000_000
        rec.add_joints(0, t, np.zeros((10, 3)), np.zeros((10, 3)), np.zeros((10, 3)), np.zeros((10, 3)))
        rec.episode_end(0, int(t[-1]), "timeout")
    info = read_info(path)
    topics = {c.topic: c for c in info.channels}
    for topic in ch.REQUIRED_TOPICS:
        assert topic in topics
    assert topics[ch.MIC_IMPACTS].message_count == 0
    rc = main(["ingest", str(path), "--out", str(tmp_path / "ds"), "--quiet"])
    assert rc == 0
    ds = Dataset(tmp_path / "ds")
    assert len(ds.run_ids) == 1 and len(ds.load("impacts")) == 0 and len(ds.load("joints")) == 10
