"""Safety messages: the supervisor's speed override."""

from __future__ import annotations

from typing import ClassVar

from bus.messages.base import Message, NonNegInt, Unit

__all__ = ["SpeedOverride"]


class SpeedOverride(Message, frozen=True, kw_only=True):
    """The speed the robot may move at, published by the safety supervisor.

    Attributes:
        scale: Allowed fraction of programmed speed, in [0, 1].
        stop: Protective stop requested (``scale`` is then 0).
        seq: Counter; a driver that sees no new value within its deadline stops.
        reason: Why this value (the limiting pair, a stale input, ...).
        separation_m: Current minimum human-robot separation, if known.
        protective_distance_m: The protective separation distance S_p, if computed.
    """

    SCHEMA: ClassVar[str] = "hricell.SpeedOverride"

    scale: Unit
    stop: bool
    seq: NonNegInt
    reason: str = ""
    separation_m: float | None = None
    protective_distance_m: float | None = None

    def __post_init__(self) -> None:
        if self.stop and self.scale != 0.0:
            raise ValueError(f"scale = {self.scale} with stop = true; a stop has scale 0")
