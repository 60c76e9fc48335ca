"""Small dense linear algebra for the compiled kernels (numba's np.linalg needs SciPy and
BLAS calls cost more than these 3x3 cases)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def inv3(S):
    """Inverse of a 3x3 matrix by cofactors (NaN when singular)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, k = S[2, 0], S[2, 1], S[2, 2]
    A = e * k - f * h
    B = -(d * k - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    out = np.empty((3, 3))
    if det == 0.0:
        out[:, :] = np.nan
        return out
    out[0, 0] = A / det
    out[0, 1] = -(b * k - c * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 0] = B / det
    out[1, 1] = (a * k - c * g) / det
    out[1, 2] = -(a * f - c * d) / det
    out[2, 0] = C / det
    out[2, 1] = -(a * h - b * g) / det
    out[2, 2] = (a * e - b * d) / det
    return out
