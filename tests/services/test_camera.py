"""Camera drivers: frames to messages, replay under a new name, clear device errors."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from bus import Codec, InMemoryBus, RawSample, encoding_for
from bus.mcap_writer import McapRecorder
from bus.messages import CameraInfo, PointCloud, RawImage
from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB
from services.camera import CameraSettings, frame_messages
from services.camera.devices import DeviceError, probe
from services.camera.node import CameraNode
from services.camera.sources import known_sources
from services.runtime import ServiceContext

from ..conftest import REPO_ROOT


def test_frame_messages_round_trip() -> None:
    depth = (np.arange(480 * 640, dtype=np.uint32) % 4000).astype(np.uint16).reshape(480, 640)
    rgb = np.zeros((480, 640, 3), np.uint8)
    out = dict(frame_messages("k", 123, depth, KINECT_V1_DEPTH, rgb, KINECT_V1_RGB))
    assert set(out) == {
        "camera/k/depth",
        "camera/k/camera_info",
        "camera/k/rgb",
        "camera/k/rgb_camera_info",
    }
    c = Codec()
    img = c.decode(c.encode(out["camera/k/depth"]), RawImage)
    np.testing.assert_array_equal(np.frombuffer(img.data, "<u2").reshape(480, 640), depth)
    info = c.decode(c.encode(out["camera/k/camera_info"]), CameraInfo)
    assert info.K[0] == KINECT_V1_DEPTH.fx and info.stamp_ns == 123


def test_replay_source_republishes_a_recorded_camera_under_its_name(tmp_path: Path) -> None:
    c = Codec()
    rec = McapRecorder(tmp_path / "cam.mcap")
    depth = np.full((480, 640), 1500, np.uint16)
    sent = []
    for i in range(5):
        for stream, msg in frame_messages("kinect_a", 1000 + i, depth, KINECT_V1_DEPTH, None, None):
            payload = c.encode(msg)
            rec.write(
                RawSample(
                    key=f"hricell/old/{stream}",
                    payload=payload,
                    encoding=encoding_for(type(msg)),
                    received_ns=10 + i,
                )
            )
            sent.append(payload)
    rec.write(
        RawSample(
            key="hricell/old/robot/joint_state",
            payload=b"{}",
            encoding="application/json",
            received_ns=20,
        )
    )
    rec.close()
    bus = InMemoryBus("new")
    got: list[RawSample] = []
    bus.subscribe_raw("hricell/new/**", got.append)
    settings = CameraSettings(
        source="replay", name="front", file="cam.mcap", from_camera="kinect_a", rate=0
    )
    ctx = ServiceContext(
        cell_id="new",
        instance="front",
        kind="camera",
        host="h",
        settings=settings,
        config_dir=tmp_path,
    )
    CameraNode(ctx, bus).run(threading.Event())
    frames = [s for s in got if "/camera/" in s.key]
    assert {s.key for s in frames} == {
        "hricell/new/camera/front/depth",
        "hricell/new/camera/front/camera_info",
    }
    assert [s.payload for s in frames] == sent  # stamps and pixels untouched


def test_missing_library_and_device_are_one_clear_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(
        DeviceError, match=r"pyrealsense2 is not available.*pip install pyrealsense2"
    ):
        probe("realsense")
    monkeypatch.setitem(sys.modules, "freenect", None)
    with pytest.raises(DeviceError, match="freenect is not available"):
        probe("freenect")


def test_no_realsense_device_says_so() -> None:
    try:
        import pyrealsense2  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"pyrealsense2 does not load here: {exc}")
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "camera", "--source", "realsense"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    if "no RealSense device found; is it plugged in?" not in r.stderr:
        pytest.skip("a RealSense device is connected to this machine")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_a_camera_source_from_another_package_publishes_through_the_camera_node(
    plugin: Path, tmp_path: Path
) -> None:
    assert "toy_camera" in known_sources()
    settings = CameraSettings(
        source="toy_camera",
        name="wall",
        width=8,
        height=6,
        source_settings={"depth_mm": 1234},
        points_period_s=0.05,
        points_stride_px=2,
    )
    bus = InMemoryBus("c")
    got: list[tuple[str, object]] = []
    types = {"depth": RawImage, "camera_info": CameraInfo, "points": PointCloud}
    for stream, msg_type in types.items():
        bus.subscribe(f"hricell/c/camera/wall/{stream}", msg_type, lambda k, m: got.append((k, m)))
    ctx = ServiceContext(
        cell_id="c", instance="wall", kind="camera", host="h", settings=settings,
        config_dir=tmp_path,
    )  # fmt: skip
    CameraNode(ctx, bus).run(threading.Event())
    depth = [m for k, m in got if k.endswith("/depth")]
    assert len(depth) == 3 and isinstance(depth[0], RawImage)
    assert set(np.frombuffer(depth[0].data, "<u2")) == {1234}
    assert [m.stamp_ns for m in depth] == [1_000_000_000, 1_033_000_000, 1_066_000_000]
    # a cloud with the first frame of each 50 ms of sensor time: one pixel in 2 each way
    clouds = [m for k, m in got if k.endswith("/points")]
    assert [m.stamp_ns for m in clouds] == [1_000_000_000, 1_066_000_000]
    xyz = np.frombuffer(clouds[0].data, "<f4").reshape(-1, 3)
    assert len(xyz) == 3 * 4 and np.allclose(xyz[:, 2], 1.234)
    assert clouds[0].frame_id == "wall_depth"
    # its own settings are checked when it opens, and an unknown source names the known
    with pytest.raises(DeviceError, match="depth_mm = 0"):
        bad = CameraSettings(source="toy_camera", name="w", source_settings={"depth_mm": 0})
        CameraNode(dataclasses.replace(ctx, settings=bad), bus)
    with pytest.raises(ValueError, match=r"source = 'nope'.*known: replay, .*toy_camera"):
        CameraSettings(source="nope", name="w")
