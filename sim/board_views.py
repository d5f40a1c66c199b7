"""Rendered views of a flat calibration board (ChArUco), for calibrations with known truth.

Each pixel's ray (with the camera's lens distortion) is intersected with the
board plane and the board image is sampled there, supersampled to anti-alias
the edges the corner detector relies on.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sensors.pinhole import Intrinsics, undistort

__all__ = ["BoardViewRenderer", "random_board_poses"]

Array = NDArray[np.float64]


class BoardViewRenderer:
    """Renders a flat board seen by one camera; the camera's (undistorted, supersampled)
    pixel rays are computed once.

    Args:
        k: The camera (its distortion bends the rays).
        supersample: Samples per pixel along each axis.
    """

    def __init__(self, k: Intrinsics, supersample: int = 3) -> None:
        self.k = k
        s = supersample
        offs = (np.arange(s) + 0.5) / s - 0.5
        u = np.arange(k.width)[None, :, None, None] + offs[None, None, None, :]
        v = np.arange(k.height)[:, None, None, None] + offs[None, None, :, None]
        u, v = np.broadcast_arrays(u.astype(float), v.astype(float))
        xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        self.xn, self.yn = undistort(xd, yd, k.dist) if k.distorted else (xd, yd)

    def render(
        self,
        camera_T_board: Array,
        board_image: NDArray[np.uint8],
        board_size_m: tuple[float, float],
        background: int = 90,
    ) -> NDArray[np.uint8]:
        """The grey image of the board at ``camera_T_board``.

        Args:
            camera_T_board: The board's pose; the board lies in its x-y plane with its
                image's top-left corner at the origin, x along the image's columns,
                y along its rows.
            board_image: The board's picture (grey, uint8).
            board_size_m: Its physical size (width along x, height along y), metres.
            background: Grey level where the board is not.
        """
        xn, yn = self.xn, self.yn
        r, o = camera_T_board[:3, :3], camera_T_board[:3, 3]
        n = r[:, 2]
        # Ray (xn, yn, 1) t meets the board plane n . p = n . o.
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (n @ o) / (n[0] * xn + n[1] * yn + n[2])
        px, py, pz = xn * t - o[0], yn * t - o[1], t - o[2]
        bx = px * r[0, 0] + py * r[1, 0] + pz * r[2, 0]
        by = px * r[0, 1] + py * r[1, 1] + pz * r[2, 1]
        h, w = board_image.shape
        col = bx / board_size_m[0] * w
        row = by / board_size_m[1] * h
        inside = (t > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        ci = np.clip(np.nan_to_num(col).astype(int), 0, w - 1)
        ri = np.clip(np.nan_to_num(row).astype(int), 0, h - 1)
        samples = np.where(inside, board_image[ri, ci], background).astype(np.float32)
        grey: NDArray[np.uint8] = np.clip(samples.mean(axis=(2, 3)), 0, 255).astype(np.uint8)
        return grey


def random_board_poses(
    rng: np.random.Generator,
    n: int,
    board_size_m: tuple[float, float],
    distance_m: tuple[float, float] = (0.5, 1.0),
    tilt_rad: float = 0.6,
) -> list[Array]:
    """``camera_T_board`` poses facing the camera, tilted up to ``tilt_rad``, roughly centred."""
    from kinematics.transforms import make_transform, rpy_to_matrix

    poses = []
    for _ in range(n):
        z = rng.uniform(*distance_m)
        roll, pitch = rng.uniform(-tilt_rad, tilt_rad, 2)
        rot = rpy_to_matrix(float(roll), float(pitch), float(rng.uniform(-0.3, 0.3)))
        centre = np.array([rng.uniform(-0.12, 0.12) * z, rng.uniform(-0.08, 0.08) * z, z])
        half = np.array([board_size_m[0] / 2, board_size_m[1] / 2, 0.0])
        poses.append(make_transform(rot, centre - rot @ half))
    return poses
