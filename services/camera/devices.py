"""Camera devices: RealSense (pyrealsense2) and Kinect v1 (libfreenect).

A missing library or device is one clear :class:`~bus.errors.HricellError`
line, not a traceback.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.errors import HricellError
from sim.disparity import depth_from_disparity_linear
from sim.pinhole import Intrinsics
from sim.scene import KINECT_V1_DEPTH, KINECT_V1_RGB

__all__ = ["DeviceError", "Frame", "freenect_frames", "probe", "realsense_frames"]

#: (stamp_ns, depth_mm, depth intrinsics, rgb, rgb intrinsics)
Frame = tuple[
    int, NDArray[np.uint16] | None, Intrinsics | None, NDArray[np.uint8] | None, Intrinsics | None
]


class DeviceError(HricellError):
    """A camera library or device is not there."""


def _import(module: str, hint: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DeviceError(f"{module} is not available ({exc}); {hint}") from None


def probe(source: str, serial: str = "", bag: str = "") -> None:
    """Fail fast, with one clear line, if the library or the device is not there.

    Raises:
        DeviceError: What is missing and how to get it.
    """
    if source == "realsense":
        rs = _import(
            "pyrealsense2", "install it with: pip install pyrealsense2 (needs libusb-1.0-0)"
        )
        if bag:
            return
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serials:
            raise DeviceError("no RealSense device found; is it plugged in?")
        if serial and serial not in serials:
            raise DeviceError(f"no RealSense with serial {serial}; connected: {', '.join(serials)}")
    elif source == "freenect":
        fn = _import(
            "freenect", "install libfreenect and its Python wrapper (pip install freenect)"
        )
        ctx = fn.init()
        try:
            if fn.num_devices(ctx) == 0:
                raise DeviceError("no Kinect found; is it plugged in and powered?")
        finally:
            fn.shutdown(ctx)


def _rs_intrinsics(profile: Any) -> Intrinsics:
    i = profile.as_video_stream_profile().get_intrinsics()
    coeffs = (list(i.coeffs) + [0.0] * 5)[:5]
    return Intrinsics(
        width=i.width,
        height=i.height,
        fx=i.fx,
        fy=i.fy,
        cx=i.ppx,
        cy=i.ppy,
        dist=(
            float(coeffs[0]),
            float(coeffs[1]),
            float(coeffs[2]),
            float(coeffs[3]),
            float(coeffs[4]),
        ),
    )


def realsense_frames(
    serial: str, bag: str, width: int, height: int, fps: int, loop: bool
) -> Iterator[Frame]:
    """Frames from a RealSense device (or a ``.bag`` recording of one).

    Raises:
        DeviceError: pyrealsense2 missing, no device, or the pipeline will not start.
    """
    rs = _import("pyrealsense2", "install it with: pip install pyrealsense2 (needs libusb-1.0-0)")
    config = rs.config()
    if bag:
        config.enable_device_from_file(bag, repeat_playback=loop)
    else:
        devices = rs.context().query_devices()
        if len(devices) == 0:
            raise DeviceError("no RealSense device found; is it plugged in?")
        if serial:
            config.enable_device(serial)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    pipeline = rs.pipeline()
    try:
        profile = pipeline.start(config)
    except RuntimeError as exc:
        raise DeviceError(f"RealSense pipeline did not start: {exc}") from None
    scale_mm = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
    k_depth = _rs_intrinsics(profile.get_stream(rs.stream.depth))
    try:
        k_rgb = _rs_intrinsics(profile.get_stream(rs.stream.color))
    except RuntimeError:
        k_rgb = None
    try:
        while True:
            frames = pipeline.wait_for_frames()
            depth = frames.get_depth_frame()
            color = frames.get_color_frame()
            stamp = int(frames.get_timestamp() * 1e6)  # device clock, ms -> ns
            d = np.asanyarray(depth.get_data()) if depth else None
            d_mm = None if d is None else np.clip(np.rint(d * scale_mm), 0, 65535).astype(np.uint16)
            c = np.asanyarray(color.get_data()) if color else None
            yield stamp, d_mm, k_depth, c, k_rgb
    finally:
        pipeline.stop()


def freenect_frames() -> Iterator[Frame]:
    """Frames from a Kinect v1 through libfreenect (raw disparity -> mm by the
    inverse-linear model; nominal Kinect v1 intrinsics until calibrated).

    Raises:
        DeviceError: the freenect module missing or no Kinect answering.
    """
    fn = _import("freenect", "install libfreenect and its Python wrapper (pip install freenect)")
    while True:
        depth = fn.sync_get_depth()
        video = fn.sync_get_video()
        if depth is None or video is None:
            raise DeviceError("no Kinect found; is it plugged in and powered?")
        raw = np.asarray(depth[0], dtype=float)
        z = depth_from_disparity_linear(raw)
        d_mm = np.where(np.isfinite(z), np.clip(np.rint(z * 1000), 0, 65535), 0).astype(np.uint16)
        yield time.time_ns(), d_mm, KINECT_V1_DEPTH, np.asarray(video[0], np.uint8), KINECT_V1_RGB
