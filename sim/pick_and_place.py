"""The simulated robot's own work when no program commands it (``cycle``): each part
picked from the table and stacked on the fixture, then home."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from kinematics import ClosedFormIK
from sim.controller import Move
from sim.scene import BoxSpec, SimSettings, box_solid

__all__ = ["TableParts", "pick_and_place_moves", "tool_down"]

Array = NDArray[np.float64]


def tool_down(xyz_m: Array) -> Array:
    """``base_T_tool`` at ``xyz_m`` with the tool's z axis pointing down."""
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = xyz_m
    return t


def pick_and_place_moves(ik: ClosedFormIK, settings: SimSettings) -> list[Move]:
    """Joint moves of one cycle: each part of ``settings`` approached, grasped, lifted,
    carried and released on the fixture's stack, then home (the IK's nearest
    solution to the move before each time)."""
    moves: list[Move] = []
    q = np.asarray(settings.q_home_rad, dtype=float)
    fixture = np.asarray(settings.fixture.center_m)
    stack = fixture[2] + settings.fixture.size_m[2] / 2
    for spec in settings.parts:
        name = spec.name
        centre = np.asarray(spec.center_m)
        top = centre[2] + spec.size_m[2] / 2
        place = fixture.copy()
        for tag, xyz, speed in (
            (f"approach {name}", centre + np.array([0, 0, spec.size_m[2] / 2 + 0.12]), 0.6),
            (f"grasp {name}", np.array([centre[0], centre[1], top - 0.01]), 0.2),
            (f"lift {name}", centre + np.array([0, 0, 0.15]), 0.3),
            (f"carry {name}", place + np.array([0, 0, 0.15 + stack]), 0.6),
            (
                f"release {name}",
                np.array([place[0], place[1], stack + spec.size_m[2] - 0.01]),
                0.2,
            ),
            (f"retreat {name}", place + np.array([0, 0, 0.2 + stack]), 0.4),
        ):
            q = ik.nearest(tool_down(np.asarray(xyz, dtype=float)), q).q
            moves.append(Move(goal_rad=q.copy(), speed_fraction=speed, tag=tag))
        stack += spec.size_m[2]
    moves.append(
        Move(goal_rad=np.asarray(settings.q_home_rad, dtype=float), speed_fraction=0.6, tag="home")
    )
    return moves


class TableParts:
    """The real parts on the table and what the gripper does to them: a finished grasp
    picks up the part between the fingers (within 4 cm of the tool centre: a gripper
    takes what is there, whatever the move's tag names), a finished release puts the
    held part down where it is.

    Args:
        specs: The parts as the cell starts (``[[services.sim.parts]]``).
    """

    def __init__(self, specs: Sequence[BoxSpec]) -> None:
        self.specs = {p.name: p for p in specs}
        #: Name -> centre in the base frame (m).
        self.centres_m: dict[str, Array] = {}
        #: The part in the gripper, if any.
        self.held: str | None = None
        self.picked = 0
        self.placed = 0
        self.reset()

    def reset(self) -> None:
        """Every part back at its starting place (a new cycle)."""
        self.centres_m = {n: np.asarray(p.center_m, dtype=float) for n, p in self.specs.items()}

    def task_done(self, finished_tag: str, base_T_tool: Array) -> None:
        """The move tagged ``finished_tag`` ended with the tool at ``base_T_tool``."""
        verb = finished_tag.partition(" ")[0]
        if verb == "grasp" and self.held is None and self.centres_m:
            tcp = base_T_tool[:3, 3]
            name, centre = min(self.centres_m.items(), key=lambda kv: np.linalg.norm(kv[1] - tcp))
            if np.linalg.norm(centre - tcp) < 0.04:
                self.held = name
                self.picked += 1
        elif verb == "release" and self.held is not None:
            self.held = None
            self.placed += 1

    def carry(self, base_T_tool: Array) -> None:
        """Move the held part with the tool (its top 1 cm inside the fingers)."""
        if self.held is not None:
            spec = self.specs[self.held]
            self.centres_m[self.held] = base_T_tool[:3, 3] - base_T_tool[:3, 2] * (
                spec.size_m[2] / 2 - 0.01
            )

    def solids(self, id_base: int) -> list[Array]:
        """Each part as a box solid, ids from ``id_base``."""
        return [
            box_solid(self.specs[name], id_base + i, center_m=centre)
            for i, (name, centre) in enumerate(self.centres_m.items())
        ]
