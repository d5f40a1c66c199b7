"""The robot driver interface, and the driver for the simulated controller over the bus.

The software robot (:mod:`services.robot.core`) talks to a robot controller only
through :class:`RobotDriver`. A driver for a real controller (Fanuc stream motion,
UR RTDE, ...) implements the same methods; ``docs/robot-interface.md`` says what
each must guarantee. The one contract no driver may weaken is the watchdog: if
:meth:`RobotDriver.set_speed_override` is not called within
:attr:`RobotDriver.watchdog_s`, the robot stops by itself, whether or not the
software robot is still alive.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from bus.messages import DriverCommand, JointState, Message, RobotStatus, SpeedOverride
from kinematics.robot_config import RobotConfig

__all__ = ["DriverContext", "DriverFeedback", "DriverMove", "RobotDriver", "SimBusDriver"]


@dataclass(frozen=True)
class DriverContext:
    """What the software robot hands a driver it creates (:meth:`RobotDriver.create`).

    Attributes:
        robot: The robot description (joint names, limits).
        publish: Publishes a message on a full key (the node's bus).
        key: The full key of a stream (``"robot/driver/command"`` -> ``hricell/<cell>/...``).
        settings: The driver's own settings (``[services.<name>.driver_settings]``).
        watchdog_s: The deadline the driver's controller must stop by without a
            :meth:`RobotDriver.set_speed_override` call (``driver_watchdog_s``).
        max_future_s: Controller states stamped further ahead are refused.
        resolve: A path relative to the cell config, made absolute.
    """

    robot: RobotConfig
    publish: Callable[[str, Message], None]
    key: Callable[[str], str]
    settings: Mapping[str, Any] = field(default_factory=dict)
    watchdog_s: float = 0.1
    max_future_s: float = 0.01
    resolve: Callable[[str], Path] = Path


@dataclass(frozen=True)
class DriverMove:
    """A point-to-point joint move for the driver.

    Attributes:
        move_id: The driver-level id; :attr:`DriverFeedback.done_id` reports it back.
        goal_rad: Joint goal, one angle per joint, within the joint limits.
        speed_fraction: Fraction of the joint velocity limits, in (0, 1].
        tag: Free text for the controller's display.
    """

    move_id: str
    goal_rad: tuple[float, ...]
    speed_fraction: float
    tag: str = ""


@dataclass(frozen=True)
class DriverFeedback:
    """The controller's state as the driver last saw it.

    Attributes:
        stamp_ns: When the controller reported it (its clock).
        position_rad: Measured joint angles (empty until the first joint state).
        velocity_rad_s: Measured (or commanded) joint velocities, or empty.
        speed_scale: The speed scale the controller applies, [0, 1].
        moving: A move is in progress and the robot is moving.
        protective_stop: The controller is in (or braking into) a protective stop.
        paused: The controller holds on its path.
        current_id: The move in progress ("" if none).
        done_id: The latest move that reached its goal.
        queued: Moves the controller holds behind the current one.
    """

    stamp_ns: int
    position_rad: tuple[float, ...] = ()
    velocity_rad_s: tuple[float, ...] = ()
    speed_scale: float = 0.0
    moving: bool = False
    protective_stop: bool = False
    paused: bool = False
    current_id: str = ""
    done_id: str = ""
    queued: int = 0

    @classmethod
    def from_state(cls, status: RobotStatus, joints: JointState | None) -> DriverFeedback:
        """The feedback a controller's ``robot/status`` and ``robot/joint_state`` give."""
        return cls(
            stamp_ns=status.stamp_ns,
            position_rad=joints.position_rad if joints is not None else (),
            velocity_rad_s=joints.velocity_rad_s if joints is not None else (),
            speed_scale=status.speed_scale,
            moving=status.moving,
            protective_stop=status.protective_stop,
            paused=status.paused,
            current_id=status.request_id,
            done_id=status.done_id,
            queued=status.queued,
        )

    def state_messages(self, names: tuple[str, ...], safety: str = "") -> list[tuple[str, Message]]:
        """This feedback as the controller's ``robot/joint_state`` (joints ``names``) and
        ``robot/status`` (``safety``: the controller's safety mode), for
        :meth:`RobotDriver.state_messages` of a driver whose controller does not
        publish them itself."""
        joints = JointState(
            stamp_ns=self.stamp_ns,
            names=names,
            position_rad=self.position_rad,
            velocity_rad_s=self.velocity_rad_s,
        )
        status = RobotStatus(
            stamp_ns=self.stamp_ns,
            speed_scale=min(max(self.speed_scale, 0.0), 1.0),
            moving=self.moving,
            protective_stop=self.protective_stop,
            request_id=self.current_id,
            done_id=self.done_id,
            paused=self.paused,
            queued=self.queued,
            safety=safety,
        )
        return [("robot/joint_state", joints), ("robot/status", status)]


class RobotDriver(abc.ABC):
    """What the software robot needs from a robot controller.

    Moves are executed in the order sent. Every method returns at once (no
    blocking I/O on the caller's thread beyond a socket write); the state comes
    back through :meth:`feedback`.
    """

    #: The driver's own deadline, seconds: without a :meth:`set_speed_override`
    #: call for this long the robot stops (protective stop or a category-2 stop),
    #: even if the software robot has died. A driver that cannot guarantee this on
    #: the controller side (a watchdog in the controller program, a stream-motion
    #: timeout) must not be used in a collaborative cell.
    watchdog_s: float

    #: The driver's name in a cell config (``driver = "..."``) and its entry point's.
    name: ClassVar[str] = ""

    #: Controller states refused for a stamp ahead of the receiver's clock.
    refused_ahead: int = 0

    @classmethod
    @abc.abstractmethod
    def create(cls, ctx: DriverContext) -> RobotDriver:
        """The driver for the software robot (its settings in ``ctx.settings``).

        Raises:
            ValueError: The settings are wrong (the message names the field).
        """

    def inputs(self) -> dict[str, type[Message]]:
        """Bus streams (full keys) the driver reads, e.g. a simulated controller's
        state; the node delivers them to :meth:`on_input`. A driver that talks to its
        controller over its own connection reads nothing here."""
        return {}

    def on_input(self, key: str, msg: Message, now_ns: int) -> None:  # noqa: B027 - optional
        """One message of :meth:`inputs`, received at ``now_ns``."""

    def poll(self, now_ns: int) -> None:  # noqa: B027 - optional
        """Called at every tick of the software robot (``rate_hz``) before
        :meth:`feedback`: a driver that reads its controller here does so."""

    def state_messages(self, now_ns: int) -> list[tuple[str, Message]]:
        """What the software robot publishes for the driver at each tick: ``(stream,
        message)`` pairs, e.g. ``("robot/joint_state", JointState(...))`` and
        ``("robot/status", RobotStatus(...))`` for a real controller (the supervisor
        needs the joint state at >= 100 Hz, stamped with the controller's sample
        time). None for a controller that publishes its own (the simulator)."""
        return []

    #: The controller moves every joint of a point-to-point move in step (they start
    #: and arrive together: a straight line in joint space, as the simulated
    #: controller, a UR ``movej`` and most PTP interpolators do), so a joint moving a
    #: short way moves slowly. False: each joint is taken at the move's speed
    #: fraction of its limit.
    synchronized_ptp: bool = False

    def move_speed_bound(
        self,
        start_rad: NDArray[np.float64],
        goal_rad: NDArray[np.float64],
        speed_fraction: float,
        vmax_rad_s: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The fastest each joint moves at override 1 on a move from ``start_rad`` to
        ``goal_rad`` at ``speed_fraction`` of the limits ``vmax_rad_s``, rad/s.

        The move's slowest joint (relative to its limit) sets the pace at
        ``speed_fraction`` of its limit; in a synchronized move joint ``i`` then peaks
        at ``|d_i| / max_k(|d_k| / vmax_k)`` times the fraction. A driver whose
        controller does something else overrides this; it must never return less
        than the controller does."""
        cap = speed_fraction * vmax_rad_s
        if not self.synchronized_ptp:
            return cap
        d = np.abs(goal_rad - start_rad)
        pace = float(np.max(d / vmax_rad_s))
        if pace <= 0.0:
            return np.zeros_like(cap)
        out: NDArray[np.float64] = np.minimum(speed_fraction * d / pace, cap)
        return out

    @abc.abstractmethod
    def send_move(self, move: DriverMove) -> None:
        """Queue a point-to-point joint move behind the moves already sent. A
        streaming driver interpolates it (time-scaled by the override) and streams
        the set-points at the controller's rate."""

    @abc.abstractmethod
    def pause(self) -> None:
        """Slow to a halt on the path within the limits, keeping the move."""

    @abc.abstractmethod
    def resume(self) -> None:
        """Continue after :meth:`pause`."""

    @abc.abstractmethod
    def cancel(self) -> None:
        """Drop every queued move and bring the move in progress to a halt, then drop
        it. Moves sent after this call run next, from where the arm stopped."""

    @abc.abstractmethod
    def set_speed_override(self, scale: float, stop: bool, stamp_ns: int) -> None:
        """Apply the speed override ``scale`` in [0, 1] (``stop``: protective stop).

        ``stamp_ns`` is the time the override was decided (the watchdog's age is
        measured from it where the controller shares the clock). The controller
        must never move faster than the latest value; each call feeds the watchdog.
        """

    @abc.abstractmethod
    def protective_stop(self, stamp_ns: int) -> None:
        """Stop now with the controller's braking (it stays stopped until an override
        without ``stop`` arrives)."""

    @abc.abstractmethod
    def feedback(self) -> DriverFeedback | None:
        """The latest controller state, or ``None`` before the first."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the connection."""


class SimBusDriver(RobotDriver):
    """The simulated controller (``services/sim``, ``command_source = "bus"``) over
    the bus: moves and controls on ``robot/driver/command`` (one ordered stream),
    overrides on ``robot/driver/override`` (the simulator's ``override_stream``),
    state from ``robot/status`` and ``robot/joint_state``.

    The watchdog is the simulated controller's own: with ``require_override =
    true`` it brakes to a stop when no override newer than ``override_timeout_s``
    has arrived, so a killed software robot stops the arm.

    Args:
        publish: Publishes a message on a full key (the node's bus).
        command_key: Full key of ``robot/driver/command``.
        override_key: Full key of ``robot/driver/override``.
        watchdog_s: The simulated controller's ``override_timeout_s``.
        max_future_s: A status or joint state stamped further ahead of the receiver's
            clock is refused and counted (:attr:`refused_ahead`): one stamped an hour
            ahead would hide every real one for the hour.
    """

    name = "sim_bus"
    synchronized_ptp = True  # sim.controller's profiles share one path parameter

    def __init__(
        self,
        publish: Callable[[str, Message], None],
        command_key: str,
        override_key: str,
        watchdog_s: float = 0.1,
        max_future_s: float = 0.01,
    ) -> None:
        self._publish = publish
        self._command_key = command_key
        self._override_key = override_key
        self.watchdog_s = watchdog_s
        self.max_future_ns = int(max_future_s * 1e9)
        self.refused_ahead = 0
        self._seq = 0
        self._status: RobotStatus | None = None
        self._joints: JointState | None = None
        self._status_key = "robot/status"
        self._joints_key = "robot/joint_state"

    @classmethod
    def create(cls, ctx: DriverContext) -> SimBusDriver:
        if ctx.settings:
            raise ValueError(f"driver_settings: sim_bus takes none, got {sorted(ctx.settings)}")
        driver = cls(
            ctx.publish,
            ctx.key("robot/driver/command"),
            ctx.key("robot/driver/override"),
            watchdog_s=ctx.watchdog_s,
            max_future_s=ctx.max_future_s,
        )
        driver._status_key = ctx.key("robot/status")
        driver._joints_key = ctx.key("robot/joint_state")
        return driver

    def inputs(self) -> dict[str, type[Message]]:
        return {self._status_key: RobotStatus, self._joints_key: JointState}

    def on_input(self, key: str, msg: Message, now_ns: int) -> None:
        if isinstance(msg, RobotStatus):
            self.on_status(msg, now_ns)
        elif isinstance(msg, JointState):
            self.on_joint_state(msg, now_ns)

    # --- commands -------------------------------------------------------------------
    def _send(self, cmd: DriverCommand) -> None:
        self._publish(self._command_key, cmd)

    def send_move(self, move: DriverMove) -> None:
        self._send(
            DriverCommand(
                stamp_ns=self._stamp(),
                action="move",
                request_id=move.move_id,
                goal_rad=move.goal_rad,
                speed_fraction=move.speed_fraction,
                tag=move.tag,
            )
        )

    def pause(self) -> None:
        self._send(DriverCommand(stamp_ns=self._stamp(), action="pause"))

    def resume(self) -> None:
        self._send(DriverCommand(stamp_ns=self._stamp(), action="resume"))

    def cancel(self) -> None:
        self._send(DriverCommand(stamp_ns=self._stamp(), action="cancel"))

    def set_speed_override(self, scale: float, stop: bool, stamp_ns: int) -> None:
        scale = 0.0 if stop else min(max(scale, 0.0), 1.0)
        self._publish(
            self._override_key,
            SpeedOverride(stamp_ns=stamp_ns, scale=scale, stop=stop, seq=self._seq),
        )
        self._seq += 1

    def protective_stop(self, stamp_ns: int) -> None:
        self.set_speed_override(0.0, True, stamp_ns)

    # --- feedback -------------------------------------------------------------------
    def on_status(self, msg: RobotStatus, now_ns: int) -> None:
        """The controller's ``robot/status``, received at ``now_ns``."""
        if msg.stamp_ns > now_ns + self.max_future_ns:
            self.refused_ahead += 1
        elif self._status is None or msg.stamp_ns >= self._status.stamp_ns:
            self._status = msg

    def on_joint_state(self, msg: JointState, now_ns: int) -> None:
        """The controller's ``robot/joint_state``, received at ``now_ns``."""
        if msg.stamp_ns > now_ns + self.max_future_ns:
            self.refused_ahead += 1
        elif self._joints is None or msg.stamp_ns >= self._joints.stamp_ns:
            self._joints = msg

    def feedback(self) -> DriverFeedback | None:
        if self._status is None:
            return None
        return DriverFeedback.from_state(self._status, self._joints)

    def _stamp(self) -> int:
        # Commands carry the controller's latest time (no clock read in the driver).
        return self._status.stamp_ns if self._status is not None else 0
