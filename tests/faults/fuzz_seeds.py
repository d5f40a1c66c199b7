"""Valid messages of every schema, shaped for the fuzzed cell (its robot, a small camera),
for the mutations to start from and to interleave with the bad payloads."""

from __future__ import annotations

import math
import time

import numpy as np

from bus.messages import (
    ArCommand,
    ArEvent,
    ArmEstimate,
    ArPart,
    ArParts,
    BenchPing,
    CameraInfo,
    CommandResult,
    CompressedImage,
    DriverCommand,
    FoxgloveTime,
    GestureEvent,
    HealthSummary,
    Heartbeat,
    JointState,
    Message,
    MotionBound,
    Person,
    PointCloud,
    RawImage,
    RealPartPose,
    RealParts,
    RobotCommand,
    RobotStatus,
    ServiceHealth,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
    TruthPoints,
)
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.body import standing_pose
from sensors.pinhole import Intrinsics
from sim.scene import CameraSpec

__all__ = [
    "CAMERA",
    "JOINTS",
    "T_TEMPLATE",
    "fresh_stamp",
    "person",
    "restamp",
    "seed",
]

JOINTS = tuple(
    j.name for j in load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml").joints
)
_SMALL = Intrinsics(width=32, height=24, fx=28.0, fy=28.0, cx=15.5, cy=11.5)
#: A small camera, so a frame is a few kB and 100 000 of them take seconds.
CAMERA = CameraSpec(
    name="c", look_from_m=(1.6, 0.9, 1.4), look_at_m=(0.45, 0.0, 0.2), depth=_SMALL, rgb=_SMALL
)


def _k(i: Intrinsics) -> tuple[float, ...]:
    return (i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0)


def _image(t: int, encoding: str, phase: float) -> RawImage:
    w, h = _SMALL.width, _SMALL.height
    if encoding == "16UC1":
        depth = np.full((h, w), 2000 + int(500 * math.sin(phase)), dtype="<u2")
        depth[h // 3 :, : w // 2] = 1200
        data, step = depth.tobytes(), 2 * w
    else:
        rgb = np.zeros((h, w, 3), dtype=np.uint8)
        rgb[..., 0] = int(127 + 120 * math.sin(phase))
        data, step = rgb.tobytes(), 3 * w
    return RawImage(
        stamp_ns=t,
        timestamp=FoxgloveTime.from_ns(t),
        frame_id="c_depth" if encoding == "16UC1" else "c_rgb",
        width=w,
        height=h,
        encoding=encoding,  # type: ignore[arg-type]
        step=step,
        data=data,
    )


def person(t: int, x_m: float, track_id: int = 1) -> Skeletons:
    """One standing person ``x_m`` in front of the robot, walking toward it."""
    joints = tuple(
        SkeletonJoint(
            name=n,  # type: ignore[arg-type]
            position_m=(float(p[0] + x_m), float(p[1] + 0.1), float(p[2])),
            velocity_m_s=(-0.4, 0.0, 0.0),
            confidence=0.9,
            covariance_m2=(1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3),
        )
        for n, p in standing_pose().items()
    )
    return Skeletons(
        stamp_ns=t, frame_id="base", people=(Person(track_id=track_id, joints=joints),)
    )


def seed(msg_type: type[Message], t: int, phase: float = 0.0) -> Message:
    """A valid ``msg_type`` message stamped ``t`` (``phase`` varies the values)."""
    s = math.sin(phase)
    q = (0.3 * s, 0.2, -0.1, 0.0, -1.2, 0.1 * s)
    ts = FoxgloveTime.from_ns(t)
    if msg_type is JointState:
        return JointState(
            stamp_ns=t,
            frame_id="base",
            names=JOINTS,
            position_rad=q,
            velocity_rad_s=(0.2 * math.cos(phase), 0.0, 0.0, 0.0, 0.0, 0.0),
            effort_nm=(1.0, 2.0, 1.0, 0.1, 0.1, 0.0),
        )
    if msg_type is Skeletons:
        return person(t, 1.3 + 0.6 * s)
    if msg_type is MotionBound:
        return MotionBound(
            stamp_ns=t, names=JOINTS, velocity_bound_rad_s=(1.0 + 0.5 * s, 0.5, 0.5, 0.0, 2.0, 0.0),
            move_ids=("1:r1",),
        )  # fmt: skip
    if msg_type is RawImage:
        return _image(t, "16UC1" if phase % 2 < 1 else "rgb8", phase)
    if msg_type is CameraInfo:
        return CameraInfo(
            stamp_ns=t, timestamp=ts, frame_id="c_depth", width=32, height=24, K=_k(_SMALL)
        )
    if msg_type is PointCloud:
        xyz = np.array([[0.1 * s, 0.0, 1.5], [0.0, 0.2, 2.0 + s]], dtype="<f4")
        return PointCloud(stamp_ns=t, timestamp=ts, frame_id="c_depth", data=xyz.tobytes())
    if msg_type is CompressedImage:
        return CompressedImage(stamp_ns=t, timestamp=ts, format="jpeg", data=b"\xff\xd8\xff\xd9")
    if msg_type is SpeedOverride:
        scale = round(0.5 + 0.4 * s, 3)
        return SpeedOverride(stamp_ns=t, frame_id="base", scale=scale, stop=False, seq=7)
    if msg_type is Heartbeat:
        return Heartbeat(
            stamp_ns=t, service="fuzz", kind="k", host="h", pid=42, seq=3, uptime_s=1.5,
            period_s=0.5, rejected={"hricell/fz/x": 2}, dropped_stale={"hricell/fz/y": 1},
        )  # fmt: skip
    if msg_type is HealthSummary:
        row = ServiceHealth(service="fuzz", healthy=True, status="ok", age_s=0.1)
        return HealthSummary(stamp_ns=t, services=(row,), all_healthy=True)
    if msg_type is GestureEvent:
        return GestureEvent(
            stamp_ns=t, frame_id="base", track_id=1, gesture="take" if s > 0 else "place",
            hand="right", position_m=(0.9, -0.2, 1.1), elbow_angle_deg=90.0,
        )  # fmt: skip
    if msg_type is BenchPing:
        return BenchPing(stamp_ns=t, seq=1, payload=b"ping")
    if msg_type is TruthPoints:
        return TruthPoints(stamp_ns=t, frame_id="base", names=("m1",), positions_m=((0.1, 0, 1),))
    if msg_type is RobotStatus:
        return RobotStatus(stamp_ns=t, speed_scale=0.5, moving=True, protective_stop=False)
    if msg_type is ArmEstimate:
        return ArmEstimate(
            stamp_ns=t, frame_id="base", camera="c", source="fused", q_rad=q,
            tool_position_m=(0.5, 0.0, 0.6), tool_quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
        )  # fmt: skip
    if msg_type is RobotCommand:
        return RobotCommand(
            stamp_ns=t, request_id=f"r{int(phase * 1000)}", sender="program", kind="move_joints",
            goal_rad=q, speed_fraction=0.3, tag="fuzz",
        )  # fmt: skip
    if msg_type is CommandResult:
        return CommandResult(stamp_ns=t, request_id="r1", sender="program", status="done")
    if msg_type is DriverCommand:
        return DriverCommand(stamp_ns=t, action="move", request_id="d1", goal_rad=q)
    if msg_type is ArParts:
        part = ArPart(
            part_id=1, part="bracket", state="placed", position_m=(0.4, 0.1, 0.12),
            quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), size_m=(0.06, 0.06, 0.04),
        )  # fmt: skip
        return ArParts(stamp_ns=t, frame_id="base", parts=(part,))
    if msg_type is ArEvent:
        return ArEvent(stamp_ns=t, frame_id="base", kind="placed", part_id=1, part="bracket")
    if msg_type is ArCommand:
        return ArCommand(stamp_ns=t, action="remove" if s > 0 else "list", part_id=1)
    if msg_type is RealParts:
        pose = RealPartPose(
            position_m=(0.4, 0.1, 0.12), yaw_rad=0.3, size_m=(0.06, 0.06, 0.04), points=50
        )
        return RealParts(stamp_ns=t, frame_id="base", camera="c", parts=(pose,))
    raise AssertionError(f"no seed for {msg_type.SCHEMA}")


#: The stamp seeds are made with: hypothesis must see the same message for the same
#: draws, so payloads are made at this stamp and :func:`restamp` moves them to now.
T_TEMPLATE = 1_111_111_111_222_222_222
_T_DIGITS = str(T_TEMPLATE).encode()
_SEC, _NSEC = str(T_TEMPLATE // 10**9).encode(), str(T_TEMPLATE % 10**9).encode()


def fresh_stamp() -> int:
    """Now, nudged so its nanoseconds have nine digits (JSON numbers have no leading 0)."""
    t = time.time_ns()
    return t + 10**8 if t % 10**9 < 10**8 else t


def restamp(data: bytes, t: int) -> bytes:
    """``data`` made at :data:`T_TEMPLATE`, its stamps (and Foxglove sec/nsec) moved to ``t``.

    ``t`` needs nine-digit nanoseconds (:func:`fresh_stamp`) where a Foxglove time occurs.
    """
    data = data.replace(_T_DIGITS, str(t).encode())
    if _SEC in data:
        data = data.replace(b'"sec":' + _SEC, b'"sec":' + str(t // 10**9).encode())
        data = data.replace(b'"nsec":' + _NSEC, b'"nsec":' + str(t % 10**9).encode())
    return data
