"""A skeleton node of the evaluation camera on a bus, its core alone, and simulated
depth frames for it, for the tracker's tests."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from bus import BaseBus
from bus.messages import RawImage
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.arm_geometry import ArmGeometry
from perception.skeleton.core import SkeletonCore
from services.runtime import ServiceContext
from services.skeleton.node import SkeletonNode, SkeletonServiceSettings
from sim.engine import CellSim
from sim.run import run
from tools.bench.skeleton_evaluate import CAMERA, _settings, sim_people

from .conftest import SHARED_DATA, wait_until


def skeleton_node(bus: BaseBus, heartbeat_period_s: float = 0.5) -> SkeletonNode:
    """The node of camera ``cam0`` (the simulator's evaluation camera) on ``bus``."""
    ctx = ServiceContext(
        cell_id="t",
        instance="skeleton",
        kind="skeleton",
        host="h",
        settings=SkeletonServiceSettings(camera=CAMERA),
        heartbeat_period_s=heartbeat_period_s,
        config_dir=CONFIGS_DIR,
    )
    return SkeletonNode(ctx, bus)


def tracker_core() -> SkeletonCore:
    """The tracker core of camera ``cam0``, with the demo robot's capsules."""
    arm = ArmGeometry(load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"))
    return SkeletonCore(CAMERA.depth, CAMERA.base_T_depth(), None, arm)


def recorded_people_frames(seconds: float) -> list[RawImage]:
    """``cam0``'s depth frames of two recorded people (seed 3) over ``seconds``; the test
    is skipped when the real data folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    sim = CellSim(_settings(sim_people(SHARED_DATA, 2), 3), CONFIGS_DIR)
    return [
        o.msg
        for o in run(sim, seconds) or []
        if o.stream == "camera/cam0/depth" and isinstance(o.msg, RawImage)
    ]


def run_node_on_frames(
    node: SkeletonNode,
    bus: BaseBus,
    frames: list[RawImage],
    settled: Callable[[], bool],
    what: str,
) -> None:
    """Run ``node`` on its own thread, publish ``frames`` on ``bus`` one at a time (the
    inbox keeps only the newest few per key), then wait until ``settled()`` (``what``
    names it in the timeout's message) and stop the node."""
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        for i, msg in enumerate(frames):
            wait_until(lambda n=i: node.core.frames >= n, 10, f"frame {i}")
            bus.publish(bus.key("camera/cam0/depth"), msg)
        wait_until(lambda: node.core.frames >= len(frames), 10, "the last frame")
        wait_until(settled, 10, what)
    finally:
        stop.set()
        thread.join(5)
