"""Camera model, rendering and detection: checked against OpenCV and against truth."""

import itertools
import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline import camera as cam
from pipeline import imaging
from pipeline.errors import RecordingError
from pipeline.params import Cameras, Robot

CAMS = Cameras()
CAL = cam.default_stereo(CAMS)
W, H = CAL.width, CAL.height
THRESH = 40.0

# The ball-flight region every consumer relies on (m).
REGION = ((0.3, 1.05), (-0.45, 0.45), (-0.3, 1.6))


def region_grid(n=(6, 7, 12)):
    axes = [np.linspace(lo, hi, k) for (lo, hi), k in zip(REGION, n)]
    return np.array(list(itertools.product(*axes)))


def random_region_points(rng, n):
    lo = np.array([r[0] for r in REGION])
    hi = np.array([r[1] for r in REGION])
    return lo + (hi - lo) * rng.random((n, 3))


def project(i, X):
    return cam.project_point(CAL.K[i], CAL.D[i], CAL.R[i], CAL.t[i], np.asarray(X, dtype=np.float64))


def triangulate_pixels(uv0, uv1, cal=CAL):
    x0 = cam.undistort_normalized(cal.K[0], cal.D[0], *uv0)
    x1 = cam.undistort_normalized(cal.K[1], cal.D[1], *uv1)
    return cam.triangulate(cal.R[0], cal.t[0], cal.R[1], cal.t[1], x0[0], x0[1], x1[0], x1[1])


def test_default_rig_geometry():
    for i in range(2):
        r = CAL.R[i]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(-r.T @ CAL.t[i], CAL.centers[i], atol=1e-12)
        target = np.array(cam.LOOK_AT_M)
        offset = target - CAL.centers[i]
        assert np.linalg.norm(offset) == pytest.approx(CAMS.distance_m)
        down = np.degrees(np.arcsin(-offset[2] / np.linalg.norm(offset)))
        assert down == pytest.approx(CAMS.pitch_deg)
        # the look-at point images at the principal point
        u, v, _ = project(i, target)
        assert (u, v) == pytest.approx((CAL.K[i][0, 2], CAL.K[i][1, 2]), abs=1e-9)
        assert CAL.centers[i][0] > REGION[0][1]  # beyond the workspace on +x
    assert np.linalg.norm(CAL.centers[0] - CAL.centers[1]) == pytest.approx(CAMS.baseline_m)
    assert CAL.centers[0][1] < 0 < CAL.centers[1][1]  # left camera at -y


def test_region_visible_in_both_cameras_with_margin():
    margin = 16.0  # window half size (12 px) + largest ball radius
    pts = region_grid()
    for i in range(2):
        for X in pts:
            u, v, depth = project(i, X)
            assert depth > 0.5
            assert margin <= u <= W - 1 - margin, (i, X, u)
            assert margin <= v <= H - 1 - margin, (i, X, v)
            r = cam.ball_radius_px(CAL.K[i], depth, 0.02)
            assert 1.2 <= r <= 4.0


def test_projection_matches_opencv():
    rng = np.random.default_rng(3)
    pts = random_region_points(rng, 200)
    for i in range(2):
        D = np.array([-0.08, 0.01, 0.001, -0.002, 0.003])  # exercise every coefficient
        rvec, _ = cv2.Rodrigues(CAL.R[i])
        ref, _ = cv2.projectPoints(pts, rvec, CAL.t[i], CAL.K[i], D)
        ref = ref.reshape(-1, 2)
        for X, uv in zip(pts, ref):
            u, v, depth = cam.project_point(CAL.K[i], D, CAL.R[i], CAL.t[i], X)
            assert abs(u - uv[0]) < 1e-9 and abs(v - uv[1]) < 1e-9
            assert depth == pytest.approx((CAL.R[i] @ X + CAL.t[i])[2])


def test_projection_behind_camera_is_nan():
    behind = 2 * CAL.centers[0] - np.array(cam.LOOK_AT_M)
    u, v, depth = project(0, behind)
    assert depth < 0 and np.isnan(u) and np.isnan(v)


def test_undistort_matches_opencv_and_truth():
    rng = np.random.default_rng(4)
    D = np.array([-0.08, 0.01, 0.001, -0.002, 0.003])
    K = CAL.K[0]
    uv = np.column_stack([rng.uniform(0, W - 1, 300), rng.uniform(0, H - 1, 300)])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=crit).reshape(-1, 2)
    ours = np.array([cam.undistort_normalized(K, D, u, v) for u, v in uv])
    assert np.abs(ours - ref).max() < 1e-6
    # OpenCV's default (5 fixed iterations, no convergence test) is ~1.5e-6 short at the corners
    D1 = CAL.D[0]
    ref5 = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D1).reshape(-1, 2)
    ours1 = np.array([cam.undistort_normalized(K, D1, u, v) for u, v in uv])
    assert np.abs(ours1 - ref5).max() < 1e-5
    # and it is the exact inverse of the projection's distortion
    pts = np.column_stack([ours, np.ones(len(ours))])
    back, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    assert np.abs(back.reshape(-1, 2) - uv).max() < 1e-8


def test_triangulation_noise_free_is_exact():
    rng = np.random.default_rng(5)
    for X in random_region_points(rng, 300):
        u0, v0, _ = project(0, X)
        u1, v1, _ = project(1, X)
        Xh = triangulate_pixels((u0, v0), (u1, v1))
        assert np.linalg.norm(Xh - X) < 1e-9


def test_triangulation_matches_opencv_with_noise():
    rng = np.random.default_rng(6)
    pts = random_region_points(rng, 200)
    n0, n1, ours = [], [], []
    for X in pts:
        (u0, v0, _), (u1, v1, _) = project(0, X), project(1, X)
        a = cam.undistort_normalized(CAL.K[0], CAL.D[0], u0 + rng.normal(0, 0.5), v0 + rng.normal(0, 0.5))
        b = cam.undistort_normalized(CAL.K[1], CAL.D[1], u1 + rng.normal(0, 0.5), v1 + rng.normal(0, 0.5))
        n0.append(a)
        n1.append(b)
        ours.append(cam.triangulate(CAL.R[0], CAL.t[0], CAL.R[1], CAL.t[1], a[0], a[1], b[0], b[1]))
    P0 = np.hstack([CAL.R[0], CAL.t[0][:, None]])
    P1 = np.hstack([CAL.R[1], CAL.t[1][:, None]])
    h = cv2.triangulatePoints(P0, P1, np.array(n0).T, np.array(n1).T)
    ref = (h[:3] / h[3]).T
    ours = np.array(ours)
    assert np.abs(ours - ref).max() < 1e-9
    err = np.linalg.norm(ours - pts, axis=1)
    # 0.5 px centroid noise at ~2 m with f = 180 px: about 13 mm rms (9, 4, 8 mm in x, y, z)
    rms = np.sqrt(np.mean(err ** 2))
    assert 0.005 < rms < 0.025, rms
    assert err.max() < 0.08


@settings(max_examples=200, deadline=None)
@given(st.floats(*REGION[0]), st.floats(*REGION[1]), st.floats(*REGION[2]))
def test_triangulate_inverts_projection(x, y, z):
    X = np.array([x, y, z])
    u0, v0, _ = project(0, X)
    u1, v1, _ = project(1, X)
    assert np.linalg.norm(triangulate_pixels((u0, v0), (u1, v1)) - X) < 1e-9


def test_calibration_dict_and_foxglove_fields():
    d = CAL.to_dict()
    back = cam.StereoCalibration.from_dict(json.loads(json.dumps(d)))
    for f in ("K", "D", "R", "t", "centers"):
        np.testing.assert_array_equal(getattr(back, f), getattr(CAL, f))
    assert back.names == ("left", "right") and (back.width, back.height) == (W, H)
    fx = CAL.foxglove_fields(1)
    assert fx["frame_id"] == "camera_right" and fx["distortion_model"] == "plumb_bob"
    assert fx["K"] == CAL.K[1].reshape(-1).tolist() and len(fx["D"]) == 5 and fx["D"][0] == CAMS.k1_distortion
    assert fx["R"] == [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    assert fx["P"][3] == 0.0 and fx["P"][7] == 0.0 and fx["P"][10] == 1.0 and fx["P"][0] == CAMS.focal_px
    P = CAL.projection_matrix(0)
    X = np.array([0.6, 0.1, 0.4])
    h = P @ np.append(X, 1.0)
    # without distortion the projection matrix agrees with project_point
    u, v, _ = cam.project_point(CAL.K[0], np.zeros(5), CAL.R[0], CAL.t[0], X)
    assert h[:2] / h[2] == pytest.approx([u, v], abs=1e-9)
    bad = dict(d, K=d["K"][:1])
    with pytest.raises(RecordingError, match="'K'.*shape"):
        cam.StereoCalibration.from_dict(bad)
    with pytest.raises(RecordingError, match="missing key.*width"):
        cam.StereoCalibration.from_dict({k: v for k, v in d.items() if k != "width"})


# ---------------------------------------------------------------- rendering, detection


def render(u, v, radius, seed=0, visible=True, cams=CAMS, hot=None):
    rng = np.random.default_rng(seed)
    if hot is None:
        hot = imaging.make_hot_pixels(rng, W, H, cams.hot_pixel_fraction)
    out = np.empty((H, W), np.uint8)
    imaging.render_frame(out, u, v, radius, visible, cams, hot[0], hot[1], rng)
    return out


def test_hot_pixels_pattern():
    rng = np.random.default_rng(1)
    idx, val = imaging.make_hot_pixels(rng, W, H, 0.001)
    assert idx.size == round(0.001 * W * H) and idx.dtype == np.int64 and val.dtype == np.uint8
    assert len(np.unique(idx)) == idx.size and idx.min() >= 0 and idx.max() < W * H
    assert val.min() >= 60 and val.max() <= 255
    idx2, val2 = imaging.make_hot_pixels(np.random.default_rng(1), W, H, 0.001)
    np.testing.assert_array_equal(idx, idx2)
    np.testing.assert_array_equal(val, val2)


def test_background_noise_statistics():
    img = render(0, 0, 2.0, visible=False, hot=(np.zeros(0, np.int64), np.zeros(0, np.uint8)))
    assert img.mean() == pytest.approx(CAMS.black_level_dn, abs=0.02)
    assert img.std() == pytest.approx(np.sqrt(CAMS.read_noise_dn ** 2 + 1 / 12), rel=0.1)
    assert img.max() < 10
    lut = imaging.noise_lut(4.0, 0.0)
    assert np.all(lut == 4)


def test_hot_pixels_and_ball_appear():
    rng = np.random.default_rng(2)
    hot = imaging.make_hot_pixels(rng, W, H, CAMS.hot_pixel_fraction)
    img = render(100.3, 60.6, 2.5, hot=hot)
    flat = img.reshape(-1)
    far = np.abs(hot[0] % W - 100) + np.abs(hot[0] // W - 60) > 8
    np.testing.assert_array_equal(flat[hot[0][far]], hot[1][far])
    assert img[61, 100] > 180  # ball centre near peak
    dark = render(100.3, 60.6, 2.5, visible=False, hot=hot)
    assert dark[61, 100] < 10


def test_render_deterministic():
    a = render(150.2, 80.7, 2.2, seed=9)
    b = render(150.2, 80.7, 2.2, seed=9)
    c = render(150.2, 80.7, 2.2, seed=10)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_window_centroid_unbiased_over_subpixel_positions():
    rng = np.random.default_rng(11)
    hot = imaging.make_hot_pixels(rng, W, H, CAMS.hot_pixel_fraction)
    out = np.empty((H, W), np.uint8)
    for radius in (1.3, 2.0, 3.5):
        errs = []
        for _ in range(400):
            u, v = rng.uniform(20, W - 20), rng.uniform(20, H - 20)
            imaging.render_frame(out, u, v, radius, True, CAMS, hot[0], hot[1], rng)
            ok, cu, cv, mass = imaging.window_centroid(out, u + rng.normal(0, 2), v + rng.normal(0, 2), 12, THRESH)
            assert ok and mass > 0
            errs.append((cu - u, cv - v))
        e = np.array(errs)
        assert np.abs(e.mean(axis=0)).max() < 0.02, (radius, e.mean(axis=0))  # no systematic bias
        assert np.abs(e).mean() < 0.1, (radius, np.abs(e).mean())


def test_window_centroid_ignores_lone_hot_pixel_and_misses():
    img = render(0, 0, 2.0, visible=False, hot=(np.zeros(0, np.int64), np.zeros(0, np.uint8)))
    img[50, 50] = 255  # a lone hot pixel is not a ball
    ok, u, v, _ = imaging.window_centroid(img, 50.0, 50.0, 12, THRESH)
    assert not ok and np.isnan(u) and np.isnan(v)
    ball = render(80.4, 50.2, 2.0, hot=(np.array([50 * W + 70]), np.array([255], np.uint8)))
    ok, u, v, _ = imaging.window_centroid(ball, 75.0, 50.0, 12, THRESH)  # hot pixel inside the window
    assert ok and abs(u - 80.4) < 0.15 and abs(v - 50.2) < 0.15
    ok, *_ = imaging.window_centroid(ball, 120.0, 50.0, 12, THRESH)  # ball outside the window
    assert not ok
    ok, u, v, _ = imaging.window_centroid(ball, np.nan, 50.0, 12, THRESH)
    assert not ok


def test_window_centroid_clipped_at_border():
    img = render(0.6, 100.3, 2.5)
    ok, u, v, _ = imaging.window_centroid(img, 2.0, 100.0, 12, THRESH)
    assert ok and 0.7 < u < 1.5 and abs(v - 100.3) < 0.2  # part of the disc is cut off: biased inward


def test_full_search_finds_ball_and_ignores_hot_pixels():
    rng = np.random.default_rng(12)
    hot = imaging.make_hot_pixels(rng, W, H, 0.002)  # 4x the default hot pixels
    for k in range(100):
        u, v = rng.uniform(5, W - 5), rng.uniform(5, H - 5)
        radius = rng.uniform(1.2, 3.6)
        img = render(u, v, radius, seed=k, hot=hot)
        ok, fu, fv = imaging.full_search(img, THRESH, 3)
        assert ok and abs(fu - u) < 0.5 and abs(fv - v) < 0.5, (k, u, v, fu, fv)
        empty = render(u, v, radius, seed=k, hot=hot, visible=False)
        ok, fu, fv = imaging.full_search(empty, THRESH, 3)
        assert not ok and np.isnan(fu)


# ------------------------------------------------------------------------- occlusion


def test_blade_axes_convention():
    a, l, n = cam.blade_axes(0.3, 0.2, 0.1)
    M = np.array([a, l, n])
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
    a0, l0, n0 = cam.blade_axes(0.0, 0.0, 0.0)
    np.testing.assert_allclose(a0, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(n0, [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(l0, [0, -1, 0], atol=1e-15)
    _, _, n1 = cam.blade_axes(0.0, np.pi / 6, 0.0)  # raised arm tilts the normal back toward -x
    np.testing.assert_allclose(n1, [-0.5, 0, np.cos(np.pi / 6)], atol=1e-12)


def test_blade_occludes_constructed_geometry():
    rb = Robot()
    args = (rb.blade_s_min_m, rb.blade_s_max_m, rb.blade_half_width_m)
    a, l, n = cam.blade_axes(0.0, 0.0, 0.0)  # horizontal blade along +x at z = 0
    above = np.array([0.0, 0.0, 2.0])
    below = np.array([0.6, 0.0, -0.3])
    ball_on_top = np.array([0.6, 0.0, 0.02])
    assert not cam.blade_occludes(above + [0.6, 0, 0], ball_on_top, a, l, n, *args)
    assert cam.blade_occludes(below + [0, 0, -1.0], ball_on_top, a, l, n, *args)
    assert not cam.blade_occludes(below + [0, 0, -1.0], np.array([0.6, 0.3, 0.02]), a, l, n, *args)  # beside
    assert not cam.blade_occludes(np.array([0.2, 0, -1.0]), np.array([0.2, 0, 0.02]), a, l, n, *args)  # s < s_min
    assert cam.blade_occludes(np.array([0.99, 0.09, -1.0]), np.array([0.99, 0.09, 0.5]), a, l, n, *args)
    assert not cam.blade_occludes(np.array([1.01, 0.0, -1.0]), np.array([1.01, 0.0, 0.5]), a, l, n, *args)
    # the default cameras look down on a level paddle: a ball resting on it stays visible,
    # a ball hanging just under its middle is hidden from both
    for i in range(2):
        c = CAL.centers[i]
        assert not cam.blade_occludes(c, np.array([0.6, 0.0, 0.02]), a, l, n, *args)
        assert cam.blade_occludes(c, np.array([0.6, 0.0, -0.05]), a, l, n, *args)
    # rotating the blade about its arm (psi) changes which side the ball is on
    a2, l2, n2 = cam.blade_axes(0.0, 0.0, np.pi / 2)  # blade is vertical, normal along t = (0, -1, 0)
    assert cam.blade_occludes(np.array([0.6, -2.0, 0.0]), np.array([0.6, 1.0, 0.0]), a2, l2, n2, *args)
    assert not cam.blade_occludes(np.array([0.6, -2.0, 0.5]), np.array([0.6, 1.0, 0.5]), a2, l2, n2, *args)


def test_ball_radius_px():
    assert cam.ball_radius_px(CAL.K[0], 2.0, 0.02) == pytest.approx(CAMS.focal_px * 0.01)
    assert cam.ball_radius_px(CAL.K[0], -1.0, 0.02) == 0.0


def test_triangulate_into_ignores_what_its_scratch_held():
    """triangulate_into writes its DLT matrix, A^T A and the Jacobi rotations before it
    reads them: scratch filled with NaN, 1e300 and -3 gives triangulate's result bit for bit."""
    rng = np.random.default_rng(5)
    for _ in range(300):
        R0, R1 = (np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(2))
        t0, t1 = rng.normal(size=3), rng.normal(size=3)
        x = rng.normal(0.0, 0.3, 4)
        want = cam.triangulate(R0, t0, R1, t1, *x)
        out = np.full(3, 7.0)
        cam.triangulate_into(R0, t0, R1, t1, *x, np.full((4, 4), np.nan), np.full((4, 4), 1e300),
                             np.full((4, 4), -3.0), out)
        assert out.tobytes() == want.tobytes()
