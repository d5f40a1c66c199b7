"""``hricell bench ros2_bridge``: a ROS 2 arm driver's ``/joint_states`` through the
bridge to ``robot/joint_state``, against raw zenoh through a relay process.

Setup: the shipped ``configs/ros2_cell.toml``'s bridge (all of its topics: the arm's
joints kept by name, ``/tf`` and capsule markers made from every joint state it
republishes) on its own router, launched with ``hricell launch``; the cell's person,
supervisor and health monitor are left out, so the bridge has the core it would share
with them to itself. This process is the ROS driver: a peer of the router, as an
rmw_zenoh node is, sending a 7-joint ``sensor_msgs/JointState`` (a gripper's joint
too) at the UR driver's 125 Hz. The baseline relays the same bytes, one process, one
zenoh hop each way, with no decoding (``tools.bench.echo --peer``), in interleaved
blocks so the machine's load hits both alike. The figure is the one-way latency from
the put to the cell sample's arrival, undecoded on both paths (one clock: both ends are
this process).
"""

from __future__ import annotations

import re
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bus import BusConfig, ZenohBus
from bus.rmw_zenoh import RosWire
from configs import CONFIGS_DIR
from tools.bench.bus_bench import free_tcp_port, measure
from tools.bench.echo import BENCH_CELL
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric, percentile

__all__ = ["run"]

PERIOD_S = 1 / 125  # the UR driver's joint-state rate
JOINTS = ["elbow_joint", "shoulder_lift_joint", "shoulder_pan_joint", "wrist_1_joint",
          "wrist_2_joint", "wrist_3_joint", "finger_joint"]  # fmt: skip


def _cell(folder: Path, port: int) -> Path:
    text = (CONFIGS_DIR / "ros2_cell.toml").read_text()
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    text = re.sub(r"services = \[[^\]]*\]", 'services = ["ros2"]', text, count=1)
    text = re.sub(r"expect = \[[^\]]*\]", 'expect = ["ros2"]', text)
    (folder / "robots").mkdir()
    (folder / "robots/ur5e.toml").write_text((CONFIGS_DIR / "robots/ur5e.toml").read_text())
    (folder / "ur_safety.toml").write_text((CONFIGS_DIR / "ur_safety.toml").read_text())
    cfg = folder / "ros2_cell.toml"
    cfg.write_text(text)
    return cfg


def _cdr(wire: RosWire, stamp_ns: int) -> bytes:
    t = wire.store.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](
                sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
            ),
            frame_id="base_link",
        ),
        name=JOINTS,
        position=np.array([1.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.02]),
        velocity=np.zeros(7),
        effort=np.zeros(7),
    )
    return wire.encode("sensor_msgs/msg/JointState", msg)


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Measure the bridge and the raw relay in interleaved blocks."""
    n_total = 500 if opts.quick else 5_000
    blocks = 10
    wire = RosWire()
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="hricell-ros2-bench-") as tmp:
        cfg = _cell(Path(tmp), port)
        launcher = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "launch", "--config", str(cfg),
             "--host", "cellpc", "--log-dir", str(Path(tmp) / "logs")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        echo: subprocess.Popen[bytes] | None = None
        bus: ZenohBus | None = None
        try:
            bus = ZenohBus(BusConfig(mode="peer", connect=(endpoint,), listen=()), "ros1")
            got_bridge, got_raw = threading.Event(), threading.Event()
            # the sample's arrival, undecoded: decoding it is the subscriber's cost, the
            # same whether a bridge or a native driver published it
            bridge_sub = bus.session.declare_subscriber(
                bus.key("robot/joint_state"), lambda _s: got_bridge.set()
            )
            echo = subprocess.Popen(
                [sys.executable, "-m", "tools.bench.echo", "--peer", endpoint],
                stdout=subprocess.PIPE,
            )
            assert echo.stdout is not None
            if echo.stdout.readline().strip() != b"ready":
                raise RuntimeError("bench relay process did not start")
            raw_sub = bus.session.declare_subscriber(
                f"hricell/{BENCH_CELL}/bench/raw_pong", lambda _s: got_raw.set()
            )
            raw_pub = bus.session.declare_publisher(f"hricell/{BENCH_CELL}/bench/raw_ping")
            h = wire.type_hash("sensor_msgs/msg/JointState")
            js_pub = bus.session.declare_publisher(
                f"0/joint_states/sensor_msgs::msg::dds_::JointState_/{h}"
            )
            gid = bytes(range(16))
            payload = _cdr(wire, time.time_ns())

            # one joint state, serialized once: the driver's own CDR cost is not the
            # bridge's (its header stamp does not matter here: nothing checks its age)
            def send_bridge(i: int) -> None:
                att = struct.pack("<qqB", i + 1, time.time_ns(), 16) + gid
                js_pub.put(payload, attachment=att)

            def send_raw(i: int) -> None:
                raw_pub.put(payload, attachment=struct.pack("<qqB", i + 1, 0, 16) + gid)

            deadline = time.monotonic() + 180
            while True:  # the launched cell comes up (its kernels may compile first)
                got_bridge.clear()
                send_bridge(0)
                if got_bridge.wait(0.5):
                    break
                if time.monotonic() > deadline or launcher.poll() is not None:
                    raise RuntimeError("the bridge did not come up within 180 s")
            measure(send_bridge, got_bridge, 100, PERIOD_S)
            measure(send_raw, got_raw, 100, PERIOD_S)
            bridge: list[float] = []
            raw: list[float] = []
            for _ in range(blocks):
                bridge += measure(send_bridge, got_bridge, n_total // blocks, PERIOD_S)
                raw += measure(send_raw, got_raw, n_total // blocks, PERIOD_S)
            raw_sub.undeclare()
            raw_pub.undeclare()
            js_pub.undeclare()
            bridge_sub.undeclare()
        finally:
            if bus is not None:
                bus.close()
            if echo is not None:
                echo.terminate()
                echo.wait(timeout=10)
            launcher.send_signal(2)
            try:
                launcher.wait(timeout=30)
            except subprocess.TimeoutExpired:
                launcher.kill()
    bridge.sort()
    raw.sort()
    b50, b99 = percentile(bridge, 0.5), percentile(bridge, 0.99)
    r50, r99 = percentile(raw, 0.5), percentile(raw, 0.99)
    note = f"{len(bridge)} JointStates at 125 Hz, put -> robot/joint_state; baseline raw relay"
    report.add(Metric("ros2_bridge.latency_p50_us", b50, "us", note=note, baseline=r50))
    report.add(Metric("ros2_bridge.latency_p99_us", b99, "us", goal=Goal(1000.0), baseline=r99))
    report.add(
        Metric(
            "ros2_bridge.overhead_p99_us", b99 - r99, "us",
            note="bridge p99 - raw relay p99: what the bridge adds",
        )
    )  # fmt: skip
