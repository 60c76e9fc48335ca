"""Stereo camera model: calibration, projection, undistortion, triangulation, occlusion
by the blade. The sensor image (rendering, hot pixels) and the ball detector are in
``imaging``.

Units: world coordinates in metres (origin at the robot shoulder, z up), image
coordinates in pixels with OpenCV's convention (pixel ``(u, v) = (column, row)``, the
centre of pixel ``[row, col]`` is at ``u = col, v = row``), intensities in digital
numbers (DN, 0..255 for mono8), times are not used here.

Camera frame (OpenCV): ``x_cam = R @ x_world + t``, the camera looks along ``+z_cam``,
``x_cam`` points right in the image and ``y_cam`` down. Lens distortion is OpenCV's
``plumb_bob`` model with coefficients ``D = (k1, k2, p1, p2, k3)``.

Every function the simulator calls per frame is ``@njit(cache=True)`` and takes plain
numpy arrays, floats, ints, the ``pipeline.params.Cameras`` NamedTuple and a
``numpy.random.Generator``. The file side (encoding frames) is ``ingest.recording.frames``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numba import njit

from .errors import RecordingError
from .linalg import jacobi_sym4_into, matmul_into
from .robot import blade_axes  # noqa: F401  (re-exported: the one blade convention)
from .params import Cameras

#: Where both cameras are aimed (m, world frame): the centre of the ball-flight region
#: x in [0.3, 1.05], |y| <= 0.45, z in [-0.3, 1.6].
LOOK_AT_M = (0.675, 0.0, 0.65)

# --------------------------------------------------------------------------------------
# Calibration container (plain Python)
# --------------------------------------------------------------------------------------


def _as_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"stereo calibration field {name!r}: not numeric ({exc})") from None
    if arr.shape != shape:
        raise RecordingError(f"stereo calibration field {name!r}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RecordingError(f"stereo calibration field {name!r}: contains non-finite values")
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class StereoCalibration:
    """Two calibrated pinhole cameras (index 0 = "left", 1 = "right").

    K: (2, 3, 3) intrinsic matrices (px). D: (2, 5) plumb_bob distortion (k1, k2, p1, p2,
    k3; dimensionless). R: (2, 3, 3) world->camera rotations. t: (2, 3) world->camera
    translations (m), ``x_cam = R @ x_world + t``. width, height: image size (px).
    centers: (2, 3) camera centres in the world (m), ``-R.T @ t``. Arrays are read-only
    float64 and C-contiguous so that ``K[i]`` etc. can go straight into the njit helpers.
    """

    names: tuple[str, str]
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    centers: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(self.names)
        if len(names) != 2 or not all(isinstance(n, str) and n for n in names):
            raise RecordingError(f"stereo calibration field 'names': expected two non-empty strings, got {self.names!r}")
        object.__setattr__(self, "names", names)
        for name, shape in (("K", (2, 3, 3)), ("D", (2, 5)), ("R", (2, 3, 3)), ("t", (2, 3)), ("centers", (2, 3))):
            object.__setattr__(self, name, _as_array(name, getattr(self, name), shape))
        for name in ("width", "height"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer, float)) or int(val) != val or val < 1:
                raise RecordingError(f"stereo calibration field {name!r}: expected a positive integer, got {val!r}")
            object.__setattr__(self, name, int(val))

    def projection_matrix(self, i: int) -> np.ndarray:
        """3x4 projection matrix ``K [R | t]`` of camera ``i`` (maps metres to pixels, no distortion)."""
        return self.K[i] @ np.hstack([self.R[i], self.t[i][:, None]])

    def foxglove_fields(self, i: int) -> dict[str, Any]:
        """Fields of a foxglove.CameraCalibration message for camera ``i`` (unrectified camera).

        R is the rectification rotation (identity) and P = K [I | 0]; the camera pose is
        published separately (frame ``camera_<name>``).
        """
        k = self.K[i]
        p = np.hstack([k, np.zeros((3, 1))])
        return {
            "width": self.width,
            "height": self.height,
            "distortion_model": "plumb_bob",
            "D": [float(x) for x in self.D[i]],
            "K": [float(x) for x in k.reshape(-1)],
            "R": [float(x) for x in np.eye(3).reshape(-1)],
            "P": [float(x) for x in p.reshape(-1)],
            "frame_id": f"camera_{self.names[i]}",
        }

    def camera_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of camera ``i``'s optical frame in the world: (translation (3,) m, the camera
        centre; rotation as a unit quaternion (x, y, z, w) of ``R[i].T``, the camera's axes
        in world coordinates), i.e. the world -> camera_<name> transform viewers expect."""
        return np.array(self.centers[i], dtype=np.float64), rotation_quaternion(self.R[i].T)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (lists of floats) that ``from_dict`` reads back exactly."""
        return {
            "names": list(self.names),
            "K": self.K.tolist(),
            "D": self.D.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
            "centers": self.centers.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StereoCalibration:
        """Inverse of ``to_dict``; raises RecordingError naming a missing or malformed key."""
        if not isinstance(data, dict):
            raise RecordingError(f"stereo calibration: expected a dict, got {type(data).__name__}")
        fields = [f.name for f in dataclasses.fields(cls)]
        missing = [f for f in fields if f not in data]
        if missing:
            raise RecordingError(f"stereo calibration: missing key(s) {', '.join(missing)}")
        unknown = [k for k in data if k not in fields]
        if unknown:
            raise RecordingError(f"stereo calibration: unknown key(s) {', '.join(map(str, unknown))}")
        return cls(**{f: data[f] for f in fields})


def rotation_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of the 3x3 rotation matrix ``R``, w >= 0: from the
    largest of the four squared components (4w^2 = 1 + tr R, 4x^2 = 1 + R00 - R11 - R22,
    ...) for accuracy, the others from the off-diagonal sums and differences."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise RecordingError(f"rotation_quaternion: expected a finite 3x3 matrix, got shape {R.shape}")
    sq = np.array([1 + R[0, 0] - R[1, 1] - R[2, 2], 1 - R[0, 0] + R[1, 1] - R[2, 2],
                   1 - R[0, 0] - R[1, 1] + R[2, 2], 1 + R[0, 0] + R[1, 1] + R[2, 2]])  # 4x^2, 4y^2, 4z^2, 4w^2
    k = int(np.argmax(sq))
    q = np.empty(4)
    big = 0.5 * np.sqrt(sq[k])
    q[k] = big
    f = 0.25 / big
    sums = {(0, 1): R[0, 1] + R[1, 0], (0, 2): R[0, 2] + R[2, 0], (1, 2): R[1, 2] + R[2, 1]}
    diffs = {0: R[2, 1] - R[1, 2], 1: R[0, 2] - R[2, 0], 2: R[1, 0] - R[0, 1]}  # 4 w x, 4 w y, 4 w z
    for j in range(4):
        if j == k:
            continue
        if k == 3:
            q[j] = diffs[j] * f
        elif j == 3:
            q[j] = diffs[k] * f
        else:
            q[j] = sums[(min(j, k), max(j, k))] * f
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def _look_at_rotation(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World->camera rotation of a camera at ``center`` looking at ``target`` (z up, no roll)."""
    fwd = target - center
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    right = right / np.linalg.norm(right)
    down = np.cross(fwd, right)
    return np.vstack([right, down, fwd])


def default_stereo(cams: Cameras) -> StereoCalibration:
    """The default rig: two cameras beyond the workspace on the +x side, looking back at it.

    Both cameras sit ``cams.distance_m`` (m) from the look-at point ``LOOK_AT_M`` at an
    elevation of ``cams.pitch_deg`` (so they look down by that angle), ``baseline_m`` (m)
    apart along y: "left" at y = -baseline/2 (it is on the left in the cameras' view),
    "right" at +baseline/2; both are aimed (toed in) at the look-at point, no roll.
    Intrinsics: fx = fy = ``focal_px``, principal point at the image centre
    ((width-1)/2, (height-1)/2) px, distortion (k1_distortion, 0, 0, 0, 0).
    """
    target = np.array(LOOK_AT_M, dtype=np.float64)
    pitch = math.radians(cams.pitch_deg)
    horiz = cams.distance_m * math.cos(pitch)
    half_b = 0.5 * cams.baseline_m
    if half_b >= horiz:
        raise RecordingError(
            f"camera baseline {cams.baseline_m} m is too wide for distance {cams.distance_m} m at pitch {cams.pitch_deg} deg")
    dx = math.sqrt(horiz * horiz - half_b * half_b)
    w, h = int(round(cams.width_px)), int(round(cams.height_px))
    k = np.array([[cams.focal_px, 0.0, 0.5 * (w - 1)], [0.0, cams.focal_px, 0.5 * (h - 1)], [0.0, 0.0, 1.0]])
    d = np.array([cams.k1_distortion, 0.0, 0.0, 0.0, 0.0])
    ks, ds, rs, ts, cs = [], [], [], [], []
    for side in (-1.0, 1.0):
        c = target + np.array([dx, side * half_b, cams.distance_m * math.sin(pitch)])
        r = _look_at_rotation(c, target)
        ks.append(k)
        ds.append(d)
        rs.append(r)
        ts.append(-r @ c)
        cs.append(c)
    return StereoCalibration(("left", "right"), np.array(ks), np.array(ds), np.array(rs), np.array(ts), w, h,
                             np.array(cs))


# --------------------------------------------------------------------------------------
# Projection, undistortion, triangulation (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def _distort(D, xn, yn):
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (D[0] + r2 * (D[1] + r2 * D[4]))
    xd = xn * radial + 2.0 * D[2] * xn * yn + D[3] * (r2 + 2.0 * xn * xn)
    yd = yn * radial + D[2] * (r2 + 2.0 * yn * yn) + 2.0 * D[3] * xn * yn
    return xd, yd


@njit(cache=True)
def project_point(K, D, R, t, X):
    """Project world point X (3,) [m] to pixels with plumb_bob distortion, like cv2.projectPoints.

    K (3,3) px, D (5,), R (3,3), t (3,) m. Returns (u px, v px, depth m), depth being
    z_cam; for depth <= 0 (behind the camera) u and v are NaN.
    """
    xc = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    yc = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    zc = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    if zc <= 0.0:
        return np.nan, np.nan, zc
    xd, yd = _distort(D, xc / zc, yc / zc)
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return u, v, zc


@njit(cache=True)
def undistort_normalized(K, D, u, v):
    """Pixel (u, v) -> undistorted normalized image coordinates (xn, yn) (dimensionless).

    Inverts the plumb_bob model by OpenCV's fixed-point iteration, run to convergence
    (change < 1e-15, at most 50 steps) rather than cv2.undistortPoints' default 5 steps.
    """
    yd = (v - K[1, 2]) / K[1, 1]
    xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x = xd
    y = yd
    for _ in range(50):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + r2 * (D[0] + r2 * (D[1] + r2 * D[4])))
        dx = 2.0 * D[2] * x * y + D[3] * (r2 + 2.0 * x * x)
        dy = D[2] * (r2 + 2.0 * y * y) + 2.0 * D[3] * x * y
        xn = (xd - dx) * icdist
        yn = (yd - dy) * icdist
        change = abs(xn - x) + abs(yn - y)
        x = xn
        y = yn
        if change < 1e-15:
            break
    return x, y


@njit(cache=True)
def _dlt_rows(A, row, R, t, x, y):
    for k in range(3):
        A[row, k] = x * R[2, k] - R[0, k]
        A[row + 1, k] = y * R[2, k] - R[1, k]
    A[row, 3] = x * t[2] - t[0]
    A[row + 1, 3] = y * t[2] - t[1]


@njit(cache=True)
def triangulate(R0, t0, R1, t1, x0n, y0n, x1n, y1n):
    """Linear (DLT) triangulation from undistorted normalized coordinates of two cameras.

    R0, R1 (3,3) and t0, t1 (3,) m are the world->camera poses; (x0n, y0n), (x1n, y1n)
    come from ``undistort_normalized``. Same algebra as cv2.triangulatePoints with
    P = [R | t]: the homogeneous solution is the right singular vector of the 4x4 DLT
    matrix A with the smallest singular value (smallest eigenvector of A^T A). Returns X
    (3,) in metres (NaN if the point is at infinity).
    """
    out = np.empty(3)
    triangulate_into(R0, t0, R1, t1, x0n, y0n, x1n, y1n, np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), out)
    return out


@njit(cache=True, inline="always")
def triangulate_into(R0, t0, R1, t1, x0n, y0n, x1n, y1n, A, M, V, out) -> None:
    """triangulate writing X into out (3,) (no allocation; A, M, V: (4, 4) scratch, the DLT
    matrix, A^T A and the Jacobi rotations)."""
    _dlt_rows(A, 0, R0, t0, x0n, y0n)
    _dlt_rows(A, 2, R1, t1, x1n, y1n)
    matmul_into(A.T, A, M)
    best = jacobi_sym4_into(M, V)
    if V[3, best] == 0.0:
        out[:] = np.nan
        return
    for k in range(3):
        out[k] = V[k, best] / V[3, best]


@njit(cache=True)
def ball_radius_px(K, depth, r_m):
    """Apparent radius (px) of a ball of radius r_m (m) at depth (m, z_cam): mean focal * r / depth; 0 if depth <= 0."""
    if depth <= 0.0:
        return 0.0
    return 0.5 * (K[0, 0] + K[1, 1]) * r_m / depth


# --------------------------------------------------------------------------------------
# Paddle occlusion (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def blade_occludes(center, X, a, l, n, s_min, s_max, half_width):
    """True when the segment camera centre -> ball centre (both (3,), m) crosses the blade.

    The blade is the rectangle {s a + w l : s in [s_min, s_max], |w| <= half_width} (m) in
    the plane through the origin with normal n. Only the line of sight to the ball centre
    is tested (a ball half hidden by the blade edge counts as visible if its centre is).
    """
    dc = n[0] * center[0] + n[1] * center[1] + n[2] * center[2]
    dx = n[0] * X[0] + n[1] * X[1] + n[2] * X[2]
    if dc * dx >= 0.0:  # both ends on the same side (or one on the plane): no crossing
        return False
    lam = dc / (dc - dx)
    p0 = center[0] + lam * (X[0] - center[0])
    p1 = center[1] + lam * (X[1] - center[1])
    p2 = center[2] + lam * (X[2] - center[2])
    s = a[0] * p0 + a[1] * p1 + a[2] * p2
    w = l[0] * p0 + l[1] * p1 + l[2] * p2
    return s_min <= s <= s_max and abs(w) <= half_width
