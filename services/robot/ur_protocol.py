"""The register protocol between hricell's UR driver and the robot program on the
controller (docs/ur.md gives the URScript): which RTDE registers carry what.

ur_rtde's IO interface may write input registers 18-22 (ints and doubles; its own
control script keeps the others), so a move is spread over them: the goal's first
five joints in the double registers, the sixth in micro-radians and the speed fraction
in millionths in two int registers, then the move's sequence number last (the program
starts a move when it changes). The program reports the move it runs and the last it
finished in two output int registers, and halts when the driver's watchdog counter
stops changing (``rtde_set_watchdog``), so a dead software robot stops the arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["REGISTERS", "ProgramCommand", "SafetyMode", "UrRegisters"]


class ProgramCommand(IntEnum):
    """``command`` register values."""

    RUN = 0
    PAUSE = 1  # hold on the path, keep the move
    CANCEL = 2  # halt and drop the move
    HOLD = 3  # the supervisor's stop: halt (speed slider 0 as well)


class SafetyMode(IntEnum):
    """The controller's ``safety_mode`` (UR's RTDE guide)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9


@dataclass(frozen=True)
class UrRegisters:
    """Register numbers (RTDE ``input_*_register_N`` / ``output_int_register_N``)."""

    goal_doubles: tuple[int, ...] = (18, 19, 20, 21, 22)  # joints 1-5, rad
    goal_q6_urad: int = 18  # input int: joint 6, micro-radians
    speed_ppm: int = 19  # input int: speed fraction, millionths
    sequence: int = 20  # input int: the move's number, written last
    command: int = 21  # input int: ProgramCommand
    watchdog: int = 22  # input int: a counter the driver bumps at every override
    running: int = 12  # output int: the sequence number in progress (0: none)
    done: int = 13  # output int: the last sequence number finished
    #: The program's watchdog (``rtde_set_watchdog(..., 10, "pause")``): the counter
    #: must change at least this often, Hz.
    watchdog_hz: float = 10.0


REGISTERS = UrRegisters()
