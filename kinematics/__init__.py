"""Kinematics of the cell's arm: a Pinocchio model from a DH table, FK, Jacobians,
closed-form and numerical IK, pose from three markers, collision capsules, URDF export,
and the rigid-transform helpers every layer uses.

Names load lazily (PEP 562): ``from kinematics import rpy_to_matrix`` does not
import Pinocchio or numba, so light users (players, configs) start fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the real imports, for type checkers
    from kinematics.arm_geometry import ArmGeometry, PlacedArm
    from kinematics.capsules import (
        ArmCapsules,
        CapsuleSet,
        ClosestPair,
        closest_pair,
        segment_distances,
    )
    from kinematics.dh import dh_matrix, static_part
    from kinematics.errors import (
        ClosedFormNotApplicableError,
        DegeneratePointsError,
        JointLimitError,
        KinematicsError,
        SingularityError,
        UnreachableError,
    )
    from kinematics.ik_closed_form import ClosedFormIK, IKSolution
    from kinematics.ik_numeric import NumericIK, NumericIKResult
    from kinematics.jit import KernelModeError, interpret_kernels, kernels_interpreted, njit
    from kinematics.joint_history import JointHistory
    from kinematics.kalman_bank import CHI2_99, KalmanBank
    from kinematics.model import ArmModel
    from kinematics.robot_config import (
        ArucoPlateSpec,
        CapsuleSpec,
        DHJoint,
        MarkerSpec,
        Placement,
        RobotConfig,
        load_robot_config,
    )
    from kinematics.sym3 import inverse3
    from kinematics.three_points import ThreePointPose, frame_from_points
    from kinematics.transforms import (
        apply_transform,
        invert_transform,
        make_transform,
        rpy_to_matrix,
    )
    from kinematics.urdf import to_urdf

_WHERE = {
    "ArmCapsules": "kinematics.capsules",
    "ArmGeometry": "kinematics.arm_geometry",
    "PlacedArm": "kinematics.arm_geometry",
    "ArmModel": "kinematics.model",
    "CapsuleSet": "kinematics.capsules",
    "CapsuleSpec": "kinematics.robot_config",
    "ClosedFormIK": "kinematics.ik_closed_form",
    "ClosedFormNotApplicableError": "kinematics.errors",
    "ClosestPair": "kinematics.capsules",
    "DHJoint": "kinematics.robot_config",
    "DegeneratePointsError": "kinematics.errors",
    "IKSolution": "kinematics.ik_closed_form",
    "JointHistory": "kinematics.joint_history",
    "JointLimitError": "kinematics.errors",
    "KinematicsError": "kinematics.errors",
    "KalmanBank": "kinematics.kalman_bank",
    "KernelModeError": "kinematics.jit",
    "interpret_kernels": "kinematics.jit",
    "kernels_interpreted": "kinematics.jit",
    "njit": "kinematics.jit",
    "CHI2_99": "kinematics.kalman_bank",
    "MarkerSpec": "kinematics.robot_config",
    "ArucoPlateSpec": "kinematics.robot_config",
    "NumericIK": "kinematics.ik_numeric",
    "NumericIKResult": "kinematics.ik_numeric",
    "Placement": "kinematics.robot_config",
    "RobotConfig": "kinematics.robot_config",
    "SingularityError": "kinematics.errors",
    "ThreePointPose": "kinematics.three_points",
    "UnreachableError": "kinematics.errors",
    "apply_transform": "kinematics.transforms",
    "closest_pair": "kinematics.capsules",
    "dh_matrix": "kinematics.dh",
    "frame_from_points": "kinematics.three_points",
    "inverse3": "kinematics.sym3",
    "invert_transform": "kinematics.transforms",
    "load_robot_config": "kinematics.robot_config",
    "make_transform": "kinematics.transforms",
    "rpy_to_matrix": "kinematics.transforms",
    "segment_distances": "kinematics.capsules",
    "static_part": "kinematics.dh",
    "to_urdf": "kinematics.urdf",
}

__all__ = [
    "CHI2_99",
    "ArmCapsules",
    "ArmGeometry",
    "ArmModel",
    "ArucoPlateSpec",
    "CapsuleSet",
    "CapsuleSpec",
    "ClosedFormIK",
    "ClosedFormNotApplicableError",
    "ClosestPair",
    "DHJoint",
    "DegeneratePointsError",
    "IKSolution",
    "JointHistory",
    "JointLimitError",
    "KalmanBank",
    "KernelModeError",
    "KinematicsError",
    "MarkerSpec",
    "NumericIK",
    "NumericIKResult",
    "PlacedArm",
    "Placement",
    "RobotConfig",
    "SingularityError",
    "ThreePointPose",
    "UnreachableError",
    "apply_transform",
    "closest_pair",
    "dh_matrix",
    "frame_from_points",
    "interpret_kernels",
    "inverse3",
    "invert_transform",
    "kernels_interpreted",
    "load_robot_config",
    "make_transform",
    "njit",
    "rpy_to_matrix",
    "segment_distances",
    "static_part",
    "to_urdf",
]


def __getattr__(name: str) -> Any:
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'kinematics' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
