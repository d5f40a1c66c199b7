"""The Universal Robots driver (``ur_rtde``) against the RTDE controller emulator: it
passes the driver conformance suite, stops the arm when the overrides end, reports the
controller's own safety stops, and gives the supervisor its joint state at every tick.

The emulator speaks UR's published RTDE protocol on port 30004 (``tools/ur_emulator``);
the driver talks to it through SDU's ``ur_rtde`` library, as it would to a real
controller. Each test has its own loopback address (ur_rtde always uses port 30004)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rtde_receive", reason="ur-rtde is not installed (pip install 'hricell[ur]')")

from bus import InMemoryBus
from bus.messages import JointState, RobotStatus, SpeedOverride
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from services.robot import RobotCore, RobotSettings
from services.robot.driver import DriverContext
from services.robot.node import RobotNode
from services.robot.ur_protocol import ProgramCommand
from services.robot.ur_rtde_driver import UrRtdeDriver
from services.runtime import ServiceContext
from tools.ur_emulator import RuntimeState

from .driver_conformance import CHECKS, TICK_NS, Rig, Run

ROBOT = load_robot_config(CONFIGS_DIR / "robots/ur5e.toml")
NAMES = tuple(j.name for j in ROBOT.joints)
Q0 = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)
_HOSTS = itertools.count(1)


def _host() -> str:
    n = next(_HOSTS)
    return f"127.{os.getpid() % 250 + 1}.{n // 250}.{n % 250 + 1}"


class UrRig:
    """The driver and the emulator (``hricell ur-emulator``, its own process: ur_rtde's
    binding holds the interpreter lock while it waits for the controller), on the wall
    clock (the emulator runs in real time)."""

    def __init__(self) -> None:
        self.host = _host()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.ur_emulator", "--host", self.host, "--q0", *map(str, Q0)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line.startswith("ready"), line
        self.driver = UrRtdeDriver.create(
            DriverContext(
                robot=ROBOT,
                publish=lambda _k, _m: None,
                key=lambda s: s,
                settings={"host": self.host, "frequency_hz": 250.0},
                watchdog_s=0.1,
            )
        )
        self.q0, self.names = Q0, NAMES
        self.t0 = time.monotonic()

    def ask(self, command: str) -> str:
        """A console command's answer."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def state(self) -> dict[str, Any]:
        """The emulated controller's state."""
        out: dict[str, Any] = json.loads(self.ask("state"))
        return out

    def advance(self, t_ns: int) -> None:
        delay = self.t0 + t_ns / 1e9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def close(self) -> None:
        self.driver.close()
        try:
            self.ask("quit")
        except (BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()


@pytest.fixture
def rig() -> Iterator[UrRig]:
    r = UrRig()
    yield r
    r.close()


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__.removeprefix("check_"))
def test_the_ur_driver_conforms(rig: UrRig, check: Callable[[Rig], None]) -> None:
    check(rig)


def test_the_speed_override_is_the_controllers_speed_slider(rig: UrRig) -> None:
    run = Run(rig)
    run.until(300 * TICK_NS // 10, override=(0.4, False))
    assert rig.state()["slider"] == pytest.approx(0.4)
    run.until(run.t_ns + 300 * TICK_NS // 10, override=(0.0, True))
    state = rig.state()
    assert state["slider"] == 0.0 and state["command"] == ProgramCommand.HOLD


def test_without_overrides_the_program_watchdog_pauses_the_arm(rig: UrRig) -> None:
    """A dead software robot: nothing writes the watchdog register any more, and the
    robot program pauses itself (its ``rtde_set_watchdog``)."""
    run = Run(rig)
    run.until(500 * 1_000_000)
    assert rig.state()["runtime_state"] == RuntimeState.PLAYING
    t_last = time.monotonic()
    deadline = t_last + 2.0
    while rig.state()["runtime_state"] != RuntimeState.PAUSED and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rig.state()["runtime_state"] == RuntimeState.PAUSED
    print(f"program paused {1e3 * (time.monotonic() - t_last):.0f} ms after the last override")


def test_stale_overrides_stop_the_arm_through_the_software_robot(rig: UrRig) -> None:
    """The supervisor dies: the software robot's deadline passes and it stops the arm
    (slider 0, the program's hold) through the driver."""
    core = RobotCore(
        RobotSettings(driver="ur_rtde", driver_settings={"host": "x"}), ROBOT, rig.driver
    )
    t0 = time.time_ns()
    last = t0
    for k in range(50):
        now = last = time.time_ns()
        core.on_override(SpeedOverride(stamp_ns=now, scale=1.0, stop=False, seq=k), now)
        rig.driver.poll(now)  # as the node does at every tick
        core.tick(now)
        time.sleep(0.01)
    deadline = last + int(core.settings.override_deadline_s * 1e9)  # of the last override
    stopped_at = None
    while time.time_ns() < deadline + int(1e9):
        now = time.time_ns()
        rig.driver.poll(now)
        core.tick(now)
        if stopped_at is None and rig.state()["slider"] == 0.0:
            stopped_at = now
        time.sleep(0.005)
    assert stopped_at is not None, "the arm was not stopped"
    assert rig.state()["command"] == ProgramCommand.HOLD
    print(f"slider 0 {(stopped_at - deadline) / 1e6:.1f} ms after the override deadline "
          f"({(deadline - t0) / 1e9:.2f} s run)")  # fmt: skip


def test_the_controllers_safety_stops_are_reported(rig: UrRig) -> None:
    run = Run(rig)
    run.until(300 * 1_000_000)
    for name in ("protective_stop", "safeguard_stop", "emergency_stop", "normal"):
        assert rig.ask(f"safety {name}") == "ok"
        run.until(run.t_ns + 100 * 1_000_000)
        status = [m for _, s, m in run.published if s == "robot/status"][-1]
        assert status.safety == name  # type: ignore[attr-defined]
        assert status.protective_stop == (name != "normal")  # type: ignore[attr-defined]


def test_the_robot_node_publishes_the_urs_joint_state_at_every_tick(rig: UrRig) -> None:
    """The software robot with the UR driver, as in configs/ur_cell.toml: its joint
    state (the controller's samples, stamped on the cell's clock) goes out at every
    tick for the supervisor."""
    rig.driver.close()  # the node makes its own
    bus = InMemoryBus("t")
    settings = RobotSettings(
        robot="robots/ur5e.toml",
        driver="ur_rtde",
        driver_settings={"host": rig.host, "frequency_hz": 250.0},
    )
    ctx = ServiceContext(
        cell_id="t", instance="robot", kind="robot", host="h", settings=settings,
        heartbeat_period_s=0.05, config_dir=CONFIGS_DIR,
    )  # fmt: skip
    node = RobotNode(ctx, bus)
    rig.driver = node.driver
    states: list[tuple[int, JointState]] = []
    statuses: list[RobotStatus] = []
    bus.subscribe(
        bus.key("robot/joint_state"), JointState, lambda _k, m: states.append((time.time_ns(), m))
    )
    bus.subscribe(bus.key("robot/status"), RobotStatus, lambda _k, m: statuses.append(m))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        time.sleep(2.0)
    finally:
        stop.set()
        thread.join(5)
    assert len(states) > 50 and statuses
    stamps = np.array([m.stamp_ns for _, m in states])
    assert np.all(np.diff(stamps) >= 0)
    assert states[-1][1].names == NAMES
    # the stamp is the controller's sample on the cell's clock: never after the receipt
    assert all(m.stamp_ns <= t for t, m in states)
    span_s = (states[-1][0] - states[0][0]) / 1e9
    fresh = np.diff(stamps) > 0
    print(
        f"{len(states) / span_s:.0f} joint states/s, {fresh.mean():.0%} with a new sample, "
        f"age at receipt p50 {np.median([(t - m.stamp_ns) / 1e6 for t, m in states]):.1f} ms"
    )
