"""Compiled per-blob measurements of the people stage (numba).

A frame has a handful of clusters of a few hundred voxels each, so numpy's
per-call cost, not the arithmetic, would be what ``find_blobs`` spends on them:
compiled, its axis reductions and each blob's image footprint are one pass per blob,
with the same blobs to the bit (docs/bench.md, "The people stage").

- :func:`blob_extent`: lowest corner, highest corner and mean of a blob in one pass.
  The mean is summed row by row in input order and then divided, as numpy's
  ``mean(axis=0)`` of a C-ordered (N, 3) array is, so the two agree to the bit.
- :func:`footprint_margin_px`: how far the blob's image footprint stays from the
  image's edges, through the camera's distortion (plumb bob).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from sensors.pinhole import Intrinsics, distort

__all__ = ["blob_extent", "footprint_margin_px"]

Array = NDArray[np.float64]

#: The lens model's plumb bob (``sensors.pinhole.distort``) compiled for scalars.
_distort = njit(cache=True, inline="always")(distort)


@njit(cache=True, nogil=True)
def _extent(points: Array) -> Array:  # pragma: no cover - compiled
    """Rows lowest corner, highest corner, mean of ``points`` (N >= 1, 3)."""
    out = np.empty((3, 3))
    for a in range(3):
        out[0, a] = points[0, a]
        out[1, a] = points[0, a]
        out[2, a] = 0.0
    for i in range(points.shape[0]):
        for a in range(3):
            v = points[i, a]
            out[0, a] = min(out[0, a], v)
            out[1, a] = max(out[1, a], v)
            out[2, a] += v
    for a in range(3):
        out[2, a] /= points.shape[0]
    return out


def blob_extent(points_m: Array) -> tuple[Array, Array, Array]:
    """``(lowest corner, highest corner, mean)`` (3 each, metres) of ``points_m`` (N, 3),
    N >= 1; the mean to the bit of ``points_m.mean(axis=0)``.

    Raises:
        ValueError: No points.
    """
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("points_m: no points")
    out = _extent(pts)
    return out[0], out[1], out[2]


@njit(cache=True, nogil=True)
def _margin(
    points: Array,
    depth_T_base: Array,
    f: Array,
    dist: tuple[float, float, float, float, float],
    distorted: bool,
    width: float,
    height: float,
) -> float:  # pragma: no cover - compiled
    fx, fy, cx, cy = f[0], f[1], f[2], f[3]
    u_lo = v_lo = math.inf
    u_hi = v_hi = -math.inf
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        m = depth_T_base
        cx_ = m[0, 0] * px + m[0, 1] * py + m[0, 2] * pz + m[0, 3]
        cy_ = m[1, 0] * px + m[1, 1] * py + m[1, 2] * pz + m[1, 3]
        cz_ = m[2, 0] * px + m[2, 1] * py + m[2, 2] * pz + m[2, 3]
        if not cz_ > 1e-6:
            return -math.inf
        xn, yn = cx_ / cz_, cy_ / cz_
        if distorted:
            xn, yn = _distort(xn, yn, dist)
        u, v = fx * xn + cx, fy * yn + cy
        u_lo, u_hi = min(u_lo, u), max(u_hi, u)
        v_lo, v_hi = min(v_lo, v), max(v_hi, v)
    return min(u_lo + 0.5, v_lo + 0.5, width - 0.5 - u_hi, height - 0.5 - v_hi)


def footprint_margin_px(points_m: Array, depth_T_base: Array, k: Intrinsics) -> float:
    """How far (pixels) the image footprint of base-frame ``points_m`` (N, 3) stays
    from the image's edges (negative: beyond one; -inf: no points, or a point behind
    the camera). ``depth_T_base``: the base frame in the depth camera's (4x4)."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return -math.inf
    d = k.dist  # floats for the compiled lens: ints would compile it again
    return float(
        _margin(
            pts,
            np.ascontiguousarray(depth_T_base, dtype=np.float64),
            np.array([k.fx, k.fy, k.cx, k.cy]),
            (float(d[0]), float(d[1]), float(d[2]), float(d[3]), float(d[4])),
            k.distorted,
            float(k.width),
            float(k.height),
        )
    )
