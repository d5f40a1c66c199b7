"""The assembly program core: the parts nearest the fixture first, one move at a time,
done -> next, preempted -> sent again, rejected -> re-planned; the tool points down."""

from __future__ import annotations

import numpy as np

from bus.messages import CommandResult, RealPartPose, RealParts
from kinematics.transforms import matrix_to_quaternion_xyzw
from services.assembly.core import AssemblyCore, AssemblySettings, tool_down

S = 1_000_000_000


def _parts(*xy: tuple[float, float]) -> RealParts:
    return RealParts(
        stamp_ns=0,
        frame_id="base",
        camera="c",
        parts=tuple(
            RealPartPose(
                position_m=(x, y, 0.125), yaw_rad=0.2, size_m=(0.05, 0.05, 0.05), points=90
            )
            for x, y in xy
        ),
    )


def _done(core: AssemblyCore, status: str = "done") -> CommandResult:
    assert core.pending is not None
    return CommandResult(stamp_ns=0, request_id=core.pending, sender="program", status=status)  # type: ignore[arg-type]


def test_pick_and_place_sequence() -> None:
    core = AssemblyCore(AssemblySettings(start_after_s=1.0))
    core.on_parts(_parts((0.40, 0.25), (0.50, 0.10), (0.45, -0.25)))  # the last is in the fixture
    assert core.tick(0) == []  # settling
    sent = core.tick(2 * S)
    assert len(sent) == 1 and sent[0].tag == "approach part 1"
    assert np.allclose(sent[0].position_m[:2], (0.50, 0.10))  # nearest the fixture first
    assert core.tick(2 * S + 1) == []  # one at a time
    tags = []
    for k in range(6):
        out = core.on_result(_done(core), (3 + k) * S) if k else sent
        tags.append(out[0].tag)
    assert tags == [
        f"{v} part 1" for v in ("approach", "grasp", "lift", "carry", "release", "retreat")
    ]
    assert core.plan[0].tag == "retreat part 1"
    core.on_result(_done(core), 10 * S)
    assert core.done_parts == 1
    assert core.pending is not None and core.plan[0].tag == "approach part 2"


def test_preempted_is_retried_and_rejected_replans() -> None:
    core = AssemblyCore(AssemblySettings(start_after_s=0.0, retry_s=1.0))
    core.on_parts(_parts((0.40, 0.25)))
    first = core.tick(0)[0]
    assert core.on_result(_done(core, "preempted"), S) == []
    assert core.tick(int(1.5 * S)) == []  # waiting to retry
    again = core.tick(int(2.5 * S))[0]
    assert again.tag == first.tag and again.request_id != first.request_id
    core.on_result(_done(core, "rejected"), 3 * S)
    assert core.plan == [] and core.rejected == 1
    assert core.tick(4 * S)[0].tag == "approach part 1"  # planned again from the parts seen


def test_tool_points_down_turned_by_yaw() -> None:
    q = np.array(tool_down(0.0))
    assert np.allclose(np.abs(q), np.abs(matrix_to_quaternion_xyzw(np.diag([1.0, -1.0, -1.0]))))
    x, y, _, _ = tool_down(0.7)
    r_zz = 1 - 2 * (x * x + y * y)
    assert abs(r_zz + 1.0) < 1e-9  # z of the tool along -z of the base
