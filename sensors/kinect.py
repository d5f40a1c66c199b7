"""The Kinect v1 (PrimeSense) as the cell models it: its lenses, the measured transform
between its two cameras, and its skeleton frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.robot_config import Placement
from kinematics.transforms import make_transform, rpy_to_matrix
from sensors.pinhole import Intrinsics

__all__ = [
    "CELL_T_SKELETON_SENSOR",
    "KINECT_V1_DEPTH",
    "KINECT_V1_RGB",
    "RGB_T_DEPTH_MATRIX",
    "kinect_rgb_T_depth",
    "placement_of",
]

Array = NDArray[np.float64]

#: Kinect v1 depth/IR intrinsics, the usual published values.
KINECT_V1_DEPTH = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5)
#: Kinect v1 RGB intrinsics (Burrus' calibration, rounded).
KINECT_V1_RGB = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)

#: [HRI-3D] eq. 5: the measured RGB <- depth transform (R nearly identity, t = 3 cm,
#: -1 cm). As printed its rotation is not exactly orthonormal; see kinect_rgb_T_depth.
RGB_T_DEPTH_MATRIX = np.array(
    [
        [0.99984, 0.00126, -0.01748, 0.03],
        [-0.00147, 0.99992, -0.01225, -0.01],
        [0.01747, 0.01227, 0.99977, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

#: Kinect skeleton space (x sensor-left, y up, z away) -> a cell frame with z up,
#: x away from the sensor, y to the sensor's left.
CELL_T_SKELETON_SENSOR = make_transform(rpy_to_matrix(np.pi / 2, 0.0, np.pi / 2), np.zeros(3))


def placement_of(matrix: Array) -> Placement:
    """A 4x4 transform as a :class:`Placement`, its rotation projected onto SO(3) first
    (the nearest rotation in the Frobenius norm)."""
    u, _, vt = np.linalg.svd(matrix[:3, :3])
    rot = u @ vt
    # R = Rz(yaw) Ry(pitch) Rx(roll), as Placement and rpy_to_matrix define it.
    pitch = float(np.arctan2(-rot[2, 0], np.hypot(rot[0, 0], rot[1, 0])))
    yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
    roll = float(np.arctan2(rot[2, 1], rot[2, 2]))
    return Placement(xyz_m=tuple(matrix[:3, 3].tolist()), rpy_rad=(roll, pitch, yaw))  # type: ignore[arg-type]


def kinect_rgb_T_depth() -> Placement:
    """[HRI-3D] eq. 5's ``rgb_T_depth`` as a proper rigid transform."""
    return placement_of(RGB_T_DEPTH_MATRIX)
