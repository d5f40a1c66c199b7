"""Compile the cell's numba kernels once, before its services start.

The kernels are compiled on first use and cached on disk (``cache=True``). On a
fresh machine every service would compile its own at start, all at once on two
cores, and a supervisor busy compiling for half a minute misses its deadlines. So
``hricell demo`` and ``hricell launch`` first run one step of each core here, in one
process, with the cell's own settings; the services then load the cached machine code
in a moment.
"""

from __future__ import annotations

import time
from collections.abc import Collection
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from bus.messages import JointState, Person, SkeletonJoint, Skeletons
from kinematics import load_robot_config
from safety import SafetyCore, load_safety_config
from services.cellconfig import CellConfig
from sim.camera_frames import depth_m, rgb_pixels
from sim.engine import CellSim, run
from sim.people import standing_pose

__all__ = ["warm_up"]


def warm_up(cell: CellConfig, config_dir: Path, only: Collection[str] | None = None) -> float:
    """Run one step of the simulator, trackers and safety core; the seconds it took.

    Args:
        cell: The cell.
        config_dir: Folder the cell's relative paths resolve against.
        only: Warm the services of these instance names (default: all); the simulator,
            if the cell has one, still renders the frames the trackers are warmed on.
    """
    t0 = time.monotonic()
    wanted = set(cell.services) if only is None else set(only)
    frames: dict[str, tuple[int, np.ndarray, np.ndarray | None]] = {}
    joints: list[tuple[int, np.ndarray]] = []
    if "sim" in cell.services:
        st = cell.service("sim").settings
        # A short run of the cell's own simulation: rendering, depth effects, IK.
        st = msgspec.structs.replace(
            st,
            command_source="cycle",
            controller=msgspec.structs.replace(st.controller, require_override=False),
        )
        for o in run(CellSim(st, config_dir), 0.3) or []:
            msg: Any = o.msg
            if o.stream == "robot/joint_state":
                joints.append((msg.stamp_ns, np.asarray(msg.position_rad)))
            elif o.stream.endswith("/depth") and o.stream.count("/") == 2:
                cam = o.stream.split("/")[1]
                d = depth_m(msg)
                frames[cam] = (msg.stamp_ns, d, None)
            elif o.stream.endswith("/rgb") and o.stream.count("/") == 2:
                cam = o.stream.split("/")[1]
                if cam in frames:
                    image = rgb_pixels(msg)
                    frames[cam] = (frames[cam][0], frames[cam][1], image)
    for name, svc in cell.services.items():
        if name not in wanted:
            continue
        s = svc.settings
        if svc.kind == "safety_supervisor":
            robot = load_robot_config(config_dir / s.robot)
            core = SafetyCore(load_safety_config(config_dir / s.config), robot)
            t = 10**18
            person = Person(
                track_id=1,
                joints=tuple(
                    SkeletonJoint(name=n, position_m=(float(p[0] + 1.5), float(p[1]), float(p[2])))  # type: ignore[arg-type]
                    for n, p in standing_pose().items()
                ),
            )
            names = tuple(j.name for j in robot.joints)
            js = JointState(stamp_ns=t, names=names, position_rad=(0.0,) * len(names))
            core.step(
                t,
                skeletons=Skeletons(stamp_ns=t, frame_id="base", people=(person,)),
                joint_state=js,
            )
        elif svc.kind == "skeleton" and s.camera.name in frames:
            from safety.arm_geometry import ArmGeometry
            from services.skeleton.core import SkeletonCore

            arm = ArmGeometry(load_robot_config(config_dir / s.robot)) if s.robot else None
            sk = SkeletonCore(s.camera.depth, s.camera.base_T_depth(), s.tracker, arm)
            stamp, depth, _ = frames[s.camera.name]
            for tj, q in joints[:1]:
                sk.joint_state(tj, q)
            for k in range(40):  # past the background's learning, into tracking
                sk.step(stamp + k * 66_000_000, depth)
        elif svc.kind == "arm_tracker":
            from kinematics import ArmModel
            from services.arm_tracker.cameras import tracker_camera
            from services.arm_tracker.core import ArmTrackerCore

            arm_model = ArmModel.from_config(load_robot_config(config_dir / s.robot))
            cams = [c for c in s.cameras if c.name in frames and frames[c.name][2] is not None]
            if cams:
                at = ArmTrackerCore(
                    arm_model,
                    [tracker_camera(c) for c in cams],
                    np.asarray(s.q_start_rad),
                    s.tracker,
                )
                for tj, q in joints:
                    at.joint_state(tj, q)
                stamp, depth, colour = frames[cams[0].name]
                assert colour is not None
                at.step(cams[0].name, stamp, colour, depth)
    return time.monotonic() - t0
