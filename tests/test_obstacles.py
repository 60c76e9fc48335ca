"""Workspace obstacles: config validation, the ball's exact first contact against closed
forms, no penetration over thousands of random flights, paddle intersection, occlusion of
the cameras exactly when the line of sight is blocked, and a run without a workspace
unchanged."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpp.resources import WORKSPACES, default_text
from pipeline import camera as cam
from pipeline.errors import ConfigError
from pipeline.obstacles import (CONTACT_TOL_M, boxes_occlude, first_contact, paddle_hits, rect_hits_box,
                                segment_hits_box)
from pipeline.params import SimConfig, Thresholds, config_from_dict, config_from_toml
from pipeline.robot import blade_axes
from pipeline.segments import concat
from pipeline.simulator import EpisodeRunner
from pipeline.workspace import Box, Workspace

G = 9.81
R = 0.02


def _dist(p, b):
    """Independent (numpy) distance from points p (n, 3) to the box row b."""
    lo, hi = np.asarray(b[:3]), np.asarray(b[3:])
    d = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return np.linalg.norm(d, axis=-1)


def _flight(p0, v0, t):
    t = np.asarray(t)[:, None]
    p = p0 + v0 * t
    p[:, 2] -= 0.5 * G * t[:, 0] ** 2
    return p


# --- config ---------------------------------------------------------------------------

def test_default_config_has_no_workspace_and_round_trips():
    assert "workspace" not in SimConfig().to_dict()
    assert config_from_dict({"workspace": {"boxes": []}}).to_dict() == SimConfig().to_dict()
    cfg = config_from_toml(default_text(WORKSPACES["window"]), "window.toml")
    assert cfg.workspace.names() == ("sill", "lintel")
    again = config_from_dict(cfg.to_dict())
    assert again == cfg
    assert cfg.workspace.array().shape == (2, 6)


@pytest.mark.parametrize("ws, words", [
    ({"boxes": [{"name": "a", "min_m": [0, 0, 0], "max_m": [1, 1]}]},
     ["workspace.boxes[0].max_m", "list of 3", "[1, 1]"]),
    ({"boxes": [{"name": "a", "min_m": [0, 0, 0], "max_m": [1, -1, 1]}]},
     ["workspace.boxes[0].max_m", "max_m.y > min_m.y", "-1"]),
    ({"boxes": [{"name": "a", "min_m": [0, 0, 0]}]}, ["workspace.boxes[0].max_m", "missing"]),
    ({"boxes": [{"name": "a", "min_m": [0, 0, 0], "max_m": [1, 1, 1], "colour": 3}]},
     ["workspace.boxes[0].colour", "unknown", "name, min_m, max_m"]),
    ({"boxes": [{"name": "A b", "min_m": [0, 0, 0], "max_m": [1, 1, 1]}]}, ["workspace.boxes[0].name", "'A b'"]),
    ({"boxes": [{"name": "a", "min_m": [0, 0, 0], "max_m": [1, 1, 1]},
                {"name": "a", "min_m": [2, 0, 0], "max_m": [3, 1, 1]}]}, ["workspace.boxes[1].name", "unique"]),
    ({"boxes": [{"name": "a", "min_m": [0, 0, "x"], "max_m": [1, 1, 1]}]}, ["workspace.boxes[0].min_m", "'x'"]),
    ({"cylinders": []}, ["workspace.cylinders", "unknown", "boxes"]),
    ({"boxes": {"name": "a"}}, ["workspace.boxes", "list of tables"]),
])
def test_workspace_errors_name_key_expected_actual(ws, words):
    with pytest.raises(ConfigError) as exc:
        config_from_dict({"workspace": ws})
    for w in words:
        assert w in str(exc.value)


def test_toml_error_names_the_file():
    with pytest.raises(ConfigError, match=r"ws\.toml: config key 'workspace.boxes\[0\].min_m'"):
        config_from_toml('[[workspace.boxes]]\nname = "a"\nmin_m = 3\nmax_m = [1, 1, 1]\n', "ws.toml")


# --- the ball's first contact against closed forms ------------------------------------

def test_horizontal_throw_hits_a_face_at_the_analytic_time_and_point():
    box = np.array([[0.5, -0.3, 0.0, 0.6, 0.3, 2.0]])
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.1, 0.5])
    tau, k = first_contact(p0, v0, 0.4, G, R, box)
    t_exact = (0.5 - R) / 2.0  # the ball surface reaches the face x = 0.5
    assert k == 0
    assert tau == pytest.approx(t_exact, abs=CONTACT_TOL_M / 2.0 + 1e-12)
    hit = _flight(p0, v0, [tau])[0]
    assert hit[0] == pytest.approx(0.5 - R, abs=2e-9)
    assert hit[1] == pytest.approx(0.1 * t_exact, abs=1e-9)
    assert hit[2] == pytest.approx(1.0 + 0.5 * t_exact - 0.5 * G * t_exact ** 2, abs=1e-9)


def test_falling_ball_hits_the_top_face_at_the_root_of_the_parabola():
    box = np.array([[-0.5, -0.5, 0.0, 0.5, 0.5, 0.3]])
    z0, vz = 1.0, 0.7
    p0, v0 = np.array([0.1, 0.0, z0]), np.array([0.05, 0.0, vz])
    tau, k = first_contact(p0, v0, 1.0, G, R, box)
    # z0 + vz t - g t^2 / 2 = 0.3 + R, the later (falling) root
    a, b, c = -0.5 * G, vz, z0 - 0.3 - R
    t_exact = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert k == 0 and tau == pytest.approx(t_exact, abs=1e-9)


def test_corner_contact_is_rounded():
    """A ball aimed at the corner along the diagonal touches the corner point at distance r
    (the sphere's Minkowski sum rounds the corner), later than an inflated box would say."""
    box = np.array([[1.0, 1.0, 1.0, 2.0, 2.0, 2.0]])
    u = np.ones(3) / math.sqrt(3.0)
    p0, speed = np.zeros(3), 3.0
    tau, k = first_contact(p0, speed * u, 1.0, 0.0, R, box)
    t_round = (math.sqrt(3.0) - R) / speed  # |p(t) - corner| = r
    t_inflated = (1.0 - R) * math.sqrt(3.0) / speed  # would be the entry into the inflated box
    assert k == 0 and tau == pytest.approx(t_round, abs=1e-9)
    assert tau - t_inflated == pytest.approx(R * (math.sqrt(3.0) - 1.0) / speed, abs=1e-9)


def test_first_of_several_boxes_and_a_miss():
    boxes = np.array([[3.0, -1, -1, 3.1, 1, 1], [1.0, -1, -1, 1.1, 1, 1], [0.3, 0.5, -1, 0.4, 1.0, 1.0]])
    tau, k = first_contact(np.zeros(3), np.array([4.0, 0, 0]), 1.0, 0.0, R, boxes)
    assert k == 1 and tau == pytest.approx((1.0 - R) / 4.0, abs=1e-9)
    assert first_contact(np.zeros(3), np.array([0.0, -4.0, 0]), 1.0, 0.0, R, boxes) == (-1.0, -1)
    assert first_contact(np.zeros(3), np.array([4.0, 0, 0]), 0.1, 0.0, R, boxes) == (-1.0, -1)  # not yet


@settings(max_examples=3000, deadline=None, derandomize=True)
@given(p=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       v=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
       c=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       h=st.lists(st.floats(0.005, 0.5), min_size=3, max_size=3),
       T=st.floats(0.001, 0.3))
def test_no_flight_penetrates_a_box(p, v, c, h, T):
    """Thousands of random flights: before the contact found no sample of the flight is
    inside the inflated box, and at it the gap is zero (within 1 nm); with no contact
    found, no sample over the whole flight is inside."""
    p, v, c, h = map(np.array, (p, v, c, h))
    box = np.concatenate([c - h, c + h])[None, :]
    if _dist(p[None, :], box[0])[0] <= R + 1e-6:
        return  # starts touching: not a flight towards the box
    tau, k = first_contact(p, v, T, G, R, box)
    end = tau if tau >= 0 else T
    ts = np.linspace(0.0, end, 2001)
    gaps = _dist(_flight(p, v, ts), box[0]) - R
    assert gaps[:-1].min() > -1e-9
    if tau >= 0:
        assert k == 0 and abs(gaps[-1]) <= 1.1 * CONTACT_TOL_M
    else:
        assert gaps[-1] > -1e-9


# --- the simulator: hit_obstacle, paddle_collision, no penetration of the truth --------

def _cfg(boxes, **kw):
    return dataclasses.replace(SimConfig(), frames=False, workspace=Workspace(tuple(boxes)), **kw)


def _run(cfg, initial=None, seed=0, perfect=True, **kw):
    calib = cam.default_stereo(cfg.cameras)
    r = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([seed, 0]), initial=initial,
                      perfect_sensing=perfect, **kw)
    segs = list(r.segments())
    return r.result(), segs


def test_episode_ends_with_hit_obstacle_at_the_exact_time_and_point():
    """A ball thrown behind the robot's base (out of the paddle's reach) at a wall."""
    wall = Box("wall", (-0.7, -1.0, -0.8), (-0.6, 1.0, 2.0))
    p0, v0 = np.array([-0.1, 0.0, 1.0]), np.array([-2.0, 0.3, 1.0])
    res, segs = _run(_cfg([wall]), initial=np.concatenate([p0, v0]))
    t_exact = (0.6 - 0.1 - R) / 2.0
    assert res.outcome == "hit_obstacle" and res.obstacle == "wall"
    assert res.obstacle_t_s == pytest.approx(t_exact, abs=1e-9)
    want = _flight(p0, v0, [t_exact])[0]
    np.testing.assert_allclose(res.obstacle_pos_m, want, atol=2e-9)
    assert res.duration_s == pytest.approx(math.ceil(t_exact / 0.001) * 0.001)  # ends with the tick
    truth = concat(segs, "truth")
    assert np.all(_dist(truth["pos_m"], wall.min_m + wall.max_m) - R > -1e-9)


@pytest.mark.parametrize("name", sorted(WORKSPACES))
def test_no_truth_sample_penetrates_the_example_workspaces(name):
    """Throws under the live controller (observer, not the truth) in each example
    workspace: no truth sample of a flying ball is inside any box inflated by the ball
    radius (1 nm); a ball on the blade is tested at tick ends, so it may be inside by at
    most what it rolls in one tick."""
    cfg = config_from_toml(default_text(WORKSPACES[name]), name)
    cfg = dataclasses.replace(cfg, episode=cfg.episode._replace(timeout_s=6.0))
    boxes = cfg.workspace.array()
    outcomes = []
    n = 0
    for seed in range(12):
        res, segs = _run(cfg, seed=seed, perfect=False)
        outcomes.append(res.outcome)
        truth = concat(segs, "truth")
        n += len(truth)
        gaps = np.min([_dist(truth["pos_m"], b) for b in boxes], axis=0) - R
        flying = ~truth["contact"]
        assert gaps[flying].min() > -1e-9
        if np.any(~flying):
            speed = np.linalg.norm(truth["vel_mps"][~flying], axis=1)
            assert np.all(gaps[~flying] > -speed * 0.001 - 1e-9)
    assert n > 1000


def test_paddle_collision_names_the_box():
    """The level blade at home (z = 0) meets a box reaching 1 cm below its plane in the
    first tick; 1 cm above it (the ball dropped out of reach, the paddle held at home) not."""
    ball = np.array([0.0, -0.5, 1.0, 0.0, 0.0, 0.0])
    res, _ = _run(_cfg([Box("far", (3, 3, 3), (4, 4, 4)), Box("low-door", (0.5, -0.05, -0.01), (0.7, 0.05, 0.5))]),
                  initial=ball)
    assert (res.outcome, res.obstacle, res.duration_s) == ("paddle_collision", "low-door", 0.001)
    res, _ = _run(_cfg([Box("low-door", (0.5, -0.05, 0.01), (0.7, 0.05, 0.5))]), initial=ball)
    assert res.outcome == "dropped" and res.obstacle == ""


def test_paddle_model_blade_rectangle_and_arm_link():
    W = np.zeros((8, 3))
    a, lat, _n = blade_axes(0.0, 0.0, 0.0)  # blade along x in the plane z = 0, s in [0.35, 1]
    def hits(b):
        return paddle_hits(a, lat, 0.35, 1.0, 0.1, np.array([b], float), W) >= 0
    assert hits([0.9, 0.09, -0.01, 1.2, 0.2, 0.01])       # over the blade's far corner
    assert not hits([1.001, -0.1, -0.01, 1.2, 0.1, 0.01])  # just beyond its tip
    assert not hits([0.5, 0.101, -0.01, 0.6, 0.2, 0.01])   # just beside it
    assert not hits([0.5, -0.1, 0.0001, 0.6, 0.1, 0.1])    # just above it
    assert hits([0.1, -0.01, -0.01, 0.2, 0.01, 0.01])      # around the arm link
    assert not hits([0.1, 0.02, -0.01, 0.2, 0.03, 0.01])   # beside the link (a segment, no width)
    # a tilted blade (theta, psi) against boxes sampled independently: a box holds a sampled
    # blade point => collision; a box far (> 1 cm) from every sampled point => none
    rng = np.random.default_rng(5)
    for _ in range(300):
        q = rng.uniform([-1.5, -0.7, -0.5], [1.5, 0.7, 0.5])
        a, lat, _n = blade_axes(*q)
        s, w = np.meshgrid(np.linspace(0.35, 1.0, 66), np.linspace(-0.1, 0.1, 21))
        pts = s.reshape(-1, 1) * a + w.reshape(-1, 1) * lat
        c, h = rng.uniform(-1, 1, 3), rng.uniform(0.02, 0.3, 3)
        b = np.concatenate([c - h, c + h])
        d = _dist(pts, b)
        got = rect_hits_box(0.675 * a, 0.325 * a, 0.1 * lat, b)
        if d.min() == 0.0:
            assert got
        elif d.min() > 0.011:
            assert not got


# --- occlusion ------------------------------------------------------------------------

def test_segment_box_slab_test_against_sampling():
    rng = np.random.default_rng(11)
    for _ in range(2000):
        p0, p1 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        c, h = rng.uniform(-1, 1, 3), rng.uniform(0.01, 0.4, 3)
        b = np.concatenate([c - h, c + h])
        pts = p0 + np.linspace(0, 1, 4001)[:, None] * (p1 - p0)
        d = _dist(pts, b)
        got = segment_hits_box(p0, p1, b)
        if d.min() == 0.0:
            assert got
        elif d.min() > 1e-3:  # 4001 samples of a <= 3.5 m segment lie within 0.5 mm of any point
            assert not got
    assert segment_hits_box(np.array([0., 0, 0]), np.array([2., 0, 0]), np.array([1., 0, 0, 1.5, 1, 1]))  # on a face


@pytest.mark.parametrize("frames", [False, True])
def test_boxes_hide_the_ball_exactly_when_the_line_of_sight_is_blocked(frames):
    """A screen between the left camera and the flight: every blob or frame of the left
    camera whose line of sight (camera centre -> true ball centre) crosses the screen shows
    no ball; every other unblocked one is found (perfect-sensing window, no drops)."""
    base = SimConfig()
    calib = cam.default_stereo(base.cameras)
    cl = np.asarray(calib.centers[0])
    # a screen half way between the left camera and the goal, covering part of the view
    mid = 0.5 * (cl + np.array([0.6, 0.0, 0.4]))
    screen = Box("screen", tuple(mid - [0.1, 0.1, 0.1]), tuple(mid + [0.1, 0.1, 0.1]))
    cfg = dataclasses.replace(base, frames=frames, workspace=Workspace((screen,)),
                              cameras=base.cameras._replace(drop_prob=0.0, centroid_jitter_px=0.0,
                                                            hot_pixel_fraction=0.0),
                              episode=base.episode._replace(timeout_s=1.5))
    boxes = cfg.workspace.array()
    blocked = seen = hidden = 0
    for seed in range(3):
        res, segs = _run(cfg, seed=seed, perfect=False,
                         initial=np.array([0.45 + 0.1 * seed, -0.2, 0.9, 0.1, 0.25, 0.0]))
        for sg in segs:
            tr, bl = sg.truth, sg.blobs[0]
            assert len(tr) == len(bl)
            for i in range(len(tr)):
                X = tr["pos_m"][i]
                a, lat, n = blade_axes(*tr["q_rad"][i])
                by_box = boxes_occlude(cl, X, boxes)
                by_blade = cam.blade_occludes(cl, X, a, lat, n, 0.35, 1.0, 0.1)
                if by_box:
                    blocked += 1
                    assert not bl["found"][i]
                    if frames:
                        u, v, _d = cam.project_point(calib.K[0], calib.D[0], calib.R[0], calib.t[0], X)
                        fr = sg.frames[i, 0]
                        ui, vi = int(round(u)), int(round(v))
                        if 2 <= ui < fr.shape[1] - 2 and 2 <= vi < fr.shape[0] - 2:
                            assert fr[vi - 2:vi + 3, ui - 2:ui + 3].max() < cfg.observer.threshold_dn
                elif bl["found"][i]:
                    seen += 1
                elif not by_blade:
                    hidden += 1
    assert blocked >= 5 and seen >= 20
    # unblocked and not found: only outside the search window (lost track) or the image
    assert hidden <= 0.3 * (seen + hidden)


# --- no workspace: unchanged ----------------------------------------------------------

def test_an_unreached_box_changes_nothing():
    """A box far from every flight and every line of sight leaves each sample as without it
    (the obstacle code draws no random numbers and moves nothing)."""
    far = Box("far", (-5.0, -5.0, -0.8), (-4.0, -4.0, -0.5))
    kw = dict(seed=4, perfect=False)
    r0, s0 = _run(_cfg([]), **kw)
    r1, s1 = _run(_cfg([far]), **kw)
    assert r0.outcome == r1.outcome and r0.duration_s == r1.duration_s and r1.obstacle == ""
    for a, b in zip(s0, s1):
        for f in ("truth", "observer", "modes", "joints", "truth_impacts", "mic", "control"):
            x, y = getattr(a, f), getattr(b, f)
            for name in x.dtype.names:  # field by field: NaN where the other has NaN is equal
                np.testing.assert_array_equal(x[name], y[name])


def test_empty_workspace_section_records_the_same_bytes(tmp_path):
    from ingest.stages.simulate import simulate_batch
    from dpp.resources import HAND_TUNED

    th = default_text(HAND_TUNED)
    base = dataclasses.replace(SimConfig(), frames=False)
    empty = config_from_dict({"frames": False, "workspace": {"boxes": []}})
    a = simulate_batch(tmp_path / "a", 1, 9, base, th)
    b = simulate_batch(tmp_path / "b", 1, 9, empty, th)
    for fa, fb in zip(a.files, b.files):
        assert open(fa, "rb").read() == open(fb, "rb").read()
    assert "by_obstacle" not in a.to_dict()


# --- recorded and reported ------------------------------------------------------------

def test_workspace_recorded_drawn_ingested_and_reported(tmp_path):
    """The window workspace: dpp.run's configuration holds the boxes, /workspace/scene one
    foxglove.SceneUpdate whose cubes are the boxes, the "dpp.obstacles" record names the
    box of every episode that ended on one; ingest carries both into the runs table without
    a warning, and the report's failures by cause count each obstacle as the simulator did."""
    import json

    from dpp.resources import HAND_TUNED
    from ingest.recording import channels as ch
    from ingest.dataset import Dataset
    from ingest.ingest import ingest
    from ingest.recording.reader import iter_decoded, read_info
    from ingest.stages.simulate import simulate_batch
    from reports.tables import failures_by_cause, success_by_cell, workspace_boxes

    cfg = config_from_toml(default_text(WORKSPACES["window"]), "window")
    summ = simulate_batch(tmp_path / "rec", 8, 3, cfg, default_text(HAND_TUNED))
    on_box = {r.episode: r.obstacle for r in summ.results if r.obstacle}
    assert on_box, "the test needs an episode ending on an obstacle"
    assert sum(summ.by_obstacle.values()) == len(on_box)
    path = summ.files[0]
    info = read_info(path)
    assert json.loads(info.metadata[ch.METADATA_RUN]["config_json"])["workspace"] == cfg.workspace.to_dict()
    assert info.metadata[ch.METADATA_OBSTACLES] == {str(k): v for k, v in on_box.items()}
    scenes = list(iter_decoded(path, [ch.WORKSPACE_SCENE]))
    assert len(scenes) == 1 and type(scenes[0].data).__name__ == "SceneUpdate"
    ents = scenes[0].data.entities
    assert [e.id for e in ents] == ["sill", "lintel"]
    for e, b in zip(ents, cfg.workspace.boxes):
        c = e.cubes[0]
        centre = [c.pose.position.x, c.pose.position.y, c.pose.position.z]
        size = [c.size.x, c.size.y, c.size.z]
        np.testing.assert_allclose(centre, 0.5 * (np.array(b.min_m) + b.max_m), atol=1e-12)
        np.testing.assert_allclose(size, np.array(b.max_m) - b.min_m, atol=1e-12)
        assert e.frame_id == ch.WORLD_FRAME and c.pose.orientation.w == 1.0
    s = ingest([str(tmp_path / "rec")], str(tmp_path / "ds"))
    assert s.ingested == 1 and not s.warnings
    ds = Dataset(str(tmp_path / "ds"))
    runs, eps = ds.runs(), ds.episodes()
    assert list(workspace_boxes(runs)["obstacle"]) == ["sill", "lintel"]
    fails = failures_by_cause(runs, eps).set_index("cause")["episodes"].to_dict()
    for key, n in summ.by_obstacle.items():
        outcome, box = key.split(":")
        assert fails[f"{outcome}: {box}"] == n
    assert sum(fails.values()) == sum(v for k, v in summ.outcomes.items() if k != "success")
    cells = success_by_cell(eps)
    assert cells["episodes"].sum() == len(eps) and cells["successes"].sum() == summ.outcomes["success"]
    assert cells["on_obstacle"].sum() == len(on_box)
    for _, c in cells.iterrows():  # each episode in the cell holding its start position
        inside = ((eps.x0_m >= c.x_lo_m - 1e-9) & (eps.x0_m < c.x_lo_m + 0.1 - 1e-9)
                  & (eps.y0_m >= c.y_lo_m - 1e-9) & (eps.y0_m < c.y_lo_m + 0.1 - 1e-9))
        assert int(inside.sum()) == c.episodes
    # dpp view's Rerun recording draws the boxes (static /world/obstacles)
    from rerun.chunk import RrdReader

    from reports.rerun_export import export_rrd, load_run_from_file

    export_rrd(load_run_from_file(path), tmp_path / "run.rrd", frames=False)
    chunks = [c for c in RrdReader(tmp_path / "run.rrd").store().stream() if c.entity_path == "/world/obstacles"]
    assert chunks and all(c.is_static for c in chunks)
    batch = chunks[0].to_record_batch()
    assert sum(c.num_rows for c in chunks) >= 1
    cols = [n for n in batch.schema.names if "Boxes3D:centers" in n or n.endswith("centers")]
    assert cols, batch.schema.names
    centres = np.asarray(batch.column(cols[0]).to_pylist()[0], float)
    np.testing.assert_allclose(centres, [0.5 * (np.array(b.min_m) + b.max_m) for b in cfg.workspace.boxes], atol=1e-6)
    # the ROS 2 export leaves the viewer-only scene out (and does not fail on it)
    from ingest.ros2.export import export_ros2

    out = export_ros2(path, tmp_path / "bag")
    assert ch.WORKSPACE_SCENE not in out["messages"] and out["messages"]
