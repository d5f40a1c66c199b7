"""The Universal Robots driver over RTDE, with the ``ur_rtde`` library (SDU's
``ur-rtde`` package: its receive and IO interfaces; ``pip install 'hricell[ur]'``).

The robot's program runs on the controller (docs/ur.md gives the URScript): the speed
override goes through the controller's own speed slider, UR's speed-scaling path, so
the program is scaled by the controller; a stop is the slider at 0 and the program's
hold command; the program's RTDE watchdog pauses it when the driver's counter stops
changing (a dead software robot stops the arm). Moves, when the software robot sends
them, go to the program through input registers (:mod:`services.robot.ur_protocol`)
and it runs them as ``movej`` (all joints arrive together). The controller's state
(joints, speed scaling, safety mode: protective stop, safeguard stop, emergency stop)
is read at every tick and published as ``robot/joint_state`` and ``robot/status``,
stamped with the controller's sample time on the cell's clock.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from bus.messages import Message
from services.robot.driver import DriverContext, DriverFeedback, DriverMove, RobotDriver
from services.robot.ur_protocol import REGISTERS, ProgramCommand, SafetyMode

__all__ = ["UrRtdeDriver"]

#: The output variables read (``RTDEReceiveInterface``'s ``variables``).
OUTPUTS = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "speed_scaling",
    "target_speed_fraction",
    "safety_mode",
    "runtime_state",
    f"output_int_register_{REGISTERS.running}",
    f"output_int_register_{REGISTERS.done}",
]

_SAFETY_NAMES = {
    SafetyMode.NORMAL: "normal",
    SafetyMode.REDUCED: "reduced",
    SafetyMode.PROTECTIVE_STOP: "protective_stop",
    SafetyMode.RECOVERY: "recovery",
    SafetyMode.SAFEGUARD_STOP: "safeguard_stop",
    SafetyMode.SYSTEM_EMERGENCY_STOP: "emergency_stop",
    SafetyMode.ROBOT_EMERGENCY_STOP: "emergency_stop",
    SafetyMode.VIOLATION: "violation",
    SafetyMode.FAULT: "fault",
}


class UrRtdeDriver(RobotDriver):
    """A UR e-Series or CB3 controller over RTDE.

    Args:
        receive: An ``rtde_receive.RTDEReceiveInterface`` (connected).
        io: An ``rtde_io.RTDEIOInterface`` (connected).
        names: The joint names (the robot description's).
        watchdog_s: The deadline a stop must come by without overrides.
    """

    name = "ur_rtde"
    synchronized_ptp = True  # movej: every joint starts and arrives together

    def __init__(self, receive: Any, io: Any, names: tuple[str, ...], watchdog_s: float) -> None:
        self.receive, self.io, self.names, self.watchdog_s = receive, io, names, watchdog_s
        self._queue: deque[DriverMove] = deque()
        self._ids: dict[int, str] = {}
        self._seq = 0
        self._running_seq = 0
        self._command = -1
        self._paused = False
        self._stopped = True
        self._beat = 0
        self._offset_ns: int | None = None
        self._fb: DriverFeedback | None = None
        self._safety = ""
        self._cancelling = False

    @classmethod
    def create(cls, ctx: DriverContext) -> UrRtdeDriver:
        host = ctx.settings.get("host")
        if not isinstance(host, str) or not host:
            raise ValueError("driver_settings.host: the controller's address is required")
        rate = float(ctx.settings.get("frequency_hz", 125.0))
        if not 100.0 <= rate <= 500.0:
            raise ValueError(f"driver_settings.frequency_hz = {rate}: must be in [100, 500]")
        unknown = set(ctx.settings) - {"host", "frequency_hz"}
        if unknown:
            raise ValueError(f"driver_settings: unknown {sorted(unknown)} (host, frequency_hz)")
        try:
            import rtde_io
            import rtde_receive
        except ImportError as exc:
            raise ValueError(
                "driver = 'ur_rtde' needs the ur-rtde package: pip install 'hricell[ur]'"
            ) from exc
        receive = rtde_receive.RTDEReceiveInterface(host, rate, OUTPUTS)
        io = rtde_io.RTDEIOInterface(host)
        return cls(receive, io, tuple(j.name for j in ctx.robot.joints), ctx.watchdog_s)

    # --- commands -----------------------------------------------------------------------
    def send_move(self, move: DriverMove) -> None:
        self._queue.append(move)
        if not self._running_seq and not self._cancelling:
            self._next()

    def _next(self) -> None:
        if not self._queue:
            return
        move = self._queue.popleft()
        reg = REGISTERS
        for n, q in zip(reg.goal_doubles, move.goal_rad[:5], strict=True):
            self.io.setInputDoubleRegister(n, float(q))
        self.io.setInputIntRegister(reg.goal_q6_urad, round(move.goal_rad[5] * 1e6))
        self.io.setInputIntRegister(reg.speed_ppm, round(move.speed_fraction * 1e6))
        self._seq += 1
        self._ids[self._seq] = move.move_id
        self._running_seq = self._seq
        self.io.setInputIntRegister(reg.sequence, self._seq)  # last: the program starts now

    def _set_command(self, command: ProgramCommand) -> None:
        if command != self._command:
            self.io.setInputIntRegister(REGISTERS.command, int(command))
            self._command = command

    def pause(self) -> None:
        self._paused = True
        self.io.setSpeedSlider(0.0)
        self._set_command(ProgramCommand.PAUSE)

    def resume(self) -> None:
        self._paused = False
        self._set_command(ProgramCommand.HOLD if self._stopped else ProgramCommand.RUN)

    def cancel(self) -> None:
        self._queue.clear()
        self._running_seq = 0
        self._set_command(ProgramCommand.CANCEL)
        self._cancelling = True  # until the arm is still: then RUN, and what came since

    def set_speed_override(self, scale: float, stop: bool, stamp_ns: int) -> None:
        self._stopped = stop
        # a pause or a stop is the slider at 0 (the program's motion thread keeps its move)
        halt = stop or self._paused
        self.io.setSpeedSlider(0.0 if halt else min(max(scale, 0.0), 1.0))
        if self._cancelling and self._fb is not None and not self._fb.moving:
            self._cancelling = False
        if stop:
            self._set_command(ProgramCommand.HOLD)  # the program latches a cancel it saw
        elif self._cancelling:
            self._set_command(ProgramCommand.CANCEL)
        else:
            self._set_command(ProgramCommand.PAUSE if self._paused else ProgramCommand.RUN)
            if not self._running_seq:
                self._next()  # what was sent while a cancel was in progress
        self._beat = (self._beat + 1) % 1_000_000
        self.io.setInputIntRegister(REGISTERS.watchdog, self._beat)  # the program's watchdog

    def protective_stop(self, stamp_ns: int) -> None:
        self.set_speed_override(0.0, True, stamp_ns)

    # --- state --------------------------------------------------------------------------
    def poll(self, now_ns: int) -> None:
        r = self.receive
        ts_ns = int(r.getTimestamp() * 1e9)
        # the controller's clock on the cell's (the caller's now_ns): the smallest
        # offset seen is the one with the least transport delay in it
        if self._offset_ns is None or now_ns - ts_ns < self._offset_ns:
            self._offset_ns = now_ns - ts_ns
        q, qd = tuple(r.getActualQ()), tuple(r.getActualQd())
        done_seq = r.getOutputIntRegister(REGISTERS.done)
        running = r.getOutputIntRegister(REGISTERS.running)
        mode = int(r.getSafetyMode())
        try:
            self._safety = _SAFETY_NAMES[SafetyMode(mode)]
        except ValueError:
            self._safety = f"unknown ({mode})"
        if self._running_seq and done_seq >= self._running_seq:
            self._running_seq = 0
            self._next()
        moving = any(abs(v) > 1e-6 for v in qd)
        self._fb = DriverFeedback(
            stamp_ns=ts_ns + self._offset_ns,
            position_rad=q,
            velocity_rad_s=qd,
            speed_scale=min(max(float(r.getSpeedScaling()), 0.0), 1.0),
            moving=moving,
            protective_stop=self._stopped or self._safety != "normal",
            paused=self._paused,
            current_id=self._ids.get(running, ""),
            done_id=self._ids.get(done_seq, ""),
            queued=len(self._queue),
        )

    def feedback(self) -> DriverFeedback | None:
        return self._fb

    def state_messages(self, now_ns: int) -> list[tuple[str, Message]]:
        return [] if self._fb is None else self._fb.state_messages(self.names, self._safety)

    def close(self) -> None:
        for iface in (self.io, self.receive):
            try:
                iface.disconnect()
            except RuntimeError:
                pass
