"""Calibration: camera intrinsics (ChArUco), camera <-> robot (affine and rigid + RANSAC),
hand-eye (AX = XB), and versioned calibration files."""

from services.calibration.board import BoardSpec, Detection, detect
from services.calibration.calibration_file import read_calibration, write_calibration
from services.calibration.errors import CalibrationError
from services.calibration.handeye import HandEyeResult, handeye, load_pose_pairs
from services.calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from services.calibration.rigid import (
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
    "read_calibration",
    "rigid_fit",
    "write_calibration",
]
