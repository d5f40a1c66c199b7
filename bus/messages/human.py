"""Human messages: tracked skeletons in a named frame."""

from __future__ import annotations

import math
from typing import ClassVar, Literal, get_args

import msgspec

from bus.messages.base import (
    MAX_CELL_COORD_M,
    Message,
    NonNegInt,
    Unit,
    Vec3,
    check_finite,
    check_within,
)

__all__ = ["JOINT_NAMES", "GestureEvent", "JointName", "Person", "SkeletonJoint", "Skeletons"]

#: Joint names follow the Kinect SDK (v2 JointType), in snake case.
#: Kinect v1 and NITE joints map onto this set (HipCenter -> spine_base,
#: ShoulderCenter -> spine_shoulder, NITE torso -> spine_mid).
JointName = Literal[
    "spine_base",
    "spine_mid",
    "neck",
    "head",
    "shoulder_left",
    "elbow_left",
    "wrist_left",
    "hand_left",
    "shoulder_right",
    "elbow_right",
    "wrist_right",
    "hand_right",
    "hip_left",
    "knee_left",
    "ankle_left",
    "foot_left",
    "hip_right",
    "knee_right",
    "ankle_right",
    "foot_right",
    "spine_shoulder",
    "hand_tip_left",
    "thumb_left",
    "hand_tip_right",
    "thumb_right",
]
JOINT_NAMES: tuple[str, ...] = get_args(JointName)


class SkeletonJoint(msgspec.Struct, frozen=True, kw_only=True):
    """One joint of a tracked person.

    Attributes:
        name: Kinect-SDK joint name.
        position_m: Position in the message's frame, metres.
        velocity_m_s: Velocity in the message's frame, m/s (zeros if not estimated).
        confidence: 1 = measured this frame, lower = inferred or predicted.
        covariance_m2: Position covariance, 3x3 row-major, m²; empty means
            unknown and consumers must assume the worst.
    """

    name: JointName
    position_m: Vec3
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)
    confidence: Unit = 1.0
    covariance_m2: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        # 21 joints a person, several people a frame, on every decode: one sum for the
        # usual all-finite joint, and the fields' names only for a bad one (the checks
        # in the same order as ever, so a bad joint gets the same reason).
        finite = math.isfinite(
            sum(self.position_m) + sum(self.velocity_m_s) + sum(self.covariance_m2)
        )
        if not finite:
            check_finite(f"{self.name}.position_m", self.position_m)
            check_finite(f"{self.name}.velocity_m_s", self.velocity_m_s)
        # Finite but absurd (1e300) positions overflow the consumers' arithmetic (the AR
        # overlay's hand pose did): no cell's joint is 10 km from the base.
        x, y, z = self.position_m
        lim = MAX_CELL_COORD_M
        if not (-lim <= x <= lim and -lim <= y <= lim and -lim <= z <= lim):
            check_within(f"{self.name}.position_m", self.position_m)
        if self.covariance_m2:
            if len(self.covariance_m2) != 9:
                raise ValueError(
                    f"{self.name}.covariance_m2 has {len(self.covariance_m2)} entries, "
                    "expected 9 (3x3 row-major) or none"
                )
            if not finite:
                check_finite(f"{self.name}.covariance_m2", self.covariance_m2)


class Person(msgspec.Struct, frozen=True, kw_only=True):
    """A tracked person: a stable id and their joints."""

    track_id: NonNegInt
    joints: tuple[SkeletonJoint, ...]

    def __post_init__(self) -> None:
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"person {self.track_id}: joints repeated: {', '.join(dup)}")

    def joint(self, name: str) -> SkeletonJoint | None:
        """The joint called ``name``, or ``None`` if this person lacks it."""
        for j in self.joints:
            if j.name == name:
                return j
        return None


class Skeletons(Message, frozen=True, kw_only=True):
    """Every person tracked in one frame (``human/skeletons``)."""

    SCHEMA: ClassVar[str] = "hricell.Skeletons"

    people: tuple[Person, ...]
    source: str = ""


class GestureEvent(Message, frozen=True, kw_only=True):
    """A take or place gesture (``human/gestures``, [HRI-3D] section 5).

    Attributes:
        track_id: The person (their ``human/skeletons`` track id).
        gesture: ``take`` (upper arm and forearm at about 90 deg, held) or ``place``
            (the arm stretched out, held).
        hand: Which arm made it.
        position_m: The hand's position in the message's frame, metres.
        elbow_angle_deg: The angle between upper arm and forearm when it fired.
    """

    SCHEMA: ClassVar[str] = "hricell.GestureEvent"

    track_id: NonNegInt
    gesture: Literal["take", "place"]
    hand: Literal["left", "right"]
    position_m: Vec3
    elbow_angle_deg: float = 0.0

    def __post_init__(self) -> None:
        check_finite("position_m", self.position_m)
