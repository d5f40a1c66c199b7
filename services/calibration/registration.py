"""RGB <-> depth registration (seed 002 section 3.1): the transform between the two sensors
from board views both see, and the mapping of depth pixels into the colour image.

The seed's procedure (eqs. 1-7) back-projects a pixel to a ray at Z = 1, moves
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

from kinematics.transforms import invert_transform, make_transform
from services.calibration.board import Detection
from services.calibration.errors import CalibrationError
from sim.pinhole import Intrinsics, backproject_depth, project

__all__ = ["RegistrationResult", "board_pose", "depth_to_rgb_pixels", "estimate_rgb_T_depth"]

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
