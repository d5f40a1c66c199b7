"""The demo report's cycle time (tools/demo/cycle_time.py): with the person as recorded,
alone as the recorded moves replayed at override 1 plus the recorded gaps."""

from __future__ import annotations

import pytest

from bus.messages import CommandResult, JointState, RobotCommand
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from tools.demo.cycle_time import CycleTime

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
NAMES = tuple(j.name for j in ROBOT.joints)


def _cycle(with_start: bool = True) -> CycleTime:
    c = CycleTime()
    if with_start:
        c.on_joint_state(JointState(stamp_ns=0, names=NAMES, position_rad=(-1.4, 0, 0, 0, 0, 0)))
    for rid, goal in (("a", (1.4, 0, 0, 0, 0, 0)), ("b", (-1.4, 0, 0, 0, 0, 0))):
        c.on_robot_command(
            RobotCommand(
                stamp_ns=0, request_id=rid, sender="p", kind="move_joints", goal_rad=goal,
                speed_fraction=1.0,
            )
        )  # fmt: skip
    results = (
        ("a", "accepted", 0.0),
        ("a", "done", 2.0),
        ("b", "accepted", 2.1),
        ("b", "done", 5.0),
    )
    for rid, status, t in results:
        c.on_result(CommandResult(stamp_ns=0, request_id=rid, sender="p", status=status), t)  # type: ignore[arg-type]
    return c


def test_alone_is_the_moves_at_override_1_plus_the_recorded_gaps() -> None:
    f = _cycle().figures(ROBOT)
    assert f["moves"] == 2 and f["with_person_s"] == 5.0
    # joint 1 through 2.8 rad twice: no faster than at its speed and acceleration limits
    j1 = ROBOT.joints[0]
    fastest = 2 * (2.8 / j1.velocity_rad_s + j1.velocity_rad_s / j1.acceleration_rad_s2)
    assert fastest <= f["alone_motion_s"] < 2 * fastest
    assert f["alone_s"] == pytest.approx(f["alone_motion_s"] + 0.1, abs=2e-3)
    assert f["ratio"] == pytest.approx(5.0 / f["alone_s"], abs=2e-3)


def test_without_a_joint_state_before_the_moves_there_is_no_alone_figure() -> None:
    f = _cycle(with_start=False).figures(ROBOT)
    assert f["with_person_s"] == 5.0 and f["alone_s"] is None and f["ratio"] is None
