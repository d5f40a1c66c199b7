"""Replay settings. The reading is :class:`bus.mcap_reader.RecordingReader`."""

from __future__ import annotations

from typing import Annotated

import msgspec

__all__ = ["DEFAULT_EXCLUDE", "ReplaySettings"]

#: Keys a replay leaves out unless asked: old heartbeats would confuse the live
#: health monitor into believing recorded services are running.
DEFAULT_EXCLUDE: tuple[str, ...] = ("hricell/*/health/**", "hricell/*/monitor/**")


class ReplaySettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<replay>]``.

    Attributes:
        file: The MCAP recording (relative to the config file's folder).
        rate: 1 = original timing, 0 = as fast as possible.
        loop: Start again at the end.
        keys: Key expressions to replay (all if empty).
        exclude: Key expressions never replayed.
    """

    file: str
    rate: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    loop: bool = False
    keys: tuple[str, ...] = ()
    exclude: tuple[str, ...] = DEFAULT_EXCLUDE
