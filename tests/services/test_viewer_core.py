"""The viewer core: objects made once then only moved, people forgotten, parts drawn."""

from __future__ import annotations

from bus.messages import ArPart, ArParts, JointState, Person, SkeletonJoint, Skeletons
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from services.viewer.core import ViewerCore, ViewerSettings

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
NAMES = tuple(j.name for j in ROBOT.joints)


def test_objects_once_then_moves_people_forgotten_parts_drawn() -> None:
    core = ViewerCore(ROBOT, ViewerSettings())
    core.on_joint_state(JointState(stamp_ns=0, names=NAMES, position_rad=(0.0,) * 6))
    first = core.frame(0)
    assert sum(op.op == "object" and op.path.startswith("robot/") for op in first) == 30
    assert [op for op in core.frame(1) if op.path.startswith("robot/")] == []  # nothing moved
    core.on_joint_state(JointState(stamp_ns=2, names=NAMES, position_rad=(0.3,) + (0.0,) * 5))
    moved = core.frame(2)
    assert moved and all(op.op == "transform" for op in moved if op.path.startswith("robot/"))
    joints = (
        SkeletonJoint(name="shoulder_right", position_m=(2.0, 0.0, 1.4)),
        SkeletonJoint(name="elbow_right", position_m=(2.0, 0.0, 1.1)),
    )
    core.on_skeletons(Skeletons(stamp_ns=3, people=(Person(track_id=7, joints=joints),)))
    assert any(op.path.startswith("people/7/") and op.op == "object" for op in core.frame(3))
    assert core.tracked() == 1
    assert any(op.path == "people/7" and op.op == "delete" for op in core.frame(int(2e9)))
    part = ArPart(
        part_id=1, part="b", state="held", position_m=(0.5, 0.0, 0.3),
        quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), size_m=(0.06, 0.06, 0.04),
    )  # fmt: skip
    core.on_parts(ArParts(stamp_ns=4, parts=(part,)))
    ops = core.frame(int(2e9) + 4)
    assert any(op.path == "parts/virtual/1" and op.op == "object" for op in ops)
    core.on_parts(ArParts(stamp_ns=5, parts=()))
    assert any(
        op.path == "parts/virtual/1" and op.op == "delete" for op in core.frame(int(2e9) + 5)
    )
