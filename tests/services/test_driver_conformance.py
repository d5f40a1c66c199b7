"""Every robot driver passes the conformance suite (``driver_conformance.py``): the
built-in simulator driver, and a driver from a separate package found through its
entry point, as an integrator's own driver would be."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bus import InMemoryBus
from bus.messages import DriverCommand, JointState, Message, RobotStatus, SpeedOverride
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from services import registry
from services.robot import RobotSettings
from services.robot.driver import DriverContext, RobotDriver, SimBusDriver
from services.robot.drivers import UnknownDriverError, driver_class, known_drivers
from services.robot.node import RobotNode
from services.runtime import ServiceContext
from sim.controller import ControllerSettings
from sim.engine import CellSim
from sim.scene import SimSettings

from ..conftest import wait_until
from .driver_conformance import CHECKS, Rig

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
NAMES = tuple(j.name for j in ROBOT.joints)


class SimRig:
    """:class:`SimBusDriver` and the simulator's controller, the bus between them
    replaced by direct calls (the same messages, no transport)."""

    def __init__(self) -> None:
        settings = SimSettings(
            command_source="bus", cameras=(), controller=ControllerSettings(require_override=True)
        )
        self.sim = CellSim(settings, CONFIGS_DIR)
        self.now_ns = 0
        self.driver: RobotDriver = SimBusDriver.create(
            DriverContext(robot=ROBOT, publish=self._to_sim, key=lambda s: s, watchdog_s=0.1)
        )
        self.q0 = tuple(float(v) for v in self.sim.controller.q_cmd)
        self.names = NAMES

    def _to_sim(self, key: str, msg: Message) -> None:
        if isinstance(msg, DriverCommand):
            self.sim.command(msg)
        elif isinstance(msg, SpeedOverride):
            self.sim.set_override(msg.scale, msg.stop, msg.stamp_ns, self.now_ns)

    def advance(self, t_ns: int) -> None:
        self.now_ns = t_ns
        for out in self.sim.advance(t_ns):
            if isinstance(out.msg, RobotStatus | JointState) and out.stream.startswith("robot/"):
                self.driver.on_input(out.stream, out.msg, t_ns)


class PluginRig:
    """The plug-in's driver (its controller is inside it)."""

    def __init__(self, cls: type[RobotDriver]) -> None:
        q0 = (0.0, 0.2, -0.2, 0.0, -1.2, 0.0)
        self.driver = cls.create(
            DriverContext(
                robot=ROBOT,
                publish=lambda _k, _m: None,
                key=lambda s: s,
                settings={"q0_rad": list(q0)},
                watchdog_s=0.1,
            )
        )
        self.q0 = q0
        self.names = NAMES

    def advance(self, t_ns: int) -> None:
        pass  # the controller runs in the driver's poll


RIGS: dict[str, Callable[[], Rig]] = {"sim_bus": SimRig}


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__.removeprefix("check_"))
def test_the_sim_driver_conforms(check: Callable[[Rig], None]) -> None:
    check(SimRig())


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__.removeprefix("check_"))
def test_a_plugin_driver_from_another_package_conforms(
    plugin: Path, check: Callable[[Rig], None]
) -> None:
    assert "toy" in known_drivers()
    cls = driver_class("toy")
    assert cls.__module__ == "hricell_toy"
    check(PluginRig(cls))


def test_a_plugin_kind_is_a_service_kind(plugin: Path) -> None:
    assert "toy_echo" in registry.known_kinds()
    assert registry.config_type_for("toy_echo").__name__ == "EchoSettings"
    assert registry.node_class_for("toy_echo").__name__ == "EchoNode"


def test_an_unknown_driver_is_refused_with_the_known_ones() -> None:
    with pytest.raises(UnknownDriverError, match=r"known: .*sim_bus"):
        driver_class("ur_rtde_typo")
    with pytest.raises(msgspec.ValidationError, match="is not a registered driver"):
        msgspec.convert({"driver": "nope"}, RobotSettings)


def test_the_robot_node_publishes_a_plugin_drivers_state(plugin: Path) -> None:
    """A driver that talks to its own controller: the node polls it at every tick and
    publishes its joint state and status for the supervisor."""
    bus = InMemoryBus("t")
    ctx = ServiceContext(
        cell_id="t",
        instance="robot",
        kind="robot",
        host="h",
        settings=RobotSettings(driver="toy", driver_settings={"q0_rad": [0.0] * 6}),
        heartbeat_period_s=0.05,
        config_dir=CONFIGS_DIR,
    )
    node = RobotNode(ctx, bus)
    states: list[JointState] = []
    bus.subscribe(bus.key("robot/joint_state"), JointState, lambda _k, m: states.append(m))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        t0 = time.monotonic()
        wait_until(lambda: len(states) >= 50, 5, "joint states from the plug-in's driver")
        rate_hz = len(states) / (time.monotonic() - t0)
        assert states[-1].names == NAMES
        assert np.all(np.diff([s.stamp_ns for s in states]) >= 0)
        assert rate_hz > 20  # the tick is 100 Hz; no timing claim on a loaded machine
    finally:
        stop.set()
        thread.join(5)
