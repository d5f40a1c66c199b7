"""A real cell over zenoh: router, simulator (moves from the bus), software robot and
event handler as OS processes. A program's moves run in order, the operator's pause
stops the robot and only the operator's resume continues it, an out-of-limits move is
refused with its reason, and a killed software robot stops the simulated arm (the
controller's own override watchdog)."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bus import ZenohBus
from bus.messages import CommandResult, Heartbeat, JointState, RobotCommand, RobotStatus

from ..cells import cell_toml, robot_cell_services
from ..conftest import copy_robot, launched_cell, wait_until

A = (0.6, 0.2, -0.2, 0.0, -1.2, 0.0)
B = (-0.9, 0.1, 0.1, 0.3, -1.4, 0.5)
C = (0.9, 0.0, 0.0, 0.0, -1.57, 0.0)


@pytest.mark.timeout(300)
def test_a_cell_runs_prioritised_commands_and_stops_without_its_robot_service(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    copy_robot(tmp_path)
    services = robot_cell_services('restart = { policy = "never" }')
    cfg = write_config(cell_toml("rc", endpoint, services, heartbeat_period_s=0.1))
    lock = threading.Lock()
    results: list[CommandResult] = []
    status: list[tuple[float, RobotStatus]] = []
    joints: list[JointState] = []
    pids: dict[str, int] = {}

    def keep(store: list, item: object) -> None:  # type: ignore[type-arg]
        with lock:
            store.append(item)

    def result(sender: str, rid: str, status_: str) -> CommandResult | None:
        with lock:
            return next(
                (
                    r
                    for r in results
                    if (r.sender, r.request_id, r.status) == (sender, rid, status_)
                ),
                None,
            )

    with launched_cell(cfg, tmp_path / "logs"):
        bus = client_bus("rc", endpoint)
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, hb: pids.__setitem__(hb.service, hb.pid)
        )
        bus.subscribe(bus.key("commands/*/result"), CommandResult, lambda _k, m: keep(results, m))
        bus.subscribe(
            bus.key("robot/status"), RobotStatus, lambda _k, m: keep(status, (time.monotonic(), m))
        )
        bus.subscribe(bus.key("robot/joint_state"), JointState, lambda _k, m: keep(joints, m))
        wait_until(lambda: {"sim", "robot", "events"} <= set(pids), 150, "the services up")

        def send(sender: str, rid: str, kind: str, **kw: object) -> None:
            bus.publish(
                bus.key(f"commands/{sender}"),
                RobotCommand(
                    stamp_ns=time.time_ns(), request_id=rid, sender=sender, kind=kind, **kw
                ),  # type: ignore[arg-type]
            )

        def q_now() -> np.ndarray:
            with lock:
                return np.array(joints[-1].position_rad)

        def q_when_done(move: str) -> np.ndarray:
            """The joints at the first status that reports ``move`` done (the status
            comes straight from the controller, the result through the software robot
            and the event handler: on a busy machine either may arrive first)."""

            def reported() -> bool:
                with lock:
                    return any(m.done_id.endswith(move) for _, m in status)

            wait_until(reported, 5, f"a status reporting {move} done")
            with lock:
                stamp = next(m.stamp_ns for _, m in status if m.done_id.endswith(move))
                return np.array(next(j.position_rad for j in joints if j.stamp_ns == stamp))

        # Handlers may still be joining the router: resend until the first is accepted.
        def first_accepted() -> bool:
            if result("assembly", "m1", "accepted") is None:
                send("assembly", "m1", "move_joints", goal_rad=A, speed_fraction=0.8)
                time.sleep(0.2)
            return result("assembly", "m1", "accepted") is not None

        wait_until(first_accepted, 20, "the first move accepted")
        # The second is long and slow, so the pause lands in it.
        send("assembly", "m2", "move_joints", goal_rad=B, speed_fraction=0.15, tag="slow")
        wait_until(lambda: result("assembly", "m1", "done") is not None, 10, "m1 done")
        np.testing.assert_allclose(q_when_done("assembly/m1"), A, atol=1e-9)
        wait_until(
            lambda: "assembly/m2" in status[-1][1].request_id and status[-1][1].speed_scale > 0.9,
            10,
            "m2 moving",
        )
        # The operator pauses: the arm stops on its path.
        send("operator", "p", "pause")
        wait_until(lambda: result("operator", "p", "done") is not None, 5, "pause confirmed")
        wait_until(lambda: status[-1][1].paused and not status[-1][1].moving, 5, "the arm held")
        held = q_now()
        assert np.abs(held - np.array(B)).max() > 0.1  # stopped short of the goal
        # The program may not resume it.
        send("assembly", "r1", "resume")
        wait_until(lambda: result("assembly", "r1", "rejected") is not None, 5, "resume refused")
        assert "paused by the operator class" in result("assembly", "r1", "rejected").reason  # type: ignore[union-attr]
        time.sleep(0.3)
        np.testing.assert_allclose(q_now(), held, atol=1e-9)  # still held
        assert result("assembly", "m2", "done") is None
        # An out-of-limits move is refused, with the joint and its limits named.
        send("assembly", "bad", "move_joints", goal_rad=(0.0, 2.0, 0.0, 0.0, 0.0, 0.0))
        wait_until(lambda: result("assembly", "bad", "rejected") is not None, 5, "bad move refused")
        assert (
            "j2 goal 2.0000 rad outside its limits" in result("assembly", "bad", "rejected").reason
        )  # type: ignore[union-attr]
        # The operator resumes: m2 finishes where it was going.
        send("operator", "r2", "resume")
        wait_until(lambda: result("assembly", "m2", "done") is not None, 20, "m2 done")
        np.testing.assert_allclose(q_when_done("assembly/m2"), B, atol=1e-9)
        done_order = [
            r.request_id for r in results if r.status == "done" and r.sender == "assembly"
        ]
        assert done_order == ["m1", "m2"]

        # Kill the software robot mid-move: the controller's watchdog stops the arm.
        send("assembly", "m3", "move_joints", goal_rad=C, speed_fraction=0.15)
        wait_until(
            lambda: "assembly/m3" in status[-1][1].request_id and status[-1][1].speed_scale > 0.9,
            10,
            "m3 moving",
        )
        killed_at = time.monotonic()
        os.kill(pids["robot"], signal.SIGKILL)
        wait_until(
            lambda: status[-1][0] > killed_at and status[-1][1].speed_scale == 0.0,
            5,
            "the arm stopped after its software robot died",
        )
        with lock:
            after = [(t, m) for t, m in status if t > killed_at]
        stopped_at = next(t for t, m in after if m.speed_scale == 0.0)
        # Watchdog 0.1 s, then the ramp down: well within a second.
        assert stopped_at - killed_at < 1.0, stopped_at - killed_at
        assert np.all(np.diff([m.speed_scale for _, m in after]) <= 1e-9)  # it only slowed
        q_stop = q_now()
        time.sleep(0.5)
        np.testing.assert_allclose(q_now(), q_stop, atol=1e-9)  # and stays stopped
        assert result("assembly", "m3", "done") is None
