"""RGB <-> depth registration ([HRI-3D] section 3.1): the transform between the two sensors
from board views both see, and the mapping of depth pixels into the colour image.

[HRI-3D]'s procedure (eqs. 1-7) back-projects a pixel to a ray at Z = 1, moves
that point by ``[R t]`` and projects it without dividing by its new depth (and
uses ``alpha_x`` for the y axis in eq. 7). That is only right for points 1 m
away; here a depth pixel is back-projected with its measured depth, moved, and
projected properly (with the colour camera's distortion).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from kinematics.transforms import invert_transform, make_transform
from sensors.calibration.board import Detection
from sensors.pinhole import Intrinsics, backproject_depth, project

__all__ = [
    "PixelGaps",
    "RegistrationResult",
    "board_pose",
    "depth_points_to_rgb",
    "depth_to_rgb_pixels",
    "estimate_rgb_T_depth",
    "pixel_gaps",
]

Array = NDArray[np.float64]


def board_pose(view: Detection, k: Intrinsics) -> Array:
    """``camera_T_board`` of one detection (PnP with the camera's intrinsics)."""
    ok, rvec, tvec = cv2.solvePnP(
        view.object_points, view.image_points, k.matrix(), np.asarray(k.dist, dtype=float)
    )
    if not ok:
        raise CalibrationError(f"{view.name}: board pose could not be estimated")
    rot, _ = cv2.Rodrigues(rvec)
    return make_transform(rot, tvec.ravel())


@dataclass(frozen=True)
class RegistrationResult:
    """The depth camera's pose in the RGB camera frame.

    Attributes:
        rgb_T_depth: 4x4, metres.
        per_view_translation_m: Each view's estimate of the translation, (N, 3).
        translation_std_m: Their spread per axis.
    """

    rgb_T_depth: Array
    per_view_translation_m: Array
    translation_std_m: Array


def estimate_rgb_T_depth(
    rgb_views: Sequence[Detection],
    depth_views: Sequence[Detection],
    k_rgb: Intrinsics,
    k_depth: Intrinsics,
) -> RegistrationResult:
    """Average ``rgb_T_board inv(depth_T_board)`` over views both cameras saw.

    Views pair by name. Rotations are averaged on SO(3) (the rotation nearest the
    mean matrix), translations arithmetically.

    Raises:
        CalibrationError: Fewer than 3 views seen by both cameras.
    """
    depth_by_name = {v.name: v for v in depth_views}
    estimates = []
    for rv in rgb_views:
        dv = depth_by_name.get(rv.name)
        if dv is None:
            continue
        estimates.append(board_pose(rv, k_rgb) @ invert_transform(board_pose(dv, k_depth)))
    if len(estimates) < 3:
        raise CalibrationError(
            f"{len(estimates)} views seen by both cameras; need at least 3 with the board in both"
        )
    u, _, vt = np.linalg.svd(sum(e[:3, :3] for e in estimates))
    rot = u @ np.diag([1.0, 1.0, float(np.linalg.det(u @ vt))]) @ vt
    trans = np.array([e[:3, 3] for e in estimates])
    return RegistrationResult(make_transform(rot, trans.mean(axis=0)), trans, trans.std(axis=0))


def depth_to_rgb_pixels(
    depth_m: Array, k_depth: Intrinsics, k_rgb: Intrinsics, rgb_T_depth: Array
) -> tuple[Array, Array]:
    """Where each depth pixel lands in the colour image: (u_rgb, v_rgb), NaN without depth."""
    pts = backproject_depth(k_depth, depth_m)
    moved = pts @ rgb_T_depth[:3, :3].T + rgb_T_depth[:3, 3]
    u, v = project(k_rgb, moved)
    valid = depth_m > 0
    return np.where(valid, u, np.nan), np.where(valid, v, np.nan)


def depth_points_to_rgb(
    u_px: Array,
    v_px: Array,
    z_m: Array,
    k_depth: Intrinsics,
    k_rgb: Intrinsics,
    rgb_T_depth: Array,
) -> tuple[Array, Array]:
    """:func:`depth_to_rgb_pixels` for scattered depth pixels (u, v) with depths ``z_m``."""
    from sensors.pinhole import undistort

    xn, yn = (u_px - k_depth.cx) / k_depth.fx, (v_px - k_depth.cy) / k_depth.fy
    if k_depth.distorted:
        xn, yn = undistort(xn, yn, k_depth.dist)
    pts = np.stack([xn * z_m, yn * z_m, z_m], axis=-1)
    return project(k_rgb, pts @ rgb_T_depth[:3, :3].T + rgb_T_depth[:3, 3])


@dataclass(frozen=True)
class PixelGaps:
    """How far a depth pixel lands from where the colour camera saw the same board corner.

    Attributes:
        before_px: Per view, the mean gap with no registration (the depth pixel's
            coordinates scaled to the colour image's size, i.e. overlaying the images).
        after_px: Per view, the mean gap after mapping with ``rgb_T_depth``.
    """

    before_px: list[float]
    after_px: list[float]

    @property
    def mean_before_px(self) -> float:
        """Mean over views, before."""
        return float(np.mean(self.before_px))

    @property
    def mean_after_px(self) -> float:
        """Mean over views, after."""
        return float(np.mean(self.after_px))


def pixel_gaps(
    pairs: Sequence[tuple[Detection, Detection]],
    k_rgb: Intrinsics,
    k_depth: Intrinsics,
    rgb_T_depth: Array,
) -> PixelGaps:
    """The gap at every board corner seen in both images of each (rgb, depth) pair.

    A corner's depth is where the depth camera's board pose puts it (an IR image has
    no depth of its own); the depth pixel is then moved with the registration.
    """
    before, after = [], []
    sx, sy = k_rgb.width / k_depth.width, k_rgb.height / k_depth.height
    for rgb_view, depth_view in pairs:
        rgb_px = {
            tuple(p): q
            for p, q in zip(
                rgb_view.object_points.reshape(-1, 3).tolist(),
                rgb_view.image_points.reshape(-1, 2).astype(float),
                strict=True,
            )
        }
        obj = depth_view.object_points.reshape(-1, 3).astype(float)
        img = depth_view.image_points.reshape(-1, 2).astype(float)
        both = [i for i, p in enumerate(obj.tolist()) if tuple(p) in rgb_px]
        if not both:
            continue
        target = np.array([rgb_px[tuple(obj[i].tolist())] for i in both])
        depth_T_board = board_pose(depth_view, k_depth)
        z = (obj[both] @ depth_T_board[:3, :3].T + depth_T_board[:3, 3])[:, 2]
        u, v = depth_points_to_rgb(img[both, 0], img[both, 1], z, k_depth, k_rgb, rgb_T_depth)
        after.append(float(np.mean(np.hypot(u - target[:, 0], v - target[:, 1]))))
        naive = img[both] * np.array([sx, sy])  # the images overlaid, scaled to one size
        before.append(float(np.mean(np.linalg.norm(naive - target, axis=1))))
    if not after:
        raise CalibrationError("no board corner was seen in both images of any view pair")
    return PixelGaps(before, after)
