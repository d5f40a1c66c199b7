"""The key-expression scheme: ``hricell/<cell>/<stream>``.

Every stream a service publishes is listed in :data:`STREAMS` with its message
type, so schemas, recordings and documentation come from one table.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from bus.messages import (
    ArCommand,
    ArEvent,
    ArmEstimate,
    ArParts,
    BenchPing,
    CameraInfo,
    CommandResult,
    CompressedImage,
    DriverCommand,
    GestureEvent,
    HealthSummary,
    Heartbeat,
    JointState,
    Message,
    MotionBound,
    PointCloud,
    RawImage,
    RealParts,
    RobotCommand,
    RobotStatus,
    Skeletons,
    SpeedOverride,
    TruthPoints,
)

__all__ = [
    "PREFIX",
    "STREAMS",
    "Priority",
    "StreamSpec",
    "cell_prefix",
    "stream_key",
    "stream_of",
    "validate_name",
]

PREFIX = "hricell"

#: Delivery priority, highest first. Safety traffic never queues behind images.
Priority = Literal["real_time", "interactive", "data", "background"]

_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")


def validate_name(kind: str, name: str) -> None:
    """Check that a cell/camera/service name is one key chunk (``[a-z0-9_-]``).

    Raises:
        ValueError: The name contains characters a key expression cannot hold.
    """
    if not _NAME_RE.match(name):
        raise ValueError(
            f"{kind} {name!r} must be lower-case letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )


@dataclass(frozen=True)
class StreamSpec:
    """One stream of the scheme.

    Attributes:
        pattern: The stream part of the key, ``{name}`` marking a variable chunk.
        msg_type: The message type published there.
        priority: zenoh delivery priority.
        description: What it carries.
    """

    pattern: str
    msg_type: type[Message]
    priority: Priority
    description: str

    def regex(self) -> re.Pattern[str]:
        """A regex matching the stream part of a concrete key."""
        return re.compile("^" + re.sub(r"\{[a-z_]+\}", r"[^/]+", self.pattern) + "$")


STREAMS: tuple[StreamSpec, ...] = (
    StreamSpec("camera/{camera}/depth", RawImage, "data", "depth image, 16UC1, mm, 0 = no data"),
    StreamSpec("camera/{camera}/rgb", RawImage, "data", "colour image, rgb8"),
    StreamSpec("camera/{camera}/rgb_jpeg", CompressedImage, "data", "colour image, JPEG"),
    StreamSpec("camera/{camera}/camera_info", CameraInfo, "data", "intrinsics of a camera"),
    StreamSpec(
        "camera/{camera}/points", PointCloud, "data", "decimated depth points, float32 xyz, m"
    ),
    StreamSpec("robot/joint_state", JointState, "interactive", "measured joint angles"),
    StreamSpec(
        "robot/motion_bound", MotionBound, "interactive", "planned joint speeds at override 1"
    ),
    StreamSpec("tracking/arm", ArmEstimate, "interactive", "the arm as the cameras track it"),
    StreamSpec("human/skeletons", Skeletons, "interactive", "tracked people"),
    StreamSpec("human/gestures", GestureEvent, "interactive", "take/place gesture events"),
    StreamSpec("ar/parts", ArParts, "data", "the virtual parts"),
    StreamSpec("ar/events", ArEvent, "interactive", "virtual parts taken, placed, refused"),
    StreamSpec("ar/command", ArCommand, "interactive", "list, remove or reset virtual parts"),
    StreamSpec("ar/real_parts", RealParts, "data", "real parts found on the table"),
    StreamSpec("camera/{camera}/overlay_jpeg", CompressedImage, "data", "the AR overlay, JPEG"),
    StreamSpec("safety/speed_override", SpeedOverride, "real_time", "allowed speed scale"),
    StreamSpec("health/{service}", Heartbeat, "data", "a service's heartbeat"),
    StreamSpec("monitor/health", HealthSummary, "data", "the cell's health summary"),
    StreamSpec("robot/status", RobotStatus, "interactive", "controller speed scale, task"),
    StreamSpec("sim/truth/joint_state", JointState, "data", "true link angles (simulator)"),
    StreamSpec("sim/truth/markers", TruthPoints, "data", "true marker positions (simulator)"),
    StreamSpec("sim/truth/skeletons", Skeletons, "data", "true skeleton joints (simulator)"),
    StreamSpec("sim/truth/parts", TruthPoints, "data", "true real-part positions (simulator)"),
    StreamSpec("commands/{sender}", RobotCommand, "interactive", "an application's robot commands"),
    StreamSpec(
        "commands/{sender}/result", CommandResult, "interactive", "what became of its commands"
    ),
    StreamSpec("robot/command", RobotCommand, "interactive", "validated commands, by priority"),
    StreamSpec("robot/result", CommandResult, "interactive", "the software robot's results"),
    StreamSpec("robot/driver/command", DriverCommand, "interactive", "moves to the sim controller"),
    StreamSpec("robot/driver/override", SpeedOverride, "real_time", "override the robot applies"),
    StreamSpec("bench/{name}", BenchPing, "real_time", "benchmark pings (hricell bench bus)"),
)

_COMPILED = tuple((spec, spec.regex()) for spec in STREAMS)


def cell_prefix(cell: str) -> str:
    """``hricell/<cell>``."""
    return f"{PREFIX}/{cell}"


def stream_key(cell: str, stream: str) -> str:
    """The full key of ``stream`` in ``cell``, e.g. ``hricell/c1/robot/joint_state``."""
    return f"{PREFIX}/{cell}/{stream}"


def stream_of(key: str) -> StreamSpec | None:
    """The :class:`StreamSpec` a concrete key belongs to, or ``None`` if unknown."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != PREFIX:
        return None
    for spec, rx in _COMPILED:
        if rx.match(parts[2]):
            return spec
    return None
