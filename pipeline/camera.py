"""Stereo camera model, frame rendering and the online ball detector.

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
from .robot import blade_axes  # noqa: F401  (re-exported: the one blade convention)
from .params import Cameras

#: Where both cameras are aimed (m, world frame): the centre of the ball-flight region
#: x in [0.3, 1.05], |y| <= 0.45, z in [-0.3, 1.6].
LOOK_AT_M = (0.675, 0.0, 0.65)

#: Shot noise gain (DN per photo-electron): a ball pixel with signal S DN gets a
#: Gaussian shot noise of standard deviation sqrt(S * gain) DN (about 7.5 DN at 230 DN).
SHOT_GAIN_DN_PER_E = 0.25

#: Relative darkening of the ball disc at its limb (mild shading): the signal at
#: distance rho from the centre is (1 - SHADING * (rho / radius)^2) times the peak.
SHADING = 0.3

#: A pixel counts for the ball only if it is above threshold AND at least one of its
#: 4-neighbours is: isolated hot pixels never contribute. The window is declared
#: "found" when at least this many such pixels contribute.
MIN_BALL_PIXELS = 3

#: Half size (px) of the window used by ``full_search`` to refine a candidate.
SEARCH_REFINE_HALF = 6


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
def _smallest_eigvec4(M):
    """Eigenvector of the symmetric 4x4 matrix M (overwritten) with the smallest eigenvalue (cyclic Jacobi)."""
    V = np.eye(4)
    for _ in range(40):
        off = 0.0
        scale = 0.0
        for p in range(4):
            scale += M[p, p] * M[p, p]
            for q in range(p + 1, 4):
                off += M[p, q] * M[p, q]
        if off <= 1e-34 * scale:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = M[p, q]
                if apq == 0.0:
                    continue
                theta = (M[q, q] - M[p, p]) / (2.0 * apq)
                if theta >= 0.0:
                    tt = 1.0 / (theta + math.sqrt(theta * theta + 1.0))
                else:
                    tt = -1.0 / (-theta + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(tt * tt + 1.0)
                s = tt * c
                for k in range(4):
                    mkp = M[k, p]
                    mkq = M[k, q]
                    M[k, p] = c * mkp - s * mkq
                    M[k, q] = s * mkp + c * mkq
                for k in range(4):
                    mpk = M[p, k]
                    mqk = M[q, k]
                    M[p, k] = c * mpk - s * mqk
                    M[q, k] = s * mpk + c * mqk
                for k in range(4):
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    best = 0
    for k in range(1, 4):
        if M[k, k] < M[best, best]:
            best = k
    return V[:, best].copy()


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
    A = np.empty((4, 4))
    _dlt_rows(A, 0, R0, t0, x0n, y0n)
    _dlt_rows(A, 2, R1, t1, x1n, y1n)
    M = np.zeros((4, 4))
    for p in range(4):
        for q in range(4):
            acc = 0.0
            for k in range(4):
                acc += A[k, p] * A[k, q]
            M[p, q] = acc
    h = _smallest_eigvec4(M)
    out = np.empty(3)
    if h[3] == 0.0:
        out[:] = np.nan
        return out
    for k in range(3):
        out[k] = h[k] / h[3]
    return out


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


# --------------------------------------------------------------------------------------
# Sensor model and rendering (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def make_hot_pixels(rng, width, height, fraction):
    """Fixed hot-pixel pattern of one camera, drawn once per recording.

    Returns (idx, values): ``round(fraction * width * height)`` distinct flat row-major
    pixel indices (int64, sorted) and their brightness (uint8 DN, uniform in 60..255).
    """
    total = width * height
    count = int(round(fraction * total))
    if count > total:
        count = total
    mark = np.zeros(total, dtype=np.uint8)
    got = 0
    while got < count:
        k = rng.integers(0, total)
        if mark[k] == 0:
            mark[k] = 1
            got += 1
    idx = np.empty(count, dtype=np.int64)
    j = 0
    for k in range(total):
        if mark[k] != 0:
            idx[j] = k
            j += 1
    values = np.empty(count, dtype=np.uint8)
    for k in range(count):
        values[k] = np.uint8(rng.integers(60, 256))
    return idx, values


@njit(cache=True)
def noise_lut(black_level_dn, read_noise_dn):
    """256-entry table mapping a uniform random byte to a quantised normal level (DN).

    Entry b is the level k (0..255) whose interval [F(k-0.5), F(k+0.5)) of the normal CDF
    F with mean black_level_dn and std read_noise_dn contains (b + 0.5)/256; so tails
    rarer than ~1/512 are cut off.
    """
    lut = np.empty(256, dtype=np.uint8)
    if read_noise_dn <= 0.0:
        level = min(max(int(round(black_level_dn)), 0), 255)
        lut[:] = level
        return lut
    k = 0
    inv = 1.0 / (read_noise_dn * math.sqrt(2.0))
    upper = 0.5 * (1.0 + math.erf((k + 0.5 - black_level_dn) * inv))
    for b in range(256):
        q = (b + 0.5) / 256.0
        while upper <= q and k < 255:
            k += 1
            upper = 0.5 * (1.0 + math.erf((k + 0.5 - black_level_dn) * inv))
        lut[b] = k
    return lut


@njit(cache=True, inline="always")
def _splitmix64(state):
    state = state + np.uint64(0x9E3779B97F4A7C15)
    z = state
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return state, z ^ (z >> np.uint64(31))


@njit(cache=True)
def _fill_background(flat, lut, seed):
    n = flat.size
    state = np.uint64(seed)
    nwords = n // 8
    for w in range(nwords):
        state, z = _splitmix64(state)
        base = 8 * w
        for j in range(8):
            flat[base + j] = lut[(z >> np.uint64(8 * j)) & np.uint64(0xFF)]
    if n > 8 * nwords:
        state, z = _splitmix64(state)
        for j in range(n - 8 * nwords):
            flat[8 * nwords + j] = lut[(z >> np.uint64(8 * j)) & np.uint64(0xFF)]


@njit(cache=True)
def render_frame(out, u, v, radius_px, visible, cams, hot_idx, hot_val, rng):
    """Render one mono8 frame in place: dark noisy background, hot pixels, the ball.

    out: (H, W) uint8 C-contiguous, overwritten. (u, v): ball centre in px, ALREADY
    including the centroid jitter (the caller adds ``cams.centroid_jitter_px`` noise).
    radius_px: apparent ball radius (px, see ``ball_radius_px``). visible: False when the
    ball is occluded or dropped (no ball drawn). cams: ``Cameras`` (uses black_level_dn,
    read_noise_dn, ball_peak_dn, all DN). hot_idx, hot_val: the camera's fixed hot-pixel
    pattern from ``make_hot_pixels``. rng: numpy Generator; one 62-bit draw seeds a
    splitmix64 stream for the background bits (8 pixels per 64-bit word through the
    quantised-normal table of ``noise_lut``) and ``standard_normal`` gives the shot noise
    of the ball pixels. Ball: disc of radius radius_px, signal (ball_peak_dn -
    black_level_dn) * (1 - SHADING (rho/r)^2) on top of the background, anti-aliased by
    4x4 supersampling of the edge pixels, shot noise std sqrt(signal * SHOT_GAIN_DN_PER_E),
    result rounded and clipped to 0..255.
    """
    height, width = out.shape
    flat = out.reshape(out.size)
    lut = noise_lut(cams.black_level_dn, cams.read_noise_dn)
    seed = rng.integers(0, 4611686018427387904)
    _fill_background(flat, lut, seed)
    for k in range(hot_idx.size):
        flat[hot_idx[k]] = hot_val[k]
    if not visible or not (radius_px > 0.0) or not (math.isfinite(u) and math.isfinite(v)):
        return
    r = radius_px
    if u < -r - 1.0 or v < -r - 1.0 or u > width + r or v > height + r:
        return
    i0 = max(int(math.floor(u - r - 1.0)), 0)
    i1 = min(int(math.ceil(u + r + 1.0)), width - 1)
    j0 = max(int(math.floor(v - r - 1.0)), 0)
    j1 = min(int(math.ceil(v + r + 1.0)), height - 1)
    amp = cams.ball_peak_dn - cams.black_level_dn
    inv_r2 = 1.0 / (r * r)
    half_diag = 0.7071067811865476
    for j in range(j0, j1 + 1):
        dy = j - v
        for i in range(i0, i1 + 1):
            dx = i - u
            d = math.sqrt(dx * dx + dy * dy)
            if d >= r + half_diag:
                continue
            if d <= r - half_diag:
                shade = 1.0 - SHADING * d * d * inv_r2
            else:
                acc = 0.0
                for sj in range(4):
                    ey = dy + (sj - 1.5) * 0.25
                    for si in range(4):
                        ex = dx + (si - 1.5) * 0.25
                        e2 = ex * ex + ey * ey
                        if e2 < r * r:
                            acc += 1.0 - SHADING * e2 * inv_r2
                shade = acc * (1.0 / 16.0)
                if shade <= 0.0:
                    continue
            signal = amp * shade
            val = out[j, i] + signal + math.sqrt(signal * SHOT_GAIN_DN_PER_E) * rng.standard_normal()
            val = math.floor(val + 0.5)
            if val < 0.0:
                val = 0.0
            elif val > 255.0:
                val = 255.0
            out[j, i] = np.uint8(val)


# --------------------------------------------------------------------------------------
# Detection (njit)
# --------------------------------------------------------------------------------------


@njit(cache=True)
def window_centroid(frame, u0, v0, half, threshold, min_pixels=MIN_BALL_PIXELS):
    """Window-manager measurement: first moment of (I - threshold)+ around (u0, v0).

    frame: (H, W) uint8. Window: pixels within ``half`` (int, px) of (round(u0),
    round(v0)), clipped to the image. threshold in DN. A pixel contributes only if
    I > threshold and at least one of its 4-neighbours (looked up in the full image) is
    above threshold too, so an isolated hot pixel never biases or fakes a ball.
    Returns (found, u px, v px, mass DN): found when at least ``min_pixels``
    (default 3) pixels contribute; otherwise u, v are NaN.
    """
    height, width = frame.shape
    if not (math.isfinite(u0) and math.isfinite(v0)):
        return False, np.nan, np.nan, 0.0
    ic = int(math.floor(u0 + 0.5))
    jc = int(math.floor(v0 + 0.5))
    i0 = max(ic - half, 0)
    i1 = min(ic + half, width - 1)
    j0 = max(jc - half, 0)
    j1 = min(jc + half, height - 1)
    mass = 0.0
    su = 0.0
    sv = 0.0
    count = 0
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            val = frame[j, i]
            if val <= threshold:
                continue
            if not ((i > 0 and frame[j, i - 1] > threshold) or (i < width - 1 and frame[j, i + 1] > threshold)
                    or (j > 0 and frame[j - 1, i] > threshold) or (j < height - 1 and frame[j + 1, i] > threshold)):
                continue
            w = val - threshold
            mass += w
            su += w * i
            sv += w * j
            count += 1
    if count < min_pixels or mass <= 0.0:
        return False, np.nan, np.nan, mass
    return True, su / mass, sv / mass, mass


@njit(cache=True)
def full_search(frame, threshold, min_pixels):
    """Whole-frame acquisition of the ball, robust to hot pixels.

    Scans every second row (a ball whose above-threshold core is >= 3 px tall cannot be
    missed: apparent radius >= ~1.2 px) for pixels above threshold (DN); each hit is a
    candidate scored by ``window_centroid`` with a 7x7 window (isolated pixels do not
    count, at least ``min_pixels`` must contribute); the candidate of largest mass is
    refined twice with a (2*SEARCH_REFINE_HALF+1)^2 window. Returns (found, u px, v px).
    """
    height, width = frame.shape
    best_mass = 0.0
    best_u = np.nan
    best_v = np.nan
    for j in range(0, height, 2):
        i = 0
        while i < width:
            if frame[j, i] > threshold:
                ok, cu, cv, m = window_centroid(frame, i, j, 3, threshold, min_pixels)
                if ok and m > best_mass:
                    best_mass = m
                    best_u = cu
                    best_v = cv
                i += 4  # the 7x7 window already covered the next pixels of this run
            else:
                i += 1
    if best_mass <= 0.0:
        return False, np.nan, np.nan
    u = best_u
    v = best_v
    for _ in range(2):
        ok, cu, cv, m = window_centroid(frame, u, v, SEARCH_REFINE_HALF, threshold, min_pixels)
        if not ok:
            break
        u = cu
        v = cv
    return True, u, v
