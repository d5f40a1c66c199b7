"""``[services.<name>]`` of kind ``event_handler``: its priority classes and senders,
the checks' tolerances, and how it watches the software robot."""

from __future__ import annotations

from typing import Annotated

import msgspec

from bus.keys import validate_name

__all__ = ["EventHandlerSettings"]


def _default_senders() -> dict[str, str]:
    return {"safety": "safety", "operator": "operator", "program": "program"}


class EventHandlerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``event_handler``.

    Attributes:
        robot: Robot description file (joint limits, IK), relative to the cell config.
        classes: The priority classes, highest first.
        senders: Sender name (the ``<sender>`` of ``commands/<sender>``) -> its class.
            A sender not listed is refused.
        joint_state_stream: The robot's joints (the IK reference for poses).
        joint_margin_rad: Goals must stay this far inside the joint limits.
        quaternion_tolerance: How far from unit length a pose's quaternion may be.
        max_pending_per_sender: Queued and running requests a sender may have.
        robot_instance: The software robot's service instance: its heartbeat's
            process id changing means it restarted, and the move it ran is lost.
        robot_silence_s: A move in flight while the software robot's heartbeat has
            been silent this long (after it was heard) is answered ``rejected``, and
            no further move is sent until it is heard again.
    """

    robot: str = "robots/lrmate200ib_opw.toml"
    classes: tuple[str, ...] = ("safety", "operator", "program")
    senders: dict[str, str] = msgspec.field(default_factory=_default_senders)
    joint_state_stream: str = "robot/joint_state"
    joint_margin_rad: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    quaternion_tolerance: Annotated[float, msgspec.Meta(gt=0.0, le=0.5)] = 1e-3
    max_pending_per_sender: Annotated[int, msgspec.Meta(ge=1)] = 64
    robot_instance: str = "robot"
    robot_silence_s: Annotated[float, msgspec.Meta(gt=0.0)] = 5.0

    def __post_init__(self) -> None:
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise ValueError(f"classes {list(self.classes)} must be distinct and not empty")
        for sender, cls in self.senders.items():
            validate_name("sender", sender)
            if cls not in self.classes:
                raise ValueError(
                    f"senders.{sender} = {cls!r} is not a class ({', '.join(self.classes)})"
                )
