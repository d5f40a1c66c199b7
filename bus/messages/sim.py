"""Simulator messages: ground truth and the controller's status."""

from __future__ import annotations

from typing import ClassVar

from bus.messages.base import Message, NonNegInt, Unit, Vec3, check_finite

__all__ = ["RobotStatus", "TruthPoints"]


class TruthPoints(Message, frozen=True, kw_only=True):
    """Named 3D points as they truly are (markers, parts), in ``frame_id``, metres."""

    SCHEMA: ClassVar[str] = "hricell.TruthPoints"

    names: tuple[str, ...]
    positions_m: tuple[Vec3, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.positions_m):
            raise ValueError(
                f"{len(self.names)} names but {len(self.positions_m)} positions; one per name"
            )
        for p in self.positions_m:
            check_finite("positions_m", p)


class RobotStatus(Message, frozen=True, kw_only=True):
    """The robot controller's status.

    Attributes:
        speed_scale: Applied speed scale (after ramps and braking), [0, 1].
        moving: A move is in progress and the scale is above zero.
        protective_stop: A protective stop is requested.
        task: What the current move is for (e.g. ``pick part_1``).
        request_id: Id of the move in progress ("" if none; bus-commanded moves).
        done_id: Id of the latest move that reached its goal.
        paused: The controller holds on its path (a pause command).
        queued: Moves waiting behind the one in progress.
        safety: The controller's own safety mode where it reports one (a real
            controller's: ``normal``, ``reduced``, ``protective_stop``,
            ``safeguard_stop``, ``emergency_stop``, ``violation``, ``fault``); ""
            for the simulator's.
    """

    SCHEMA: ClassVar[str] = "hricell.RobotStatus"

    speed_scale: Unit
    moving: bool
    protective_stop: bool
    task: str = ""
    request_id: str = ""
    done_id: str = ""
    paused: bool = False
    queued: NonNegInt = 0
    safety: str = ""
