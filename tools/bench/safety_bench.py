"""``hricell bench safety``: skeleton published -> speed override received, over zenoh,
through the supervisor as its own process; and the safety core's step alone.

Baseline (same run, interleaved blocks): a ping of the same size as the skeleton
message echoed by another client of the same router, i.e. the same bus round trip
without the supervisor.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

from bus import BusConfig, BusError, ZenohBus
from bus.messages import (
    BenchPing,
    Heartbeat,
    JointState,
    Person,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
)
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.body import standing_pose
from safety import SafetyCore, load_safety_config
from tools.bench.bus_bench import free_tcp_port
from tools.bench.echo import BENCH_CELL
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric, percentile
from tools.bench.safety_baseline import brute_force_decision

__all__ = ["run"]

CONFIGS = CONFIGS_DIR
Q = (0.0, 0.2, -0.1, 0.0, -0.5, 0.0)
QD = (0.5, 0.3, 0.2, 0.0, 0.1, 0.0)


def _people(stamp_ns: int) -> Skeletons:
    """Two people in front of the robot, walking towards it, with covariances."""
    people = []
    for track_id, (x, y) in enumerate(((1.6, 0.3), (2.2, -0.5)), start=1):
        joints = tuple(
            SkeletonJoint(
                name=n,  # type: ignore[arg-type]
                position_m=(float(p[0] + x), float(p[1] + y), float(p[2])),
                velocity_m_s=(-0.5, 0.1, 0.0),
                covariance_m2=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4),
            )
            for n, p in standing_pose().items()
        )
        people.append(Person(track_id=track_id, joints=joints))
    return Skeletons(stamp_ns=stamp_ns, frame_id="base", people=tuple(people))


def _core_step_us(n: int) -> tuple[float, float, float, str]:
    """Median µs of a supervisor cycle with a new joint state, with a new skeleton too,
    and of the brute-force baseline of the first (every pair the plain way); and how
    the baseline's decision compares with the core's."""
    robot = load_robot_config(CONFIGS / "robots/lrmate200ib_opw.toml")
    core = SafetyCore(load_safety_config(CONFIGS / "safety.toml"), robot)
    names = tuple(j.name for j in robot.joints)
    t0 = 1_800_000_000_000_000_000
    step, both = [], []
    for k in range(n + 200):
        t = t0 + k * 10_000_000
        js = JointState(stamp_ns=t, names=names, position_rad=Q, velocity_rad_s=QD)
        sk = _people(t)
        a = time.perf_counter_ns()
        core.step(t, skeletons=sk, joint_state=js)
        b = time.perf_counter_ns()
        js2 = JointState(stamp_ns=t + 5_000_000, names=names, position_rad=Q, velocity_rad_s=QD)
        core.step(t + 5_000_000, joint_state=js2)
        c = time.perf_counter_ns()
        if k >= 200:  # after compilation and the limiter settling
            both.append((b - a) / 1e3)
            step.append((c - b) / 1e3)
    # The baseline decides the last cycle again, every pair the plain way.
    t = t0 + (n + 199) * 10_000_000 + 5_000_000
    held_robot = core._robot
    assert (
        held_robot is not None and held_robot.qd_rad_s is not None and core.status.pairs is not None
    )
    placed = core.arm.place(held_robot.q_rad)
    body, _ = core.skeletons.body()
    held = core.skeletons.stamp_ns
    assert held is not None
    args = (
        placed,
        body,
        held_robot.qd_rad_s,
        core.arm.velocity_limits_rad_s,
        (t - held) / 1e9,
        core.config,
        core.braking,
    )
    base = []
    for _ in range(max(20, n // 20)):
        a = time.perf_counter_ns()
        sep, override = brute_force_decision(*args)
        base.append((time.perf_counter_ns() - a) / 1e3)
    pairs = core.status.pairs
    agree = (
        f"baseline separation {sep:.4f} m, override {override:.4f}; "
        f"core {pairs.min_separation_m:.4f} m, {pairs.override:.4f}"
    )
    return float(np.median(step)), float(np.median(both)), float(np.median(base)), agree


def _cell_config(folder: Path, endpoint: str) -> Path:
    cfg = folder / "cell.toml"
    cfg.write_text(
        textwrap.dedent(f"""
        [cell]
        id = "{BENCH_CELL}"
        [[hosts]]
        name = "bench"
        services = ["safety"]
        [hosts.router]
        listen = ["{endpoint}"]
        [services.safety]
        kind = "safety_supervisor"
        config = "{CONFIGS / "safety.toml"}"
        robot = "{CONFIGS / "robots/lrmate200ib_opw.toml"}"
        """)
    )
    return cfg


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the safety metrics to ``report``."""
    quick = opts.quick
    n_total = 1_000 if quick else 10_000
    blocks = 10
    step_us, both_us, base_us, agree = _core_step_us(500 if quick else 3000)
    latencies, baseline = _latencies(n_total, blocks)
    note = f"{len(latencies)} skeleton messages (2 people), supervisor in its own process"
    p50, p99 = percentile(latencies, 0.5), percentile(latencies, 0.99)
    report.add(Metric("safety.latency_p50_ms", p50, "ms", note=note))
    report.add(Metric("safety.latency_p99_ms", p99, "ms", goal=Goal(2.0)))
    report.add(Metric("safety.latency_max_ms", max(latencies), "ms"))
    b50, b99 = percentile(baseline, 0.5), percentile(baseline, 0.99)
    report.add(
        Metric(
            "safety.baseline_rtt_p50_ms",
            b50,
            "ms",
            note="same-size ping echoed by a process on the same router (the bus alone), same run",
        )
    )
    report.add(Metric("safety.baseline_rtt_p99_ms", b99, "ms"))
    report.add(Metric("safety.latency_over_baseline", p50 / b50, "ratio", note="p50 / p50"))
    report.add(
        Metric(
            "safety.step_us",
            step_us,
            "us",
            goal=Goal(100.0),
            note="core alone, 2 people (38 body x 10 arm capsules): a cycle with a new joint "
            "state (distance + S_p + override, the 100 Hz cycle); baseline every pair in "
            f"numpy + the one-pair solver ({agree})",
            baseline=base_us,
        )
    )
    report.add(
        Metric(
            "safety.step_with_skeleton_us",
            both_us,
            "us",
            note="a cycle that also takes in a new skeleton message (30 Hz)",
        )
    )


def _latencies(n_total: int, blocks: int) -> tuple[list[float], list[float]]:
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        cell = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "launch",
                "--config",
                str(_cell_config(Path(tmp), endpoint)),
                "--host",
                "bench",
                "--log-dir",
                str(Path(tmp) / "logs"),
            ],
            stderr=subprocess.DEVNULL,
        )
        echo: subprocess.Popen[bytes] | None = None
        try:
            _connect(endpoint, 60.0).close()  # the router is up
            # The baseline's echo joins the same router, as the supervisor does.
            echo = subprocess.Popen(
                [sys.executable, "-m", "tools.bench.echo", "--connect", endpoint],
                stdout=subprocess.PIPE,
            )
            assert echo.stdout is not None
            if echo.stdout.readline().strip() != b"ready":
                raise RuntimeError("bench echo process did not start")
            return _measure_both(endpoint, n_total, blocks)
        finally:
            for p in (cell, echo):
                if p is None:
                    continue
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()


def _connect(endpoint: str, timeout_s: float) -> ZenohBus:
    """A client session of the cell's router, once the launcher has it listening."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return ZenohBus(BusConfig(mode="client", connect=(endpoint,), listen=()), BENCH_CELL)
        except BusError:  # nothing listens there yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _measure_both(endpoint: str, n_total: int, blocks: int) -> tuple[list[float], list[float]]:
    bus = _connect(endpoint, 60.0)
    echo_bus = bus
    robot = load_robot_config(CONFIGS / "robots/lrmate200ib_opw.toml")
    names = tuple(j.name for j in robot.joints)
    stop = threading.Event()
    try:
        up = threading.Event()
        bus.subscribe(
            bus.key("health/safety"),
            Heartbeat,
            lambda _k, _m: up.set(),
        )
        if not up.wait(60):
            raise RuntimeError("the safety supervisor did not start within 60 s")
        wanted = [0]
        got = threading.Event()

        def on_override(_k: str, m: SpeedOverride) -> None:
            if m.skeletons_stamp_ns == wanted[0]:
                got.set()

        bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, on_override)
        pong = threading.Event()
        echo_bus.subscribe(echo_bus.key("bench/pong"), BenchPing, lambda _k, _m: pong.set())
        sk_key, js_key = bus.key("human/skeletons"), bus.key("robot/joint_state")
        ping_key = echo_bus.key("bench/ping")
        size = len(bus.codec.encode(_people(time.time_ns())))
        payload = b"\x00" * max(size * 3 // 4 - 60, 0)  # base64: same size on the wire

        def joints() -> None:  # the robot's encoders, fresh all along
            while not stop.is_set():
                now = time.time_ns()
                bus.publish(
                    js_key, JointState(stamp_ns=now, names=names, position_rad=Q, velocity_rad_s=QD)
                )
                stop.wait(0.008)

        threading.Thread(target=joints, daemon=True).start()
        time.sleep(1.0)

        def one_skeleton() -> float:
            got.clear()
            stamp = time.time_ns()
            wanted[0] = stamp
            msg = _people(stamp)
            t0 = time.perf_counter_ns()
            bus.publish(sk_key, msg)
            if not got.wait(2.0):
                raise RuntimeError("no override for a skeleton message within 2 s")
            return (time.perf_counter_ns() - t0) / 1e6

        def one_ping(i: int) -> float:
            pong.clear()
            msg = BenchPing(stamp_ns=time.time_ns(), seq=i, payload=payload)
            t0 = time.perf_counter_ns()
            echo_bus.publish(ping_key, msg)
            if not pong.wait(2.0):
                raise RuntimeError("no echo within 2 s")
            return (time.perf_counter_ns() - t0) / 1e6

        for i in range(100):  # warm up both paths
            one_skeleton()
            one_ping(i)
        latencies: list[float] = []
        baseline: list[float] = []
        for _ in range(blocks):  # interleaved, so drifting load hits both alike
            for _i in range(n_total // blocks):
                latencies.append(one_skeleton())
                time.sleep(0.002)  # skeletons come at camera rates, not back to back
            for i in range(n_total // blocks // 5):
                baseline.append(one_ping(i))
        latencies.sort()
        baseline.sort()
        return latencies, baseline
    finally:
        stop.set()
        bus.close()
