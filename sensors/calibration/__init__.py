"""Calibration: camera intrinsics (ChArUco), camera <-> robot (affine and rigid + RANSAC),
hand-eye (AX = XB), depth <-> RGB registration: the maths, no bus (the procedures that
collect the views are the calibration service, ``hricell calibrate`` the command)."""

from bus.errors import CalibrationError
from sensors.calibration.board import BoardSpec, Detection, detect
from sensors.calibration.handeye import HandEyeResult, handeye, load_pose_pairs
from sensors.calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from sensors.calibration.rigid import (
    AffineFit,
    RigidFit,
    affine_fit,
    orthonormality_error,
    ransac_rigid_fit,
    rigid_fit,
)

__all__ = [
    "AffineFit",
    "BoardSpec",
    "CalibrationError",
    "Detection",
    "HandEyeResult",
    "IntrinsicsResult",
    "RigidFit",
    "affine_fit",
    "calibrate_intrinsics",
    "detect",
    "handeye",
    "load_pose_pairs",
    "orthonormality_error",
    "ransac_rigid_fit",
    "rigid_fit",
]
