"""A message used by the bus benchmark."""

from __future__ import annotations

from typing import ClassVar

from bus.messages.base import Message, NonNegInt

__all__ = ["BenchPing"]


class BenchPing(Message, frozen=True, kw_only=True):
    """A ping carrying an opaque payload, echoed back by the benchmark's peer."""

    SCHEMA: ClassVar[str] = "hricell.BenchPing"

    seq: NonNegInt
    payload: bytes = b""
