"""Robot-side messages: measured joint states."""

from __future__ import annotations

from typing import ClassVar

from bus.messages.base import Message, check_finite, check_len

__all__ = ["JointState"]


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
