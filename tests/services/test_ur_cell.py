"""The shipped UR cell (configs/ur_cell.toml) as OS processes over zenoh, its robot the
RTDE emulator: the software robot publishes the UR's joint state, the supervisor guards
with it and its override reaches the controller's speed slider, and killing the
supervisor stops the arm (slider 0, the program's hold)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rtde_receive", reason="ur-rtde is not installed (pip install 'hricell[ur]')")

from bus import ZenohBus
from bus.messages import Heartbeat, JointState, SpeedOverride
from services.robot.ur_protocol import ProgramCommand

from ..conftest import launched_cell, wait_until
from .conftest import shipped_cell
from .test_ur_driver import UrRig


@pytest.mark.timeout(300)
def test_the_ur_cell_guards_the_emulated_arm(
    tmp_path: Path, port: int, shared_data: Path, client_bus: object
) -> None:
    rig = UrRig()  # the emulator; its driver is not used (the cell's robot has its own)
    rig.driver.close()
    try:
        cfg = shipped_cell(
            "ur_cell.toml", tmp_path, port, 7457, shared_data,
            **{'host = "127.0.0.1"': f'host = "{rig.host}"'},
        )  # fmt: skip
        lock = threading.Lock()
        pids: dict[str, int] = {}
        joints: list[tuple[float, JointState]] = []
        overrides: list[SpeedOverride] = []
        with launched_cell(cfg, tmp_path / "logs", host="cellpc"):
            bus: ZenohBus = client_bus("ur1", f"tcp/127.0.0.1:{port}")  # type: ignore[operator]
            bus.subscribe(
                bus.key("health/*"), Heartbeat, lambda _k, h: pids.__setitem__(h.service, h.pid)
            )

            def keep_joint(_k: str, m: JointState) -> None:
                with lock:
                    joints.append((time.monotonic(), m))

            def keep_override(_k: str, m: SpeedOverride) -> None:
                with lock:
                    overrides.append(m)

            bus.subscribe(bus.key("robot/joint_state"), JointState, keep_joint)
            bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, keep_override)
            wait_until(lambda: {"safety", "robot", "people"} <= set(pids), 150, "the services up")
            # the supervisor decides on the UR's joint state, and the slider follows it
            wait_until(
                lambda: any(o.joint_state_stamp_ns and o.scale > 0 for o in list(overrides)),
                60,
                "an override above 0 decided on the UR's joint state",
            )
            wait_until(lambda: rig.state()["slider"] > 0.0, 10, "the speed slider above 0")
            time.sleep(1.5)
            with lock:
                recent = [m for t, m in joints if t > time.monotonic() - 1.0]
            assert recent and recent[-1].names[0] == "shoulder_pan_joint"
            print(f"{len(recent)} UR joint states in the last second")
            # the supervisor dies (while it lets the arm move: the slider above 0), and
            # the software robot stops the arm at its deadline
            wait_until(lambda: rig.state()["slider"] > 0.0, 30, "the supervisor letting it move")
            killed = time.monotonic()
            os.kill(pids["safety"], signal.SIGKILL)
            wait_until(lambda: rig.state()["slider"] == 0.0, 10, "the slider at 0")
            state = rig.state()
            print(f"slider 0 {1e3 * (time.monotonic() - killed):.0f} ms after the kill")
            assert state["command"] == ProgramCommand.HOLD
    finally:
        rig.close()
