"""The human body as capsules between skeleton joints, shared by the simulator (which
renders people with it) and the safety core (which measures separation with it)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["BONES", "body_capsules", "standing_pose"]

Array = NDArray[np.float64]

#: Body capsules: (name, joint a, joint b, radius m). 15 capsules, sized for an adult.
BONES: tuple[tuple[str, str, str, float], ...] = (
    ("head", "spine_shoulder", "head", 0.10),
    ("torso", "spine_base", "spine_shoulder", 0.15),
    ("shoulder_left", "spine_shoulder", "shoulder_left", 0.06),
    ("shoulder_right", "spine_shoulder", "shoulder_right", 0.06),
    ("upper_arm_left", "shoulder_left", "elbow_left", 0.05),
    ("upper_arm_right", "shoulder_right", "elbow_right", 0.05),
    ("forearm_left", "elbow_left", "wrist_left", 0.04),
    ("forearm_right", "elbow_right", "wrist_right", 0.04),
    ("hand_left", "wrist_left", "hand_left", 0.045),
    ("hand_right", "wrist_right", "hand_right", 0.045),
    ("thigh_left", "hip_left", "knee_left", 0.075),
    ("thigh_right", "hip_right", "knee_right", 0.075),
    ("shin_left", "knee_left", "ankle_left", 0.055),
    ("shin_right", "knee_right", "ankle_right", 0.055),
    ("pelvis", "hip_left", "hip_right", 0.09),
)


def body_capsules(joints: dict[str, Array]) -> list[tuple[str, Array, Array, float]]:
    """The capsules of the bones whose two joints are present.

    Args:
        joints: Joint name -> position (3,), metres.

    Returns:
        ``(bone name, end a (3,) m, end b (3,) m, radius m)`` per bone.
    """
    return [
        (name, joints[a], joints[b], r) for name, a, b, r in BONES if a in joints and b in joints
    ]


def standing_pose() -> dict[str, Array]:
    """A built-in standing adult (1.75 m), feet at z = 0, facing +x, in metres."""
    y_z = {
        "spine_base": (0.0, 0.95),
        "spine_mid": (0.0, 1.15),
        "spine_shoulder": (0.0, 1.42),
        "neck": (0.0, 1.50),
        "head": (0.0, 1.64),
        "shoulder_left": (0.19, 1.40),
        "elbow_left": (0.22, 1.12),
        "wrist_left": (0.24, 0.88),
        "hand_left": (0.25, 0.80),
        "shoulder_right": (-0.19, 1.40),
        "elbow_right": (-0.22, 1.12),
        "wrist_right": (-0.24, 0.88),
        "hand_right": (-0.25, 0.80),
        "hip_left": (0.10, 0.92),
        "knee_left": (0.10, 0.50),
        "ankle_left": (0.10, 0.08),
        "foot_left": (0.10, 0.03),
        "hip_right": (-0.10, 0.92),
        "knee_right": (-0.10, 0.50),
        "ankle_right": (-0.10, 0.08),
        "foot_right": (-0.10, 0.03),
    }
    return {k: np.array([0.0, y, z]) for k, (y, z) in y_z.items()}
