"""Pinhole cameras with OpenCV (plumb-bob) distortion: projection, rays, back-projection.

Camera frame: x right, y down, z forward (optical axis), metres. ``base_T_camera``
places the camera in the cell.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

__all__ = ["Intrinsics", "backproject_depth", "distort", "pixel_rays", "project", "undistort"]

Array = NDArray[np.float64]


class Intrinsics(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A camera's intrinsics.

    Attributes:
        width: Pixels per row.
        height: Rows.
        fx: Focal length along x, pixels.
        fy: Focal length along y, pixels.
        cx: Principal point x, pixels.
        cy: Principal point y, pixels.
        dist: OpenCV distortion (k1, k2, p1, p2, k3).
    """

    width: Annotated[int, msgspec.Meta(gt=0)]
    height: Annotated[int, msgspec.Meta(gt=0)]
    fx: Annotated[float, msgspec.Meta(gt=0)]
    fy: Annotated[float, msgspec.Meta(gt=0)]
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def matrix(self) -> Array:
        """The 3x3 K matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def distorted(self) -> bool:
        """True if any distortion coefficient is non-zero."""
        return any(self.dist)


def distort(xn: Array, yn: Array, dist: tuple[float, ...]) -> tuple[Array, Array]:
    """Apply plumb-bob distortion to normalised coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


def undistort(
    xd: Array, yd: Array, dist: tuple[float, ...], iterations: int = 20
) -> tuple[Array, Array]:
    """Invert :func:`distort` by fixed-point iteration (OpenCV's method)."""
    k1, k2, p1, p2, k3 = dist
    xn, yn = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        dx = 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        dy = p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        xn = (xd - dx) / radial
        yn = (yd - dy) / radial
    return xn, yn


def pixel_rays(k: Intrinsics) -> Array:
    """Unit ray direction of every pixel centre in the camera frame, (H, W, 3).

    With distortion, each pixel's ray is where the lens sends it (undistorted).
    """
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    xn, yn = undistort(xd, yd, k.dist) if k.distorted else (xd, yd)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
    unit: Array = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    return unit


def project(k: Intrinsics, points_cam: Array) -> tuple[Array, Array]:
    """Pixel coordinates (u, v) of camera-frame points (..., 3), with distortion."""
    z = points_cam[..., 2]
    xn, yn = points_cam[..., 0] / z, points_cam[..., 1] / z
    if k.distorted:
        xn, yn = distort(xn, yn, k.dist)
    return k.fx * xn + k.cx, k.fy * yn + k.cy


def backproject_depth(k: Intrinsics, depth_m: Array) -> Array:
    """Camera-frame points (H, W, 3) from a depth image in metres (z along the axis; 0 = none)."""
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    xn, yn = undistort(xd, yd, k.dist) if k.distorted else (xd, yd)
    return np.stack([xn * depth_m, yn * depth_m, depth_m], axis=-1)
