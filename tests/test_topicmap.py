"""The topic map's checker (ingest.ros2.topicmap over ingest.ros2.mapspec): the example
map parses, and every kind of bad value is refused with a ConfigError that names the
file, the key, what was expected and what was given. No bag needed: fast."""

from __future__ import annotations

import pathlib

import pytest

from ingest.ros2.topicmap import parse_map, with_run_files
from pipeline.errors import ConfigError

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLE = (ROOT / "fixtures" / "ros2_map.toml").read_text(encoding="utf-8")


def edited(old: str, new: str) -> str:
    assert old in EXAMPLE, old
    return EXAMPLE.replace(old, new, 1)


def test_the_example_map_parses_into_roles_and_times():
    m = parse_map(EXAMPLE, "m.toml", base=str(ROOT / "fixtures"))
    assert m.source == "sim" and m.from_bag and m.default_time == "header"
    assert m.roles["/joint_states"] == (("joints", "joints.topic"),)
    assert m.cameras["left"].image == "/camera/left/image_raw" and m.joint_names == ("phi", "theta", "psi")
    assert m.paddle == ("/tf", "world", "paddle") and m.episodes_source == "topic"
    assert m.time_of("/tf") == ("header", 0)
    offset = parse_map(edited('world_frame = "world"', 'world_frame = "world"\n[time.topics."/mic"]\n'
                              'source = "log"\noffset_s = -0.004'), "m.toml")
    assert offset.time_of("/mic") == ("log", -4_000_000)


@pytest.mark.parametrize("old, new, message", [
    ("from_bag = true", "from_bag = 1", "m.toml: key 'run.from_bag': expected true or false, got 1"),
    ('default = "header"', 'default = "wall"', "key 'time.default': expected one of 'header', 'log', got 'wall'"),
    ('topic = "/joint_states"', 'topic = "joint_states"',
     "key 'joints.topic': expected a topic name starting with '/', got 'joint_states'"),
    ('names = ["phi", "theta", "psi"]', 'names = ["phi", "phi", "psi"]',
     "key 'joints.names': expected a list of 3 distinct joint names (phi, theta, psi), got ['phi', 'phi', 'psi']"),
    ('source = "tf_static"', 'source = "map"', "key 'cameras.left.rotation' is missing (extrinsics.source = 'map')"),
    ('field = "amplitude"', 'field = "a-b"', "key 'microphone.field': expected a field name or dotted path"),
    ('source = "topic"        #', 'source = "times"\ntimes = [[2.0, 1.0]]  #',
     "key 'episodes.times': expected a non-empty list of [start_s, end_s] pairs"),
    ('source = "topic"        #', 'source = "gaps"\ngap_s = 0.0\ngaps_on = "/joint_states"  #',
     "key 'episodes.gap_s': expected a number in [0.001, 1e+06], got 0.0"),
    ('source = "topic"        #', 'source = "gaps"\ngaps_on = "/elsewhere"  #',
     "key 'episodes.gaps_on': expected a topic the map names elsewhere"),
    ("version = 1", "version = 2", "key 'version': expected 1 (the topic map format version), got 2"),
    ("version = 1", "version = 1\ncolour = 3", "key 'colour' is unknown; allowed top-level keys"),
    ('child = "paddle"', 'child = "paddle"\ncolour = 3', "key 'paddle.colour' is unknown; allowed keys in [paddle]"),
    ('left = "/dpp/camera/left/blobs"', 'left = "/joint_states"',
     "topic /joint_states is named by more than one key (joints.topic, blobs.left)"),
    ('[cameras.right]', '[cameras.middle]\nimage = "/a"\ninfo = "/b"\n[cameras.right]',
     "key 'cameras.middle' is unknown; the cameras are 'left' and 'right'"),
    ('from_bag = true', 'config = "no-such.toml"', "key 'run.config': cannot read"),
])
def test_bad_values_are_refused_naming_file_key_expected_and_given(old, new, message):
    with pytest.raises(ConfigError) as err:
        parse_map(edited(old, new), "m.toml", base=str(ROOT / "fixtures"))
    assert str(err.value).startswith("m.toml: ") and message in str(err.value)


def test_run_files_from_the_command_line_change_the_map_digest(tmp_path):
    m = parse_map(EXAMPLE, "m.toml")
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[physics]\nrestitution = 0.7\n")
    with_cfg = with_run_files(m, config=str(cfg))
    assert with_cfg.sha256 != m.sha256 and '"restitution": 0.7' in with_cfg.config_json
    assert with_run_files(m) is m
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(ConfigError, match="bad.json"):
        with_run_files(m, thresholds=str(bad))
