"""Safety supervisor node: skeletons and joint states in, ``safety/speed_override`` out.

Publishes after every skeleton message and at ``rate_hz``; its heartbeat is degraded while an
input is missing, stale or invalid (the override is then a stop). The robot side
stops by itself when overrides stop arriving (the simulated controller's
``require_override``; a real driver must do the same).
"""

from __future__ import annotations

import time

from bus import BaseBus
from bus.messages import JointState, Message, MotionBound, Skeletons
from kinematics import load_robot_config
from safety import load_safety_config
from services.runtime.node import Node, Outputs, ServiceContext
from services.safety_supervisor.core import SupervisorCore, SupervisorSettings

__all__ = ["MAX_AHEAD_S", "SupervisorNode"]

#: An input stamped further ahead of the clock than this is not clock skew but bogus:
#: rejected and counted. Nearer ones reach the core, which stops for them.
MAX_AHEAD_S = 1.0


class SupervisorNode(Node):
    """Runs :class:`SupervisorCore` on the bus."""

    kernel_modules = ("safety.", "kinematics.")

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: SupervisorSettings = ctx.settings
        self.core = SupervisorCore(
            load_safety_config(ctx.resolve(self.settings.config)),
            load_robot_config(ctx.resolve(self.settings.robot)),
            self.settings.skeleton_sources,
        )
        self.tick_period_s = 1.0 / self.settings.rate_hz
        self._out = bus.key("safety/speed_override")
        self._skeletons = bus.key(self.settings.skeletons_stream)
        self._joints = bus.key(self.settings.joint_state_stream)
        stream = self.settings.motion_bound_stream
        self._bound = bus.key(stream) if stream else ""

    def counts(self) -> dict[str, int]:
        """The core's counters (implausible skeletons)."""
        return self.core.counts()

    def inputs(self) -> dict[str, type[Message]]:
        inputs: dict[str, type[Message]] = {self._skeletons: Skeletons, self._joints: JointState}
        if self._bound:
            inputs[self._bound] = MotionBound
        return inputs

    def inbox_lane(self, key: str, msg: Message) -> str:
        # One lane per tracker: both cameras' messages for an instant arrive together,
        # and with one queue a burst from one could drop the other's, delaying that
        # instant's decision by a frame.
        return msg.source if isinstance(msg, Skeletons) else ""

    def on_message(self, key: str, msg: Message) -> Outputs:
        now = time.time_ns()
        ahead_s = (msg.stamp_ns - now) / 1e9
        if ahead_s > MAX_AHEAD_S:
            # The core would hold it and ignore every older (valid) message after it:
            # the robot would stay stopped until the clock caught up, for ever for 2**63.
            self.bus.rejects.reject(
                key, f"stamp_ns {msg.stamp_ns} is {ahead_s:.3g} s ahead of the clock"
            )
            return ()
        if isinstance(msg, Skeletons):
            listed = self.settings.skeleton_sources
            if listed and msg.source not in listed:
                self.bus.rejects.reject(
                    key, f"source {msg.source!r} is not one of skeleton_sources {list(listed)}"
                )
                return ()
            return [(self._out, self.core.on_skeletons(msg, now))]
        if isinstance(msg, MotionBound):
            self.core.on_motion_bound(msg, now)
            return ()
        assert isinstance(msg, JointState)
        self.core.on_joint_state(msg, now)
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        return [(self._out, self.core.tick(now_ns))]

    def status(self) -> tuple[str, str]:
        return self.core.status()
