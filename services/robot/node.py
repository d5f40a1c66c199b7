"""Software robot node: ``robot/command`` and the speed override in, the driver out,
``robot/result`` back.

Every override is applied through the driver on arrival; the tick at ``rate_hz``
feeds the driver's watchdog with the held override or, when it is missing or
stale, commands a protective stop (an extra tick at the instant the held override
goes stale makes that stop come at the deadline, not up to a cycle after it). The
driver's state (``robot/status``, ``robot/joint_state`` for the simulated controller)
completes moves.
"""

from __future__ import annotations

import time

from bus import BaseBus
from bus.messages import (
    CommandResult,
    JointState,
    Message,
    RobotCommand,
    RobotStatus,
    SpeedOverride,
)
from kinematics import load_robot_config
from services.robot.core import RobotCore, RobotSettings
from services.robot.driver import SimBusDriver
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["RobotNode"]


class RobotNode(Node):
    """Runs :class:`RobotCore` on the bus with the :class:`SimBusDriver`."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: RobotSettings = ctx.settings
        self.driver = SimBusDriver(
            bus.publish,
            bus.key("robot/driver/command"),
            bus.key("robot/driver/override"),
            watchdog_s=self.settings.driver_watchdog_s,
            max_future_s=self.settings.max_future_s,
        )
        self.core = RobotCore(
            self.settings, load_robot_config(ctx.resolve(self.settings.robot)), self.driver
        )
        self.tick_period_s = 1.0 / self.settings.rate_hz
        self._command = bus.key("robot/command")
        self._override = bus.key(self.settings.override_stream)
        self._status = bus.key("robot/status")
        self._joints = bus.key("robot/joint_state")
        self._result = bus.key("robot/result")
        self._bound = bus.key("robot/motion_bound")

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self._command: RobotCommand,
            self._override: SpeedOverride,
            self._status: RobotStatus,
            self._joints: JointState,
        }

    def on_message(self, key: str, msg: Message) -> Outputs:
        now = time.time_ns()
        if isinstance(msg, SpeedOverride):
            self.core.on_override(msg, now)
            return ()
        if isinstance(msg, RobotStatus):
            self.driver.on_status(msg, now)
            return self._out(self.core.poll(now))
        if isinstance(msg, JointState):
            self.driver.on_joint_state(msg, now)
            return ()
        assert isinstance(msg, RobotCommand)
        return self._out(self.core.on_command(msg, now))

    def on_tick(self, now_ns: int) -> Outputs:
        out = self._out(self.core.tick(now_ns))
        bound = self.core.motion_bound(now_ns)
        return out if bound is None else [*out, (self._bound, bound)]

    def tick_due_ns(self) -> int | None:
        # Stop the instant the held override goes stale, not up to a cycle later.
        expires = self.core.expires_ns()
        if expires is None or self.core.stopped_for:
            return None  # nothing to expire, or already stopped
        return expires + 1

    def _out(self, results: list[CommandResult]) -> Outputs:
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
