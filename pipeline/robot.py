"""Bühgler paddle kinematics (SCIENCE.md, "Robot and paddle").

Joint angles q = (phi, theta, psi) [rad]: base yaw, shoulder elevation, paddle roll
about the arm axis. All three joint axes pass through the world origin, so the blade
moves as a pure rotation about the origin and the velocity of any blade point p is
omega x p. The blade is the rectangle {s a + w l : s in [s_min, s_max], |w| <= half
width} in the plane through the origin with normal n; the ball sits on the +n side.

All functions are numba-compiled and take/return float64 scalars or (3,) arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def blade_axes(phi: float, theta: float, psi: float):
    """Blade frame for joint angles [rad]: arm axis a, in-plane lateral l, normal n (the
    rows of one (3, 3) array, blade_axes_into's)."""
    A = np.empty((3, 3))
    blade_axes_into(phi, theta, psi, A)
    return A[0], A[1], A[2]


@njit(cache=True)
def blade_normal(phi: float, theta: float, psi: float):
    """Blade normal n (3,) only; cheaper than blade_axes."""
    nx, ny, nz = blade_normal_xyz(phi, theta, psi)
    return np.array([nx, ny, nz])


@njit(cache=True)
def blade_normal_xyz(phi: float, theta: float, psi: float):
    """Blade normal as three floats (no allocation), for hot loops."""
    return normal_of_trig(math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi),
                          math.sin(psi))


@njit(cache=True)
def angular_velocity(phi: float, theta: float, psi: float, dphi: float, dtheta: float, dpsi: float):
    """Blade angular velocity omega [rad/s] (3,) from joint angles and rates.

    omega = dphi z + dtheta h + dpsi a with the shoulder axis h = (sin phi, -cos phi, 0)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    return np.array([dtheta * sph + dpsi * cth * cph,
                     -dtheta * cph + dpsi * cth * sph,
                     dphi + dpsi * sth])


@njit(cache=True, inline="always")
def dot3(u, v) -> float:
    """Dot product of two (3,) arrays (no BLAS call)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit(cache=True)
def cross(u, v):
    """Cross product of two (3,) arrays."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


@njit(cache=True)
def point_velocity(q, qd, p):
    """Velocity [m/s] of the blade material point at world position p [m]."""
    w = angular_velocity(q[0], q[1], q[2], qd[0], qd[1], qd[2])
    return cross(w, p)


@njit(cache=True)
def blade_quaternion(phi: float, theta: float, psi: float):
    """Quaternion (x, y, z, w) of the paddle frame in the world: x along the arm a, z along
    the blade normal n, y = n x a (= -l), a right-handed frame."""
    a, lat, n = blade_axes(phi, theta, psi)
    m00, m01, m02 = a[0], -lat[0], n[0]
    m10, m11, m12 = a[1], -lat[1], n[1]
    m20, m21, m22 = a[2], -lat[2], n[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return np.array([(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s])
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return np.array([0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s])
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return np.array([(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s])
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return np.array([(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s])


def blade_quaternions(q: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) xyzw for joint angles q (n, 3) [rad]: blade_quaternion of each
    row, in one compiled call (the recorder's paddle poses: one call per segment, not one
    per pose)."""
    return _blade_quaternions(np.asarray(q, dtype=np.float64))


@njit(cache=True)
def _blade_quaternions(q):
    out = np.empty((q.shape[0], 4))
    for i in range(q.shape[0]):
        out[i] = blade_quaternion(q[i, 0], q[i, 1], q[i, 2])
    return out


# --- allocation-free forms for the simulator's 1 kHz loop (write into caller's arrays) ---

@njit(cache=True)
def blade_axes_into(phi: float, theta: float, psi: float, A) -> None:
    """The blade frame's rows a (arm axis), lat (in-plane lateral), n (normal) into A (3, 3)
    (blade_axes's body; frame_of_trig is the same frame up to the sign of a zero)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    n0x, n0y, n0z = -sth * cph, -sth * sph, cth
    tx, ty, tz = sph, -cph, 0.0
    A[0, 0], A[0, 1], A[0, 2] = cth * cph, cth * sph, sth
    A[2, 0], A[2, 1], A[2, 2] = cps * n0x + sps * tx, cps * n0y + sps * ty, cps * n0z + sps * tz
    A[1, 0], A[1, 1], A[1, 2] = cps * tx - sps * n0x, cps * ty - sps * n0y, cps * tz - sps * n0z


@njit(cache=True)
def blade_frame_into(phi: float, theta: float, psi: float, F) -> None:
    """Fill F (3, 3) with the rows a, l, n of the blade frame (see blade_axes)."""
    frame_of_trig(math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi), F)


@njit(cache=True, inline="always")
def frame_of_trig(cph: float, sph: float, cth: float, sth: float, cps: float, sps: float, F) -> None:
    """blade_frame_into from the cosines and sines of the joint angles (the same operations)."""
    F[0, 0], F[0, 1], F[0, 2] = cth * cph, cth * sph, sth
    n0x, n0y, n0z = -sth * cph, -sth * sph, cth
    F[2, 0], F[2, 1], F[2, 2] = cps * n0x + sps * sph, cps * n0y - sps * cph, cps * n0z
    F[1, 0], F[1, 1], F[1, 2] = cps * sph - sps * n0x, -cps * cph - sps * n0y, -sps * n0z


@njit(cache=True)
def angular_velocity_into(q, qd, w) -> None:
    """Fill w (3,) with the blade angular velocity [rad/s] (see angular_velocity)."""
    angular_velocity_of_trig(math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1]), qd, w)


@njit(cache=True, inline="always")
def angular_velocity_of_trig(cph: float, sph: float, cth: float, sth: float, qd, w) -> None:
    """angular_velocity_into from the cosines and sines of phi, theta (the same operations)."""
    w[0] = qd[1] * sph + qd[2] * cth * cph
    w[1] = -qd[1] * cph + qd[2] * cth * sph
    w[2] = qd[0] + qd[2] * sth


@njit(cache=True, inline="always")
def normal_of_trig(cph: float, sph: float, cth: float, sth: float, cps: float, sps: float):
    """blade_normal_xyz from the cosines and sines of the joint angles (the same operations)."""
    return -cps * sth * cph + sps * sph, -cps * sth * sph - sps * cph, cps * cth


# --- the cosines and sines of recent joint angles, kept for the simulator's tick ---
# A servo tick takes the sines and cosines of the same joints several times (the contact
# step at its start and end, the outcome check at its end, which is the next tick's
# start). TRIG_ROWS rows of (phi, theta, psi, their 3 cosines, their 3 sines); trig_row
# gives the row of q, filling the oldest one when q is not kept (row TRIG_ROWS, column 0:
# the row filled next; the other cells of that row are unused). A row's columns: the angles
# at TRIG_Q, their cosines at TRIG_COS, their sines at TRIG_SIN (joint j at + j). The
# values are math.cos / math.sin of the same angles: the kinematics of a kept row are bit
# for bit those computed afresh.
TRIG_ROWS = 2
TRIG_Q, TRIG_COS, TRIG_SIN = 0, 3, 6  # the columns of a row: angles, cosines, sines (3 each)


def new_trig() -> np.ndarray:
    """An empty (TRIG_ROWS + 1, 9) trig cache (no angles kept: NaN never matches)."""
    t = np.full((TRIG_ROWS + 1, 9), np.nan)
    t[TRIG_ROWS, 0] = 0.0
    return t


@njit(cache=True, inline="always")
def same_float(a: float, b: float) -> bool:
    """a and b the same float (a zero's sign counts: sin(-0.0) is -0.0)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@njit(cache=True, inline="always")
def trig_row(trig, q):
    """The row of trig (new_trig) holding the cosines and sines of the joints q (3,)."""
    for k in range(TRIG_ROWS):
        row = trig[k]
        if same_float(row[TRIG_Q], q[0]) and same_float(row[TRIG_Q + 1], q[1]) and same_float(row[TRIG_Q + 2], q[2]):
            return row
    k = int(trig[TRIG_ROWS, 0])
    trig[TRIG_ROWS, 0] = float((k + 1) % TRIG_ROWS)
    row = trig[k]
    for j in range(3):
        x = q[j]
        row[TRIG_Q + j] = x
        row[TRIG_COS + j] = math.cos(x)
        row[TRIG_SIN + j] = math.sin(x)
    return row


@njit(cache=True, inline="always")
def blade_frame_cached(trig, q, F) -> None:
    """blade_frame_into(q[0], q[1], q[2], F) with the trig cache (bit for bit the same)."""
    r = trig_row(trig, q)
    frame_of_trig(r[TRIG_COS], r[TRIG_SIN], r[TRIG_COS + 1], r[TRIG_SIN + 1], r[TRIG_COS + 2], r[TRIG_SIN + 2], F)


@njit(cache=True, inline="always")
def angular_velocity_cached(trig, q, qd, w) -> None:
    """angular_velocity_into(q, qd, w) with the trig cache (bit for bit the same)."""
    r = trig_row(trig, q)
    angular_velocity_of_trig(r[TRIG_COS], r[TRIG_SIN], r[TRIG_COS + 1], r[TRIG_SIN + 1], qd, w)


@njit(cache=True, inline="always")
def blade_normal_cached(trig, q):
    """blade_normal_xyz(q[0], q[1], q[2]) with the trig cache (bit for bit the same)."""
    r = trig_row(trig, q)
    return normal_of_trig(r[TRIG_COS], r[TRIG_SIN], r[TRIG_COS + 1], r[TRIG_SIN + 1], r[TRIG_COS + 2],
                          r[TRIG_SIN + 2])


@njit(cache=True)
def point_velocity_into(w, p, r: float, n, u) -> None:
    """u = w x (p - r n): velocity of the blade point under a ball centre p [m]."""
    cx, cy, cz = p[0] - r * n[0], p[1] - r * n[1], p[2] - r * n[2]
    u[0] = w[1] * cz - w[2] * cy
    u[1] = w[2] * cx - w[0] * cz
    u[2] = w[0] * cy - w[1] * cx
