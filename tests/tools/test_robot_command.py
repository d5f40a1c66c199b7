"""``hricell command``: the command made from its arguments, the results that end it,
and the CLI against a real cell (router, simulator, software robot, event handler as
OS processes): a move runs to its goal, an out-of-limits one is refused with the event
handler's reason, the operator's pause holds the arm and a program may not resume it."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from bus import ZenohBus
from bus.messages import CommandResult, Heartbeat, JointState
from tools.robot_command.core import EXIT, CommandArgsError, ResultWatch, build_command

from ..cells import cell_toml, robot_cell_services
from ..conftest import REPO_ROOT, copy_robot, launched_cell, wait_until


def test_arguments_make_the_command_or_say_what_is_wrong() -> None:
    move = build_command(
        "move", "operator", "r1", 5, joints="0.1, 0.2,0,0,-1.2,0", speed_fraction=0.3
    )
    assert (move.kind, move.goal_rad, move.speed_fraction) == (
        "move_joints", (0.1, 0.2, 0.0, 0.0, -1.2, 0.0), 0.3,
    )  # fmt: skip
    pose = build_command("move", "operator", "r2", 5, pose="0.5,0,0.4")
    assert pose.kind == "move_pose" and pose.quaternion_xyzw == (0.0, 1.0, 0.0, 0.0)
    assert build_command("cancel", "operator", "c", 5, target_id="r1").target_id == "r1"
    for kw, where in (
        ({"joints": "1,x"}, "--joints: '1,x' is not a list of numbers"),
        ({"joints": "nan,0,0,0,0,0"}, "not finite"),
        ({"pose": "1,2"}, "--pose: 2 numbers ('1,2'), expected 3 or 7"),
        ({"joints": "0,0,0,0,0,0", "speed_fraction": 1.5}, "--speed: 1.5 is outside (0, 1]"),
        ({}, "give exactly one of --joints and --pose"),
    ):
        with pytest.raises(CommandArgsError, match=re.escape(where)):
            build_command("move", "operator", "r", 5, **kw)  # type: ignore[arg-type]
    with pytest.raises(CommandArgsError, match="for move only"):
        build_command("pause", "operator", "p", 5, joints="0")


def test_a_watch_ends_on_the_requests_own_answers() -> None:
    def res(rid: str, status: str) -> CommandResult:
        return CommandResult(stamp_ns=1, request_id=rid, sender="operator", status=status)  # type: ignore[arg-type]

    w = ResultWatch("r1", wait=True)
    assert w.step(res("other", "rejected")) is None  # another request's
    assert w.step(res("r1", "accepted")) is None  # waiting for the goal
    assert w.step(res("r1", "done")) == EXIT["ok"]
    assert ResultWatch("r1", wait=False).step(res("r1", "accepted")) == EXIT["ok"]
    assert ResultWatch("r1", wait=True).step(res("r1", "preempted")) == EXIT["refused"]


@pytest.mark.timeout(300)
def test_the_cli_moves_pauses_and_is_refused_by_a_running_cell(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    services = robot_cell_services()
    cfg = write_config(cell_toml("cmd", endpoint, services, heartbeat_period_s=0.1))

    def command(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "tools.cli", "command", *args, "--config", str(cfg)],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip

    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("cmd", endpoint)
        up: set[str] = set()
        joints: list[JointState] = []
        bus.subscribe(bus.key("health/*"), Heartbeat, lambda _k, hb: up.add(hb.service))
        bus.subscribe(bus.key("robot/joint_state"), JointState, lambda _k, m: joints.append(m))
        wait_until(lambda: {"sim", "robot", "events"} <= up and joints, 150, "the services up")
        goal = "0.5,0.2,-0.2,0,-1.2,0"
        r = command("move", "--joints", goal, "--speed", "0.8", "--wait", "--timeout", "30")
        assert r.returncode == 0, (r.stdout, r.stderr)
        assert "accepted" in r.stdout and "done" in r.stdout
        time.sleep(0.3)
        assert abs(joints[-1].position_rad[0] - 0.5) < 1e-6
        # beyond j2's limits: refused, with the event handler's reason, exit 1
        r = command("move", "--joints", "0,3.0,0,0,0,0")
        assert r.returncode == 1 and "rejected" in r.stdout and "outside its limits" in r.stdout
        # the operator pauses; a program may not resume; the operator may
        assert command("pause", "--wait").returncode == 0
        r = command("resume", "--as", "assembly")
        assert r.returncode == 1 and "paused by the operator class" in r.stdout, r.stdout
        assert command("resume", "--wait").returncode == 0
        # a sender the event handler does not know of is refused
        r = command("stop", "--as", "stranger")
        assert r.returncode == 1 and "unknown sender" in r.stdout, r.stdout
