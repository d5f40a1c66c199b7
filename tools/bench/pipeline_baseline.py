"""Baselines of the pipeline benchmark, measured in the same run.

- In-process: the same frames through the same cores in one process, one after
  the other, no bus: decode every camera's frame, step its tracker, build its
  skeleton message, then one supervisor cycle with each. What the pipeline's
  latency would be if nothing but the work itself took time (and no two cameras
  ran at once).
- Frame transit: a frame-sized payload echoed by a peer of the cell's router
  (raw zenoh, no decoding): the bus's share of the latency.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bus import BaseBus, Codec
from bus.messages import JointState
from kinematics import load_robot_config
from kinematics.arm_geometry import ArmGeometry
from perception.skeleton.core import STAGES, SkeletonCore
from safety import load_safety_config
from sensors.camera_frames import depth_mm
from services.safety_supervisor.core import SupervisorCore
from services.skeleton.node import MM, skeletons_message
from tools.bench.pipeline_cell import tracker_name
from tools.bench.pipeline_frames import FPS, FrameSet

__all__ = ["InProcess", "frame_transit_ms", "in_process"]

T0_NS = 1_800_000_000_000_000_000


@dataclass
class InProcess:
    """The in-process figures of one frame set.

    Attributes:
        frame_ms: Per frame instant: every camera decoded and tracked one after the
            other, and the supervisor cycle on each skeleton message, ms.
        tracker_ms: Per camera, per frame: decode + tracker step + skeleton message, ms.
        supervisor_ms: Per camera, per frame: the supervisor cycle on its message, ms.
        after_ms: Per camera, per frame: what the tracker does after the message is
            out (as the node does): the frame's gestures and background update, and
            its hypotheses for the next frame, ms.
        stages_ms: Median per tracker stage (decode, background, ..., gestures), ms.
        people_seen: Mean people tracked per frame.
    """

    frame_ms: list[float] = field(default_factory=list)
    tracker_ms: dict[str, list[float]] = field(default_factory=dict)
    supervisor_ms: dict[str, list[float]] = field(default_factory=dict)
    after_ms: dict[str, list[float]] = field(default_factory=dict)
    stages_ms: dict[str, float] = field(default_factory=dict)
    people_seen: float = 0.0


def in_process(
    frames: FrameSet,
    cameras: tuple[str, ...],
    configs: Path,
    warm: int,
    paced: bool = False,
    fps: float = FPS,
    safety: Path | None = None,
) -> InProcess:
    """Run ``warm`` frame instants (not timed: background, compilation) then one loop;
    back to back, or ``paced`` at the camera rate ``fps`` (each instant a frame period
    after the one before, the process idle in between, as the services are between
    frames). The supervisor runs ``safety`` (default ``configs/safety.toml``)."""
    robot = load_robot_config(configs / "robots/lrmate200ib_opw.toml")
    arm = ArmGeometry(robot)
    specs = {c.name: c for c in frames.cameras}
    trackers = {
        c: SkeletonCore(specs[c].depth, specs[c].base_T_depth(), None, arm) for c in cameras
    }
    supervisor = SupervisorCore(
        load_safety_config(safety or configs / "safety.toml"),
        robot,
        tuple(tracker_name(c) for c in cameras),
    )
    codec = Codec()
    out = InProcess(
        tracker_ms={c: [] for c in cameras},
        supervisor_ms={c: [] for c in cameras},
        after_ms={c: [] for c in cameras},
    )
    stages: dict[str, list[float]] = {s: [] for s in ("decode", *STAGES)}
    seen: list[int] = []
    q = np.asarray(frames.q_home_rad)
    period_ns = round(1e9 / fps)
    start = time.perf_counter()
    for k in range(warm + len(frames)):
        if paced:
            time.sleep(max(0.0, start + k / fps - time.perf_counter()))
        stamp = T0_NS + k * period_ns
        for tracker in trackers.values():
            tracker.joint_state(stamp, q)
        # As the probe publishes them (measured zero velocities: the same compiled
        # kernels as in the services).
        js = JointState(
            stamp_ns=stamp,
            names=frames.joint_names,
            position_rad=frames.q_home_rad,
            velocity_rad_s=(0.0,) * len(frames.q_home_rad),
        )
        supervisor.on_joint_state(js, stamp)
        timed = k >= warm
        t_frame = time.perf_counter()
        for cam, tracker in trackers.items():
            a = time.perf_counter()
            depth = depth_mm(frames.image(cam, k, stamp, codec))
            b = time.perf_counter()
            result = tracker.step(stamp, depth, MM, defer_finish=True)  # as the node does
            msg = skeletons_message(result, tracker_name(cam))
            c = time.perf_counter()
            supervisor.on_skeletons(msg, stamp + 1)
            d = time.perf_counter()
            # After the message, as the node does (the stages get the finish's times).
            after_s = time.perf_counter()
            tracker.finish(result.stage_s)
            tracker.refine()
            after_s = time.perf_counter() - after_s
            if timed:
                out.tracker_ms[cam].append((c - a) * 1e3)
                out.supervisor_ms[cam].append((d - c) * 1e3)
                out.after_ms[cam].append(after_s * 1e3)
                stages["decode"].append((b - a) * 1e3)
                for s in STAGES:
                    stages[s].append(result.stage_s[s] * 1e3)
                seen.append(len(result.people))
        if timed:
            after = sum(out.after_ms[c][-1] for c in trackers)
            out.frame_ms.append((time.perf_counter() - t_frame) * 1e3 - after)
    out.stages_ms = {s: float(np.median(v)) for s, v in stages.items()}
    out.people_seen = float(np.mean(seen)) if seen else 0.0
    return out


def frame_transit_ms(bus: BaseBus, endpoint: str, size: int, n: int) -> list[float]:
    """One-way times (half the round trip) of ``n`` raw payloads of ``size`` bytes echoed
    by a peer of the router at ``endpoint`` (its own process), ms."""
    echo = subprocess.Popen(
        [sys.executable, "-m", "tools.bench.echo", "--peer", endpoint],
        stdout=subprocess.PIPE,
    )
    pong = threading.Event()
    sub = bus.subscribe_raw(bus.key("bench/raw_pong"), lambda _s: pong.set())
    try:
        assert echo.stdout is not None
        if echo.stdout.readline().strip() != b"ready":
            raise RuntimeError("bench echo process did not start")
        payload = bytes(size)
        key = bus.key("bench/raw_ping")
        enc = "application/octet-stream"
        deadline = time.monotonic() + 20.0
        while True:  # until the routes to the new peer are up
            pong.clear()
            bus.publish_raw(key, payload, enc)
            if pong.wait(0.5):
                break
            if time.monotonic() > deadline:
                raise RuntimeError("no echo of a frame-sized payload within 20 s")
        out = []
        for _ in range(n):
            pong.clear()
            t0 = time.perf_counter_ns()
            bus.publish_raw(key, payload, enc)
            if not pong.wait(2.0):
                raise RuntimeError("no echo of a frame-sized payload within 2 s")
            out.append((time.perf_counter_ns() - t0) / 2e6)
            time.sleep(1.0 / FPS)  # at the camera rate, not back to back
        return out
    finally:
        sub.close()
        echo.terminate()
        echo.wait(timeout=10)
