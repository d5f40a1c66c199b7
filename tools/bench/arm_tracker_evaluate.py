"""Run the arm tracker against the simulator's ground truth (for tests and ``bench``).

The scenario is the pick-and-place cycle seen by realistic cameras (depth noise,
dropouts, flying pixels), with the arm's mechanics on (gravity sag, backlash,
servo lag, encoder quantisation: the encoders are not the truth), each camera's
calibration slightly wrong (as a real calibration leaves it), and optionally one
camera's lens covered for a while.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from bus.messages import JointState, RawImage, TruthPoints
from kinematics import ThreePointPose
from perception.arm_tracker.core import ArmTrackerCore, ArmTrackerSettings
from perception.arm_tracker.markers import MarkerMeasurement, combine_measurements
from sensors.camera_frames import depth_m, rgb_pixels
from services.arm_tracker.cameras import tracker_camera
from sim.controller import ControllerSettings, RobotEffects
from sim.engine import CellSim
from sim.run import run
from sim.scene import CameraSpec, SimSettings

__all__ = [
    "REALISTIC_MECHANICS",
    "TrackerRun",
    "TrackerScenario",
    "collect_streams",
    "run_tracker_on_sim",
    "sim_with_cameras",
    "tracker_for",
]

Array = NDArray[np.float64]

#: Mechanics of a small industrial arm: what the motor encoders do not see.
REALISTIC_MECHANICS = RobotEffects(
    servo_lag_s=0.01,
    gravity_compliance_rad_per_nm=2e-5,
    backlash_rad=3e-4,
    encoder_resolution_rad=1e-5,
)

View = tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class TrackerScenario:
    """What to simulate.

    Attributes:
        views: Each camera's (position, look-at point), base frame, m.
        seconds: Cell time.
        occluded: ``(camera index, start_s, end_s)``: that lens covered meanwhile.
        calibration_error: Each camera's calibration is off by this (m, rad), in a
            random direction per camera.
        bump_at_s: From this time camera 0's calibration is 3 cm off in x (a bump).
        mechanics: The arm's mechanical effects.
        seed: Simulator and perturbation seed.
        targets: What the tool carries and the tracker tracks.
        encoder_referee: Whether the encoders referee the per-point filters.
    """

    views: tuple[View, ...]
    seconds: float
    occluded: tuple[int, float, float] | None = None
    calibration_error: tuple[float, float] = (0.003, np.radians(0.15))
    bump_at_s: float | None = None
    mechanics: RobotEffects = REALISTIC_MECHANICS
    seed: int = 0
    targets: Literal["colour_markers", "aruco_plate"] = "colour_markers"
    encoder_referee: bool = True


@dataclass
class TrackerRun:
    """Tool position errors (m) per frame time where raw, filtered and fused all exist.

    ``steps`` holds, per frame time within 0.5 s of an occlusion boundary, the jump of
    the fused estimate's correction to the encoders divided by the standard deviation
    the EKF claimed along it just before.
    """

    raw: list[float] = field(default_factory=list)
    filtered: list[float] = field(default_factory=list)
    fused: list[float] = field(default_factory=list)
    encoders: list[float] = field(default_factory=list)
    fused_all: list[tuple[int, float]] = field(default_factory=list)
    flags: list[tuple[int, bool]] = field(default_factory=list)
    steps: list[float] = field(default_factory=list)
    accepted: list[tuple[int, str, int]] = field(default_factory=list)
    frames: int = 0
    resets: int = 0

    def rms(self, which: str) -> float:
        """RMS of ``raw``, ``filtered``, ``fused`` or ``encoders``."""
        v = np.asarray(getattr(self, which))
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")

    def max_step_sigma(self) -> float:
        """The largest step at an occlusion boundary, in sigmas (NaN without one)."""
        return max(self.steps) if self.steps else float("nan")


def tracker_for(sim: CellSim, cams: list[CameraSpec] | CameraSpec) -> ArmTrackerCore:
    """An arm tracker calibrated exactly for ``cams`` of ``sim``, starting at home."""
    specs = [cams] if isinstance(cams, CameraSpec) else cams
    return ArmTrackerCore(
        sim.arm, [tracker_camera(c) for c in specs], np.asarray(sim.settings.q_home_rad)
    )


def sim_with_cameras(
    config_dir: Path,
    views: tuple[View, ...],
    effects: Literal["ideal", "realistic"] = "realistic",
    seed: int = 0,
    occluded: tuple[int, float, float] | None = None,
    mechanics: RobotEffects | None = None,
    targets: Literal["colour_markers", "aruco_plate"] = "colour_markers",
) -> tuple[CellSim, list[CameraSpec]]:
    """The pick-and-place cycle seen by cameras ``cam0``, ``cam1``, ... (no supervisor)."""
    cams = [
        CameraSpec(
            name=f"cam{i}",
            look_from_m=eye,
            look_at_m=at,
            effects=effects,
            occluded_s=((occluded[1], occluded[2]),) if occluded and occluded[0] == i else (),
        )
        for i, (eye, at) in enumerate(views)
    ]
    settings = SimSettings(
        seed=seed,
        controller=ControllerSettings(require_override=False),
        cameras=tuple(cams),
        robot_effects=mechanics or RobotEffects(),
        tool_targets=(targets,),
    )
    return CellSim(settings, config_dir), cams


def _rotation(axis: Array, angle_rad: float) -> Array:
    """Rodrigues: the rotation by ``angle_rad`` about the unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    r: Array = np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * k @ k
    return r


def _perturbed(base_T_depth: Array, error: tuple[float, float], rng: np.random.Generator) -> Array:
    """``base_T_depth`` moved by ``error[0]`` m and turned by ``error[1]`` rad, at random."""
    t = base_T_depth.copy()
    d, axis = rng.normal(size=3), rng.normal(size=3)
    t[:3, 3] += d / np.linalg.norm(d) * error[0]
    t[:3, :3] = _rotation(axis / np.linalg.norm(axis), error[1]) @ t[:3, :3]
    return t


def collect_streams(
    sim: CellSim, seconds: float
) -> tuple[dict[int, dict[str, object]], list[tuple[int, Array]]]:
    """Run ``sim`` for ``seconds``: camera frames and truth by stamp and stream, and the
    encoders' ``(stamp_ns, q_rad)``."""
    frames: dict[int, dict[str, object]] = {}
    encoders: list[tuple[int, Array]] = []
    for o in run(sim, seconds) or []:
        if isinstance(o.msg, RawImage | TruthPoints) and o.stream.startswith(
            ("camera/", "sim/truth/markers")
        ):
            frames.setdefault(o.msg.stamp_ns, {})[o.stream] = o.msg
        elif o.stream == "robot/joint_state" and isinstance(o.msg, JointState):
            encoders.append((o.msg.stamp_ns, np.array(o.msg.position_rad)))
    return frames, encoders


def run_tracker_on_sim(config_dir: Path, scenario: TrackerScenario) -> TrackerRun:
    """Simulate ``scenario`` and track the arm; errors against the simulator's truth."""
    sim, cams = sim_with_cameras(
        config_dir,
        scenario.views,
        seed=scenario.seed,
        occluded=scenario.occluded,
        mechanics=scenario.mechanics,
        targets=scenario.targets,
    )
    rng = np.random.default_rng(scenario.seed + 1000)
    calibrated = [_perturbed(c.base_T_depth(), scenario.calibration_error, rng) for c in cams]
    core = ArmTrackerCore(
        sim.arm,
        [tracker_camera(c, t) for c, t in zip(cams, calibrated, strict=True)],
        np.asarray(sim.settings.q_home_rad),
        ArmTrackerSettings(targets=scenario.targets, encoder_referee=scenario.encoder_referee),
    )
    # The truth is the coloured markers' positions (published whatever the tool carries).
    assert sim.arm.config.markers is not None
    truth_pose = ThreePointPose(sim.arm.config.markers)
    frames, encoders = collect_streams(sim, scenario.seconds)
    boundaries = [] if scenario.occluded is None else [s * 1e9 for s in scenario.occluded[1:]]
    out = TrackerRun()
    enc_i = 0
    last: tuple[Array, Array] | None = None  # the previous correction and its covariance
    for stamp in sorted(frames):
        f = frames[stamp]
        truth = f.get("sim/truth/markers")
        if not isinstance(truth, TruthPoints):
            continue
        # Encoders up to one period after the exposure have arrived by the time it has.
        while enc_i < len(encoders) and encoders[enc_i][0] <= stamp + 8_000_000:
            core.joint_state(*encoders[enc_i])
            enc_i += 1
        if scenario.bump_at_s is not None and stamp >= scenario.bump_at_s * 1e9:
            bumped = calibrated[0].copy()
            bumped[:3, 3] += [0.03, 0.0, 0.0]
            core.cameras["cam0"] = tracker_camera(cams[0], bumped)
        measured: list[MarkerMeasurement] = []
        est = None
        flagged = False
        for cam in cams:
            depth_msg = f.get(f"camera/{cam.name}/depth")
            rgb_msg = f.get(f"camera/{cam.name}/rgb")
            if not isinstance(depth_msg, RawImage) or not isinstance(rgb_msg, RawImage):
                continue
            d = depth_m(depth_msg)
            rgb = rgb_pixels(rgb_msg)
            meas = core.measure(cam.name, rgb, d)
            measured.append(meas)
            e = core.step_points(cam.name, stamp, meas.points_m, meas.covariances_m2, meas.valid)
            if e is not None:
                est, flagged = e, flagged or e.disagreement
                out.accepted.append((stamp, cam.name, e.fused.accepted if e.fused else 0))
        if est is None:
            continue
        out.frames += 1
        out.flags.append((stamp, flagged))
        tool = truth_pose.tool_pose(np.array(truth.positions_m))[:3, 3]
        raw = combine_measurements(measured)
        raw_pose = core.pose_from_points.tool_pose(raw.points_m) if raw.valid.all() else None
        q_enc = core.encoders_at(stamp)
        fused = est.fused
        if fused is not None and q_enc is not None:
            err = float(np.linalg.norm(fused.tool_pose[:3, 3] - tool))
            out.fused_all.append((stamp, err))
            correction = fused.tool_pose[:3, 3] - core.arm.fk(q_enc)[:3, 3]
            near = any(abs(stamp - b) <= 0.5e9 for b in boundaries)
            if last is not None and near:
                jump = correction - last[0]
                size = float(np.linalg.norm(jump))
                if size > 0:
                    u = jump / size
                    out.steps.append(size / float(np.sqrt(u @ last[1] @ u)))
            last = (correction, fused.tool_position_covariance)
        poses = (raw_pose, est.tool_pose, None if fused is None else fused.tool_pose)
        if all(p is not None for p in poses) and q_enc is not None:
            for name, p in zip(("raw", "filtered", "fused"), poses, strict=True):
                assert p is not None
                getattr(out, name).append(float(np.linalg.norm(p[:3, 3] - tool)))
            out.encoders.append(float(np.linalg.norm(core.arm.fk(q_enc)[:3, 3] - tool)))
    out.resets = core.ekf.resets
    return out
