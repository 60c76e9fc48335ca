"""Small dense linear algebra for the compiled kernels (numba's np.linalg needs SciPy and
BLAS calls cost more than these 3x3 and 4x4 cases)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def inv3(S):
    """Inverse of a 3x3 matrix by cofactors (NaN when singular)."""
    out = np.empty((3, 3))
    inv3_into(S, out)
    return out


@njit(cache=True, inline="always")
def inv3_into(S, out) -> None:
    """inv3 writing into out (3, 3) (no allocation; out must not be S)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, k = S[2, 0], S[2, 1], S[2, 2]
    A = e * k - f * h
    B = -(d * k - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        out[:, :] = np.nan
        return
    out[0, 0] = A / det
    out[0, 1] = -(b * k - c * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 0] = B / det
    out[1, 1] = (a * k - c * g) / det
    out[1, 2] = -(a * f - c * d) / det
    out[2, 0] = C / det
    out[2, 1] = -(a * h - b * g) / det
    out[2, 2] = (a * e - b * d) / det


@njit(cache=True)
def matmul(A, B):
    """A @ B for small dense matrices, each entry summed in index order (explicit, no BLAS)."""
    out = np.empty((A.shape[0], B.shape[1]))
    matmul_into(A, B, out)
    return out


@njit(cache=True, inline="always")
def matmul_into(A, B, out) -> None:
    """matmul writing into out (n, p) (no allocation; out must be neither A nor B)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def smallest_eigvec_sym4(M):
    """Eigenvector of the symmetric 4x4 matrix M (overwritten) with the smallest eigenvalue (cyclic Jacobi)."""
    V = np.empty((4, 4))
    best = jacobi_sym4_into(M, V)
    return V[:, best].copy()


@njit(cache=True, inline="always")
def jacobi_sym4_into(M, V) -> int:
    """smallest_eigvec_sym4 without allocation: the cyclic Jacobi of M (overwritten) with its
    rotations accumulated into V (4, 4; set to the identity here); returns the column of V
    that holds the eigenvector of the smallest eigenvalue."""
    for i in range(4):
        for j in range(4):
            V[i, j] = 1.0 if i == j else 0.0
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
    return best


@njit(cache=True)
def inv3_quad(r, S):
    """r^T S^-1 r for a 3-vector r and a 3x3 matrix S (a squared Mahalanobis distance;
    NaN when S is singular)."""
    return inv3_quad_into(r, S, np.empty((3, 3)))


@njit(cache=True, inline="always")
def inv3_quad_into(r, S, Si) -> float:
    """inv3_quad with S's inverse written into Si (3, 3) (no allocation)."""
    inv3_into(S, Si)
    acc = 0.0
    for a in range(3):
        for c in range(3):
            acc += r[a] * Si[a, c] * r[c]
    return acc


@njit(cache=True)
def spd_inv(N):
    """Inverse of a symmetric positive definite matrix by Cholesky; (inverse, ok).

    ok is False (and the inverse zero) when N is not numerically positive definite."""
    n = N.shape[0]
    L = np.zeros((n, n))
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(N[i, i]))
    if not scale > 0.0:
        return np.zeros((n, n)), False
    for j in range(n):
        acc = N[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 1e-13 * scale:
            return np.zeros((n, n)), False
        L[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = N[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    # inverse of L (lower triangular), then N^-1 = L^-T L^-1
    Li = np.zeros((n, n))
    for i in range(n):
        Li[i, i] = 1.0 / L[i, i]
        for j in range(i):
            acc = 0.0
            for k in range(j, i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = 0.0
            for k in range(i, n):
                acc += Li[k, i] * Li[k, j]
            out[i, j] = acc
            out[j, i] = acc
    return out, True
