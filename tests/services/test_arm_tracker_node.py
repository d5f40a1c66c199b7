"""The arm tracker node: simulated camera frames and joint states in, ``tracking/arm`` out,
through the node's real run loop on the in-memory bus; bad frames counted, not fatal."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bus import InMemoryBus
from bus.codec import Codec
from bus.messages import ArmEstimate, JointState, RawImage, TruthPoints
from configs import CONFIGS_DIR
from kinematics.transforms import matrix_to_quaternion_xyzw
from sensors.camera_frames import frame_messages
from services.arm_tracker.node import ArmTrackerNode, ArmTrackerServiceSettings
from services.runtime import ServiceContext
from sim.run import run
from tools.bench.arm_tracker_evaluate import sim_with_cameras

from ..conftest import wait_until


@pytest.fixture(scope="module")
def recorded():  # type: ignore[no-untyped-def]
    sim, cams = sim_with_cameras(CONFIGS_DIR, (((1.3, 0.9, 1.3), (0.35, 0.0, 0.35)),))
    return cams[0], list(run(sim, 1.5) or [])


def _node(cam, bus: InMemoryBus) -> ArmTrackerNode:  # type: ignore[no-untyped-def]
    ctx = ServiceContext(
        cell_id="t",
        instance="arm_tracker",
        kind="arm_tracker",
        host="h",
        settings=ArmTrackerServiceSettings(cameras=(cam,)),
        heartbeat_period_s=0.05,
        config_dir=CONFIGS_DIR,
    )
    return ArmTrackerNode(ctx, bus)


def test_node_tracks_the_arm_through_its_run_loop(recorded) -> None:  # type: ignore[no-untyped-def]
    cam, outputs = recorded
    bus = InMemoryBus("t")
    node = _node(cam, bus)
    got: list[ArmEstimate] = []
    bus.subscribe(bus.key("tracking/arm"), ArmEstimate, lambda _k, m: got.append(m))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    truth: dict[int, np.ndarray] = {}
    frames = 0
    try:
        wait_until(lambda: any("health/arm_tracker" in s.key for s in bus.published), 5, "up")
        for o in outputs:
            if o.stream == "sim/truth/markers" and isinstance(o.msg, TruthPoints):
                truth[o.msg.stamp_ns] = np.array(o.msg.positions_m)
            elif o.stream.startswith(("camera/cam0/rgb", "camera/cam0/depth")) or (
                o.stream == "robot/joint_state"
            ):
                if o.stream.endswith("depth"):
                    frames += 1
                    # One frame at a time: the inbox keeps only the newest few per key.
                    wait_until(lambda n=frames - 1: len(got) >= n, 10, f"estimate {frames - 1}")
                bus.publish(bus.key(o.stream), o.msg)
        wait_until(lambda: len(got) >= frames, 10, "the last estimate")
    finally:
        stop.set()
        thread.join(5)
    fused = [m for m in got if m.source == "fused"]
    assert len(fused) >= 0.9 * frames
    errors = []
    for m in fused:
        pts = truth[m.stamp_ns]
        tool = node.core.pose_from_points.tool_pose(pts)
        assert m.tool_position_m is not None
        errors.append(np.linalg.norm(np.array(m.tool_position_m) - tool[:3, 3]))
        assert m.tool_quaternion_xyzw is not None
        q_truth = np.array(matrix_to_quaternion_xyzw(tool[:3, :3]))
        assert abs(float(np.dot(m.tool_quaternion_xyzw, q_truth))) > 0.999
        assert len(m.q_covariance_rad2) == 36
        if m.vision_q_rad:
            cov = np.array(m.vision_q_covariance_rad2).reshape(6, 6)
            assert np.linalg.eigvalsh(cov).min() > -1e-12
    assert max(errors) < 0.005
    # Every estimate survives the bus codec unchanged.
    codec = Codec()
    assert codec.decode(codec.encode(got[-1]), ArmEstimate) == got[-1]


def test_bad_frames_are_counted_and_the_node_carries_on(recorded) -> None:  # type: ignore[no-untyped-def]
    cam, outputs = recorded
    bus = InMemoryBus("t")
    node = _node(cam, bus)
    small = next(
        m
        for s, m in frame_messages(
            "cam0", 1, np.zeros((240, 320), np.uint16), cam.depth, None, None
        )
        if s.endswith("depth")
    )
    key = bus.key("camera/cam0/depth")
    assert node.on_message(key, small) == ()
    assert node.rejected == {key: 1}
    bad_joints = JointState(stamp_ns=2, names=("a",), position_rad=(0.0,))
    assert node.on_message(bus.key("robot/joint_state"), bad_joints) == ()
    assert node.rejected[bus.key("robot/joint_state")] == 1
    published = []
    for o in outputs[:200]:
        wanted = o.stream.startswith("camera/cam0/") or o.stream == "robot/joint_state"
        if wanted and isinstance(o.msg, RawImage | JointState):
            published += list(node.on_message(bus.key(o.stream), o.msg))
    assert published and all(isinstance(m, ArmEstimate) for _, m in published)
    status, detail = node.status()
    assert status == "ok", detail
