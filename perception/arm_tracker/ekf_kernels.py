"""The joint-space EKF's per-marker correction, compiled (numba).

A marker's correction is a dozen small matrix products on a state of 12-18 numbers;
as numpy calls, their per-call cost, not the arithmetic, would be most of
:meth:`JointSpaceEKF.update` (docs/bench.md). One compiled pass does the same algebra:

* ``H = [J_i, 0 .. I, -[r]x .. 0]`` with ``J_i = J_v - [l]x J_w`` (``l``: the marker
  from the tool's origin, ``r``: from the camera's);
* ``S = H P H^T + R``, the chi-square gate on ``innov^T S^-1 innov``;
* ``K = P H^T S^-1``, ``x += K innov``, ``P = (I - K H) P (I - K H)^T + K R K^T``
  (Joseph form: stays symmetric positive semi-definite).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.sym3 import inverse3

__all__ = ["ACCEPTED", "GATED", "SINGULAR", "fuse_marker"]

Array = NDArray[np.float64]

#: :func:`fuse_marker` results.
ACCEPTED, GATED, SINGULAR = 1, 0, -1


@njit(cache=True, nogil=True)
def fuse_marker(
    x: Array,
    p: Array,
    jac: Array,
    n: int,
    block: int,
    lever_m: Array,
    r_m: Array,
    innov_m: Array,
    cov_m2: Array,
    gate_chi2: float,
) -> int:  # pragma: no cover - compiled
    """Correct state ``x`` (dim) and covariance ``p`` (dim, dim) in place with one marker.

    Args:
        x: The state: ``n`` joint biases (rad), then 6 per camera (m, rad).
        p: Its covariance.
        jac: The tool's 6 x n Jacobian (linear rows first) at the linearisation point.
        n: Joints.
        block: Index in ``x`` of the seeing camera's shift (its turn follows).
        lever_m: The marker minus the tool's origin, base frame, m.
        r_m: The marker minus the camera's position, base frame, m.
        innov_m: Measured minus predicted marker position, m.
        cov_m2: The measurement's covariance, 3x3, m².
        gate_chi2: Innovation gate.

    Returns:
        :data:`ACCEPTED`, :data:`GATED` (left unchanged: beyond the gate) or
        :data:`SINGULAR` (left unchanged: ``S`` cannot be inverted).
    """
    dim = x.shape[0]
    h = np.zeros((3, dim))
    lx, ly, lz = lever_m[0], lever_m[1], lever_m[2]
    for j in range(n):
        wx, wy, wz = jac[3, j], jac[4, j], jac[5, j]
        h[0, j] = jac[0, j] - (ly * wz - lz * wy)
        h[1, j] = jac[1, j] - (lz * wx - lx * wz)
        h[2, j] = jac[2, j] - (lx * wy - ly * wx)
    rx, ry, rz = r_m[0], r_m[1], r_m[2]
    for a in range(3):
        h[a, block + a] = 1.0
    h[0, block + 4], h[0, block + 5] = rz, -ry
    h[1, block + 3], h[1, block + 5] = -rz, rx
    h[2, block + 3], h[2, block + 4] = ry, -rx
    ph = p @ h.T
    s = h @ ph + cov_m2
    s_inv = np.empty((3, 3))
    # An exactly singular S is refused, as numpy's inv does; a non-finite one too.
    det = inverse3(s, s_inv)
    if det == 0.0 or not np.isfinite(det):
        return SINGULAR
    chi2 = innov_m @ (s_inv @ innov_m)
    if chi2 > gate_chi2:
        return GATED
    gain = ph @ s_inv
    x += gain @ innov_m
    ikh = np.eye(dim) - gain @ h
    p[:, :] = ikh @ p @ ikh.T + gain @ cov_m2 @ gain.T
    return ACCEPTED
