"""Camera driver core: settings, and device frames -> bus messages (``sensors.camera_frames``)."""

from __future__ import annotations

from typing import Annotated, Any

import msgspec

from sensors.camera_frames import frame_messages
from services.camera.sources import UnknownSourceError, known_sources

__all__ = ["CameraSettings", "frame_messages"]  # frame_messages: re-exported for drivers


class CameraSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<camera>]`` with ``kind = "camera"``.

    Attributes:
        source: ``replay`` (an MCAP recording), or a registered camera source
            (``hricell.cameras`` entry points, ``services/camera/sources.py``): built
            in, ``realsense`` (pyrealsense2: a device or a recording of one, ``.bag``
            or ``.db3``) and ``freenect`` (Kinect v1 through libfreenect). Simulated
            cameras are published by the ``sim`` service (``[[services.sim.cameras]]``).
        source_settings: A plug-in source's own settings (what they are is the
            source's).
        name: Camera name in the keys (``camera/<name>/...``).
        file: Recording (replay) or ``.bag``/``.db3`` file (realsense), relative to the
            config.
        from_camera: Replay: the camera name in the recording (default: ``name``).
        rate: Playback speed of a file (1 = recorded timing, 0 = as fast as possible).
        loop: Start again at the end of a file.
        serial: RealSense serial number ("" = the first device).
        width: Stream width, pixels.
        height: Stream height, pixels.
        fps: Frame rate.
        points_period_s: Also publish the depth's decimated point cloud
            (``camera/<name>/points``, for the 3D scene) with the first depth frame of
            each such period of sensor time (0 = never). Not for ``replay``, which
            republishes what was recorded.
        points_stride_px: Its decimation: one pixel in this many along each axis.
    """

    source: str
    name: str
    file: str = ""
    from_camera: str = ""
    rate: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    loop: bool = False
    serial: str = ""
    width: Annotated[int, msgspec.Meta(gt=0)] = 640
    height: Annotated[int, msgspec.Meta(gt=0)] = 480
    fps: Annotated[int, msgspec.Meta(gt=0, le=90)] = 30
    points_period_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    points_stride_px: Annotated[int, msgspec.Meta(ge=1, le=64)] = 16
    source_settings: dict[str, Any] = msgspec.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source != "replay" and self.source not in known_sources():
            raise UnknownSourceError(self.source, ("replay", *known_sources()))
        if self.source == "replay" and not self.file:
            raise ValueError("source = 'replay' needs file = the MCAP recording")
