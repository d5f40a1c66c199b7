"""The base of every bus message: a stamped, framed, versioned, frozen struct."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Annotated, ClassVar, Literal

import msgspec

__all__ = [
    "MAX_CELL_COORD_M",
    "FoxgloveTime",
    "Message",
    "NonNegInt",
    "Rgb",
    "Unit",
    "Vec3",
    "check_finite",
    "check_len",
    "check_within",
]

#: An integer that is never negative (stamps, counters, sizes), and fits in an int64, as
#: the raw images' protobuf stamps and numpy's integers do: JSON integers have no size,
#: and one of a thousand digits overflows the first float or array made of it.
NonNegInt = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
#: A float in [0, 1] (scales, confidences).
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
#: A colour, red, green and blue each 0-255 (bounded, as JSON integers are not, so a
#: viewer's conversion to floats cannot overflow).
Rgb = tuple[
    Annotated[int, msgspec.Meta(ge=0, le=255)],
    Annotated[int, msgspec.Meta(ge=0, le=255)],
    Annotated[int, msgspec.Meta(ge=0, le=255)],
]
#: A 3-vector in metres (or m/s); exactly three numbers.
Vec3 = tuple[float, float, float]


def check_finite(field: str, values: Iterable[float]) -> None:
    """Raise ``ValueError`` naming ``field`` if any value is NaN or infinite."""
    # A NaN or an infinity makes the sum non-finite: one C call for the usual case. A
    # finite sum that overflows falls through to the value-by-value check (it passes).
    if isinstance(values, tuple | list) and math.isfinite(sum(values)):
        return
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"{field}[{i}] = {v!r} is not finite")


#: Positions and sizes beyond this (m) are no cell's: finite but absurd values (1e200)
#: overflow every consumer's distance and drawing arithmetic.
MAX_CELL_COORD_M = 1e4


def check_within(field: str, values: Iterable[float], limit_m: float = MAX_CELL_COORD_M) -> None:
    """Raise ``ValueError`` naming ``field`` if any value's magnitude exceeds ``limit_m``.

    Args:
        field: The field's name, for the message.
        values: Its values, m.
        limit_m: The largest magnitude allowed, m.
    """
    for i, v in enumerate(values):
        if abs(v) > limit_m:
            raise ValueError(f"{field}[{i}] = {v!r} is beyond {limit_m:g} m of the base")


def check_len(field: str, values: tuple[object, ...], expected: int, what: str) -> None:
    """Raise ``ValueError`` if ``values`` does not have ``expected`` entries."""
    if len(values) != expected:
        raise ValueError(f"{field} has {len(values)} entries, expected {expected} ({what})")


class Message(msgspec.Struct, frozen=True, kw_only=True):
    """Fields every message carries.

    Attributes:
        stamp_ns: Sensor (or event) time in nanoseconds since the Unix epoch,
            in the producer's clock. Cores take time from here, never from the
            wall clock.
        frame_id: Coordinate frame of any geometry in the message ("" if none).
        schema_version: Version of this message's layout; a receiver rejects
            versions it does not know.
    """

    #: Schema name used on the wire (zenoh encoding) and in recordings.
    SCHEMA: ClassVar[str] = "hricell.Message"

    stamp_ns: NonNegInt
    frame_id: str = ""
    schema_version: Literal[1] = 1


class FoxgloveTime(msgspec.Struct, frozen=True):
    """Foxglove's ``{sec, nsec}`` time, kept beside ``stamp_ns`` so Foxglove reads images."""

    sec: NonNegInt
    nsec: Annotated[int, msgspec.Meta(ge=0, lt=1_000_000_000)]

    @classmethod
    def from_ns(cls, stamp_ns: int) -> FoxgloveTime:
        """Split a nanosecond stamp into seconds and nanoseconds."""
        return cls(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)

    def to_ns(self) -> int:
        """The stamp in nanoseconds."""
        return self.sec * 1_000_000_000 + self.nsec
