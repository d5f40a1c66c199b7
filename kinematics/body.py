"""The human body as capsules between skeleton joints, shared by the simulator (which
renders people with it) and the safety core (which measures separation with it)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["BONES", "body_capsules"]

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
