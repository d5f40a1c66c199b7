"""Kinematics of the cell's arm, and the rigid-transform helpers every layer uses.

The Pinocchio DH model, IK and collision capsules arrive with the kinematics issue.
"""

from kinematics.transforms import apply_transform, invert_transform, make_transform, rpy_to_matrix

__all__ = ["apply_transform", "invert_transform", "make_transform", "rpy_to_matrix"]
