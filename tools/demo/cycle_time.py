"""The assembly's cycle time in the demo, with the person and with nobody in the cell.

With the person: from the program's first move accepted to its last move done
(``commands/<sender>/result``), as recorded. With nobody: the same joint moves the
software robot received (``robot/command``, in order, from the joint state before the
first) replayed in the simulator's controller at override 1 (what the supervisor
allows with nobody tracked), plus the recorded time between one move's ``done`` and
the next one's ``accepted`` (the program, event handler and bus, which no person
changes). The replay is the safety-check's "alone" replay for the demo's program.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bus.messages import CommandResult, JointState, RobotCommand
from kinematics.robot_config import RobotConfig
from sim.controller import ControllerSettings, Move, RobotController

__all__ = ["CycleTime"]

#: Controller step of the replay (the simulator's joint-state period), ns.
_STEP_NS = 4_000_000
#: A move that has not ended after this long is reported as not finishing, s.
_MAX_MOVE_S = 60.0


class CycleTime:
    """Collects the program's results and the robot's moves from a recording."""

    def __init__(self) -> None:
        self.accepted: dict[str, float] = {}
        self.done: list[tuple[str, float]] = []
        self.moves: list[RobotCommand] = []
        self.q0: tuple[float, ...] | None = None
        self._last_q: tuple[float, ...] | None = None

    def on_result(self, msg: CommandResult, t_s: float) -> None:
        """A ``commands/<sender>/result`` at recording time ``t_s``."""
        if msg.status == "accepted":
            self.accepted.setdefault(msg.request_id, t_s)
        elif msg.status == "done":
            self.done.append((msg.request_id, t_s))

    def on_robot_command(self, msg: RobotCommand) -> None:
        """A ``robot/command`` (the event handler's, in joint goals)."""
        if msg.kind == "move_joints":
            if not self.moves:
                self.q0 = self._last_q
            self.moves.append(msg)

    def on_joint_state(self, msg: JointState) -> None:
        """A measured ``robot/joint_state`` (the start of the replay)."""
        self._last_q = msg.position_rad

    def figures(self, robot: RobotConfig) -> dict[str, Any]:
        """``with_person_s``, ``alone_s``, their ratio and the moves, for the report."""
        if not self.done or not self.accepted:
            return {"moves": 0, "with_person_s": None, "alone_s": None, "ratio": None}
        first = min(self.accepted.values())
        last = max(t for _, t in self.done)
        with_person = last - first
        # the gaps the program and the bus take between moves
        gaps = [
            self.accepted[rid] - t_done
            for (_, t_done), (rid, _) in zip(self.done, self.done[1:], strict=False)
            if rid in self.accepted and self.accepted[rid] >= t_done
        ]
        motion = self._replay(robot)
        alone = None if motion is None else motion + float(sum(gaps))
        return {
            "moves": len(self.done),
            "with_person_s": round(with_person, 3),
            "alone_s": None if alone is None else round(alone, 3),
            "alone_motion_s": None if motion is None else round(motion, 3),
            "ratio": None if not alone else round(with_person / alone, 3),
            "method": "alone: the recorded robot/command moves replayed in the simulator's "
            "controller at override 1, plus the recorded done -> accepted gaps",
        }

    def _replay(self, robot: RobotConfig) -> float | None:
        """Seconds the recorded moves take at override 1 (None: no start pose)."""
        if self.q0 is None or not self.moves:
            return None
        ctl = RobotController(
            q0=np.asarray(self.q0, dtype=float),
            vmax=robot.velocity_limits(),
            amax=np.array([j.acceleration_rad_s2 for j in robot.joints]),
            settings=ControllerSettings(require_override=False),
        )
        total_ns = 0
        for cmd in self.moves:
            ctl.command(Move(goal_rad=np.asarray(cmd.goal_rad), speed_fraction=cmd.speed_fraction))
            t_ns = 0
            ctl.step(total_ns)
            while not ctl.idle:
                t_ns += _STEP_NS
                ctl.step(total_ns + t_ns)
                if t_ns > _MAX_MOVE_S * 1e9:
                    return None
            total_ns += t_ns
        return total_ns / 1e9
