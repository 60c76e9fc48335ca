"""`dpp simulate` / `dpp info` end to end: the JSON summary against the files, byte
determinism (seed, frames, workers), refusing a used folder, configuration errors with
exit code 2, recordings readable with nothing but their embedded schemas and by `rerun`,
and the help texts."""

from __future__ import annotations

import json
import math
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from dpp.cli import main
from dpp.resources import HAND_TUNED, default_text
from ingest.recording import channels as ch
from ingest.recording.reader import iter_decoded, read_info
from test_recording import _rerun_images, embedded_schema_messages

BIN = pathlib.Path(sys.executable).parent
RERUN = BIN / "rerun"
SUMMARY_KEYS = {"episodes", "outcomes", "success_rate", "success_interval", "median_time_to_rest_s",
                "simulated_s", "wall_s"}
OUTCOMES = ("success", "dropped", "out_of_reach", "timeout")


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """main(argv) -> (exit code, stdout, stderr)."""
    capsys.readouterr()
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def simulate(capsys, out: pathlib.Path, *extra: str, episodes: int = 1, seed: int = 5) -> dict:
    rc, stdout, err = run(capsys, "simulate", "--episodes", str(episodes), "--seed", str(seed), "--out", str(out),
                          "--json", *extra)
    assert rc == 0, err
    return json.loads(stdout)


def files_of(folder: pathlib.Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def snapshot(folder: pathlib.Path) -> dict[str, tuple[bytes, int]]:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


# ---------------------------------------------------------------------------------------
# 1. the JSON summary matches the files


def test_json_summary_matches_recordings(tmp_path, capsys):
    out = tmp_path / "run"
    rc, stdout, err = run(capsys, "simulate", "--episodes", "3", "--seed", "5", "--out", str(out), "--no-frames",
                          "--json")
    assert rc == 0, err
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, stdout  # exactly one JSON object, nothing else on stdout
    d = json.loads(lines[0])
    assert isinstance(d, dict) and SUMMARY_KEYS <= set(d), sorted(d)
    assert d["episodes"] == 3
    assert set(d["outcomes"]) >= set(OUTCOMES)
    assert all(isinstance(n, int) and n >= 0 for n in d["outcomes"].values())
    assert sum(d["outcomes"].values()) == 3
    assert d["success_rate"] == pytest.approx(d["outcomes"]["success"] / 3)
    lo, hi = d["success_interval"]
    assert 0.0 <= lo <= d["success_rate"] <= hi <= 1.0 and lo < hi
    assert d["simulated_s"] > 0 and d["wall_s"] > 0
    assert d["frames"] is False

    files = [pathlib.Path(f) for f in d["files"]]
    assert files and all(f.is_file() and f.parent == out for f in files)
    assert sorted(p.name for p in out.iterdir()) == sorted(f.name for f in files)  # no .partial left over
    episodes = []
    for f in files:
        info = read_info(f)
        assert info.complete
        assert info.metadata[ch.METADATA_RUN]["seed"] == "5"
        assert info.metadata[ch.METADATA_RUN]["frame_encoding"] == "raw"
        assert info.channel(ch.LEFT_IMAGE) is None or info.channel(ch.LEFT_IMAGE).message_count == 0
        episodes += info.episodes
    assert [e.episode for e in episodes] == [0, 1, 2]
    counts = {name: 0 for name in OUTCOMES}
    for e in episodes:
        assert e.outcome in OUTCOMES
        counts[e.outcome] += 1
        assert e.start_t_ns is not None and e.end_t_ns is not None and e.end_t_ns > e.start_t_ns
    assert counts == {k: d["outcomes"][k] for k in OUTCOMES}
    simulated = sum((e.end_t_ns - e.start_t_ns) / 1e9 for e in episodes)
    assert simulated == pytest.approx(d["simulated_s"], abs=1e-6 * 3)
    rests = [e.time_to_rest_s for e in episodes if e.outcome == "success"]
    if rests:
        assert d["median_time_to_rest_s"] == pytest.approx(float(np.median(rests)))
        assert all(0 < r <= (e.end_t_ns - e.start_t_ns) / 1e9 for r, e in
                   zip(rests, [e for e in episodes if e.outcome == "success"]))
    else:
        assert math.isnan(d["median_time_to_rest_s"])


def test_text_summary(tmp_path, capsys):
    rc, out, err = run(capsys, "simulate", "--episodes", "2", "--seed", "3", "--out", str(tmp_path / "t"),
                       "--no-frames")
    assert rc == 0, err
    assert "simulated 2 episodes" in out and "success rate" in out and str(tmp_path / "t") in out
    for name in OUTCOMES:
        assert name in out


# ---------------------------------------------------------------------------------------
# 2. determinism


def test_same_seed_same_bytes_no_frames(tmp_path, capsys):
    simulate(capsys, tmp_path / "a", "--no-frames", episodes=2, seed=11)
    simulate(capsys, tmp_path / "b", "--no-frames", episodes=2, seed=11)
    simulate(capsys, tmp_path / "c", "--no-frames", episodes=2, seed=12)
    a, b, c = files_of(tmp_path / "a"), files_of(tmp_path / "b"), files_of(tmp_path / "c")
    assert a and list(a) == list(b)
    assert a == b
    (ac,), (cc,) = a.values(), c.values()
    assert ac != cc  # a different seed gives a different recording


def test_same_seed_same_bytes_with_frames(tmp_path, capsys):
    d1 = simulate(capsys, tmp_path / "a", seed=21)
    simulate(capsys, tmp_path / "b", seed=21)
    assert d1["frames"] is True
    a, b = files_of(tmp_path / "a"), files_of(tmp_path / "b")
    assert a == b
    (path,) = (tmp_path / "a").iterdir()
    info = read_info(path)
    assert info.metadata[ch.METADATA_RUN]["frame_encoding"] == "jpeg"  # the default encoding
    assert info.channel(ch.LEFT_IMAGE).schema_name == ch.COMPRESSED_IMAGE
    assert info.channel(ch.LEFT_IMAGE).message_count > 0 and info.channel(ch.RIGHT_IMAGE).message_count > 0
    simulate(capsys, tmp_path / "c", seed=22)
    (c,) = files_of(tmp_path / "c").values()
    assert c != next(iter(a.values()))


def test_workers_and_grouping_do_not_change_bytes(tmp_path, capsys):
    simulate(capsys, tmp_path / "one", "--no-frames", "--workers", "1", "--per-file", "1", episodes=2, seed=9)
    d = simulate(capsys, tmp_path / "two", "--no-frames", "--workers", "2", "--per-file", "1", episodes=2, seed=9)
    one, two = files_of(tmp_path / "one"), files_of(tmp_path / "two")
    assert len(one) == 2 and list(one) == list(two)
    assert one == two
    assert sum(d["outcomes"].values()) == 2
    # the grouping only splits episodes into files: the same episodes appear in one file
    simulate(capsys, tmp_path / "grouped", "--no-frames", "--per-file", "2", episodes=2, seed=9)
    (grouped,) = (tmp_path / "grouped").iterdir()
    split = [e for n in one for e in read_info(tmp_path / "one" / n).episodes]
    joined = read_info(grouped).episodes
    assert [(e.episode, e.outcome) for e in joined] == [(e.episode, e.outcome) for e in split]
    assert [e.end_t_ns - e.start_t_ns for e in joined] == [e.end_t_ns - e.start_t_ns for e in split]


def test_ray_executor_gives_the_same_bytes(tmp_path, capsys):
    """A sweep run as Ray tasks (a local Ray here; a cluster with --ray-address) writes the
    same recordings, byte for byte, as the local pool."""
    pytest.importorskip("ray")
    simulate(capsys, tmp_path / "local", "--no-frames", "--workers", "2", "--per-file", "1", episodes=3, seed=12)
    d = simulate(capsys, tmp_path / "ray", "--no-frames", "--workers", "2", "--per-file", "1", "--executor", "ray",
                 episodes=3, seed=12)
    local, ray = files_of(tmp_path / "local"), files_of(tmp_path / "ray")
    assert len(local) == 3 and local == ray
    assert sum(d["outcomes"].values()) == 3


# ---------------------------------------------------------------------------------------
# 3. a used output folder is refused


def test_refuses_folder_with_recordings(tmp_path, capsys):
    out = tmp_path / "used"
    simulate(capsys, out, "--no-frames", seed=1)
    (out / "notes.txt").write_text("keep")
    before = snapshot(out)
    rc, stdout, err = run(capsys, "simulate", "--episodes", "1", "--seed", "2", "--out", str(out), "--no-frames")
    assert rc == 2
    assert str(out) in err and "refusing" in err and "sim-s1-e000000.mcap" in err
    assert stdout == ""
    assert snapshot(out) == before  # nothing added, removed or touched

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "other.mcap").write_bytes(b"not ours")
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "2", "--out", str(foreign), "--no-frames")
    assert rc == 2 and str(foreign) in err
    assert files_of(foreign) == {"other.mcap": b"not ours"}


def test_out_that_is_a_file_is_a_usage_error(tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("x")
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "2", "--out", str(target), "--no-frames")
    assert rc == 2 and str(target) in err
    assert target.read_text() == "x"


# ---------------------------------------------------------------------------------------
# 4. configuration errors


CONFIG_ERRORS = {
    "unknown_key": ("[physics]\nbogus = 1\n", ["physics.bogus", "unknown", "restitution", "gravity_mps2"]),
    "wrong_type": ("[physics]\nrestitution = \"high\"\n", ["physics.restitution", "'high'", "number"]),
    "out_of_range": ("[physics]\nrestitution = 1.5\n", ["physics.restitution", "1.5", "[0.0, 1.0]"]),
    "unknown_section": ("[nosuch]\nx = 1\n", ["nosuch", "unknown", "physics", "throw", "cameras"]),
    "invalid_toml": ("[physics\nrestitution = 0.5\n", ["not valid TOML", "line 1"]),
    "bad_preset": ("throw_preset = \"huge\"\n", ["throw_preset", "'huge'", "default", "wide"]),
    "bad_quality": ("jpeg_quality = 0\n", ["jpeg_quality", "0", "[1, 100]"]),
    "cross_field": ("[throw]\nheight_min_m = 2.0\nheight_max_m = 1.0\n", ["height_min_m", "2.0", "height_max_m"]),
}


@pytest.mark.parametrize("case", sorted(CONFIG_ERRORS))
def test_config_errors_exit_2_and_name_key_value_allowed(case, tmp_path, capsys):
    text, needles = CONFIG_ERRORS[case]
    cfg = tmp_path / f"{case}.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    rc, stdout, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(out), "--no-frames",
                          "--config", str(cfg))
    assert rc == 2, err
    assert str(cfg) in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert "Traceback" not in err and stdout == ""
    assert not out.exists()  # refused before any folder or file is made


def test_missing_config_file(tmp_path, capsys):
    cfg = tmp_path / "absent.toml"
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(tmp_path / "o"),
                     "--no-frames", "--config", str(cfg))
    assert rc == 2 and str(cfg) in err


@pytest.mark.parametrize("value", ["-1", "nan", "101"])
def test_pokes_out_of_range(value, tmp_path, capsys):
    out = tmp_path / "o"
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(out), "--no-frames",
                     "--pokes", value)
    assert rc == 2
    assert "--pokes" in err and "[0, 100]" in err
    assert not out.exists()


@pytest.mark.parametrize("flag,value", [("--episodes", "0"), ("--seed", "-1"), ("--per-file", "0")])
def test_bad_counts_are_usage_errors(flag, value, tmp_path, capsys):
    args = {"--episodes": "1", "--seed": "1", "--per-file": "10", flag: value}
    argv = ["simulate", "--out", str(tmp_path / "o"), "--no-frames"] + [x for kv in args.items() for x in kv]
    rc, _, err = run(capsys, *argv)
    assert rc == 2 and flag in err and value in err
    assert not (tmp_path / "o").exists()


def _thresholds_without_k3(tmp_path) -> pathlib.Path:
    doc = json.loads(default_text(HAND_TUNED))
    del doc["thresholds"]["k3_mps"]
    path = tmp_path / "th_no_k3.json"
    path.write_text(json.dumps(doc))
    return path


def test_bad_thresholds_refused_naming_the_key(tmp_path, capsys):
    th = _thresholds_without_k3(tmp_path)
    out = tmp_path / "o"
    rc, stdout, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(out), "--no-frames",
                          "--thresholds", str(th))
    assert rc != 0 and stdout == ""
    assert "thresholds.k3_mps" in err and "missing" in err
    assert not out.exists()  # refused before any file is made


def test_bad_thresholds_is_a_config_error_naming_the_file(tmp_path, capsys):
    """A thresholds file is configuration: exit 2 (usage/config), and the message names the file."""
    th = _thresholds_without_k3(tmp_path)
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(tmp_path / "o"),
                     "--no-frames", "--thresholds", str(th))
    assert rc == 2, err
    assert str(th) in err, err


def test_missing_thresholds_file(tmp_path, capsys):
    th = tmp_path / "absent.json"
    rc, _, err = run(capsys, "simulate", "--episodes", "1", "--seed", "1", "--out", str(tmp_path / "o"),
                     "--no-frames", "--thresholds", str(th))
    assert rc == 2 and str(th) in err


def test_valid_overrides_take_effect(tmp_path, capsys):
    cfg = tmp_path / "wide.toml"
    cfg.write_text('throw_preset = "wide"\n\n[throw]\nradius_m = 0.05\n\n[episode]\ntimeout_s = 4.0\n')
    th = tmp_path / "th.json"
    doc = json.loads(default_text(HAND_TUNED))
    doc["thresholds"]["k2_m"] = 0.07
    th.write_text(json.dumps(doc))
    d = simulate(capsys, tmp_path / "o", "--no-frames", "--config", str(cfg), "--thresholds", str(th),
                 "--pokes", "0.5", seed=4)
    assert d["throw_preset"] == "wide"
    (path,) = [pathlib.Path(f) for f in d["files"]]
    run_md = read_info(path).metadata[ch.METADATA_RUN]
    recorded = json.loads(run_md["config_json"])
    assert recorded["throw_preset"] == "wide"
    assert recorded["throw"]["radius_m"] == 0.05  # the explicit override
    assert recorded["throw"]["hspeed_max_mps"] == 0.6  # from the "wide" preset
    assert recorded["episode"]["timeout_s"] == 4.0
    assert recorded["pokes"]["rate_hz"] == 0.5  # --pokes
    assert recorded["frames"] is False  # --no-frames
    assert recorded["physics"]["restitution"] == 0.7  # untouched default
    assert json.loads(run_md["thresholds_json"])["thresholds"]["k2_m"] == 0.07
    # the thresholds in force are the ones recorded on the mode channel
    modes = [m for m in iter_decoded(path, [ch.CONTROLLER_MODE])]
    assert modes and all(m.scalars["k2_m"] == 0.07 for m in modes)
    # every episode ends within the overridden timeout (plus the success hold)
    for e in read_info(path).episodes:
        assert (e.end_t_ns - e.start_t_ns) / 1e9 <= 4.0 + 1e-6


# ---------------------------------------------------------------------------------------
# 5. recordings are valid MCAP for other tools


@pytest.fixture(scope="module")
def full_recording(tmp_path_factory):
    """One short episode with frames (JPEG) and pokes, under the default deployment file (so that
    /controller/behaviour is there too), so that every channel is present."""
    base = tmp_path_factory.mktemp("full")
    cfg = base / "short.toml"
    cfg.write_text("[episode]\ntimeout_s = 3.0\n")
    out = base / "rec"
    rc = main(["simulate", "--episodes", "1", "--seed", "7", "--out", str(out), "--pokes", "3", "--config", str(cfg),
               "--deployment", "fixtures/deployment_default.json", "--quiet"])
    assert rc == 0
    (path,) = out.glob("*.mcap")
    return path


def test_embedded_schemas_alone_decode_every_channel(full_recording):
    import cv2

    info = read_info(full_recording)
    assert {c.topic for c in info.channels} == set(ch.CHANNELS)
    msgs: dict[str, list] = {}
    samples: dict[str, int] = {}
    for _schema, channel, message, decoded in embedded_schema_messages(full_recording):
        msgs.setdefault(channel.topic, []).append((message.log_time, decoded))
        n = len(decoded.t_ns) if ch.CHANNELS[channel.topic].kind == ch.KIND_BATCH else 1
        samples[channel.topic] = samples.get(channel.topic, 0) + n
    assert set(msgs) == set(ch.CHANNELS)
    for c in info.channels:
        assert len(msgs[c.topic]) == c.message_count, c.topic
        assert samples[c.topic] == c.sample_count, c.topic

    def col(topic, name):
        return np.concatenate([np.asarray(list(getattr(m, name))) for _, m in msgs[topic]])

    z = col(ch.TRUTH_STATE, "z_m")
    # above the floor; pokes plus paddle hits can send the ball higher than a throw (<= 1.2 m)
    assert np.all(np.isfinite(z)) and np.all((z >= -0.8 - 1e-9) & (z <= 5.0))
    t = col(ch.TRUTH_STATE, "t_ns").astype(np.int64)
    assert np.all(np.diff(t) > 0)
    # between impacts, pokes and contact the truth is ballistic: vz drops at g, vx, vy constant
    events = np.array([m.t_ns for topic in (ch.TRUTH_IMPACTS, ch.TRUTH_POKES) for _, m in msgs[topic]], np.int64)
    contact = col(ch.TRUTH_STATE, "contact").astype(bool)
    free = np.array([i for i in range(len(t) - 1) if not (contact[i] or contact[i + 1])
                     and not ((events >= t[i] - 1) & (events <= t[i + 1] + 1)).any()])
    assert len(free) > len(t) // 2
    dt = (t[free + 1] - t[free]) / 1e9
    for name, acc in (("vz_mps", -9.81), ("vx_mps", 0.0), ("vy_mps", 0.0)):
        v = col(ch.TRUTH_STATE, name)
        assert np.allclose((v[free + 1] - v[free]) / dt, acc, atol=1e-3), name
    valid = col(ch.OBSERVER_STATE, "valid").astype(bool)
    assert len(col(ch.OBSERVER_STATE, "var_diag")) == 6 * len(valid)
    oz = col(ch.OBSERVER_STATE, "z_m")[valid]
    assert oz.size and np.all((oz > -1.0) & (oz < 2.5))
    modes = col(ch.CONTROLLER_MODE, "mode")
    assert modes.size and np.all((modes >= 0) & (modes <= 3))
    for _, m in msgs[ch.CONTROLLER_MODE]:
        assert (m.k1_jpkg, m.k2_m, m.k3_mps, m.k4_jpkg) == (1.5, 0.06, 0.25, 9.0)
    behaviours = col(ch.CONTROLLER_BEHAVIOUR, "mode")  # palm, catch, juggle, hold
    assert np.array_equal(col(ch.CONTROLLER_BEHAVIOUR, "t_ns"), col(ch.CONTROLLER_MODE, "t_ns"))
    assert np.array_equal(np.array(["juggle", "catch", "palm", "hold"])[modes],
                          np.array(["palm", "catch", "juggle", "hold"])[behaviours])
    for cam in ch.CAMERAS:
        found = col(ch.blobs_topic(cam), "found").astype(bool)
        u, v = col(ch.blobs_topic(cam), "u_px")[found], col(ch.blobs_topic(cam), "v_px")[found]
        assert found.any() and np.all((u >= 0) & (u < 320) & (v >= 0) & (v < 240))
        assert all(m.camera == cam for _, m in msgs[ch.blobs_topic(cam)])
        ((_, cal),) = msgs[ch.calibration_topic(cam)]
        assert (cal.width, cal.height, cal.frame_id) == (320, 240, f"camera_{cam}")
        assert len(cal.K) == 9 and len(cal.P) == 12
        frames = msgs[ch.image_topic(cam)]
        for t, img in frames[:: max(1, len(frames) // 5)]:
            assert img.format == "jpeg" and img.frame_id == f"camera_{cam}"
            assert img.timestamp.seconds * 1_000_000_000 + img.timestamp.nanos == t
            pix = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
            assert pix is not None and pix.shape[:2] == (240, 320)
    for _, p in msgs[ch.ROBOT_PADDLE]:
        q = p.rotation
        assert (p.parent_frame_id, p.child_frame_id) == (ch.PADDLE_PARENT_FRAME, ch.PADDLE_CHILD_FRAME)
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, abs_tol=1e-6)
    for _, e in msgs[ch.MIC_IMPACTS]:
        assert e.amplitude >= 0
    for _, pk in msgs[ch.TRUTH_POKES]:
        assert 0 < math.sqrt(pk.dvx_mps ** 2 + pk.dvy_mps ** 2 + pk.dvz_mps ** 2) <= 0.6 + 1e-9
    kinds = [m.kind for _, m in msgs[ch.EPISODE]]
    assert kinds == [ch.EPISODE_MARKER_START, ch.EPISODE_MARKER_END]
    end = msgs[ch.EPISODE][1][1]
    assert ch.OUTCOME_NAMES[end.outcome] == info.episodes[0].outcome
    phi = col(ch.ROBOT_JOINTS, "phi_rad")
    assert np.all(np.isfinite(phi)) and np.all(np.abs(phi) <= math.pi / 2 + 1e-6)
    # the embedded-schema decode agrees with our own reader
    ours = np.concatenate([m.data["z_m"] for m in iter_decoded(full_recording, [ch.TRUTH_STATE])])
    assert np.array_equal(ours, z)


def test_rerun_mcap_convert_shows_both_cameras(full_recording, tmp_path):
    if not RERUN.exists() and shutil.which("rerun") is None:
        pytest.skip(f"rerun CLI not installed (looked for {RERUN} and rerun on PATH)")
    exe = str(RERUN) if RERUN.exists() else shutil.which("rerun")
    rrd = tmp_path / "out.rrd"
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "cfg"), XDG_DATA_HOME=str(tmp_path / "data"))
    r = subprocess.run([exe, "mcap", "convert", str(full_recording), "-o", str(rrd)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert rrd.stat().st_size > 0
    info = read_info(full_recording)
    images = _rerun_images(rrd)
    for cam in ch.CAMERAS:
        payloads = images.get(ch.image_topic(cam), [])
        assert len(payloads) == info.channel(ch.image_topic(cam)).message_count > 0, (cam, sorted(images))
        assert payloads[0][:2] == b"\xff\xd8"  # JPEG
    stats = subprocess.run([exe, "rrd", "stats", str(rrd)], capture_output=True, text=True, env=env, timeout=120)
    if stats.returncode == 0:
        for topic in ch.CHANNELS:
            assert topic in stats.stdout, topic


# ---------------------------------------------------------------------------------------
# 6. dpp info


def test_info_json_and_errors(tmp_path, capsys):
    d = simulate(capsys, tmp_path / "o", "--no-frames", episodes=2, seed=3)
    (path,) = d["files"]
    rc, out, err = run(capsys, "info", path, "--json")
    assert rc == 0, err
    j = json.loads(out)
    assert j["path"] == path and j["complete"] is True
    topics = {c["topic"]: c for c in j["channels"]}
    assert {ch.EPISODE, ch.OBSERVER_STATE, ch.CONTROLLER_MODE, ch.TRUTH_STATE} <= set(topics)
    info = read_info(path)
    for c in info.channels:
        assert topics[c.topic]["message_count"] == c.message_count
        assert topics[c.topic]["sample_count"] == c.sample_count
    assert [e["episode"] for e in j["episodes"]] == [0, 1]
    outcomes = [e["outcome"] for e in j["episodes"]]
    assert sorted(outcomes) == sorted(k for k, n in d["outcomes"].items() for _ in range(n))
    assert j["metadata"][ch.METADATA_RUN]["seed"] == "3"

    rc, out, err = run(capsys, "info", path)
    assert rc == 0 and path in out and ch.OBSERVER_STATE in out and "episodes   2" in out

    missing = tmp_path / "missing.mcap"
    rc, out, err = run(capsys, "info", str(missing))
    assert rc == 1 and str(missing) in err and out == ""
    text = tmp_path / "notes.txt"
    text.write_text("just some text, not a recording\n" * 10)
    rc, out, err = run(capsys, "info", str(text))
    assert rc == 1 and str(text) in err and "MCAP" in err and out == ""
    assert "Traceback" not in err


# ---------------------------------------------------------------------------------------
# 7. help


def _help(capsys, *argv: str) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_help_mentions_every_flag(capsys):
    top = _help(capsys)
    assert "simulate" in top and "info" in top and "--version" in top
    sim = _help(capsys, "simulate")
    flags = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", sim))
    want = {"--episodes", "--seed", "--out", "--config", "--thresholds", "--pokes", "--no-frames", "--workers",
            "--json", "--per-file", "--quiet", "--executor", "--ray-address"}
    assert want <= flags, want - flags
    info = _help(capsys, "info")
    assert "--json" in info and "file" in info
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("dpp ")
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--seed", "1"])  # --episodes and --out missing
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--episodes" in err and "--out" in err
