"""Simulator configuration (pipeline.params): TOML overrides with key, type and range
validation, presets, cross-field checks and the JSON round trip stored in recordings."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ingest.stages.simulate import config_from_json, config_json
from pipeline import params
from pipeline.errors import ConfigError
from pipeline.params import THROW_PRESETS, SimConfig, config_from_dict, config_from_toml

GROUPS = {f.name: f.default for f in dataclasses.fields(SimConfig) if hasattr(f.default, "_fields")}
RANGED = sorted((g, k, lo, hi) for g, keys in params._RANGES.items() for k, (lo, hi) in keys.items())


def toml_number(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def test_defaults_are_valid_and_within_ranges():
    cfg = SimConfig()
    assert config_from_dict({}) == cfg
    assert config_from_toml("") == cfg
    for group, key, lo, hi in RANGED:
        assert key in GROUPS[group]._fields, f"_RANGES names {group}.{key}, which is not a parameter"
        v = getattr(getattr(cfg, group), key)
        assert lo <= v <= hi, f"default {group}.{key} = {v} outside its allowed [{lo}, {hi}]"
    for preset, throw in THROW_PRESETS.items():
        for key, v in throw._asdict().items():
            lo, hi = params._RANGES["throw"][key]
            assert lo <= v <= hi, (preset, key, v)
    params.validate_config(cfg)


@pytest.mark.parametrize("text", [
    "",
    'throw_preset = "wide"\n',
    'throw_preset = "wide"\nframes = false\nframe_encoding = "png"\njpeg_quality = 75\n'
    "[throw]\nradius_m = 0.05\n[physics]\nrestitution = 0.6\n[pokes]\nrate_hz = 2\n",
])
def test_json_round_trip(text):
    cfg = config_from_toml(text)
    assert config_from_json(config_json(cfg)) == cfg
    assert config_json(config_from_json(config_json(cfg))) == config_json(cfg)  # stable text


def test_overrides_and_presets():
    cfg = config_from_toml("[physics]\nrestitution = 1\n[cameras]\ndrop_prob = 0.25\n")
    assert cfg.physics.restitution == 1.0 and isinstance(cfg.physics.restitution, float)  # TOML int -> float
    assert cfg.cameras.drop_prob == 0.25
    assert cfg.physics._replace(restitution=0.7) == SimConfig().physics  # nothing else changed
    assert cfg.cameras._replace(drop_prob=0.01) == SimConfig().cameras

    wide = config_from_toml('throw_preset = "wide"\n')
    assert wide.throw == THROW_PRESETS["wide"] and wide.throw_preset == "wide"
    both = config_from_toml('throw_preset = "wide"\n[throw]\nradius_m = 0.05\n')
    assert both.throw == THROW_PRESETS["wide"]._replace(radius_m=0.05)
    only = config_from_toml("[throw]\nradius_m = 0.05\n")
    assert only.throw == THROW_PRESETS["default"]._replace(radius_m=0.05) and only.throw_preset == "default"
    scal = config_from_toml('frames = false\nframe_encoding = "raw"\njpeg_quality = 1\n')
    assert (scal.frames, scal.frame_encoding, scal.jpeg_quality) == (False, "raw", 1)


@pytest.mark.parametrize("group,key,lo,hi", RANGED)
def test_range_bounds(group, key, lo, hi):
    """Both ends are allowed (unless a cross-field rule objects, naming the key); just
    outside either end is refused naming the key, the value and the range."""
    for v in (lo, hi):
        try:
            cfg = config_from_toml(f"[{group}]\n{key} = {toml_number(v)}\n")
        except ConfigError as exc:
            assert f"{group}.{key}" in str(exc), str(exc)  # a cross-field rule, naming the key
        else:
            assert getattr(getattr(cfg, group), key) == float(v)
    for v in (lo - max(1e-6, abs(lo) * 1e-3), hi + max(1e-6, abs(hi) * 1e-3)):
        with pytest.raises(ConfigError) as exc:
            config_from_toml(f"[{group}]\n{key} = {toml_number(v)}\n", source="rig.toml")
        msg = str(exc.value)
        assert msg.startswith("rig.toml: ")
        assert f"{group}.{key}" in msg and "out of range" in msg and f"[{lo}, {hi}]" in msg, msg


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_in_range_value_is_taken_as_is(data):
    group, key, lo, hi = data.draw(st.sampled_from(RANGED))
    v = data.draw(st.floats(lo, hi, allow_nan=False))
    try:
        cfg = config_from_dict({group: {key: v}})
    except ConfigError as exc:
        assert f"{group}.{key}" in str(exc)  # cross-field rule
    else:
        assert getattr(getattr(cfg, group), key) == v
        assert config_from_json(config_json(cfg)) == cfg


@pytest.mark.parametrize("literal,shown", [
    ('"0.5"', "'0.5'"), ("true", "True"), ("[0.5]", "[0.5]"), ("{ a = 1 }", "{'a': 1}"),
    ("1979-05-27", "1979"),
])
def test_wrong_types_are_refused(literal, shown):
    with pytest.raises(ConfigError) as exc:
        config_from_toml(f"[physics]\nrestitution = {literal}\n", source="c.toml")
    msg = str(exc.value)
    assert "physics.restitution" in msg and "expected a number" in msg and shown in msg, msg


@pytest.mark.parametrize("literal", ["nan", "inf", "-inf"])
def test_non_finite_numbers_are_refused(literal):
    with pytest.raises(ConfigError, match=r"physics\.gravity_mps2.*finite"):
        config_from_toml(f"[physics]\ngravity_mps2 = {literal}\n")


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_unknown_key_in_each_group_lists_the_allowed_keys(group):
    with pytest.raises(ConfigError) as exc:
        config_from_toml(f"[{group}]\nnot_a_key = 1\n")
    msg = str(exc.value)
    assert f"{group}.not_a_key" in msg and "unknown" in msg
    for key in GROUPS[group]._fields:
        assert key in msg, (key, msg)


def test_unknown_top_level_key_and_section():
    for text in ("nosuch = 1\n", "[nosuch]\nx = 1\n", "[physics.sub]\nx = 1\n"):
        with pytest.raises(ConfigError) as exc:
            config_from_toml(text)
        msg = str(exc.value)
        if "physics.sub" in text:
            assert "physics.sub" in msg and "unknown" in msg, msg
        else:
            assert "'nosuch'" in msg and "unknown" in msg
            for name in (*GROUPS, "throw_preset", "frames", "frame_encoding", "jpeg_quality"):
                assert name in msg, (name, msg)
    with pytest.raises(ConfigError, match=r"\[physics\].*expected a table"):
        config_from_toml("physics = 1\n")


@pytest.mark.parametrize("text,needles", [
    ('throw_preset = "huge"\n', ["throw_preset", "'huge'", "default", "wide"]),
    ("throw_preset = 1\n", ["throw_preset", "expected str", "1"]),
    ('frames = "yes"\n', ["frames", "expected bool", "'yes'"]),
    ('frame_encoding = "gif"\n', ["frame_encoding", "'gif'", "raw", "png", "jpeg"]),
    ("jpeg_quality = 101\n", ["jpeg_quality", "101", "[1, 100]"]),
    ("jpeg_quality = 90.0\n", ["jpeg_quality", "expected int", "90.0"]),
    ("jpeg_quality = true\n", ["jpeg_quality", "expected int", "True"]),
])
def test_scalar_settings_are_validated(text, needles):
    with pytest.raises(ConfigError) as exc:
        config_from_toml(text)
    for needle in needles:
        assert needle in str(exc.value), (needle, str(exc.value))


@pytest.mark.parametrize("text,needles", [
    ("[robot]\nblade_s_min_m = 1.0\nblade_s_max_m = 0.5\n", ["blade_s_min_m", "1.0", "blade_s_max_m", "0.5"]),
    ("[throw]\nheight_min_m = 2.0\nheight_max_m = 1.0\n", ["height_min_m", "2.0", "height_max_m", "1.0"]),
    ("[throw]\nvz_min_mps = 1.0\nvz_max_mps = 0.0\n", ["vz_min_mps", "1.0", "vz_max_mps", "0.0"]),
    ("[pokes]\nelevation_min_deg = 80\nelevation_max_deg = 10\n", ["elevation_min_deg", "80", "elevation_max_deg"]),
])
def test_cross_field_rules(text, needles):
    with pytest.raises(ConfigError) as exc:
        config_from_toml(text, source="x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ")
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_invalid_toml_names_the_source_and_position():
    with pytest.raises(ConfigError) as exc:
        config_from_toml("[physics\nrestitution = 0.5\n", source="broken.toml")
    msg = str(exc.value)
    assert msg.startswith("broken.toml: not valid TOML") and "line 1" in msg
    with pytest.raises(ConfigError, match="not valid TOML"):
        config_from_toml("[physics]\nrestitution = 0.5\nrestitution = 0.6\n")  # duplicate key


@pytest.mark.parametrize("preset", ["huge", ["wide"], 3])
def test_bad_preset_is_a_config_error_whatever_the_key_order(preset):
    """config_from_dict takes any mapping (JSON from recordings is key-sorted, so "throw"
    comes before "throw_preset"): a bad preset must be a ConfigError, not a KeyError."""
    with pytest.raises(ConfigError, match="throw_preset"):
        config_from_dict({"throw": {"radius_m": 0.1}, "throw_preset": preset})


def test_a_recorded_configuration_with_a_once_valid_value_still_reads():
    """Review F1.4: aa7a750 narrowed contact_release_frames to 3-8; runs recorded with
    fixtures/sim_contain.toml between 7f64acc and aa7a750 hold 2, and reading their recorded
    configuration (ingest.stages.runner.run_config) refused them. A recorded configuration
    is read with the ranges it was made under; a new one keeps the narrower range, and its
    error says why and that recordings still read."""
    from ingest.stages.runner import run_config

    old = '{"observer": {"contact_release_frames": 2.0, "contact_release_sigmas": 2.5}}'
    cfg = config_from_json(old, recorded=True)
    assert (cfg.observer.contact_release_frames, cfg.observer.contact_release_sigmas) == (2.0, 2.5)
    assert config_from_json(config_json(cfg), recorded=True) == cfg
    got, note = run_config({"run_id": "r0", "config_json": old})
    assert got == cfg and note == "recorded configuration"
    with pytest.raises(ConfigError) as exc:
        config_from_dict({"observer": {"contact_release_sigmas": 2.5, "contact_release_frames": 2}})
    msg = str(exc.value)
    assert "observer.contact_release_frames" in msg and "allowed [3, 8]" in msg and "recorded" in msg, msg
    for bad in (1, 9, 2.5):   # outside what was ever allowed, or not whole: refused on reading too
        with pytest.raises(ConfigError, match="contact_release_frames"):
            config_from_dict({"observer": {"contact_release_frames": bad}}, recorded=True)
    from ingest.stages.runner import StageError

    with pytest.raises(StageError, match="contact_release_frames"):
        run_config({"run_id": "r1", "config_json": '{"observer": {"contact_release_frames": 1}}'})
