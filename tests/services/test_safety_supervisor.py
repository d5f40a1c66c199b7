"""The safety supervisor service: the core's publish rules, the node's run loop on the
in-memory bus, and a real cell (router, simulator, supervisor as OS processes over
zenoh) where a person walking in slows and stops the robot and a killed supervisor
stops it too."""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus import InMemoryBus, ZenohBus
from bus.messages import (
    Heartbeat,
    JointState,
    Message,
    Person,
    RobotStatus,
    SkeletonJoint,
    Skeletons,
    SpeedOverride,
)
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from kinematics.body import standing_pose
from safety import load_safety_config
from services.runtime import ServiceContext
from services.runtime.node import Outputs
from services.safety_supervisor import SupervisorCore, SupervisorSettings
from services.safety_supervisor.node import SupervisorNode

from ..cells import cell_toml
from ..conftest import copy_robot, launched_cell, wait_until

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
NAMES = tuple(j.name for j in ROBOT.joints)
T0 = 1_800_000_000_000_000_000


def _joints(t: int) -> JointState:
    return JointState(stamp_ns=t, names=NAMES, position_rad=(0.0, 0.2, -0.1, 0.0, -0.5, 0.0))


def _person_at(t: int, x_m: float) -> Skeletons:
    joints = tuple(
        SkeletonJoint(name=n, position_m=(float(p[0] + x_m), float(p[1]), float(p[2])))  # type: ignore[arg-type]
        for n, p in standing_pose().items()
    )
    return Skeletons(stamp_ns=t, frame_id="base", people=(Person(track_id=1, joints=joints),))


def test_every_input_is_decided_at_once_and_a_silent_input_stops_at_the_next_tick() -> None:
    core = SupervisorCore(load_safety_config(CONFIGS_DIR / "safety.toml"), ROBOT)
    assert core.tick(T0).stop  # nothing yet: stop
    ms = 1_000_000
    core.on_joint_state(_joints(T0), T0)
    out = core.on_skeletons(_person_at(T0, 4.0), T0 + 1 * ms)
    assert out.skeletons_stamp_ns == T0 and out.joint_state_stamp_ns == T0
    # Joint states keep coming, the skeletons stop: stale after 0.1 s, stop at that tick.
    t = T0
    while t < T0 + 300 * ms:
        t += 8 * ms
        core.on_joint_state(_joints(t), t)
        tick = core.tick(t + ms)
        if (t + ms - T0) / 1e9 > 0.1 + 0.01:
            assert tick.stop and "skeletons stale" in tick.reason
    status, detail = core.status()
    assert status == "degraded" and "skeletons stale" in detail


def test_implausible_skeletons_are_counted_for_the_heartbeat() -> None:
    """A hand 2 m off for one frame: one implausible frame, one joint (Heartbeat.counts)."""
    core = SupervisorCore(load_safety_config(CONFIGS_DIR / "safety.toml"), ROBOT)
    ms = 1_000_000
    for k in range(5):
        t = T0 + 33 * k * ms
        msg = _person_at(t, 2.0)
        if k == 2:
            person = msg.people[0]
            joints = tuple(
                msgspec.structs.replace(j, position_m=(j.position_m[0], j.position_m[1] + 2.0,
                                                       j.position_m[2]))
                if j.name == "hand_right" else j
                for j in person.joints
            )  # fmt: skip
            msg = msgspec.structs.replace(
                msg, people=(msgspec.structs.replace(person, joints=joints),)
            )
        core.on_joint_state(_joints(t), t)
        core.on_skeletons(msg, t + ms)
    assert core.counts() == {
        "implausible_skeleton_frames": 1,
        "implausible_skeleton_joints": 1,
        "motion_bounds_refused": 0,
    }


def test_one_stale_cycle_is_counted_in_the_heartbeat_and_a_stale_stream_degrades_it() -> None:
    core = SupervisorCore(load_safety_config(CONFIGS_DIR / "safety.toml"), ROBOT)
    ms = 1_000_000
    t = T0
    core.on_joint_state(_joints(t), t)
    core.on_skeletons(_person_at(t, 4.0), t + ms)
    for _ in range(20):  # fresh inputs at 100 Hz
        t += 10 * ms
        core.on_joint_state(_joints(t), t)
        core.on_skeletons(_person_at(t, 4.0), t + ms)
        core.tick(t + 2 * ms)
    assert core.tick(t + 200 * ms).stop  # one late tick: the skeletons are stale
    status, detail = core.status()
    assert status == "ok" and "1/42 cycles stopped on: skeletons stale" in detail, detail
    for _ in range(10):  # the skeletons stay away
        t += 10 * ms
        core.on_joint_state(_joints(t), t)
        assert core.tick(t + ms).stop
    status, detail = core.status()
    assert status == "degraded" and "skeletons stale" in detail, detail


def _node(bus: InMemoryBus, queue_depth: int | None = None) -> SupervisorNode:
    """The supervisor node on ``bus`` with the repository's configs (and the runtime's
    inbox depth unless ``queue_depth`` is given)."""
    ctx = ServiceContext(
        cell_id="t",
        instance="safety",
        kind="safety_supervisor",
        host="h",
        settings=SupervisorSettings(config="safety.toml", robot="robots/lrmate200ib_opw.toml"),
        heartbeat_period_s=0.05,
        config_dir=CONFIGS_DIR,
    )
    if queue_depth is not None:
        ctx = dataclasses.replace(ctx, queue_depth=queue_depth)
    return SupervisorNode(ctx, bus)


def test_node_publishes_per_input_and_at_its_rate(tmp_path: Path) -> None:
    bus = InMemoryBus("t")
    node = _node(bus)
    got: list[SpeedOverride] = []
    bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, lambda _k, m: got.append(m))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        wait_until(lambda: len(got) >= 10, 5, "ticks")
        assert all(m.stop for m in got)  # no inputs: stopped
        silent = threading.Event()

        def sensors() -> None:
            while not silent.is_set():
                now = time.time_ns()
                bus.publish(bus.key("robot/joint_state"), _joints(now))
                bus.publish(bus.key("human/skeletons"), _person_at(now, 4.0))
                time.sleep(0.01)

        feeder = threading.Thread(target=sensors, daemon=True)
        feeder.start()
        # The stop is held 0.5 s after the inputs are good (hysteresis), then it rises.
        wait_until(lambda: not got[-1].stop and got[-1].scale > 0, 5, "moving with fresh inputs")
        silent.set()
        feeder.join(5)
        n = len(got)
        time.sleep(0.3)  # inputs silent
        assert got[-1].stop and "stale" in got[-1].reason
        # 0.3 s at 100 Hz, give or take the machine's load.
        assert len(got) - n >= 10
    finally:
        stop.set()
        thread.join(5)


def test_a_burst_from_one_tracker_does_not_drop_the_others_message() -> None:
    """The inbox keeps a lane per skeleton source: with a depth of 2, five messages of
    one tracker queued behind a busy loop still leave the other tracker's one."""
    bus = InMemoryBus("t")
    node = _node(bus, queue_depth=2)
    key = bus.key("human/skeletons")
    assert node.inbox_lane(key, _joints(T0)) == ""
    busy, seen = threading.Event(), []
    handle = node.on_message

    def on_message(k: str, msg: Message) -> Outputs:
        if isinstance(msg, Skeletons):
            seen.append((msg.source, msg.stamp_ns))
            busy.wait(5)  # the loop is busy while the burst comes in
        return handle(k, msg)

    node.on_message = on_message  # type: ignore[method-assign]
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        now = time.time_ns()
        bus.publish(key, msgspec.structs.replace(_person_at(now, 4.0), source="cam0"))
        wait_until(lambda: bool(seen), 5, "the first message in the loop")
        for i in range(1, 6):
            bus.publish(key, msgspec.structs.replace(_person_at(now + i, 4.0), source="cam0"))
        bus.publish(key, msgspec.structs.replace(_person_at(now + 3, 4.0), source="cam1"))
        busy.set()
        wait_until(lambda: len(seen) >= 4, 5, "the queued messages")
        time.sleep(0.1)
        assert seen == [("cam0", now), ("cam0", now + 4), ("cam0", now + 5), ("cam1", now + 3)]
    finally:
        busy.set()
        stop.set()
        thread.join(5)


#: Within this surface distance of the arm, it must have stopped (metres); where the
#: person's closest approach is farther (the arm stopped turned away from them), within
#: 5 cm of that approach.
NEAR_M = 0.25


@pytest.mark.timeout(300)
def test_a_real_cell_slows_and_stops_for_a_person_and_stops_without_its_supervisor(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    (tmp_path / "safety.toml").write_text((CONFIGS_DIR / "safety.toml").read_text())
    services = {
        "sim": """
            robot = "robots/arm.toml"
            [[services.sim.people]]
            start_xy_m = [3.5, 0.0]
            end_xy_m = [0.6, 0.0]
            speed_m_s = 1.0
            pause_s = 2.0
            start_s = 1.0
            [[services.sim.cameras]]
            name = "tiny"
            render_rgb = false
            fps = 30.0
            depth = { width = 80, height = 60, fx = 72.5, fy = 72.5, cx = 39.5, cy = 29.5 }
        """,
        "safety": """
            kind = "safety_supervisor"
            robot = "robots/arm.toml"
            skeletons_stream = "sim/truth/skeletons"
        """,
    }
    cfg = write_config(cell_toml("ss", endpoint, services, heartbeat_period_s=0.1))
    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("ss", endpoint)
        pids: dict[str, int] = {}
        status: list[tuple[float, RobotStatus]] = []
        overrides: list[SpeedOverride] = []
        bus.subscribe(
            bus.key("health/*"),
            Heartbeat,
            lambda _k, hb: pids.__setitem__(hb.service, hb.pid),
        )
        bus.subscribe(
            bus.key("robot/status"),
            RobotStatus,
            lambda _k, m: status.append((time.monotonic(), m)),
        )
        arrived: list[float] = []  # when each override came

        def on_override(_k: str, m: SpeedOverride) -> None:
            overrides.append(m)
            arrived.append(time.monotonic())

        bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, on_override)
        wait_until(lambda: {"sim", "safety"} <= set(pids), 150, "sim and supervisor up")
        # The person walks in (1 m/s from 3.5 m): the robot slows, then stops.
        wait_until(lambda: any(0 < m.scale < 0.9 for m in overrides), 30, "a slow-down")
        wait_until(lambda: any(m.stop for m in overrides[-50:]), 30, "a protective stop")
        wait_until(lambda: status and status[-1][1].speed_scale == 0.0, 10, "the robot stopped")
        # The person comes on to 0.6 m from the base (the robot may resume for a moment
        # while they stand still outside S_p first) ...
        wait_until(
            lambda: any(m.separation_m is not None and m.separation_m <= 0.45 for m in overrides),
            30,
            "the person near the arm",
        )
        # ... and walks back: the robot resumes.
        wait_until(lambda: any(m.scale > 0.5 for m in overrides[-20:]), 30, "a resume")
        # The person walks up to 0.6 m from the base, into the table the robot works
        # over: they may touch the arm, and the arm must have stopped before. Checked
        # after the visit: at the first stop the person may or may not have arrived.
        seen = [(t, m) for t, m in zip(arrived, overrides, strict=False) if m.separation_m]
        closest = min(m.separation_m for _, m in seen)  # type: ignore[type-var]
        assert closest <= 0.45, f"the person never came near the arm ({closest:.3f} m)"
        near_m = max(NEAR_M, closest + 0.05)
        near_at = [t for t, m in seen if m.separation_m <= near_m]  # type: ignore[operator]
        near = [m for _, m in seen if m.separation_m <= near_m]  # type: ignore[operator]
        assert all(m.stop and m.scale == 0.0 for m in near), [m.reason for m in near]
        # The robot stops at S_p at its slowest speed (~0.5 m here) and brakes in 0.1 s
        # while the person walks 1 m/s: stopped well before they are within NEAR_M.
        last_before = [m.speed_scale for t, m in status if t < near_at[0]][-1]
        while_near = [m.speed_scale for t, m in status if near_at[0] <= t <= near_at[-1]]
        assert last_before == 0.0 and max(while_near, default=0.0) == 0.0, (
            last_before,
            max(while_near, default=0.0),
        )
        wait_until(lambda: status[-1][1].speed_scale > 0.2, 10, "the robot moving again")
        # Kill the supervisor: the controller's watchdog stops the robot on its own.
        killed_at = time.monotonic()
        before = len(overrides)
        os.kill(pids["safety"], signal.SIGKILL)
        wait_until(
            lambda: status[-1][0] > killed_at and status[-1][1].speed_scale == 0.0,
            5,
            "the robot stopped after its supervisor died",
        )
        # What the supervisor's last decisions allowed: the last one received before the
        # kill, or one still in flight then, which the controller may have followed (read
        # before the kill alone, a resume ramping 0.505 -> 0.510 failed a CI run). By now
        # all have arrived: the controller waited 0.1 s for one before braking.
        allowed = max(m.scale for m in overrides[before - 1 :])
        stopped_at = next(t for t, m in status if t > killed_at and m.speed_scale == 0.0)
        # Override timeout 0.1 s, then braking: well within a second.
        assert stopped_at - killed_at < 1.0, stopped_at - killed_at
        scales = np.array([m.speed_scale for t, m in status if t > killed_at])
        # Never faster than the last override allowed (the controller may still be
        # ramping up to it when the supervisor dies), and only slowing once it brakes.
        assert scales.max() <= allowed + 1e-9, (scales.max(), allowed)
        peak = int(np.argmax(scales))
        assert np.all(np.diff(scales[peak:]) <= 1e-9)
