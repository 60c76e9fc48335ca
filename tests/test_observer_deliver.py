"""The one delivery path (pipeline.observer_deliver): an episode of the containment rig (the
contact release and poke detection on, outward pokes) replayed from its logs through the
same calls the loop makes (benchmarks/observer_release.py's replay) gives the loop's observer
bit for bit; logging the joints at every tick for that replay changes nothing else."""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

from observer_release import measurements, replay  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline.camera import default_stereo  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.params import config_from_toml  # noqa: E402
from pipeline.segments import concat  # noqa: E402
from pipeline.simulator import EpisodeRunner, draw_throw  # noqa: E402
from pipeline.thresholdsfile import Thresholds  # noqa: E402

ROOT = Path(__file__).parent.parent
RIG = ROOT / "fixtures" / "sim_contain.toml"


def _episode(ep: int, joint_every: int):
    cfg = dataclasses.replace(config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)), frames=False)
    spec = read_deployment(str(ROOT / "fixtures" / "deployment_contain.json")).spec
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    calib = default_stereo(cfg.cameras)
    init = draw_throw(cfg, np.random.default_rng([8, ep, 1]), (0.6, 0.0), cfg.throw.radius_m)
    run = EpisodeRunner(cfg, calib, law, np.random.default_rng([8, ep]), episode=ep, initial=init,
                        joint_every=joint_every)
    q0, qd0 = run.st["q"][0].copy(), run.st["qd"][0].copy()
    return cfg, calib, run, q0, qd0, list(run.segments())


def _replayed_is_the_loops(ep: int) -> tuple[int, int, int]:
    cfg, calib, run, q0, qd0, segs = _episode(ep, 1)
    _c, _k, run5, _q, _qd, segs5 = _episode(ep, 5)
    for ch in ("truth", "observer", "control"):   # the joint log's period changes nothing else
        assert np.array_equal(concat(segs, ch), concat(segs5, ch)), ch
    assert np.array_equal(concat(segs, "joints")[4::5], concat(segs5, "joints"))   # every tick, the 5th ones as before
    o = cfg.observer
    _est, _held, post = replay(segs, cfg, calib, q0, qd0, o.contact_release_sigmas, int(o.contact_release_frames))
    logged = concat(segs, "observer")
    t_k, _X, _ok = measurements(segs, calib)
    idx = np.searchsorted(t_k, logged["t_s"])
    assert np.array_equal(t_k[idx], logged["t_s"])
    assert np.array_equal(post[idx, :3], logged["pos_m"]) and np.array_equal(post[idx, 3:], logged["vel_mps"])
    return int(run.ob[0]["n_released"]), int(run.ob[0]["n_pokes"]), int(run.ob[0]["n_impacts"])


def test_a_replay_through_the_delivery_functions_is_the_loops_observer():
    """Throws 0, 1 and 6 of bench_workspace's seed 8 under the containing deployment: between
    them a contact release, poke detections and 68 impacts, every posterior identical."""
    counts = np.array([_replayed_is_the_loops(ep) for ep in (0, 1, 6)])
    assert counts[:, 0].sum() >= 1 and counts[:, 1].sum() >= 1 and counts[:, 2].sum() >= 30


def test_joint_every_is_checked():
    cfg = dataclasses.replace(config_from_toml(RIG.read_text(encoding="utf-8"), str(RIG)), frames=False)
    with pytest.raises(ValueError, match="joint_every"):
        EpisodeRunner(cfg, default_stereo(cfg.cameras), Thresholds(), np.random.default_rng(1), joint_every=0)
