"""AR settings: the virtual parts a person can take and place, and the cell's fixed boxes."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from bus.configfile import StrictConfig
from bus.messages.base import Rgb

__all__ = ["ArSettings", "FixedBox", "PartSpec", "TargetPose"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class TargetPose(StrictConfig, frozen=True, kw_only=True):
    """Where a part belongs in the assembly (base frame).

    Attributes:
        position_m: Its centre.
        yaw_rad: Its turn about the base's z axis.
        tolerance_m: A placement this close counts as assembled.
    """

    position_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    tolerance_m: Positive = 0.03


class PartSpec(StrictConfig, frozen=True, kw_only=True):
    """A kind of virtual part ([HRI-3D] sections 5 and 6.2).

    Attributes:
        name: Its name (``bracket``, ``cover``, ...).
        shape: ``box``, or ``cylinder`` (axis along z; collisions use its box).
        size_m: Box sides (x, y, z), or the cylinder's (diameter, diameter, height).
        colour_rgb: Drawing colour, 0-255.
        target: Where it belongs, if anywhere.
    """

    name: str
    shape: Literal["box", "cylinder"] = "box"
    size_m: tuple[Positive, Positive, Positive] = (0.06, 0.06, 0.04)
    colour_rgb: Rgb = (255, 140, 0)
    target: TargetPose | None = None


class FixedBox(StrictConfig, frozen=True, kw_only=True):
    """A fixed obstacle of the cell (the table), axis-aligned but for its yaw.

    Attributes:
        name: Its name.
        center_m: Centre, base frame.
        size_m: Sides.
        yaw_rad: Turn about z.
    """

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[Positive, Positive, Positive]
    yaw_rad: float = 0.0


class ArSettings(StrictConfig, frozen=True, kw_only=True):
    """The AR session.

    Attributes:
        parts: The parts handed out, in order (the sequence loops).
        fixed: Fixed obstacles (the table, fixtures).
        hand_offset_m: A held part's centre sits this far beyond the hand along the
            forearm (the part is in the hand, not in the wrist).
        clearance_m: Smallest gap a placed part keeps to anything (robot, table, parts).
        rest_on_surfaces: A part released just above a fixed box's top (within
            ``snap_m``) is set down on it rather than refused or left floating.
        snap_m: That distance.
        stale_hand_s: A held part whose hand is not seen for this long is dropped
            (removed, with an event), never left hanging where the hand was.
    """

    parts: tuple[PartSpec, ...] = (PartSpec(name="part"),)
    fixed: tuple[FixedBox, ...] = ()
    hand_offset_m: float = 0.05
    clearance_m: Annotated[float, msgspec.Meta(ge=0.0)] = 0.005
    rest_on_surfaces: bool = True
    snap_m: Annotated[float, msgspec.Meta(ge=0.0)] = 0.05
    stale_hand_s: Positive = 2.0
