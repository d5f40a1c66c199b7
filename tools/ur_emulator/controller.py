"""An emulated UR controller and the hricell robot program on it (docs/ur.md): what a
real arm does with the RTDE inputs the driver writes, for tests and for trying a UR
cell without hardware.

The arm moves in joint-space straight lines (``movej``: every joint arrives together)
at the move's speed fraction of the slowest joint's limit, times the controller's speed
scaling. Speed scaling follows the speed slider (``speed_slider_fraction``, applied
when ``speed_slider_mask`` is 1) at 2/s up and 10/s down; it falls to 0 while the
program is told to hold or pause, while the program is paused, and in any safety mode
but normal. The program's watchdog pauses it when the driver's counter register stops
changing for longer than ``1 / watchdog_hz`` (``rtde_set_watchdog(..., "pause")``);
``play()`` (the dashboard's) resumes it. Time comes from ``step``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from services.robot.ur_protocol import REGISTERS, ProgramCommand, SafetyMode

__all__ = ["EmulatedUr", "RuntimeState"]

Array = NDArray[np.float64]


class RuntimeState:
    """``runtime_state`` values (UR's RTDE guide)."""

    STOPPED = 1
    PLAYING = 2
    PAUSED = 4


@dataclass
class EmulatedUr:
    """The controller's state.

    Attributes:
        q_rad: Joint angles.
        vmax_rad_s: Joint speed limits (a UR5e's: 180 deg/s each).
    """

    q_rad: Array = field(default_factory=lambda: np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]))
    vmax_rad_s: Array = field(default_factory=lambda: np.full(6, np.pi))
    rise_per_s: float = 2.0
    fall_per_s: float = 10.0

    def __post_init__(self) -> None:
        self.lock = threading.Lock()
        self.qd_rad_s = np.zeros(6)
        self.inputs: dict[str, float] = {}
        self.slider = 1.0
        self.scale = 0.0
        self.safety_mode = SafetyMode.NORMAL
        self.runtime_state = RuntimeState.PLAYING
        self.timestamp_s = 0.0
        self._move: tuple[Array, Array, float, int] | None = None  # start, delta, duration, seq
        self._progress = 0.0
        self.running = 0
        self.done = 0
        self._seen_seq = 0
        self._cancel = False  # a cancel seen: the move is dropped once the arm is still
        self._watchdog: float | None = None
        self._watchdog_at = 0.0

    # --- inputs -----------------------------------------------------------------------
    def set_inputs(self, values: dict[str, float]) -> None:
        """One RTDE input package's variables."""
        with self.lock:
            if values.get("speed_slider_mask", 0) == 1 and "speed_slider_fraction" in values:
                self.slider = min(max(float(values["speed_slider_fraction"]), 0.0), 1.0)
            key = f"input_int_register_{REGISTERS.watchdog}"
            if key in values and values[key] != self._watchdog:
                self._watchdog, self._watchdog_at = values[key], self.timestamp_s
            self.inputs.update(values)

    # --- the dashboard and the safety system (tests and the emulator's console) ---------
    def play(self) -> None:
        """Resume a paused program (the dashboard's ``play``)."""
        with self.lock:
            self.runtime_state = RuntimeState.PLAYING
            self._watchdog_at = self.timestamp_s

    def safety_event(self, mode: SafetyMode) -> None:
        """Enter a safety mode (a protective stop, a safeguard stop, an emergency stop;
        ``NORMAL`` again once cleared)."""
        with self.lock:
            self.safety_mode = mode

    # --- time ---------------------------------------------------------------------------
    def _register(self, kind: str, n: int) -> float:
        return float(self.inputs.get(f"input_{kind}_register_{n}", 0))

    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds."""
        with self.lock:
            self.timestamp_s += dt_s
            reg = REGISTERS
            if (
                self._watchdog is not None
                and self.runtime_state == RuntimeState.PLAYING
                and self.timestamp_s - self._watchdog_at > 1.0 / reg.watchdog_hz
            ):
                self.runtime_state = RuntimeState.PAUSED  # rtde_set_watchdog's "pause"
            command = int(self._register("int", reg.command))
            if command == ProgramCommand.CANCEL and self._move is not None:
                self._cancel = True
            seq = int(self._register("int", reg.sequence))
            if (
                seq != self._seen_seq
                and seq > 0
                and self.runtime_state == RuntimeState.PLAYING
                and command != ProgramCommand.CANCEL
                and not self._cancel
                and self._move is None
            ):
                self._seen_seq = seq
                self._start_move(seq)
            go = (
                self.safety_mode == SafetyMode.NORMAL
                and self.runtime_state == RuntimeState.PLAYING
                and command == ProgramCommand.RUN
                and not self._cancel
            )
            target = self.slider if go else 0.0
            step = target - self.scale
            self.scale += min(max(step, -self.fall_per_s * dt_s), self.rise_per_s * dt_s)
            self.qd_rad_s = np.zeros(6)
            if self._move is None:
                return
            if self._cancel and self.scale <= 0.0:
                self._move, self.running, self._cancel = None, 0, False
                return
            start, delta, duration, seq = self._move
            rate = self.scale / duration  # path parameter per second
            self._progress = min(1.0, self._progress + rate * dt_s)
            self.q_rad = start + self._progress * delta
            self.qd_rad_s = delta * rate if self._progress < 1.0 else np.zeros(6)
            if self._progress >= 1.0:
                self._move, self.running, self.done = None, 0, seq

    def _start_move(self, seq: int) -> None:
        reg = REGISTERS
        goal = np.array(
            [self._register("double", n) for n in reg.goal_doubles]
            + [self._register("int", reg.goal_q6_urad) * 1e-6]
        )
        fraction = min(max(self._register("int", reg.speed_ppm) * 1e-6, 1e-6), 1.0)
        delta = goal - self.q_rad
        pace = float(np.max(np.abs(delta) / self.vmax_rad_s))
        duration = max(pace / fraction, 1e-6)
        self._move, self._progress, self.running = (
            (self.q_rad.copy(), delta, duration, seq),
            0.0,
            seq,
        )

    # --- outputs ------------------------------------------------------------------------
    def output(self, name: str) -> object:
        """The value of output variable ``name`` now (the caller holds ``lock``)."""
        if name == "timestamp":
            return self.timestamp_s
        if name in ("actual_q", "target_q"):
            return tuple(float(v) for v in self.q_rad)
        if name in ("actual_qd", "target_qd"):
            return tuple(float(v) for v in self.qd_rad_s)
        if name == "speed_scaling":
            return self.scale
        if name == "target_speed_fraction":
            return self.slider
        if name == "robot_mode":
            return 7  # RUNNING
        if name == "safety_mode":
            return int(self.safety_mode)
        if name == "safety_status_bits":
            return 1 << (int(self.safety_mode) - 1)
        if name == "robot_status_bits":
            return 0b11  # power on, program running
        if name == "runtime_state":
            return self.runtime_state
        if name == f"output_int_register_{REGISTERS.running}":
            return self.running
        if name == f"output_int_register_{REGISTERS.done}":
            return self.done
        return self.inputs.get(name, 0)
