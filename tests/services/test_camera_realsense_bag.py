"""The ``realsense`` camera source playing a RealSense recording, without hardware.

A synthetic recording is written with pyrealsense2 itself (a ``software_device``
with a depth and a colour sensor, wrapped in an ``rs.recorder``) and played
through the driver the service uses. This pyrealsense2 (2.59) records only ROS 2
``.db3`` files ("Output file must have .db3 extension" for any other name); it
still reads ROS 1 ``.bag`` files, which the last test plays when a real one is
under ``../shared/data``.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from bus import BusConfig, Codec, InMemoryBus, RawSample, ZenohBus
from bus.messages import CameraInfo, RawImage
from sensors.pinhole import Intrinsics
from services.camera import CameraSettings
from services.camera.devices import DeviceError, probe, realsense_frames
from services.camera.node import CameraNode
from services.runtime import ServiceContext

from ..conftest import hricell, wait_until

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 does not load here")

W, H, N = 640, 480, 15
DEPTH_UNITS_M = 0.0001  # 100 um per count (a D405's scale): the driver must rescale to mm
K_DEPTH = Intrinsics(width=W, height=H, fx=383.5, fy=384.25, cx=319.75, cy=238.5)
K_RGB = Intrinsics(
    width=W,
    height=H,
    fx=615.0,
    fy=615.5,
    cx=321.0,
    cy=241.0,
    dist=(0.125, -0.25, 0.001, -0.002, 0.0625),
)


def depth_mm(i: int) -> NDArray[np.uint16]:
    """Frame ``i``: a wall 1.5 m away + i cm, leaning (1 mm per column), a hole."""
    z = 1500 + 10 * i + np.arange(W, dtype=np.uint16)[None, :].repeat(H, 0)
    z[100:120, 200:240] = 0  # no depth there
    return z.astype(np.uint16)


def rgb(i: int) -> NDArray[np.uint8]:
    c = np.empty((H, W, 3), np.uint8)
    c[..., 0] = np.arange(W)[None, :] % 256
    c[..., 1] = np.arange(H)[:, None] % 256
    c[..., 2] = 10 * i
    return c


def depth_stamp_ms(i: int) -> float:
    return 5000.0 + i * 1000.0 / 30


def rgb_stamp_ms(i: int) -> float:
    return depth_stamp_ms(i) + 1.5  # colour exposes a little later, as on a D435


@dataclass(frozen=True)
class Recording:
    path: Path
    write_s: float  # seconds to write it


def _rs_intrinsics(k: Intrinsics) -> Any:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = k.width, k.height, k.fx, k.fy, k.cx, k.cy
    i.model = rs.distortion.brown_conrady
    i.coeffs = list(k.dist)
    return i


def _video_stream(kind: Any, uid: int, fmt: Any, bpp: int, k: Intrinsics) -> Any:
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = W, H, 30, bpp, fmt
    vs.intrinsics = _rs_intrinsics(k)
    return vs


def write_recording(path: Path) -> None:
    """N depth (z16) and N colour (rgb8) frames through a recorded software device."""
    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
    dp = depth_sensor.add_video_stream(
        _video_stream(rs.stream.depth, 0, rs.format.z16, 2, K_DEPTH)
    ).as_video_stream_profile()
    cp = color_sensor.add_video_stream(
        _video_stream(rs.stream.color, 1, rs.format.rgb8, 3, K_RGB)
    ).as_video_stream_profile()
    recorder = rs.recorder(str(path), dev)
    depth_sensor.open(dp)
    color_sensor.open(cp)
    queues = rs.frame_queue(2 * N), rs.frame_queue(2 * N)
    depth_sensor.start(queues[0])
    color_sensor.start(queues[1])
    keep: list[NDArray[Any]] = []  # the pixels must outlive on_video_frame
    for i in range(N):
        raw = np.rint(depth_mm(i) / 1000.0 / DEPTH_UNITS_M).astype(np.uint16)
        keep += [raw, rgb(i)]
        for sensor, prof, pixels, bpp, stamp in (
            (depth_sensor, dp, raw, 2, depth_stamp_ms(i)),
            (color_sensor, cp, keep[-1], 3, rgb_stamp_ms(i)),
        ):
            f = rs.software_video_frame()  # a fresh one per frame
            f.pixels, f.bpp, f.stride = pixels, bpp, W * bpp
            f.timestamp, f.domain = stamp, rs.timestamp_domain.hardware_clock
            f.frame_number, f.profile = i, prof
            sensor.on_video_frame(f)
    for s in (depth_sensor, color_sensor):
        s.stop()
        s.close()
    recorder.pause()
    del recorder  # closes the file


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Recording:
    path = tmp_path_factory.mktemp("realsense") / "synthetic.db3"
    t0 = time.perf_counter()
    write_recording(path)
    return Recording(path, time.perf_counter() - t0)


def _ns(ms: float) -> int:
    return round(ms * 1e6)


def _assert_intrinsics(k: Intrinsics | None, want: Intrinsics) -> None:
    assert k is not None and (k.width, k.height) == (want.width, want.height)
    got = (k.fx, k.fy, k.cx, k.cy, *k.dist)
    assert got == pytest.approx((want.fx, want.fy, want.cx, want.cy, *want.dist), abs=1e-6)


def test_driver_plays_every_frame_once_with_its_stamp_pixels_and_intrinsics(
    recording: Recording,
) -> None:
    t0 = time.perf_counter()
    frames = list(realsense_frames("", str(recording.path), 0, 0, 0, loop=False))
    took = time.perf_counter() - t0
    depth = [(t, d, k) for t, d, k, _, _ in frames if d is not None]
    color = [(t, c, k) for t, _, _, c, k in frames if c is not None]
    assert len(depth) == N and len(color) == N and len(frames) == 2 * N  # no repeats, no gaps
    assert [t for t, _, _ in depth] == [_ns(depth_stamp_ms(i)) for i in range(N)]
    assert [t for t, _, _ in color] == [_ns(rgb_stamp_ms(i)) for i in range(N)]
    for i, (_, d, k) in enumerate(depth):
        assert d.dtype == np.uint16 and d.shape == (H, W)
        np.testing.assert_array_equal(d, depth_mm(i))  # counts x depth scale = mm, exactly
        _assert_intrinsics(k, K_DEPTH)
    for i, (_, c, k) in enumerate(color):
        assert c.dtype == np.uint8 and c.shape == (H, W, 3)
        np.testing.assert_array_equal(c, rgb(i))
        _assert_intrinsics(k, K_RGB)
    assert took < 5.0  # the end of the file ends it (no 5 s wait_for_frames timeout)


def test_looping_plays_the_file_again(recording: Recording) -> None:
    gen = realsense_frames("", str(recording.path), 0, 0, 0, loop=True)
    stamps = [t for (t, d, *_), _ in zip(gen, range(4 * N + 2), strict=False) if d is not None]
    gen.close()
    once = [_ns(depth_stamp_ms(i)) for i in range(N)]
    assert stamps[: 2 * N] == once + once


def test_camera_node_publishes_the_recording_as_camera_messages(
    recording: Recording, tmp_path: Path
) -> None:
    bus = InMemoryBus("c")
    got: list[RawSample] = []
    bus.subscribe_raw("hricell/c/camera/**", got.append)
    settings = CameraSettings(source="realsense", name="front", file=str(recording.path), rate=0)
    ctx = ServiceContext(
        cell_id="c",
        instance="front",
        kind="camera",
        host="h",
        settings=settings,
        config_dir=tmp_path,
    )
    node = CameraNode(ctx, bus)
    node.run(threading.Event())
    _check_messages(got, "c")
    # depth, rgb and their camera_info per frame, and the first frame's point cloud
    # (the recording is shorter than the cloud period)
    assert node.published == 4 * N + 1


def _check_messages(got: list[RawSample], cell: str) -> None:
    codec = Codec()

    def decoded(stream: str, t: type[Any]) -> list[Any]:
        key = f"hricell/{cell}/camera/front/{stream}"
        return [codec.decode(s.payload, t) for s in got if s.key == key]

    depth, info = decoded("depth", RawImage), decoded("camera_info", CameraInfo)
    color, rgb_info = decoded("rgb", RawImage), decoded("rgb_camera_info", CameraInfo)
    assert [len(depth), len(info), len(color), len(rgb_info)] == [N] * 4
    assert [m.stamp_ns for m in depth] == [m.stamp_ns for m in info]
    assert [m.stamp_ns for m in depth] == [_ns(depth_stamp_ms(i)) for i in range(N)]
    assert [m.stamp_ns for m in color] == [_ns(rgb_stamp_ms(i)) for i in range(N)]
    for i, m in enumerate(depth):
        assert (m.encoding, m.width, m.height, m.step, m.frame_id) == (
            "16UC1",
            W,
            H,
            2 * W,
            "front_depth",
        )
        np.testing.assert_array_equal(np.frombuffer(m.data, "<u2").reshape(H, W), depth_mm(i))
    for i, m in enumerate(color):
        assert (m.encoding, m.step, m.frame_id) == ("rgb8", 3 * W, "front_rgb")
        np.testing.assert_array_equal(np.frombuffer(m.data, np.uint8).reshape(H, W, 3), rgb(i))
    for msgs, k in ((info, K_DEPTH), (rgb_info, K_RGB)):
        m = msgs[0]
        assert (m.width, m.height) == (k.width, k.height)
        k_got, dist_got = m.K, m.D
        assert k_got == pytest.approx(tuple(k.matrix().ravel()), abs=1e-6)
        assert dist_got == pytest.approx(k.dist, abs=1e-6)


# Every frame must arrive: the camera starts playing as soon as its session is open, and
# on a busy machine its first frames go out before the listener's subscription reached it.
@pytest.mark.alone
def test_camera_service_process_publishes_the_recording_over_zenoh(
    recording: Recording, port: int
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    listener = ZenohBus(BusConfig(mode="peer", connect=(), listen=(endpoint,)), "zc")
    got: list[RawSample] = []
    lock = threading.Lock()

    def keep(s: RawSample) -> None:
        with lock:
            got.append(s)

    listener.subscribe_raw("hricell/zc/camera/**", keep)
    cam = hricell(
        "camera",
        "--source",
        "realsense",
        "--name",
        "front",
        "--file",
        str(recording.path),
        "--cell",
        "zc",
        "--connect",
        endpoint,
        stderr=subprocess.PIPE,
    )
    try:
        _, err = cam.communicate(timeout=60)  # a file that does not loop ends the service
        assert cam.returncode == 0, err.decode()
        wait_until(lambda: len(got) >= 4 * N, 5, f"{4 * N} camera messages")
        with lock:
            samples = list(got)
        _check_messages(samples, "zc")
        # rate 1 (the default): paced by the sensor stamps, so never faster than recorded
        depth_rx = [s.received_ns for s in samples if s.key.endswith("/depth")]
        span_s = (depth_stamp_ms(N - 1) - depth_stamp_ms(0)) / 1000
        assert (depth_rx[-1] - depth_rx[0]) / 1e9 >= 0.9 * span_s
    finally:
        if cam.poll() is None:
            cam.send_signal(signal.SIGINT)
            cam.wait(timeout=20)
        listener.close()


def test_a_missing_recording_is_one_clear_line(tmp_path: Path) -> None:
    with pytest.raises(DeviceError, match=r"^no RealSense recording .*nope\.bag$"):
        probe("realsense", bag=str(tmp_path / "nope.bag"))


def test_realsense_source_plays_a_real_bag_file(shared_data: Path) -> None:
    bags = sorted([*shared_data.rglob("*.bag"), *shared_data.rglob("*.db3")])
    if not bags:
        pytest.skip(
            f"no RealSense .bag/.db3 sample under {shared_data}: only the synthetic .db3 "
            "is played (this pyrealsense2 cannot write a ROS 1 .bag)"
        )
    frames = realsense_frames("", str(bags[0]), 0, 0, 0, loop=False)
    try:
        first_depth = next(f for f in frames if f[1] is not None)
    finally:
        frames.close()
    stamp, depth, k_depth, _, _ = first_depth
    assert stamp > 0 and depth is not None and k_depth is not None
    assert depth.shape == (k_depth.height, k_depth.width) and depth.dtype == np.uint16
    assert (depth > 0).mean() > 0.1  # a real depth frame, mostly valid
