"""Robot-side messages: measured joint states, and the arm as the cameras track it."""

from __future__ import annotations

from typing import ClassVar, Literal

from bus.messages.base import Message, NonNegInt, Vec3, check_finite, check_len

__all__ = ["ArmEstimate", "JointState", "MotionBound"]


class JointState(Message, frozen=True, kw_only=True):
    """Joint positions (and optionally velocities and efforts) at ``stamp_ns``.

    Attributes:
        names: Joint names, in order.
        position_rad: Joint angles in radians, one per name.
        velocity_rad_s: Joint velocities in rad/s, one per name, or empty.
        effort_nm: Joint torques in N·m, one per name, or empty.
    """

    SCHEMA: ClassVar[str] = "hricell.JointState"

    names: tuple[str, ...]
    position_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...] = ()
    effort_nm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.names)
        check_len("position_rad", self.position_rad, n, "one per name")
        check_finite("position_rad", self.position_rad)
        for field in ("velocity_rad_s", "effort_nm"):
            values = getattr(self, field)
            if values:
                check_len(field, values, n, "one per name, or none")
                check_finite(field, values)


class MotionBound(Message, frozen=True, kw_only=True):
    """The robot's planned motion as the safety supervisor needs it
    (``robot/motion_bound``, from the software robot): the fastest each joint will
    move at override 1 over the move in progress and the next one.

    While it is fresh the supervisor bounds the robot's speed toward a person by it
    instead of by every joint at its limit (docs/safety.md, "Productive SSM"); a
    robot that is idle with nothing queued publishes none (a command could start any
    move). ``stamp_ns`` is when the software robot computed it.

    Attributes:
        names: Joint names, in order.
        velocity_bound_rad_s: Per joint, the largest speed of the planned motion at
            override 1, rad/s (>= 0).
        move_ids: The moves it covers: the one in progress, then the next (driver
            move ids, for the record).
    """

    SCHEMA: ClassVar[str] = "hricell.MotionBound"

    names: tuple[str, ...]
    velocity_bound_rad_s: tuple[float, ...]
    move_ids: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_len(
            "velocity_bound_rad_s", self.velocity_bound_rad_s, len(self.names), "one per name"
        )
        check_finite("velocity_bound_rad_s", self.velocity_bound_rad_s)
        if any(v < 0.0 for v in self.velocity_bound_rad_s):
            raise ValueError(
                f"velocity_bound_rad_s {list(self.velocity_bound_rad_s)} has a negative speed"
            )


class ArmEstimate(Message, frozen=True, kw_only=True):
    """The arm as the tracker sees it after one camera frame (``tracking/arm``).

    Attributes:
        camera: The camera whose frame this follows.
        source: ``fused`` (encoders corrected by the cameras), ``vision`` (cameras
            only: no encoder data) or ``none`` (markers lost, no encoders).
        q_rad: Joint angles (empty for ``none``).
        q_covariance_rad2: Their covariance, n x n row-major (rad²).
        tool_position_m: Tool centre in the base frame.
        tool_position_covariance_m2: Its covariance, 3x3 row-major.
        tool_quaternion_xyzw: Tool orientation in the base frame.
        vision_q_rad: Joints from closed-form IK on the filtered markers (empty if lost).
        vision_tool_covariance: Pose covariance of that tool pose, 6x6 row-major
            ([x y z rx ry rz], m², rad²).
        vision_q_covariance_rad2: The vision joints' covariance through the inverse
            Jacobian, n x n row-major (empty near a singularity).
        markers_seen: Markers measured in this frame.
        markers_lost: Markers whose filter is lost.
        disagreement: A marker of this frame failed the gate against the encoders'
            prediction (a bumped camera, a slipped joint).
        camera_offset_m: The EKF's estimate of this camera's calibration residual.
        rejected_total: Measurements gated out so far.
    """

    SCHEMA: ClassVar[str] = "hricell.ArmEstimate"

    camera: str
    source: Literal["fused", "vision", "none"]
    q_rad: tuple[float, ...] = ()
    q_covariance_rad2: tuple[float, ...] = ()
    tool_position_m: Vec3 | None = None
    tool_position_covariance_m2: tuple[float, ...] = ()
    tool_quaternion_xyzw: tuple[float, float, float, float] | None = None
    vision_q_rad: tuple[float, ...] = ()
    vision_tool_covariance: tuple[float, ...] = ()
    vision_q_covariance_rad2: tuple[float, ...] = ()
    markers_seen: NonNegInt = 0
    markers_lost: NonNegInt = 0
    disagreement: bool = False
    camera_offset_m: Vec3 | None = None
    rejected_total: NonNegInt = 0

    def __post_init__(self) -> None:
        n = len(self.q_rad)
        check_finite("q_rad", self.q_rad)
        if self.q_covariance_rad2:
            check_len("q_covariance_rad2", self.q_covariance_rad2, n * n, "n x n or none")
            check_finite("q_covariance_rad2", self.q_covariance_rad2)
        if self.tool_position_m is not None:
            check_finite("tool_position_m", self.tool_position_m)
        if self.tool_position_covariance_m2:
            check_len("tool_position_covariance_m2", self.tool_position_covariance_m2, 9, "3x3")
            check_finite("tool_position_covariance_m2", self.tool_position_covariance_m2)
        nv = len(self.vision_q_rad)
        if self.vision_q_covariance_rad2:
            check_len("vision_q_covariance_rad2", self.vision_q_covariance_rad2, nv * nv, "n x n")
            check_finite("vision_q_covariance_rad2", self.vision_q_covariance_rad2)
        if self.vision_tool_covariance:
            check_len("vision_tool_covariance", self.vision_tool_covariance, 36, "6x6")
            check_finite("vision_tool_covariance", self.vision_tool_covariance)
        if self.source != "none" and (not n or self.tool_position_m is None):
            raise ValueError(f"source {self.source!r} needs q_rad and tool_position_m")
