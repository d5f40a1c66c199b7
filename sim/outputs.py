"""What the simulator publishes: each message with its publication time (:class:`SimOutput`);
what the simulated robot publishes at a joint-state instant (its joint state and
status, and its true joint angles), and the ground truth at an exposure instant: the
markers, the people's skeletons and the parts (``sim/truth/*``), what the trackers are
scored against."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from bus.messages import (
    JointState,
    Message,
    Person,
    RobotStatus,
    SkeletonJoint,
    Skeletons,
    TruthPoints,
)
from sim.controller import ControllerState

__all__ = ["SimOutput", "robot_messages", "truth_messages"]

Array = NDArray[np.float64]


@dataclass(order=True)
class SimOutput:
    """A message due for publication.

    Attributes:
        publish_ns: When it leaves the sensor (the bus time to publish it at).
        seq: Tie-breaker keeping order among equal times.
        stream: Stream name (``camera/kinect_a/depth``, ...).
        msg: The message (its ``stamp_ns`` is the sensor's clock).
    """

    publish_ns: int
    seq: int
    stream: str = field(compare=False)
    msg: Message = field(compare=False)


def truth_messages(
    t_ns: int,
    markers_m: Array,
    skeletons: dict[int, tuple[Array, Array]],
    parts_m: dict[str, Array],
) -> list[tuple[str, Message]]:
    """``(stream, message)`` of the truth at ``t_ns``: the markers' positions (base
    frame, m), each person's joint names and positions by track id, and the parts' centres."""
    out: list[tuple[str, Message]] = [
        (
            "sim/truth/markers",
            TruthPoints(
                stamp_ns=t_ns,
                frame_id="base",
                names=("m1", "m2", "m3")[: len(markers_m)],
                positions_m=tuple(tuple(p) for p in markers_m.tolist()),
            ),
        )
    ]
    people = tuple(
        Person(
            track_id=tid,
            joints=tuple(
                SkeletonJoint(name=str(n), position_m=tuple(p.tolist()))  # type: ignore[arg-type]
                for n, p in zip(names, pos, strict=True)
            ),
        )
        for tid, (names, pos) in skeletons.items()
    )
    out.append(
        (
            "sim/truth/skeletons",
            Skeletons(stamp_ns=t_ns, frame_id="base", people=people, source="sim"),
        )
    )
    if parts_m:
        names = tuple(parts_m)
        out.append(
            (
                "sim/truth/parts",
                TruthPoints(
                    stamp_ns=t_ns,
                    frame_id="base",
                    names=names,
                    positions_m=tuple(tuple(parts_m[n].tolist()) for n in names),  # type: ignore[misc]
                ),
            )
        )
    return out


def robot_messages(
    t_ns: int,
    joint_names: tuple[str, ...],
    state: ControllerState,
    queued: int,
    effort_nm: tuple[float, ...] = (),
) -> list[tuple[str, Message]]:
    """``(stream, message)`` of the controller's ``state`` at ``t_ns``: the measured joint
    state (the commanded velocities, and the torque readings ``effort_nm`` if any), the
    true link angles (``sim/truth/joint_state``) and the robot's status with ``queued``
    moves waiting."""
    return [
        (
            "robot/joint_state",
            JointState(
                stamp_ns=t_ns,
                frame_id="base",
                names=joint_names,
                position_rad=tuple(state.q_measured.tolist()),
                velocity_rad_s=tuple(state.qd_cmd.tolist()),
                effort_nm=effort_nm,
            ),
        ),
        (
            "sim/truth/joint_state",
            JointState(
                stamp_ns=t_ns,
                frame_id="base",
                names=joint_names,
                position_rad=tuple(state.q_link.tolist()),
            ),
        ),
        (
            "robot/status",
            RobotStatus(
                stamp_ns=t_ns,
                speed_scale=float(min(max(state.speed_scale, 0.0), 1.0)),
                moving=state.moving,
                protective_stop=state.protective_stop,
                task=state.tag,
                request_id=state.request_id,
                done_id=state.done_id,
                paused=state.paused,
                queued=queued,
            ),
        ),
    ]
