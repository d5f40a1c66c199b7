"""Run the arm tracker against the simulator's ground truth (for tests and ``bench``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from bus.messages import JointState, RawImage, TruthPoints
from services.arm_tracker.core import ArmTrackerCore
from sim.controller import ControllerSettings
from sim.engine import CellSim, run
from sim.scene import CameraSpec, SimSettings

__all__ = ["TrackerRun", "run_tracker_on_sim", "sim_with_camera", "tracker_for"]

Array = NDArray[np.float64]


@dataclass
class TrackerRun:
    """Tool position errors (m) per frame where raw, filtered and fused all exist."""

    raw: list[float] = field(default_factory=list)
    filtered: list[float] = field(default_factory=list)
    fused: list[float] = field(default_factory=list)
    flags: list[tuple[int, bool]] = field(default_factory=list)
    frames: int = 0

    def rms(self, which: str) -> float:
        """RMS of ``raw``, ``filtered`` or ``fused``."""
        v = np.asarray(getattr(self, which))
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")


def tracker_for(sim: CellSim, cam: CameraSpec) -> ArmTrackerCore:
    """An arm tracker calibrated exactly for ``cam`` of ``sim``, starting at the home pose."""
    return ArmTrackerCore(
        sim.arm,
        cam.depth,
        cam.rgb,
        cam.rgb_from_depth().matrix(),
        cam.base_T_depth(),
        np.asarray(sim.settings.q_home_rad),
    )


def sim_with_camera(
    config_dir: Path,
    cam_eye: tuple[float, float, float],
    cam_at: tuple[float, float, float],
    effects: Literal["ideal", "realistic"] = "realistic",
    seed: int = 0,
) -> tuple[CellSim, CameraSpec]:
    """The pick-and-place cycle seen by one camera named ``cam`` (no supervisor needed)."""
    cam = CameraSpec(name="cam", look_from_m=cam_eye, look_at_m=cam_at, effects=effects)
    settings = SimSettings(
        seed=seed, controller=ControllerSettings(require_override=False), cameras=(cam,)
    )
    return CellSim(settings, config_dir), cam


def _interpolate(stamps: Array, qs: list[Array], t: int) -> Array:
    i = int(np.clip(np.searchsorted(stamps, t), 1, len(stamps) - 1))
    w = (t - stamps[i - 1]) / max(stamps[i] - stamps[i - 1], 1)
    q: Array = qs[i - 1] * (1 - w) + qs[i] * w
    return q


def run_tracker_on_sim(
    config_dir: Path,
    cam_eye: tuple[float, float, float],
    cam_at: tuple[float, float, float],
    seconds: float,
    bump_at_s: float | None = None,
    seed: int = 0,
) -> TrackerRun:
    """Simulate the pick-and-place cycle seen by one realistic camera and track the arm.

    Args:
        config_dir: Folder of the robot configs.
        cam_eye: Camera position (base frame).
        cam_at: Point it looks at.
        seconds: Cell time.
        bump_at_s: From this time the tracker's camera calibration is 3 cm off in x
            (a bumped camera).
        seed: Simulator seed.
    """
    sim, cam = sim_with_camera(config_dir, cam_eye, cam_at, seed=seed)
    frames: dict[int, dict[str, object]] = {}
    stamps_l: list[int] = []
    qs: list[Array] = []
    for o in run(sim, seconds) or []:
        if isinstance(o.msg, RawImage | TruthPoints) and o.stream.startswith(
            ("camera/cam/", "sim/truth/markers")
        ):
            frames.setdefault(o.msg.stamp_ns, {})[o.stream.rsplit("/", 1)[1]] = o.msg
        elif o.stream == "robot/joint_state" and isinstance(o.msg, JointState):
            stamps_l.append(o.msg.stamp_ns)
            qs.append(np.array(o.msg.position_rad))
    base_T_depth = cam.base_T_depth()
    core = tracker_for(sim, cam)
    stamps = np.asarray(stamps_l)
    out = TrackerRun()
    for stamp in sorted(frames):
        f = frames[stamp]
        if not {"depth", "rgb", "markers"} <= set(f):
            continue
        if bump_at_s is not None and stamp >= bump_at_s * 1e9:
            core.base_T_depth = base_T_depth.copy()
            core.base_T_depth[:3, 3] += [0.03, 0.0, 0.0]
        depth_msg, rgb_msg, truth = f["depth"], f["rgb"], f["markers"]
        assert isinstance(depth_msg, RawImage) and isinstance(rgb_msg, RawImage)
        assert isinstance(truth, TruthPoints)
        d = np.frombuffer(depth_msg.data, "<u2").reshape(480, 640) / 1000.0
        rgb = np.frombuffer(rgb_msg.data, np.uint8).reshape(480, 640, 3)
        est = core.step(stamp, rgb, d, _interpolate(stamps, qs, stamp))
        out.frames += 1
        tool = core.pose_from_points.tool_pose(np.array(truth.positions_m))[:3, 3]
        poses = (est.raw_tool_pose, est.tool_pose, est.fused_tool_pose)
        if all(p is not None for p in poses):
            for name, p in zip(("raw", "filtered", "fused"), poses, strict=True):
                assert p is not None
                getattr(out, name).append(float(np.linalg.norm(p[:3, 3] - tool)))
        out.flags.append((stamp, est.disagreement))
    return out
