"""Command messages: what applications ask of the robot, what they hear back, and what
the software robot sends its driver.

``RobotCommand`` is deliberately lenient (no range checks at decode): the event
handler validates it and answers the sender with a ``CommandResult`` naming the
reason, which a decode failure could not do.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import msgspec

from bus.messages.base import Message, Vec3, check_finite

__all__ = [
    "COMMAND_KINDS",
    "CommandKind",
    "CommandResult",
    "CommandStatus",
    "DriverCommand",
    "RobotCommand",
]

CommandKind = Literal["move_joints", "move_pose", "pause", "resume", "stop", "cancel"]
COMMAND_KINDS: tuple[str, ...] = ("move_joints", "move_pose", "pause", "resume", "stop", "cancel")
CommandStatus = Literal["accepted", "rejected", "done", "preempted", "cancelled"]


class RobotCommand(Message, frozen=True, kw_only=True):
    """A command for the robot (``commands/<sender>`` into the event handler,
    ``robot/command`` from it to the software robot).

    Attributes:
        request_id: The sender's id for this request; results quote it.
        sender: Who sends it (must match ``<sender>`` in the key).
        kind: ``move_joints`` (``goal_rad``), ``move_pose`` (``position_m`` and
            ``quaternion_xyzw`` of the tool in the base frame), ``pause`` (hold on the
            path), ``resume``, ``stop`` (abort motion) or ``cancel`` (``target_id``).
        goal_rad: Joint goal, one angle per joint (``move_joints``).
        position_m: Tool position in the base frame (``move_pose``).
        quaternion_xyzw: Tool orientation in the base frame (``move_pose``).
        speed_fraction: Fraction of the joint velocity limits, in (0, 1].
        tag: Free text carried to the controller's status (``pick part_1``).
        target_id: The request a ``cancel`` aborts ("" = every request of the sender).
    """

    SCHEMA: ClassVar[str] = "hricell.RobotCommand"

    request_id: str
    sender: str
    kind: CommandKind
    goal_rad: tuple[float, ...] = ()
    position_m: Vec3 | None = None
    quaternion_xyzw: tuple[float, float, float, float] | None = None
    speed_fraction: float = 1.0
    tag: str = ""
    target_id: str = ""


class CommandResult(Message, frozen=True, kw_only=True):
    """What became of a command (``commands/<sender>/result``; ``robot/result`` from
    the software robot to the event handler).

    Attributes:
        request_id: The request's id, as the sender gave it.
        sender: Who sent the request.
        status: ``accepted`` (valid, queued), ``rejected`` (with ``reason``),
            ``done`` (a move reached its goal; a control command took effect),
            ``preempted`` (aborted for a higher-priority command) or ``cancelled``
            (aborted by the sender's own stop or cancel).
        reason: Why, for every status but a plain ``accepted``/``done``.
    """

    SCHEMA: ClassVar[str] = "hricell.CommandResult"

    request_id: str
    sender: str
    status: CommandStatus
    reason: str = ""


class DriverCommand(Message, frozen=True, kw_only=True):
    """The software robot to the simulated controller (``robot/driver/command``): one
    ordered stream for moves and controls, so a cancel never overtakes the move it
    aborts nor the move after it.

    Attributes:
        action: ``move`` (queue a point-to-point joint move), ``pause`` (hold on the
            path), ``resume``, ``cancel`` (decelerate, drop the move in progress and
            every queued one).
        request_id: The move's id, reported back in ``RobotStatus``.
        goal_rad: Joint goal (``move``).
        speed_fraction: Fraction of the joint velocity limits (``move``).
        tag: Carried to ``RobotStatus.task``.
    """

    SCHEMA: ClassVar[str] = "hricell.DriverCommand"

    action: Literal["move", "pause", "resume", "cancel"]
    request_id: str = ""
    goal_rad: tuple[float, ...] = ()
    speed_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0
    tag: str = ""

    def __post_init__(self) -> None:
        check_finite("goal_rad", self.goal_rad)
        if self.action == "move" and not self.goal_rad:
            raise ValueError("a move needs goal_rad")
