"""Foreground pixels to a point cloud in the robot base frame, with the robot taken out.

The robot moves, so the background model cannot hold it: every foreground pixel
whose back-projected point lies inside one of the arm's collision capsules (placed
from the joint state by the compiled DH kinematics of ``kinematics.arm_geometry``)
grown by ``robot_margin_m`` is dropped. The margin covers the capsules' own slack,
the markers and a held part, the calibration error and the depth noise. Pixels are
taken on a ``stride`` grid (every pixel of a 640x480 frame is ~4x more than the
body fit needs).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from sensors.pinhole import Intrinsics

__all__ = ["ForegroundCloud", "foreground_points"]

Array = NDArray[np.float64]


@njit(cache=True)
def _points_kernel(
    depth: Array,
    mask: NDArray[np.bool_],
    stride: int,
    depth_stride: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    base_T_cam: Array,
    p0: Array,
    p1: Array,
    radius: Array,
    margin: float,
    out: Array,
    pix: NDArray[np.int32],
) -> tuple[int, int]:  # pragma: no cover - compiled
    gh, gw = mask.shape
    n = 0
    robot = 0
    k = p0.shape[0]
    # A sphere around every grown capsule: a point outside it is in none, so most
    # points (people away from the arm) skip the capsules.
    sx = sy = sz = 0.0
    for c in range(k):
        sx += 0.5 * (p0[c, 0] + p1[c, 0]) / k
        sy += 0.5 * (p0[c, 1] + p1[c, 1]) / k
        sz += 0.5 * (p0[c, 2] + p1[c, 2]) / k
    reach = 0.0
    for c in range(k):
        for e in (p0, p1):
            d = math.sqrt((e[c, 0] - sx) ** 2 + (e[c, 1] - sy) ** 2 + (e[c, 2] - sz) ** 2)
            reach = max(reach, d + radius[c] + margin)
    reach2 = (reach * (1.0 + 1e-9) + 1e-9) ** 2
    for gi in range(gh):
        for gj in range(gw):
            i, j = gi * stride, gj * stride
            z = depth[gi * depth_stride, gj * depth_stride]
            if not mask[gi, gj] or not 0.0 < z < 1.0e6:  # NaN or 0: no data
                continue
            xc = (j - cx) * z / fx
            yc = (i - cy) * z / fy
            x = base_T_cam[0, 0] * xc + base_T_cam[0, 1] * yc + base_T_cam[0, 2] * z
            y = base_T_cam[1, 0] * xc + base_T_cam[1, 1] * yc + base_T_cam[1, 2] * z
            zz = base_T_cam[2, 0] * xc + base_T_cam[2, 1] * yc + base_T_cam[2, 2] * z
            x += base_T_cam[0, 3]
            y += base_T_cam[1, 3]
            zz += base_T_cam[2, 3]
            inside = False
            near = (x - sx) ** 2 + (y - sy) ** 2 + (zz - sz) ** 2 <= reach2
            for c in range(k if near else 0):
                ax, ay, az = p0[c, 0], p0[c, 1], p0[c, 2]
                dx, dy, dz = p1[c, 0] - ax, p1[c, 1] - ay, p1[c, 2] - az
                ll = dx * dx + dy * dy + dz * dz
                t = 0.0
                if ll > 0.0:
                    t = ((x - ax) * dx + (y - ay) * dy + (zz - az) * dz) / ll
                    t = min(1.0, max(0.0, t))
                ex, ey, ez = x - ax - t * dx, y - ay - t * dy, zz - az - t * dz
                if math.sqrt(ex * ex + ey * ey + ez * ez) < radius[c] + margin:
                    inside = True
                    break
            if inside:
                robot += 1
                continue
            out[n, 0], out[n, 1], out[n, 2] = x, y, zz
            pix[n, 0], pix[n, 1] = i, j
            n += 1
    return n, robot


class ForegroundCloud:
    """Foreground points of one frame.

    Attributes:
        points_m: (N, 3) base frame, metres.
        pixels: (N, 2) their (row, column).
        robot_pixels: Foreground pixels (on the grid) dropped as the robot.
    """

    def __init__(self, points_m: Array, pixels: NDArray[np.int32], robot_pixels: int) -> None:
        self.points_m = points_m
        self.pixels = pixels
        self.robot_pixels = robot_pixels


def foreground_points(
    depth_m: Array,
    mask: NDArray[np.bool_],
    k: Intrinsics,
    base_T_cam: Array,
    robot_p0: Array | None = None,
    robot_p1: Array | None = None,
    robot_radius: Array | None = None,
    robot_margin_m: float = 0.08,
    stride: int = 2,
    depth_on_grid: bool = False,
) -> ForegroundCloud:
    """The foreground pixels as base-frame points, minus those inside the robot's
    capsules (``robot_*``: ends (K, 3) and radii (K,), base frame). ``mask`` is on the
    ``stride`` grid of the image (every ``stride``-th pixel of each row and column, as
    :class:`~perception.skeleton.background.BackgroundModel` gives it); ``depth_m`` is
    the whole image (m), or that grid of it if ``depth_on_grid``.
    """
    if depth_on_grid and depth_m.shape != mask.shape:
        raise ValueError(f"mask is {mask.shape}, the depth grid is {depth_m.shape}")
    h, w = depth_m.shape
    want = (-(-h // stride), -(-w // stride))
    if not depth_on_grid and mask.shape != want:
        raise ValueError(f"mask is {mask.shape}, the stride-{stride} grid of {h}x{w} is {want}")
    if robot_p0 is None or robot_p1 is None or robot_radius is None:
        robot_p0 = robot_p1 = np.zeros((0, 3))
        robot_radius = np.zeros(0)
    cap = int(mask.sum())
    out = np.empty((cap, 3))
    pix = np.empty((cap, 2), dtype=np.int32)
    d = np.ascontiguousarray(depth_m, dtype=float)  # the kernel skips NaN
    n, robot = _points_kernel(
        d,
        np.ascontiguousarray(mask),
        stride,
        1 if depth_on_grid else stride,
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        np.ascontiguousarray(base_T_cam, dtype=float),
        np.ascontiguousarray(robot_p0, dtype=float),
        np.ascontiguousarray(robot_p1, dtype=float),
        np.ascontiguousarray(robot_radius, dtype=float),
        robot_margin_m,
        out,
        pix,
    )
    return ForegroundCloud(out[:n], pix[:n], robot)
