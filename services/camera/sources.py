"""Camera sources by name: the ``hricell.cameras`` entry points.

A camera source turns a device (or a recording of one) into :data:`Frame` tuples; the
camera node publishes them (``camera/<name>/depth``, ``rgb``, ``camera_info``). A
separate package adds a source by declaring an entry point in that group, its name the
source's (what ``source = "..."`` selects), its value the :class:`CameraSource`
subclass; the built-in ``realsense`` and ``freenect`` register the same way
(pyproject.toml). Only the source a camera uses is imported, so a vendor library need
not be installed for the others. ``replay`` (an MCAP recording, republished as
recorded) is the node's own, not a source.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgspec

from sensors.disparity_model import DisparityModel
from services.camera.devices import DeviceError, Frame, freenect_frames, probe, realsense_frames
from services.registry import UnknownPluginError, load_plugin, plugin_names

__all__ = [
    "SOURCE_GROUP",
    "CameraSource",
    "FreenectSource",
    "RealSenseSource",
    "SourceContext",
    "UnknownSourceError",
    "known_sources",
    "source_class",
]

#: The entry-point group camera sources are registered under.
SOURCE_GROUP = "hricell.cameras"

_BUILTIN = {
    "realsense": "services.camera.sources:RealSenseSource",
    "freenect": "services.camera.sources:FreenectSource",
}


class UnknownSourceError(UnknownPluginError):
    """``source`` names no registered camera source (``known``: those that are)."""

    def __init__(self, source: str, known: tuple[str, ...]) -> None:
        super().__init__("source", source, known)


@dataclass(frozen=True)
class SourceContext:
    """What the camera node hands a source it opens.

    Attributes:
        name: The camera's name (``camera/<name>/...``).
        file: A recording to play instead of the device, made absolute; "" for none.
        serial: The device's serial number ("" = the first).
        width: Requested stream width, pixels.
        height: Requested stream height, pixels.
        fps: Requested frame rate.
        loop: Play a file again from its start at its end.
        settings: The source's own settings (``[services.<name>.source_settings]``).
    """

    name: str
    file: str = ""
    serial: str = ""
    width: int = 640
    height: int = 480
    fps: int = 30
    loop: bool = False
    settings: Mapping[str, Any] = field(default_factory=dict)


class CameraSource(abc.ABC):
    """A camera: opened once (failing then, with one clear line, if the library or
    the device is missing), then its frames.

    Attributes:
        name: The source's registered name.
        paced: Its frames come from a file as fast as it is read: the node paces them
            by their stamps (scaled by the camera's ``rate``); False for a live device.
    """

    name: ClassVar[str] = ""
    paced: bool = False

    @classmethod
    @abc.abstractmethod
    def open(cls, ctx: SourceContext) -> CameraSource:
        """Check the library and device and make the source.

        Raises:
            HricellError: What is missing and how to get it (``DeviceError``).
        """

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """``(stamp_ns, depth_mm, depth intrinsics, rgb, rgb intrinsics)`` until the
        device stops or the file ends (either image may be ``None``).

        Raises:
            HricellError: The device stopped answering.
        """

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device."""


class RealSenseSource(CameraSource):
    """An Intel RealSense through pyrealsense2, or a recording of one (``file``)."""

    name = "realsense"

    def __init__(self, ctx: SourceContext) -> None:
        self.ctx = ctx
        self.paced = bool(ctx.file)

    @classmethod
    def open(cls, ctx: SourceContext) -> RealSenseSource:
        probe("realsense", ctx.serial, ctx.file)
        return cls(ctx)

    def frames(self) -> Iterator[Frame]:
        c = self.ctx
        return realsense_frames(c.serial, c.file, c.width, c.height, c.fps, c.loop)


class FreenectSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``source_settings`` of ``source = "freenect"``.

    Attributes:
        disparity: The raw disparity -> depth model: the form ([HRI-3D] eq. 8's
            ``tan`` or ``inverse_linear``, the default) and its constants, as
            ``hricell calibrate disparity`` fits and prints them for the cell's Kinect.
    """

    disparity: DisparityModel = DisparityModel()


class FreenectSource(CameraSource):
    """A Kinect v1 through libfreenect."""

    name = "freenect"

    def __init__(self, settings: FreenectSettings) -> None:
        self.settings = settings

    @classmethod
    def open(cls, ctx: SourceContext) -> FreenectSource:
        try:
            settings = msgspec.convert(dict(ctx.settings), FreenectSettings)
        except msgspec.ValidationError as exc:
            raise DeviceError(f"source_settings: {exc}") from None
        probe("freenect")
        return cls(settings)

    def frames(self) -> Iterator[Frame]:
        return freenect_frames(self.settings.disparity)


def known_sources() -> tuple[str, ...]:
    """The registered camera sources, sorted (nothing is imported)."""
    return plugin_names(SOURCE_GROUP, _BUILTIN)


def source_class(name: str) -> type[CameraSource]:
    """The source class registered as ``name`` (imported now).

    Raises:
        UnknownSourceError: None is registered under that name.
        PluginError: Its entry point does not load or is not a camera source.
    """
    if name not in known_sources():
        raise UnknownSourceError(name, ("replay", *known_sources()))
    cls: type[CameraSource] = load_plugin(SOURCE_GROUP, _BUILTIN, "source", name, CameraSource)
    return cls
