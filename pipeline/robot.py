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
    """Blade frame for joint angles [rad]: arm axis a, in-plane lateral l, normal n."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    a = np.array([cth * cph, cth * sph, sth])
    n0 = np.array([-sth * cph, -sth * sph, cth])
    t = np.array([sph, -cph, 0.0])
    n = cps * n0 + sps * t
    lat = cps * t - sps * n0
    return a, lat, n


@njit(cache=True)
def blade_normal(phi: float, theta: float, psi: float):
    """Blade normal n (3,) only; cheaper than blade_axes."""
    nx, ny, nz = blade_normal_xyz(phi, theta, psi)
    return np.array([nx, ny, nz])


@njit(cache=True)
def blade_normal_xyz(phi: float, theta: float, psi: float):
    """Blade normal as three floats (no allocation), for hot loops."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return -cps * sth * cph + sps * sph, -cps * sth * sph - sps * cph, cps * cth


@njit(cache=True)
def angular_velocity(phi: float, theta: float, psi: float, dphi: float, dtheta: float, dpsi: float):
    """Blade angular velocity omega [rad/s] (3,) from joint angles and rates.

    omega = dphi z + dtheta h + dpsi a with the shoulder axis h = (sin phi, -cos phi, 0)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    return np.array([dtheta * sph + dpsi * cth * cph,
                     -dtheta * cph + dpsi * cth * sph,
                     dphi + dpsi * sth])


@njit(cache=True)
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
def blade_frame_into(phi: float, theta: float, psi: float, F) -> None:
    """Fill F (3, 3) with the rows a, l, n of the blade frame (see blade_axes)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    F[0, 0], F[0, 1], F[0, 2] = cth * cph, cth * sph, sth
    n0x, n0y, n0z = -sth * cph, -sth * sph, cth
    F[2, 0], F[2, 1], F[2, 2] = cps * n0x + sps * sph, cps * n0y - sps * cph, cps * n0z
    F[1, 0], F[1, 1], F[1, 2] = cps * sph - sps * n0x, -cps * cph - sps * n0y, -sps * n0z


@njit(cache=True)
def angular_velocity_into(q, qd, w) -> None:
    """Fill w (3,) with the blade angular velocity [rad/s] (see angular_velocity)."""
    cph, sph = math.cos(q[0]), math.sin(q[0])
    cth, sth = math.cos(q[1]), math.sin(q[1])
    w[0] = qd[1] * sph + qd[2] * cth * cph
    w[1] = -qd[1] * cph + qd[2] * cth * sph
    w[2] = qd[0] + qd[2] * sth


@njit(cache=True)
def point_velocity_into(w, p, r: float, n, u) -> None:
    """u = w x (p - r n): velocity of the blade point under a ball centre p [m]."""
    cx, cy, cz = p[0] - r * n[0], p[1] - r * n[1], p[2] - r * n[2]
    u[0] = w[1] * cz - w[2] * cy
    u[1] = w[2] * cx - w[0] * cz
    u[2] = w[0] * cy - w[1] * cx
