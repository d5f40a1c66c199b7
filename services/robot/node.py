"""Software robot node: ``robot/command`` and the speed override in, the driver out,
``robot/result`` and the planned motion back.

Every override is applied through the driver on arrival; the tick at ``rate_hz``
feeds the driver's watchdog with the held override or, when it is missing or
stale, commands a protective stop (an extra tick at the instant the held override
goes stale makes that stop come at the deadline, not up to a cycle after it). The
driver's state completes moves: the streams it reads (``robot/status``,
``robot/joint_state`` of the simulated controller) or what it polls from its own
controller, which the node then publishes for it (``RobotDriver.state_messages``).
The driver is the one the settings name (``services.robot.drivers``).
"""

from __future__ import annotations

import time

from bus import BaseBus
from bus.messages import (
    CommandResult,
    Message,
    RobotCommand,
    RobotStatus,
    SpeedOverride,
)
from kinematics import load_robot_config
from services.robot.core import RobotCore, RobotSettings
from services.robot.driver import DriverContext
from services.robot.drivers import driver_class
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["RobotNode"]


class RobotNode(Node):
    """Runs :class:`RobotCore` on the bus with the driver its settings name."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: RobotSettings = ctx.settings
        robot = load_robot_config(ctx.resolve(self.settings.robot))
        self.driver = driver_class(self.settings.driver).create(
            DriverContext(
                robot=robot,
                publish=bus.publish,
                key=bus.key,
                settings=self.settings.driver_settings,
                watchdog_s=self.settings.driver_watchdog_s,
                max_future_s=self.settings.max_future_s,
                resolve=lambda p: ctx.resolve(p),
            )
        )
        self._driver_inputs = self.driver.inputs()
        self.core = RobotCore(self.settings, robot, self.driver)
        self.tick_period_s = 1.0 / self.settings.rate_hz
        self._command = bus.key("robot/command")
        self._override = bus.key(self.settings.override_stream)
        self._result = bus.key("robot/result")
        self._bound = bus.key("robot/motion_bound")

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self._command: RobotCommand,
            self._override: SpeedOverride,
            **self._driver_inputs,
        }

    def on_message(self, key: str, msg: Message) -> Outputs:
        now = time.time_ns()
        if isinstance(msg, SpeedOverride):
            self.core.on_override(msg, now)
            return ()
        if key in self._driver_inputs:
            self.driver.on_input(key, msg, now)
            # a controller state may finish a move (the joint states come too often
            # to look each time; the status says when a move is done)
            return self._out(self.core.poll(now)) if isinstance(msg, RobotStatus) else ()
        assert isinstance(msg, RobotCommand)
        return self._out(self.core.on_command(msg, now))

    def on_tick(self, now_ns: int) -> Outputs:
        self.driver.poll(now_ns)
        out = [
            (self.bus.key(stream), m) for stream, m in self.driver.state_messages(now_ns)
        ] + self._out(self.core.tick(now_ns))
        bound = self.core.motion_bound(now_ns)
        return out if bound is None else [*out, (self._bound, bound)]

    def tick_due_ns(self) -> int | None:
        # Stop the instant the held override goes stale, not up to a cycle later.
        expires = self.core.expires_ns()
        if expires is None or self.core.stopped_for:
            return None  # nothing to expire, or already stopped
        return expires + 1

    def _out(self, results: list[CommandResult]) -> list[tuple[str, Message]]:
        return [(self._result, r) for r in results]

    def status(self) -> tuple[str, str]:
        state, detail = self.core.status(time.time_ns())
        if self.driver.refused_ahead:
            # Someone publishes the controller's state with a clock ahead of ours.
            detail += f"; {self.driver.refused_ahead} controller states stamped ahead refused"
            state = "degraded"
        if self.core.refused_overrides:
            # Someone's clock (or a forger's) is ahead of ours on the override stream.
            detail += f"; {self.core.refused_overrides} speed overrides stamped ahead refused"
            state = "degraded"
        if self.core.held_for_bound:
            detail += f"; moves waited {self.core.held_for_bound} times for the supervisor"
        if self.core.late_stops:
            detail += f"; {self.core.late_stops} stops arrived late (applied)"
        return state, detail

    def close(self) -> None:
        self.driver.close()
