"""Tool pose from three marker points, with its covariance propagated from the points'.

The frame is built as in [KINECT-ERR]: origin at marker 1, x towards marker 2,
z normal to the markers' plane, y = z x x. The tool pose is the observed marker
frame composed with the inverse of the same frame built from the markers'
known positions on the tool, so it is exact for exact points.

The 6x6 covariance is first-order: ``J diag(S1, S2, S3) J^T`` with ``J`` the
derivative of ``[translation; rotation]`` with respect to the nine point
coordinates (central differences; the map is smooth away from collinearity).
Rotation perturbations are in the base axes: ``R' = exp([d]) R``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.errors import DegeneratePointsError
from kinematics.robot_config import MarkerSpec
from kinematics.transforms import invert_transform

__all__ = ["ThreePointPose", "frame_from_points"]

Array = NDArray[np.float64]

#: The three markers must span a triangle whose smallest angle's sine exceeds this.
MIN_SINE = 1e-3


def frame_from_points(p1: Array, p2: Array, p3: Array) -> Array:
    """``ref_T_markers``: origin p1, x to p2, z normal to the plane (p1, p2, p3).

    Raises:
        DegeneratePointsError: Points coincide or are (nearly) collinear.
    """
    x = p2 - p1
    nx = float(np.linalg.norm(x))
    v = p3 - p1
    nv = float(np.linalg.norm(v))
    if nx < 1e-9 or nv < 1e-9:
        raise DegeneratePointsError(
            f"marker points coincide (|p2 - p1| = {nx:.2e} m, |p3 - p1| = {nv:.2e} m)"
        )
    x = x / nx
    z = _cross(x, v)
    nz = float(np.linalg.norm(z))
    if nz / nv < MIN_SINE:
        raise DegeneratePointsError(
            f"marker points are collinear (sine of their angle {nz / nv:.1e} < {MIN_SINE:g})"
        )
    z = z / nz
    y = _cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, p1
    return t


def _cross(a: Array, b: Array) -> Array:
    """``a x b`` over the last axis (np.cross's axis handling costs ~10 us a call)."""
    c: Array = np.empty(np.broadcast_shapes(a.shape, b.shape))
    c[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    c[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    c[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return c


def _frames_batch(p: Array) -> Array:
    """:func:`frame_from_points` for a batch of point triples (B, 3, 3), no checks."""
    x = p[:, 1] - p[:, 0]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    z = _cross(x, p[:, 2] - p[:, 0])
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = _cross(z, x)
    t = np.zeros((len(p), 4, 4))
    t[:, :3, 0], t[:, :3, 1], t[:, :3, 2], t[:, :3, 3] = x, y, z, p[:, 0]
    t[:, 3, 3] = 1.0
    return t


def _unit_steps() -> Array:
    """(18, 3, 3): each coordinate of the three points moved by +1 then -1."""
    steps = np.zeros((18, 3, 3))
    for k in range(9):
        i, axis = divmod(k, 3)
        steps[2 * k, i, axis] = 1.0
        steps[2 * k + 1, i, axis] = -1.0
    steps.flags.writeable = False
    return steps


_STEPS = _unit_steps()


class ThreePointPose:
    """Tool pose from the three markers of ``spec`` (positions in the tool frame).

    Args:
        spec: The markers' positions on the tool.
    """

    def __init__(self, spec: MarkerSpec) -> None:
        self.model_points = np.array([spec.p1_m, spec.p2_m, spec.p3_m], dtype=float)
        self.markers_T_tool = invert_transform(frame_from_points(*self.model_points))

    def tool_pose(self, points: Array) -> Array:
        """``ref_T_tool`` from the markers observed at ``points`` (3x3, rows p1, p2, p3)."""
        return frame_from_points(points[0], points[1], points[2]) @ self.markers_T_tool

    def tool_pose_with_covariance(
        self, points: Array, point_covariances: Array, step_m: float = 1e-6
    ) -> tuple[Array, Array]:
        """The pose and its 6x6 covariance (``[x y z, rx ry rz]``, m² and rad²).

        Args:
            points: Observed marker positions, 3x3 (rows), metres.
            point_covariances: Their 3x3 covariances, shape (3, 3, 3), m².
            step_m: Finite-difference step.
        """
        pose = self.tool_pose(points)
        # All 18 perturbed point sets at once (one batched frame construction).
        frames = _frames_batch(points[None] + _STEPS * step_m) @ self.markers_T_tool
        rel = frames[:, :3, :3] @ pose[:3, :3].T  # rotation relative to the estimate
        # For the small rotations of a finite difference, log(R) = vee(R - R^T) / 2 to
        # O(step^2), below the difference's own error.
        rot = 0.5 * np.stack(
            [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]],
            axis=1,
        )
        trans = frames[:, :3, 3]
        jac = np.zeros((6, 9))
        jac[:3] = ((trans[0::2] - trans[1::2]) / (2 * step_m)).T
        jac[3:] = ((rot[0::2] - rot[1::2]) / (2 * step_m)).T
        sigma = np.zeros((9, 9))
        for i in range(3):
            sigma[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = point_covariances[i]
        cov = jac @ sigma @ jac.T
        return pose, 0.5 * (cov + cov.T)
