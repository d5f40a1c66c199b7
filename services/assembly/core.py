"""Assembly program core: pick the real parts found on the table, stack them in the fixture.

A program like any other application of the cell: it sees the real parts on
``ar/real_parts``, sends tool poses to the event handler (``commands/<sender>``,
tool pointing down, turned with the part's yaw) one at a time, and goes on when
the move's result says ``done``. Per part: approach above it, descend and grasp,
lift, carry over the fixture, descend and release, retreat. A rejected move is
given up (the part is skipped and the next detection re-plans); a preempted or
cancelled one (a stop from higher up) is sent again after ``retry_s``. Speed is
the supervisor's business, not the program's: the program never checks people.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import CommandResult, RealParts, RobotCommand
from kinematics.transforms import matrix_to_quaternion_xyzw

__all__ = ["AssemblyCore", "AssemblySettings", "Step"]

Array = NDArray[np.float64]


class AssemblySettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>]`` of kind ``assembly``.

    Attributes:
        sender: Its name towards the event handler (``commands/<sender>``).
        fixture_center_m: Centre of the fixture's top, base frame.
        fixture_half_m: Half size of the fixture's footprint (parts over it are done).
        approach_m: Height above a part to approach from.
        grip_depth_m: How far below a part's top the tool closes.
        speed_fast: Speed fraction of free moves.
        speed_slow: Speed fraction near parts.
        retry_s: Wait before re-sending a preempted move.
        start_on: When the program's clock starts: ``at_start`` of the service, or
            ``cell_ready``, at the first health summary with every service healthy
            (the simulator's script can then start at the same moment).
        start_after_s: Wait after that before the first move (the cell settles).
        max_parts: Stop after this many parts (0 = no limit).
    """

    sender: str = "program"
    fixture_center_m: tuple[float, float, float] = (0.45, -0.25, 0.12)
    fixture_half_m: Annotated[float, msgspec.Meta(gt=0.0)] = 0.07
    approach_m: float = 0.12
    grip_depth_m: float = 0.01
    speed_fast: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.6
    speed_slow: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.25
    retry_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    start_on: Literal["at_start", "cell_ready"] = "at_start"
    start_after_s: Annotated[float, msgspec.Meta(ge=0.0)] = 2.0
    max_parts: Annotated[int, msgspec.Meta(ge=0)] = 0


@dataclass(frozen=True)
class Step:
    """One move of a plan: its tag, tool position (m), yaw (rad) and speed fraction."""

    tag: str
    position_m: tuple[float, float, float]
    yaw_rad: float
    speed: float


def tool_down(yaw_rad: float) -> tuple[float, float, float, float]:
    """The quaternion of a tool pointing down (z to -z of the base), turned by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return matrix_to_quaternion_xyzw(rz @ np.diag([1.0, -1.0, -1.0]))


class AssemblyCore:
    """The program's state.

    Args:
        settings: Where the fixture is, speeds.
    """

    def __init__(self, settings: AssemblySettings) -> None:
        self.settings = settings
        self.parts: RealParts | None = None
        self.plan: list[Step] = []
        self.pending: str | None = None
        self.retry_at_ns: int | None = None
        self.start_ns: int | None = None
        self.stack_m = 0.0
        self.done_parts = 0
        self.moves_sent = 0
        self.rejected = 0
        self._n = 0

    def on_parts(self, msg: RealParts) -> None:
        """The newest real parts."""
        self.parts = msg

    def on_result(self, msg: CommandResult, now_ns: int) -> list[RobotCommand]:
        """A result from the event handler for one of our requests."""
        if msg.request_id != self.pending:
            return []
        if msg.status == "done":
            self.pending = None
            step = self.plan.pop(0)
            if step.tag.startswith("retreat"):
                self.done_parts += 1
            return self.tick(now_ns)
        if msg.status == "rejected":
            # A move the robot cannot make: drop this part's plan, re-plan from new data.
            self.rejected += 1
            self.pending = None
            self.plan = []
            return []
        if msg.status in ("preempted", "cancelled"):
            self.pending = None
            self.retry_at_ns = now_ns + int(self.settings.retry_s * 1e9)
        return []

    def tick(self, now_ns: int) -> list[RobotCommand]:
        """Send the next move when the last one is done."""
        s = self.settings
        if self.start_ns is None:
            self.start_ns = now_ns
        if self.pending is not None or now_ns - self.start_ns < s.start_after_s * 1e9:
            return []
        if self.retry_at_ns is not None and now_ns < self.retry_at_ns:
            return []
        self.retry_at_ns = None
        if not self.plan:
            if s.max_parts and self.done_parts >= s.max_parts:
                return []
            self.plan = self._plan_next()
            if not self.plan:
                return []
        step = self.plan[0]
        self._n += 1
        self.pending = f"{step.tag.split()[0]}-{self._n}"
        self.moves_sent += 1
        return [
            RobotCommand(
                stamp_ns=now_ns,
                frame_id="base",
                request_id=self.pending,
                sender=s.sender,
                kind="move_pose",
                position_m=step.position_m,
                quaternion_xyzw=tool_down(step.yaw_rad),
                speed_fraction=step.speed,
                tag=step.tag,
            )
        ]

    def _plan_next(self) -> list[Step]:
        """The moves that take the part nearest the fixture into it."""
        s = self.settings
        if self.parts is None:
            return []
        fixture = np.asarray(s.fixture_center_m, dtype=float)
        todo = [
            p
            for p in self.parts.parts
            if np.max(np.abs(np.asarray(p.position_m[:2]) - fixture[:2])) > s.fixture_half_m
        ]
        if not todo:
            return []
        part = min(todo, key=lambda p: float(np.linalg.norm(np.asarray(p.position_m) - fixture)))
        c = np.asarray(part.position_m, dtype=float)
        height = float(part.size_m[2])
        top = c[2] + height / 2
        k = self.done_parts + 1
        stack = fixture[2] + self.stack_m
        self.stack_m += height

        def at(p: Array | list[float]) -> tuple[float, float, float]:
            v = np.asarray(p, dtype=float)
            return (float(v[0]), float(v[1]), float(v[2]))

        up = np.array([0.0, 0.0, 1.0])
        hover = c + up * (height / 2 + s.approach_m)
        over_fixture = fixture + up * (self.stack_m + s.approach_m)
        yaw = part.yaw_rad
        return [
            Step(f"approach part {k}", at(hover), yaw, s.speed_fast),
            Step(f"grasp part {k}", at([c[0], c[1], top - s.grip_depth_m]), yaw, s.speed_slow),
            Step(f"lift part {k}", at(hover), yaw, s.speed_slow),
            Step(f"carry part {k}", at(over_fixture), 0.0, s.speed_fast),
            Step(
                f"release part {k}",
                at([fixture[0], fixture[1], stack + height - s.grip_depth_m]),
                0.0,
                s.speed_slow,
            ),
            Step(f"retreat part {k}", at(over_fixture + up * 0.05), 0.0, s.speed_fast),
        ]
