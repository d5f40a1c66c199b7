"""Rigid transforms as 4x4 homogeneous matrices (``A_T_B`` maps B coordinates to A)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "apply_transform",
    "invert_transform",
    "make_transform",
    "matrix_to_quaternion_xyzw",
    "quaternion_xyzw_to_matrix",
    "rpy_to_matrix",
    "z_to_quaternion_xyzw",
]

Array = NDArray[np.float64]


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Array:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed-axis X-Y-Z, the ROS/URDF convention)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def make_transform(rotation: Array, translation_m: Array) -> Array:
    """A 4x4 transform from a 3x3 rotation and a translation in metres."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation_m
    return t


def invert_transform(a_t_b: Array) -> Array:
    """``B_T_A`` from ``A_T_B`` (uses the rotation's transpose, no general inverse)."""
    r = a_t_b[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ a_t_b[:3, 3]
    return out


def apply_transform(a_t_b: Array, points_b: Array) -> Array:
    """Map points (..., 3) from frame B into frame A."""
    return points_b @ a_t_b[:3, :3].T + a_t_b[:3, 3]


def quaternion_xyzw_to_matrix(q_xyzw: Array) -> Array:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion_xyzw(rotation: Array) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` of a rotation matrix, ``w >= 0`` (Shepperd:
    from the largest of the four diagonal combinations, so it stays accurate near 180°)."""
    r = np.asarray(rotation, dtype=float)
    tr = float(np.trace(r))
    cands = [tr, float(r[0, 0]), float(r[1, 1]), float(r[2, 2])]
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = (s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s)
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s)
    v = np.asarray(q, dtype=float)
    v /= np.linalg.norm(v)
    if v[3] < 0:
        v = -v
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def z_to_quaternion_xyzw(u: Array) -> tuple[float, float, float, float]:
    """The shortest rotation ``(x, y, z, w)`` turning +z onto the unit vector ``u`` (a
    cylinder's axis: Foxglove's and RViz's cylinders stand along their z)."""
    c = float(u[2])
    if c < -1 + 1e-9:
        return (1.0, 0.0, 0.0, 0.0)  # +z onto -z: half a turn about x
    v = np.cross([0.0, 0.0, 1.0], u)
    q = np.array([v[0], v[1], v[2], 1.0 + c])
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
