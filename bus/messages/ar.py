"""AR messages: the virtual parts, what happened to them, commands, and the real parts."""

from __future__ import annotations

from typing import ClassVar, Literal

import msgspec

from bus.messages.base import Message, NonNegInt, Rgb, Vec3, check_finite, check_within

__all__ = ["ArCommand", "ArEvent", "ArPart", "ArParts", "RealPartPose", "RealParts"]


class ArPart(msgspec.Struct, frozen=True, kw_only=True):
    """One virtual part.

    Attributes:
        part_id: Its id.
        part: Its kind's name.
        state: ``held`` (in a hand) or ``placed``.
        position_m: Centre, in the message's frame.
        quaternion_xyzw: Orientation.
        size_m: Its box's sides.
        colour_rgb: Drawing colour, 0-255.
        track_id: Who holds it (held parts).
        hand: Which hand.
    """

    part_id: NonNegInt
    part: str
    state: Literal["held", "placed"]
    position_m: Vec3
    quaternion_xyzw: tuple[float, float, float, float]
    size_m: Vec3
    colour_rgb: Rgb = (255, 140, 0)
    track_id: NonNegInt | None = None
    hand: Literal["left", "right"] | None = None

    def __post_init__(self) -> None:
        check_finite(f"part {self.part_id} position_m", self.position_m)
        check_finite(f"part {self.part_id} quaternion_xyzw", self.quaternion_xyzw)


class ArParts(Message, frozen=True, kw_only=True):
    """Every virtual part now (``ar/parts``; on change and periodically)."""

    SCHEMA: ClassVar[str] = "hricell.ArParts"

    parts: tuple[ArPart, ...]


class ArEvent(Message, frozen=True, kw_only=True):
    """Something that happened to a virtual part (``ar/events``).

    Attributes:
        kind: ``created`` (taken), ``placed``, ``refused`` (with what it would hit),
            ``dropped`` (its hand lost), ``removed``, ``reset``, ``assembled`` (placed at
            its target), ``rejected`` (a bad command, with why).
        part_id: The part (0 for reset and rejected).
        part: Its kind's name.
        position_m: Where.
        reason: Why (refusals, rejections).
    """

    SCHEMA: ClassVar[str] = "hricell.ArEvent"

    kind: Literal[
        "created", "placed", "refused", "dropped", "removed", "reset", "assembled", "rejected"
    ]
    part_id: NonNegInt
    part: str = ""
    position_m: Vec3 = (0.0, 0.0, 0.0)
    reason: str = ""


class ArCommand(Message, frozen=True, kw_only=True):
    """A command to the AR session (``ar/command``).

    Attributes:
        action: ``list`` (publish ``ar/parts`` now), ``remove`` one part, ``reset`` all.
        part_id: For ``remove``.
    """

    SCHEMA: ClassVar[str] = "hricell.ArCommand"

    action: Literal["list", "remove", "reset"]
    part_id: NonNegInt = 0


class RealPartPose(msgspec.Struct, frozen=True, kw_only=True):
    """A real part found on the table.

    Attributes:
        position_m: Centre, base frame.
        yaw_rad: Turn about z, in [0, pi/2).
        size_m: Footprint and height as measured.
        points: Depth points seen on it.
    """

    position_m: Vec3
    yaw_rad: float
    size_m: Vec3
    points: NonNegInt

    def __post_init__(self) -> None:
        check_finite("position_m", self.position_m)
        # The fuzz found the assembly program dying on a part at 1e200 m.
        check_within("position_m", self.position_m)
        check_within("size_m", self.size_m)


class RealParts(Message, frozen=True, kw_only=True):
    """The real parts on the table (``ar/real_parts``), from one camera."""

    SCHEMA: ClassVar[str] = "hricell.RealParts"

    camera: str
    parts: tuple[RealPartPose, ...]
