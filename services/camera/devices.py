"""Camera devices: RealSense (pyrealsense2) and Kinect v1 (libfreenect).

A missing library or device is one clear :class:`~bus.errors.HricellError`
line, not a traceback.
"""

from __future__ import annotations

import importlib
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.errors import HricellError
from sensors.disparity_model import DisparityModel
from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB
from sensors.pinhole import Intrinsics

__all__ = ["DeviceError", "Frame", "freenect_frames", "probe", "realsense_frames"]

#: (stamp_ns, depth_mm, depth intrinsics, rgb, rgb intrinsics)
Frame = tuple[
    int, NDArray[np.uint16] | None, Intrinsics | None, NDArray[np.uint8] | None, Intrinsics | None
]


#: A live RealSense silent this long is an error (a recording ends instead).
RS_SILENCE_S = 5.0
_RS_HINT = "install it with: pip install pyrealsense2 (needs libusb-1.0-0)"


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
        rs = _import("pyrealsense2", _RS_HINT)
        if bag:
            if not Path(bag).is_file():
                raise DeviceError(f"no RealSense recording {bag}")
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


def _rs_stamp_ns(frame: Any) -> int:
    return round(float(frame.get_timestamp()) * 1e6)  # sensor clock, ms -> ns


#: Colour formats of a recording, and how to make rgb8 of them.
_RS_COLOUR: dict[str, Any] = {
    "rgb8": lambda c: c,
    "bgr8": lambda c: c[..., ::-1],
    "rgba8": lambda c: c[..., :3],
    "bgra8": lambda c: c[..., 2::-1],
}


def realsense_frames(
    serial: str, bag: str, width: int, height: int, fps: int, loop: bool
) -> Iterator[Frame]:
    """Frames from a RealSense device, or a recording of one (``bag``: a ROS 1
    ``.bag``, or a ROS 2 ``.db3`` as librealsense 2.59 records them).

    Each depth and each colour frame comes out once, as its own depth-only or
    colour-only :data:`Frame` with its own sensor timestamp; depth in mm (the
    device's depth scale), colour as rgb8. A recording plays every frame in file
    order, as fast as it is read (pace it by the stamps, as
    :class:`~services.camera.node.CameraNode` does), and ends at its end unless
    ``loop``.

    Raises:
        DeviceError: pyrealsense2 missing, no device, the device or file will not
            start, or a live device stopped sending frames.
    """
    rs = _import("pyrealsense2", _RS_HINT)
    if bag:
        return _rs_file_frames(rs, bag, loop)
    return _rs_device_frames(rs, serial, width, height, fps)


def _rs_device_frames(rs: Any, serial: str, width: int, height: int, fps: int) -> Iterator[Frame]:
    devices = rs.context().query_devices()
    if len(devices) == 0:
        raise DeviceError("no RealSense device found; is it plugged in?")
    config = rs.config()
    if serial:
        config.enable_device(serial)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    pipeline = rs.pipeline()
    try:
        profile = pipeline.start(config)
    except RuntimeError as exc:
        raise DeviceError(f"RealSense pipeline did not start: {exc}") from None
    return _rs_pipeline_frames(rs, pipeline, profile)


def _rs_pipeline_frames(rs: Any, pipeline: Any, profile: Any) -> Iterator[Frame]:
    try:
        scale_mm = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        k_depth = _rs_intrinsics(profile.get_stream(rs.stream.depth))
        k_rgb = _rs_intrinsics(profile.get_stream(rs.stream.color))
        last_depth = last_rgb = -1
        silent_since = time.monotonic()
        while True:
            ok, frames = pipeline.try_wait_for_frames(100)
            if not ok:
                if time.monotonic() - silent_since > RS_SILENCE_S:
                    raise DeviceError(f"the RealSense sent no frame for {RS_SILENCE_S:g} s")
                continue
            silent_since = time.monotonic()
            # a frameset repeats a stream's last frame until a new one comes: by number
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            out: list[Frame] = []
            if depth and depth.get_frame_number() != last_depth:
                last_depth = depth.get_frame_number()
                out.append((_rs_stamp_ns(depth), _rs_mm(depth, scale_mm), k_depth, None, None))
            if color and color.get_frame_number() != last_rgb:
                last_rgb = color.get_frame_number()
                c = np.array(color.get_data(), dtype=np.uint8)  # a copy: frees the frame pool
                out.append((_rs_stamp_ns(color), None, None, c, k_rgb))
            yield from sorted(out, key=lambda f: f[0])
    finally:
        pipeline.stop()


def _rs_mm(depth: Any, scale_mm: float) -> NDArray[np.uint16]:
    d = np.asanyarray(depth.get_data())
    mm: NDArray[np.uint16] = np.clip(np.rint(d * scale_mm), 0, 65535).astype(np.uint16)
    return mm


def _rs_file_frames(rs: Any, bag: str, loop: bool) -> Iterator[Frame]:
    """A recording's frames straight from its playback sensors, not a pipeline: a
    pipeline starts the playback in real time, and frames read before it can be
    switched off are dropped behind a busy reader (its first frames, typically)."""
    while True:
        yield from _rs_file_pass(rs, bag)
        if not loop:
            return


def _rs_file_pass(rs: Any, bag: str) -> Iterator[Frame]:
    try:
        playback = rs.context().load_device(bag).as_playback()
    except RuntimeError as exc:
        raise DeviceError(f"RealSense recording {bag} did not open: {exc}") from None
    playback.set_real_time(False)  # every frame, as fast as they are taken
    try:
        scale_mm = playback.first_depth_sensor().get_depth_scale() * 1000.0
    except RuntimeError:
        scale_mm = 1.0  # no depth sensor: librealsense's default unit, 1 mm
    inbox: queue.Queue[Any] = queue.Queue(maxsize=8)
    ended, closing = threading.Event(), threading.Event()

    def on_status(status: Any) -> None:
        if status == rs.playback_status.stopped:
            ended.set()

    def on_frame(frame: Any) -> None:  # the playback thread: waits for the reader
        while not closing.is_set():
            try:
                inbox.put(frame, timeout=0.1)
                return
            except queue.Full:
                pass

    streams: dict[tuple[Any, int], tuple[str, Intrinsics]] = {}
    started = []
    for sensor in playback.query_sensors():
        profiles = sensor.get_stream_profiles()
        for p in profiles:
            kind, fmt = p.stream_type(), p.format()
            if kind == rs.stream.depth and fmt == rs.format.z16:
                streams[kind, p.stream_index()] = ("depth", _rs_intrinsics(p))
            elif kind == rs.stream.color:
                name = str(fmt).rsplit(".", 1)[-1]
                if name not in _RS_COLOUR:
                    raise DeviceError(
                        f"RealSense recording {bag}: colour format {name} is not supported"
                        f" ({', '.join(_RS_COLOUR)})"
                    )
                streams[kind, p.stream_index()] = (name, _rs_intrinsics(p))
        if any((p.stream_type(), p.stream_index()) in streams for p in profiles):
            started.append(sensor)
    if not streams:
        raise DeviceError(f"RealSense recording {bag} has neither a depth nor a colour stream")
    playback.set_status_changed_callback(on_status)
    try:
        playback.pause()  # the first sensor started would start reading the file
        for sensor in started:
            sensor.open(sensor.get_stream_profiles())
            sensor.start(on_frame)
        playback.resume()
        while True:
            try:
                frame = inbox.get(timeout=0.1)
            except queue.Empty:
                if ended.is_set() and playback.current_status() == rs.playback_status.stopped:
                    return  # the end of the file
                continue
            p = frame.get_profile()
            what = streams.get((p.stream_type(), p.stream_index()))
            if what is None:
                continue  # infrared, say
            name, k = what
            if name == "depth":
                yield _rs_stamp_ns(frame), _rs_mm(frame, scale_mm), k, None, None
            else:
                c = np.array(frame.get_data(), dtype=np.uint8)  # a copy: frees the pool
                yield _rs_stamp_ns(frame), None, None, _RS_COLOUR[name](c), k
    finally:
        closing.set()
        for sensor in started:
            try:
                sensor.stop()
                sensor.close()
            except RuntimeError:
                pass  # not started, or stopped by the end of the file


def disparity_to_mm(
    raw: NDArray[np.float64], model: DisparityModel | None = None
) -> NDArray[np.uint16]:
    """A raw 11-bit disparity image as a ``16UC1`` depth image (mm, 0 = no data)."""
    z = (model or DisparityModel()).depth_m(raw)
    mm: NDArray[np.uint16] = np.where(
        np.isfinite(z), np.clip(np.rint(z * 1000), 0, 65535), 0
    ).astype(np.uint16)
    return mm


def freenect_frames(model: DisparityModel | None = None) -> Iterator[Frame]:
    """Frames from a Kinect v1 through libfreenect (raw disparity -> mm by ``model``,
    by default the inverse-linear form's published constants; nominal Kinect v1
    intrinsics until calibrated).

    Raises:
        DeviceError: the freenect module missing or no Kinect answering.
    """
    fn = _import("freenect", "install libfreenect and its Python wrapper (pip install freenect)")
    while True:
        depth = fn.sync_get_depth()
        video = fn.sync_get_video()
        if depth is None or video is None:
            raise DeviceError("no Kinect found; is it plugged in and powered?")
        d_mm = disparity_to_mm(np.asarray(depth[0], dtype=float), model)
        yield time.time_ns(), d_mm, KINECT_V1_DEPTH, np.asarray(video[0], np.uint8), KINECT_V1_RGB
