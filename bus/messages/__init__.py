"""Typed, immutable bus messages (msgspec structs) and their schema registry."""

from __future__ import annotations

from bus.messages.ar import ArCommand, ArEvent, ArPart, ArParts, RealPartPose, RealParts
from bus.messages.base import FoxgloveTime, Message, Vec3, check_finite, check_len
from bus.messages.bench import BenchPing
from bus.messages.camera import (
    IMAGE_ENCODINGS,
    POINT_STRIDE_B,
    CameraInfo,
    CompressedImage,
    PointCloud,
    RawImage,
)
from bus.messages.command import (
    COMMAND_KINDS,
    CommandResult,
    DriverCommand,
    RobotCommand,
)
from bus.messages.health import HealthSummary, Heartbeat, ServiceHealth
from bus.messages.human import (
    JOINT_NAMES,
    GestureEvent,
    JointName,
    Person,
    SkeletonJoint,
    Skeletons,
)
from bus.messages.robot import ArmEstimate, JointState, MotionBound
from bus.messages.safety import LimitingPair, ProtectiveTerms, SpeedOverride
from bus.messages.sim import RobotStatus, TruthPoints

__all__ = [
    "ALL_MESSAGES",
    "COMMAND_KINDS",
    "IMAGE_ENCODINGS",
    "JOINT_NAMES",
    "POINT_STRIDE_B",
    "ArCommand",
    "ArEvent",
    "ArPart",
    "ArParts",
    "ArmEstimate",
    "BenchPing",
    "CameraInfo",
    "CommandResult",
    "CompressedImage",
    "DriverCommand",
    "FoxgloveTime",
    "GestureEvent",
    "HealthSummary",
    "Heartbeat",
    "JointName",
    "JointState",
    "LimitingPair",
    "Message",
    "MotionBound",
    "Person",
    "PointCloud",
    "ProtectiveTerms",
    "RawImage",
    "RealPartPose",
    "RealParts",
    "RobotCommand",
    "RobotStatus",
    "ServiceHealth",
    "SkeletonJoint",
    "Skeletons",
    "SpeedOverride",
    "TruthPoints",
    "Vec3",
    "check_finite",
    "check_len",
    "message_type",
]

#: Every message type, by schema name.
ALL_MESSAGES: dict[str, type[Message]] = {
    t.SCHEMA: t
    for t in (
        Heartbeat,
        HealthSummary,
        JointState,
        MotionBound,
        SpeedOverride,
        RawImage,
        CompressedImage,
        CameraInfo,
        PointCloud,
        Skeletons,
        GestureEvent,
        BenchPing,
        TruthPoints,
        RobotStatus,
        ArmEstimate,
        RobotCommand,
        CommandResult,
        DriverCommand,
        ArParts,
        ArEvent,
        ArCommand,
        RealParts,
    )
}


def message_type(schema: str) -> type[Message] | None:
    """The message type registered under ``schema`` (e.g. ``hricell.Heartbeat``)."""
    return ALL_MESSAGES.get(schema)
