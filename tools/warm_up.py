"""Compile the cell's numba kernels once, before its services start.

The kernels are compiled on first use and cached on disk (``cache=True``). On a
fresh machine every service would compile its own at start, all at once on two
cores, and a tracker busy compiling for half a minute publishes nothing. So
``hricell demo``, ``hricell launch`` and ``hricell warm-up`` (which ``make``'s set-up
runs) first drive each core here, in one process, with the cell's own settings,
through every path a running service takes: the trackers see their cameras'
empty scene until their background is learnt, then a person walking in view
(blobs, body fits, the other hypotheses, joint filters, gestures); the arm
tracker fuses several frames of each of its cameras with the encoders; the
safety supervisor decides on people and on nobody. The services then load the
cached machine code in a moment.

When every kernel the cell's nodes load already has a signature in the cache for its
current source (a warm machine: the last warm-up ran on these sources), the warm-up
returns at once; an edited source file invalidates its kernels' cache, and the next
launch warms again.

``tests/tools/test_warm_up.py`` holds this to every cached kernel a service node can
reach (found from the sources, not listed by hand), on an empty cache.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Collection
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from bus.messages import JointState, Person, RawImage, SkeletonJoint, Skeletons
from kinematics import load_robot_config
from kinematics.body import standing_pose
from safety import SafetyCore, load_safety_config
from sensors.camera_frames import depth_m, depth_mm, rgb_pixels
from services.cellconfig import CellConfig
from services.registry import node_class_for
from services.runtime.kernel_cache import uncached_kernels
from sim.engine import CellSim
from sim.run import run
from sim.scene import CameraSpec, PersonSpec, SimSettings

__all__ = ["warm_up"]

log = logging.getLogger(__name__)

#: Metres per unit of a 16UC1 depth image.
MM = 1e-3
#: Seconds of the walking person the trackers are warmed on.
PERSON_S = 1.2

#: One camera's frame: (stamp_ns, its depth message, rgb image or None).
Frame = tuple[int, RawImage, np.ndarray | None]


def _cell_sim(cell: CellConfig) -> SimSettings | None:
    for svc in cell.services.values():
        if svc.kind == "sim":
            settings: SimSettings = svc.settings
            return settings
    return None


def _in_view(cam: CameraSpec) -> PersonSpec:
    """A person walking towards ``cam`` from 3.4 to 2.2 m in front of it."""
    t = cam.base_T_depth()
    eye, forward = t[:3, 3], t[:3, 2]
    f = forward[:2] / (np.linalg.norm(forward[:2]) + 1e-12)
    start, end = eye[:2] + 3.4 * f, eye[:2] + 2.2 * f
    return PersonSpec(
        start_xy_m=(float(start[0]), float(start[1])),
        end_xy_m=(float(end[0]), float(end[1])),
        speed_m_s=1.0,
        pause_s=10.0,
        track_id=1,
    )


def _frames(
    base: SimSettings,
    cameras: list[CameraSpec],
    config_dir: Path,
    empty_s: float,
    facing: CameraSpec | None = None,
) -> tuple[dict[str, list[Frame]], list[tuple[int, np.ndarray]]]:
    """Each camera's frames, ``empty_s`` of the scene without people, then
    :data:`PERSON_S` of one person walking in the view of ``facing`` (default: the
    first camera); and the joint
    states (stamp_ns, angles) over both."""
    st = msgspec.structs.replace(
        base,
        cameras=tuple(cameras),
        gestures=(),
        command_source="cycle",
        script_start="at_start",
        controller=msgspec.structs.replace(base.controller, require_override=False),
    )
    out: dict[str, list[Frame]] = {c.name: [] for c in cameras}
    joints: list[tuple[int, np.ndarray]] = []
    t0 = 0
    phases: list[tuple[tuple[PersonSpec, ...], float]] = [((), empty_s)]
    if cameras:
        phases.append(((_in_view(facing or cameras[0]),), PERSON_S))
    for people, seconds in phases:
        rgb: dict[str, np.ndarray] = {}
        phase = CellSim(msgspec.structs.replace(st, people=people), config_dir)
        for o in run(phase, seconds) or []:
            msg: Any = o.msg
            parts = o.stream.split("/")
            if o.stream == "robot/joint_state":
                joints.append((t0 + msg.stamp_ns, np.asarray(msg.position_rad)))
            elif len(parts) != 3 or parts[0] != "camera" or not isinstance(msg, RawImage):
                continue
            elif parts[2] == "rgb":
                rgb[parts[1]] = rgb_pixels(msg)
            elif parts[2] == "depth" and parts[1] in out:
                out[parts[1]].append((t0 + msg.stamp_ns, msg, rgb.get(parts[1])))
        t0 += int(seconds * 1e9) + 1
    return out, joints


def warm_up(
    cell: CellConfig, config_dir: Path, only: Collection[str] | None = None, workers: int = 0
) -> float:
    """Drive every core of the cell's services once through its paths; the seconds it took.

    Args:
        cell: The cell.
        config_dir: Folder the cell's relative paths resolve against.
        only: Warm the services of these instance names (default: all).
        workers: Processes to compile in (0: one per CPU this process may use). The
            skeleton trackers, the largest share, compile in one, the other
            services in another; numba writes each cache file whole, so the two
            can share the cache.
    """
    t0 = time.monotonic()
    wanted = [
        (name, svc) for name, svc in cell.services.items() if only is None or name in set(only)
    ]
    missing = _uncached({svc.kind for _, svc in wanted})
    if not missing:
        log.info("warm-up: every kernel of these services is in the cache already")
        return time.monotonic() - t0
    log.info(f"warm-up: {len(missing)} kernels to compile, e.g. {missing[0]}")
    groups = [
        g
        for g in (
            [n for n, svc in wanted if svc.kind == "skeleton"],
            [n for n, svc in wanted if svc.kind != "skeleton"],
        )
        if g
    ]
    workers = workers or len(os.sched_getaffinity(0))
    if workers < 2 or len(groups) < 2:
        _warm(cell, config_dir, [n for n, _ in wanted])
        return time.monotonic() - t0
    with ProcessPoolExecutor(len(groups), mp_context=get_context("spawn")) as pool:
        jobs = [pool.submit(_warm_group, cell, config_dir, g) for g in groups]
        for job in jobs:
            try:
                problems = job.result()
            except Exception as exc:  # a broken worker: its services compile their own
                problems = [f"warm-up process failed: {exc!r}"]
            for problem in problems:
                log.warning("%s", problem)
    return time.monotonic() - t0


class _Problems(logging.Handler):
    """Keeps the warnings of a warm-up process for its parent to log."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _warm_group(cell: CellConfig, config_dir: Path, names: list[str]) -> list[str]:
    """Warm the services ``names`` (in a process of its own); the warnings logged."""
    problems = _Problems()
    log.addHandler(problems)
    log.propagate = False  # the parent logs them, in its own format
    try:
        _warm(cell, config_dir, names)
    finally:
        log.removeHandler(problems)
    return problems.messages


def _warm(cell: CellConfig, config_dir: Path, names: list[str]) -> None:
    """Render the frames the services ``names`` need and drive their cores on them."""
    wanted = [(n, cell.services[n]) for n in names]
    kinds = {svc.kind for _, svc in wanted}
    sim = _cell_sim(cell)
    cameras: dict[str, CameraSpec] = {}
    learn = 2
    learn_fps = float("inf")  # the slowest camera whose tracker learns a background
    facing: CameraSpec | None = None  # the person walks in front of a skeleton camera
    robot: str | None = None  # for a scene of the trackers' cameras when no simulator
    for _, svc in wanted:
        s = svc.settings
        if svc.kind == "skeleton":
            cameras.setdefault(s.camera.name, CameraSpec.of(s.camera))
            learn = max(learn, s.tracker.background.learn_frames)
            learn_fps = min(learn_fps, s.camera.fps)
            facing = facing or CameraSpec.of(s.camera)
            robot = robot or s.robot or None
        elif svc.kind == "arm_tracker":
            for c in s.cameras:
                cameras.setdefault(c.name, CameraSpec.of(c))
            robot = robot or s.robot
    if sim is not None:
        # The simulator's own cameras (their effects) where it has the tracker's camera.
        own = {c.name: c for c in sim.cameras}
        cameras = {n: own.get(n, c) for n, c in cameras.items()}
        if "sim" in kinds or not cameras:
            cameras = {**own, **cameras}
    frames: dict[str, list[Frame]] = {}
    joints: list[tuple[int, np.ndarray]] = []
    # What cannot be warmed is logged, never a reason not to start: a service then
    # compiles what it needs itself (and counts it in its heartbeat).
    try:
        if sim is not None or (cameras and robot is not None):
            base = sim or SimSettings(cameras=tuple(cameras.values()), robot=robot or "")
            cams = list(cameras.values()) or list(base.cameras)
            if cams:
                empty_s = (learn + 2) / learn_fps if learn_fps < float("inf") else 0.3
                # The simulator's own spec of that camera, where it has one.
                walk_to = cameras.get(facing.name) if facing is not None else None
                frames, joints = _frames(base, cams, config_dir, empty_s, walk_to)
            else:  # a simulator without cameras: its controller and kinematics alone
                _frames(base, [], config_dir, 0.3)
    except Exception as exc:  # logged: the services still start
        log.warning("warm-up: the cameras' frames could not be rendered: %s", exc)
    for name, svc in wanted:
        try:
            if svc.kind == "safety_supervisor":
                _warm_safety(svc.settings, config_dir)
            elif svc.kind == "skeleton":
                seen = frames.get(svc.settings.camera.name, [])
                _warm_skeleton(svc.settings, config_dir, seen, joints)
            elif svc.kind == "arm_tracker":
                _warm_arm_tracker(svc.settings, config_dir, frames, joints)
        except Exception as exc:  # logged: the service still starts
            log.warning("warm-up of %s failed, it will compile its own kernels: %s", name, exc)


def _uncached(kinds: set[str]) -> list[str]:
    """The kernels the nodes of ``kinds`` load that are not in the cache yet (all of
    them on a fresh machine, none once a warm-up ran for the current sources)."""
    prefixes: tuple[str, ...] = ()
    for k in sorted(kinds):
        prefixes += node_class_for(k).kernel_modules
    return uncached_kernels(prefixes)


def _warm_safety(s: Any, config_dir: Path) -> None:
    robot = load_robot_config(config_dir / s.robot)
    core = SafetyCore(load_safety_config(config_dir / s.config), robot)
    names = tuple(j.name for j in robot.joints)
    t = 10**18
    for k in range(6):
        stamp = t + k * 33_000_000
        person = Person(
            track_id=1,
            joints=tuple(
                SkeletonJoint(
                    name=n,  # type: ignore[arg-type]
                    position_m=(float(p[0] + 1.5 - 0.03 * k), float(p[1]), float(p[2])),
                )
                for n, p in standing_pose().items()
            ),
        )
        q = (0.01 * k,) * len(names)
        core.step(
            stamp,
            skeletons=Skeletons(stamp_ns=stamp, frame_id="base", people=(person,) if k < 5 else ()),
            joint_state=JointState(stamp_ns=stamp, names=names, position_rad=q),
        )


def _warm_skeleton(
    s: Any, config_dir: Path, frames: list[Frame], joints: list[tuple[int, np.ndarray]]
) -> None:
    from kinematics.arm_geometry import ArmGeometry
    from perception.skeleton.core import SkeletonCore

    if not frames:
        return
    # Every path on the few frames there are: the other hypotheses tried each frame.
    body = msgspec.structs.replace(s.tracker.body, reseed_every_frames=2, reinit_every_frames=3)
    tracker = msgspec.structs.replace(s.tracker, body=body)
    robot = load_robot_config(config_dir / s.robot) if s.robot else None
    arm = ArmGeometry(robot) if robot is not None else None
    core = SkeletonCore(s.camera.depth, s.camera.base_T_depth(), tracker, arm)
    for stamp, q in joints[:1] if robot is not None else []:
        core.joint_state(stamp, q)
    for stamp, msg, _ in frames:
        core.step(stamp, depth_mm(msg), MM, defer_finish=True)  # as the node runs it
        core.finish()
        core.apply_hypotheses(core.try_hypotheses(core.take_hypotheses()))


def _warm_arm_tracker(
    s: Any,
    config_dir: Path,
    frames: dict[str, list[Frame]],
    joints: list[tuple[int, np.ndarray]],
) -> None:
    from kinematics import ArmModel
    from perception.arm_tracker.core import ArmTrackerCore
    from services.arm_tracker.cameras import tracker_camera

    cams = [c for c in s.cameras if any(f[2] is not None for f in frames.get(c.name, []))]
    if not cams:
        return
    arm_model = ArmModel.from_config(load_robot_config(config_dir / s.robot))
    at = ArmTrackerCore(
        arm_model, [tracker_camera(c) for c in cams], np.asarray(s.q_start_rad), s.tracker
    )
    shots = sorted(
        (stamp, c.name, msg, colour)
        for c in cams
        for stamp, msg, colour in frames[c.name][-6:]
        if colour is not None
    )
    fed = 0
    for stamp, name, msg, colour in shots:
        while fed < len(joints) and joints[fed][0] <= stamp:
            at.joint_state(*joints[fed])
            fed += 1
        at.step(name, stamp, colour, depth_m(msg))  # as the node runs it
