"""Safety supervisor core: when to run :class:`safety.SafetyCore` and what to publish.

Every skeleton message runs a cycle at once and its override is published, so a
person stepping closer reaches the robot within the bus and one cycle; joint
states are taken in and decided on at the fixed-rate tick, which also drives the
override to a stop within one tick past an input's freshness deadline. Time comes
from the caller (the node passes the wall clock, the clock the sensors stamp
with); nothing here reads a clock.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from bus.messages import JointState, MotionBound, Skeletons, SpeedOverride
from kinematics.robot_config import RobotConfig
from safety import SafetyConfig, SafetyCore

__all__ = ["SupervisorCore", "SupervisorSettings"]


class SupervisorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``safety_supervisor``.

    Attributes:
        config: The safety configuration file (relative to the cell config).
        robot: Robot description file (relative to the cell config).
        rate_hz: Fixed publication rate (>= 100 Hz).
        skeletons_stream: Where tracked people come from (``human/skeletons``; the
            simulator's ``sim/truth/skeletons`` stands in for a tracker in tests).
        joint_state_stream: Where the robot's joints come from.
        motion_bound_stream: Where the robot's planned motion comes from (the software
            robot's ``robot/motion_bound``); "" to bound the robot's speed by every
            joint at its limit always.
        skeleton_sources: The trackers (``Skeletons.source``: their instance names)
            that must all have sent, and stay fresh, before the robot moves: list
            every camera's tracker. Any other source is held once it sends and must
            stay fresh too (a cell's sources are fixed; a vanished one stops it).
    """

    config: str = "safety.toml"
    robot: str = "robots/lrmate200ib_opw.toml"
    rate_hz: Annotated[float, msgspec.Meta(ge=100.0, le=1000.0)] = 100.0
    skeletons_stream: str = "human/skeletons"
    joint_state_stream: str = "robot/joint_state"
    motion_bound_stream: str = "robot/motion_bound"
    skeleton_sources: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if len(set(self.skeleton_sources)) != len(self.skeleton_sources):
            raise ValueError(f"skeleton_sources lists a source twice: {self.skeleton_sources}")


class SupervisorCore:
    """Runs the safety core per input and per tick.

    Args:
        config: Safety configuration.
        robot: Robot description.
        skeleton_sources: Skeleton sources that must all be fresh (see
            :class:`SupervisorSettings`).
    """

    def __init__(
        self, config: SafetyConfig, robot: RobotConfig, skeleton_sources: tuple[str, ...] = ()
    ) -> None:
        self.safety = SafetyCore(config, robot, skeleton_sources)
        self.last: SpeedOverride | None = None
        self.cycles = 0
        self.changes = 0
        # Since the last status report: cycles, and those stopped on an input fault
        # (with the latest such faults).
        self._period_cycles = 0
        self._period_faulted = 0
        self._period_faults: tuple[str, ...] = ()

    def on_skeletons(self, msg: Skeletons, now_ns: int) -> SpeedOverride:
        """Take a skeleton message received at ``now_ns`` and decide."""
        return self._decide(self.safety.step(now_ns, skeletons=msg))

    def on_joint_state(self, msg: JointState, now_ns: int) -> None:
        """Take a joint state received at ``now_ns``; the next tick decides on it.

        Joint states come at the controller's rate (125 Hz and more); a decision on each
        would double the supervisor's work for a robot whose own speed the override
        already bounds, and the tick follows within one period.
        """
        self.safety.on_joint_state(msg)

    def on_motion_bound(self, msg: MotionBound, now_ns: int) -> None:
        """Take the robot's planned motion received at ``now_ns``; the next decision
        uses it while it is fresh."""
        self.safety.on_motion_bound_message(msg)

    def tick(self, now_ns: int) -> SpeedOverride:
        """The fixed-rate cycle: inputs age, a stale one stops the robot."""
        return self._decide(self.safety.step(now_ns))

    def _decide(self, out: SpeedOverride) -> SpeedOverride:
        self.cycles += 1
        self._period_cycles += 1
        if self.safety.status.faults:
            self._period_faulted += 1
            self._period_faults = self.safety.status.faults
        last = self.last
        if last is None or (last.scale, last.stop) != (out.scale, out.stop):
            self.changes += 1
        self.last = out
        return out

    def counts(self) -> dict[str, int]:
        """Implausible skeleton frames and joints seen (``safety.plausibility``) and
        refused motion bounds, for the heartbeat."""
        return {
            **self.safety.implausible_counts,
            "motion_bounds_refused": self.safety.motion_bound_refused,
        }

    def status(self) -> tuple[str, str]:
        """``degraded`` with the faults while the inputs were unusable (missing, stale,
        invalid) in most cycles since the last report, else ``ok``.

        One stale skeleton on a busy machine stops the robot for that cycle (every
        override says why) but is not how the service is doing: the heartbeat counts
        such cycles in its detail instead.
        """
        cycles, faulted, faults = self._period_cycles, self._period_faulted, self._period_faults
        self._period_cycles = self._period_faulted = 0
        self._period_faults = ()
        last = self.last
        if last is None:
            return "degraded", "no cycle yet"
        if 2 * faulted > cycles:
            return "degraded", "; ".join(faults)[:200]
        detail = f"scale {last.scale:.2f}{' stop' if last.stop else ''}"
        if faulted:
            detail += f"; {faulted}/{cycles} cycles stopped on: " + "; ".join(faults)
        return "ok", detail[:200]
