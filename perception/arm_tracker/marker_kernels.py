"""Compiled inner loops of the marker detector (numba).

The tracker's budget is about 1 ms a frame for three markers; numpy's temporary
arrays over a search window alone cost more than that, so the two per-pixel loops
are written out: the colour mask of a window, and the depth pixels of a window that
land on a marker's blob in the RGB image.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit

__all__ = ["blob_depth_points", "colour_mask", "marker_centre"]

Array = NDArray[np.float64]


@njit(cache=True)
def colour_mask(
    rgb: NDArray[np.uint8], ch: int, min_chroma: float, min_sum: int
) -> NDArray[np.uint8]:  # pragma: no cover - compiled
    """1 where channel ``ch`` / (sum of channels) > ``min_chroma`` and the sum >= ``min_sum``."""
    h, w = rgb.shape[0], rgb.shape[1]
    out = np.zeros((h, w), dtype=np.uint8)
    for y in range(h):
        for x in range(w):
            r, g, b = int(rgb[y, x, 0]), int(rgb[y, x, 1]), int(rgb[y, x, 2])
            total = r + g + b
            c = r if ch == 0 else (g if ch == 1 else b)
            if total >= min_sum and c > min_chroma * max(total, 1):
                out[y, x] = 1
    return out


@njit(cache=True)
def blob_depth_points(
    depth_m: Array,
    window: NDArray[np.int64],
    k_depth: Array,
    k_rgb: Array,
    dist_rgb: Array,
    rgb_T_depth: Array,
    box: NDArray[np.int64],
    mask: NDArray[np.bool_],
) -> Array:  # pragma: no cover - compiled
    """Depth-camera points of ``window`` whose registration lands on the blob's pixels.

    Args:
        depth_m: Depth image, metres, 0 = no data.
        window: ``(u0, u1, v0, v1)`` of the depth image to search.
        k_depth: ``(fx, fy, cx, cy)`` of the depth camera (undistorted).
        k_rgb: ``(fx, fy, cx, cy)`` of the RGB camera.
        dist_rgb: Its OpenCV distortion ``(k1, k2, p1, p2, k3)``.
        rgb_T_depth: Registration, 4x4.
        box: The blob's ``(x, y, w, h)`` in the RGB image.
        mask: The blob's pixels over its box.

    Returns:
        (N, 3) points in the depth camera frame, metres.
    """
    u0, u1, v0, v1 = window[0], window[1], window[2], window[3]
    out = np.empty(((u1 - u0) * (v1 - v0), 3))
    n = 0
    k1, k2, p1, p2, k3 = dist_rgb[0], dist_rgb[1], dist_rgb[2], dist_rgb[3], dist_rgb[4]
    bx, by, bw, bh = box[0], box[1], box[2], box[3]
    for v in range(v0, v1):
        for u in range(u0, u1):
            z = depth_m[v, u]
            if not z > 0.0:
                continue
            x = (u - k_depth[2]) / k_depth[0] * z
            y = (v - k_depth[3]) / k_depth[1] * z
            xr = rgb_T_depth[0, 0] * x + rgb_T_depth[0, 1] * y + rgb_T_depth[0, 2] * z
            yr = rgb_T_depth[1, 0] * x + rgb_T_depth[1, 1] * y + rgb_T_depth[1, 2] * z
            zr = rgb_T_depth[2, 0] * x + rgb_T_depth[2, 1] * y + rgb_T_depth[2, 2] * z
            xr += rgb_T_depth[0, 3]
            yr += rgb_T_depth[1, 3]
            zr += rgb_T_depth[2, 3]
            if zr <= 0.0:
                continue
            xn, yn = xr / zr, yr / zr
            r2 = xn * xn + yn * yn
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
            yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
            iu = int(np.floor(k_rgb[0] * xd + k_rgb[2])) - bx
            iv = int(np.floor(k_rgb[1] * yd + k_rgb[3])) - by
            if 0 <= iu < bw and 0 <= iv < bh and mask[iv, iu]:
                out[n, 0], out[n, 1], out[n, 2] = x, y, z
                n += 1
    return out[:n]


@njit(cache=True)
def marker_centre(
    points_m: Array, noise_coeff_per_m: float
) -> tuple[Array, int]:  # pragma: no cover - compiled
    """The per-axis median of a blob's depth points (N, 3) within the depth noise of their
    median depth (flying pixels at the blob's edge dropped), and how many those are;
    NaN if fewer than 3. Compiled: numpy's median costs ~20 µs a call on a few points."""
    out = np.full(3, np.nan)
    zm = np.median(points_m[:, 2])
    tol = max(0.03, 4.0 * noise_coeff_per_m * zm * zm)
    keep = np.abs(points_m[:, 2] - zm) < tol
    n = int(keep.sum())
    if n < 3:
        return out, n
    picked = points_m[keep]
    for a in range(3):
        out[a] = np.median(picked[:, a])
    return out, n
