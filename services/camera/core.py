"""Camera driver core: settings, and device frames -> bus messages (no I/O)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import FoxgloveTime, Message, RawImage
from sim.pinhole import Intrinsics, camera_info_message

__all__ = ["CameraSettings", "frame_messages"]


class CameraSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<camera>]`` with ``kind = "camera"``.

    Attributes:
        source: ``replay`` (an MCAP recording), ``realsense`` (pyrealsense2: a device or
            a ``.bag`` file) or ``freenect`` (Kinect v1 through libfreenect). Simulated
            cameras are published by the ``sim`` service (``[[services.sim.cameras]]``).
        name: Camera name in the keys (``camera/<name>/...``).
        file: Recording (replay) or ``.bag`` file (realsense), relative to the config.
        from_camera: Replay: the camera name in the recording (default: ``name``).
        rate: Replay speed (1 = recorded timing, 0 = as fast as possible).
        loop: Start again at the end of a file.
        serial: RealSense serial number ("" = the first device).
        width: Stream width, pixels.
        height: Stream height, pixels.
        fps: Frame rate.
    """

    source: Literal["replay", "realsense", "freenect"]
    name: str
    file: str = ""
    from_camera: str = ""
    rate: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    loop: bool = False
    serial: str = ""
    width: Annotated[int, msgspec.Meta(gt=0)] = 640
    height: Annotated[int, msgspec.Meta(gt=0)] = 480
    fps: Annotated[int, msgspec.Meta(gt=0, le=90)] = 30

    def __post_init__(self) -> None:
        if self.source == "replay" and not self.file:
            raise ValueError("source = 'replay' needs file = the MCAP recording")


def frame_messages(
    name: str,
    stamp_ns: int,
    depth_mm: NDArray[np.uint16] | None,
    k_depth: Intrinsics | None,
    rgb: NDArray[np.uint8] | None,
    k_rgb: Intrinsics | None,
) -> list[tuple[str, Message]]:
    """``(stream, message)`` pairs for one captured frame (depth and/or colour)."""
    out: list[tuple[str, Message]] = []
    t = FoxgloveTime.from_ns(stamp_ns)
    if depth_mm is not None and k_depth is not None:
        d = np.ascontiguousarray(depth_mm, dtype="<u2")
        fid = f"{name}_depth"
        out.append(
            (
                f"camera/{name}/depth",
                RawImage(
                    stamp_ns=stamp_ns,
                    timestamp=t,
                    frame_id=fid,
                    width=d.shape[1],
                    height=d.shape[0],
                    encoding="16UC1",
                    step=2 * d.shape[1],
                    data=d.tobytes(),
                ),
            )
        )
        out.append((f"camera/{name}/camera_info", camera_info_message(k_depth, stamp_ns, fid)))
    if rgb is not None and k_rgb is not None:
        c = np.ascontiguousarray(rgb, dtype=np.uint8)
        fid = f"{name}_rgb"
        out.append(
            (
                f"camera/{name}/rgb",
                RawImage(
                    stamp_ns=stamp_ns,
                    timestamp=t,
                    frame_id=fid,
                    width=c.shape[1],
                    height=c.shape[0],
                    encoding="rgb8",
                    step=3 * c.shape[1],
                    data=c.tobytes(),
                ),
            )
        )
        out.append((f"camera/{name}/rgb_camera_info", camera_info_message(k_rgb, stamp_ns, fid)))
    return out
