"""``[services.<name>]`` of kind ``foxglove``: the live Foxglove WebSocket server."""

from __future__ import annotations

import ipaddress
from typing import Annotated

import msgspec

from scene.config import SceneConfig

__all__ = ["DEFAULT_STREAMS", "FoxgloveSettings"]

#: What a Foxglove user wants to see of a running cell (no raw images: 30 MB/s).
DEFAULT_STREAMS = (
    "safety/speed_override",
    "robot/joint_state",
    "robot/status",
    "robot/motion_bound",
    "human/skeletons",
    "human/gestures",
    "tracking/arm",
    "ar/parts",
    "ar/real_parts",
    "ar/events",
    "monitor/health",
    "sim/truth/skeletons",
    "camera/*/camera_info",
    "camera/*/points",
    "camera/*/overlay_jpeg",
)


class FoxgloveSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``foxglove``.

    Attributes:
        bind: The IP address the WebSocket server listens on: loopback unless set. The
            Foxglove protocol has no authentication: anyone who reaches the port sees the
            cell (docs/security.md).
        port: Its port (8765, Foxglove's default; 0: a free one, said in the heartbeat's
            ``counts`` as ``port``).
        streams: The cell streams sent (wildcards allowed), each on a channel of its key.
        scene: Also send the 3D scene (``scene.config.SceneConfig``); ``None``: not.
        queue_depth: Samples held per key for the sender; past it the oldest are dropped
            and counted (the heartbeat's ``dropped_stale``): a slow viewer never holds the
            bus, and this service runs in its own process, never on the safety path.
        backlog: Messages the server buffers per connected client before it drops the
            oldest.
    """

    bind: str = "127.0.0.1"
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 8765
    streams: tuple[str, ...] = DEFAULT_STREAMS
    scene: SceneConfig | None = None
    queue_depth: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 8
    backlog: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 1024

    def __post_init__(self) -> None:
        try:
            ipaddress.ip_address(self.bind)
        except ValueError:
            raise ValueError(f"bind {self.bind!r} is not an IP address") from None
