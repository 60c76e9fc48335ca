"""benchmarks/palm_causes.py: where a dropped ball left the blade (synthetic truth frames), and
its counts on a few probes against pipeline.domainfit.probe_behaviour's own on the same draws."""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import palm_causes  # noqa: E402
from ingest.deployment import read_deployment  # noqa: E402
from pipeline.domainfit import probe_behaviour  # noqa: E402
from pipeline.params import Robot, config_from_toml  # noqa: E402

ROBOT = Robot()  # blade s in [0.35, 1.0] m, half width 0.1 m


def _frames(s, lat, h):
    t = np.arange(len(s)) / 60.0
    return t, np.asarray(s, float), np.asarray(lat, float), np.asarray(h, float)


def test_where_the_ball_left_the_blade():
    assert palm_causes.where_off(*_frames([0.6, 0.6, 0.6], [0.05, 0.09, 0.11], [0, 0, 0]), 0.0, ROBOT) == ("side", 0.0)
    assert palm_causes.where_off(*_frames([0.4, 0.36, 0.34], [0, 0, 0], [0, 0, 0]), 0.0, ROBOT)[0] == "inner end"
    assert palm_causes.where_off(*_frames([0.9, 0.99, 1.01], [0, 0, 0], [0, 0.02, 0]), 0.0, ROBOT) == ("outer end", 0.02)
    assert palm_causes.where_off(*_frames([0.6, 0.6], [0, 0], [0, -0.02]), 0.0, ROBOT)[0] == "below the plane"
    assert palm_causes.where_off(*_frames([0.6, 0.6], [0, 0], [0, 0]), 0.0, ROBOT)[0] == "not off"
    # from the last touch on: a ball that was off the side before it (at frame 0) is not counted there
    assert palm_causes.where_off(*_frames([0.6, 0.6, 0.3], [0.2, 0.0, 0.0], [0, 0, 0]), 1 / 60.0, ROBOT)[0] == "inner end"


def test_its_counts_are_probe_behaviours_on_the_same_draws(capsys):
    dep, rig = (os.path.join(ROOT, "fixtures", f) for f in ("deployment_contain.json", "sim_contain.toml"))
    assert palm_causes.main(["--deployment", dep, "--config", rig, "--probes", "16", "--seed", "5",
                             "--workers", "1"]) == 0
    out = capsys.readouterr().out
    cfg = dataclasses.replace(config_from_toml(open(rig, encoding="utf-8").read(), rig), frames=False)
    pr = probe_behaviour(read_deployment(dep).spec, "palm", cfg, 16, 5)
    assert f"{pr.n_lockon_lost} lost in the lock-on, {len(pr.success)} invoked" in out
    row = next(line for line in out.splitlines() if line.startswith("all invoked"))
    unpoked, poked = (int(x) for x in row.split()[3:6:2])          # "success (unpoked / poked)" column
    assert unpoked + poked == int(pr.success.sum())


def _run(capsys, *extra):
    dep, rig = (os.path.join(ROOT, "fixtures", f) for f in ("deployment_contain.json", "sim_contain.toml"))
    rc = palm_causes.main(["--deployment", dep, "--config", rig, "--probes", "6", "--seed", "5", "--workers", "1",
                           *extra])
    return rc, capsys.readouterr()


def _table(out: str) -> list[str]:
    return [line for line in out.splitlines() if not line.startswith("palm in ")]


def test_set_reads_as_the_same_deployment_written_with_the_key(capsys, tmp_path):
    """--set kp_radpm=0.5 gives the counts of a deployment file that has kp_radpm 0.5 in palm's row,
    and they differ from the file's own palm (the override is applied, not ignored)."""
    import json

    src = os.path.join(ROOT, "fixtures", "deployment_contain.json")
    doc = json.load(open(src, encoding="utf-8"))
    next(b for b in doc["behaviours"] if b["name"] == "palm")["kp_radpm"] = 0.5
    written = tmp_path / "dep.json"
    written.write_text(json.dumps(doc), encoding="utf-8")
    rig = os.path.join(ROOT, "fixtures", "sim_contain.toml")
    common = ["--config", rig, "--probes", "6", "--seed", "5", "--workers", "1"]
    assert palm_causes.main(["--deployment", str(written), *common]) == 0
    want = _table(capsys.readouterr().out)
    rc, got = _run(capsys, "--set", "kp_radpm=0.5")
    assert rc == 0 and "kp_radpm=0.5" in got.out
    assert _table(got.out) == want
    assert palm_causes._spec(src, "palm", {"kp_radpm": 0.5}) == read_deployment(written).spec
    assert palm_causes._spec(src, "palm", {}) != read_deployment(written).spec


def test_a_bad_set_is_one_line_naming_the_key_not_a_traceback(capsys):
    rc, got = _run(capsys, "--set", "kp_radpm=-3")
    assert rc == 2 and "behaviours[1].kp_radpm" in got.err and "got -3" in got.err
    assert "Traceback" not in got.err and got.out == ""
    rc, got = _run(capsys, "--set", "no_such_key=1")
    assert rc == 2 and "no_such_key" in got.err and "Traceback" not in got.err


def test_perfect_sensing_loses_nothing_in_the_lock_on(capsys):
    """With the true state in the controller there is no lock-on: every probe is invoked."""
    rc, got = _run(capsys, "--perfect")
    assert rc == 0 and "perfect sensing" in got.out and "0 lost in the lock-on, 6 invoked" in got.out
