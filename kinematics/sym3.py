"""The inverse of a 3x3 matrix by its cofactors, compiled for use inside kernels (the
filter bank's innovation covariance, the body fit's 3x3 blocks, the arm tracker's EKF
correction): no LAPACK call for a matrix this small."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit

__all__ = ["inverse3"]

Array = NDArray[np.float64]


@njit(inline="always")
def inverse3(m: Array, out: Array) -> float:  # pragma: no cover - compiled
    """``out`` = the inverse of the 3x3 ``m`` (by cofactors); returns the determinant.

    Args:
        m: The matrix (3, 3).
        out: Where the inverse goes (3, 3); left as it was when the determinant is 0.
    """
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det: float = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    if det == 0.0:
        return det
    out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
    out[0, 1] = (m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]) / det
    out[1, 1] = (m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]) / det
    out[2, 1] = (m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]) / det
    out[0, 2] = (m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]) / det
    out[1, 2] = (m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]) / det
    out[2, 2] = (m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]) / det
    return det
