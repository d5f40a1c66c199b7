"""Arm tracker node: camera frames and joint states in, ``tracking/arm`` out.

Inputs: ``camera/<name>/rgb`` and ``camera/<name>/depth`` of every configured camera
(paired by stamp), and ``robot/joint_state``. Output: one :class:`ArmEstimate` per
paired frame. Frames of the wrong size or encoding are rejected, counted and
logged; a camera silent for ``camera_timeout_s`` makes the heartbeat degraded.
"""

from __future__ import annotations

import time
from typing import Any

import msgspec
import numpy as np

from bus import BaseBus, CalibrationError
from bus.messages import ArmEstimate, JointState, Message, RawImage
from kinematics import ArmModel, KinematicsError, load_robot_config
from kinematics.transforms import matrix_to_quaternion_xyzw
from perception.arm_tracker.core import ArmTrackerCore, ArmTrackerSettings, TrackerEstimate
from sensors.camera import CameraMount
from sensors.camera_frames import depth_m, rgb_pixels
from services.arm_tracker.cameras import CameraCalibration, tracker_camera_from_files
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["ArmTrackerNode", "ArmTrackerServiceSettings"]


class ArmTrackerServiceSettings(
    msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True
):
    """``[services.<name>]`` of kind ``arm_tracker``.

    Attributes:
        robot: Robot description file (relative to the cell config).
        cameras: The cameras as calibrated: the same tables as the simulator's
            cameras (name, pose or look_from/look_at, intrinsics, rgb_T_depth).
        q_start_rad: Joints to start the IK branch choice from.
        calibration: Per camera, the files ``hricell calibrate`` wrote (they replace
            the table's placement and intrinsics).
        tracker: Tracker and EKF settings.
        camera_timeout_s: A camera silent this long makes the service degraded.
        pair_tolerance_s: A colour and a depth frame of one camera whose stamps differ
            by less than this are one frame (Kinect v1 registers them; a RealSense
            without hardware sync stamps each stream on its own).
    """

    cameras: tuple[CameraMount, ...]
    robot: str = "robots/lrmate200ib_opw.toml"
    q_start_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, -1.5707963267948966, 0.0)
    calibration: tuple[CameraCalibration, ...] = ()
    tracker: ArmTrackerSettings = ArmTrackerSettings()
    camera_timeout_s: float = 1.0
    pair_tolerance_s: float = 0.017


#: Beyond this Jacobian condition number the vision joints' covariance is not given.
MAX_CONDITION = 1e4


def _joint_covariance(core: ArmTrackerCore, est: TrackerEstimate) -> tuple[float, ...]:
    """``J^-1 S J^-T``: the pose covariance carried to the joints (6-joint arms)."""
    if est.q_rad is None or est.tool_covariance is None or core.arm.dof != 6:
        return ()
    jac = core.arm.jacobian(est.q_rad)
    if np.linalg.cond(jac) > MAX_CONDITION:
        return ()
    j_inv = np.linalg.inv(jac)
    cov = j_inv @ est.tool_covariance @ j_inv.T
    return tuple((0.5 * (cov + cov.T)).ravel().tolist())


def estimate_message(est: TrackerEstimate, core: ArmTrackerCore) -> ArmEstimate:
    """The bus message for one tracker result."""
    fused = est.fused
    common: dict[str, Any] = {
        "stamp_ns": est.stamp_ns,
        "frame_id": "base",
        "camera": est.camera,
        "markers_seen": int(np.isfinite(est.raw_points_m).all(axis=1).sum()),
        "markers_lost": int(est.lost.sum()),
        "disagreement": est.disagreement,
        "rejected_total": int(core.bank.rejected.sum() + core.ekf.rejected_total),
        "vision_q_rad": () if est.q_rad is None else tuple(est.q_rad.tolist()),
        "vision_tool_covariance": ()
        if est.tool_covariance is None or est.q_rad is None
        else tuple(est.tool_covariance.ravel().tolist()),
        "vision_q_covariance_rad2": _joint_covariance(core, est),
    }
    if fused is not None:
        tool = fused.tool_pose
        cam = core._index[est.camera]
        return ArmEstimate(
            source="fused",
            q_rad=tuple(fused.q_rad.tolist()),
            q_covariance_rad2=tuple(fused.q_covariance.ravel().tolist()),
            tool_position_m=tuple(tool[:3, 3].tolist()),  # type: ignore[arg-type]
            tool_position_covariance_m2=tuple(fused.tool_position_covariance.ravel().tolist()),
            tool_quaternion_xyzw=matrix_to_quaternion_xyzw(tool[:3, :3]),
            camera_offset_m=tuple(fused.offsets_m[cam].tolist()),  # type: ignore[arg-type]
            **common,
        )
    if est.tool_pose is not None and est.q_rad is not None and est.tool_covariance is not None:
        tool = est.tool_pose
        return ArmEstimate(
            source="vision",
            q_rad=tuple(est.q_rad.tolist()),
            tool_position_m=tuple(tool[:3, 3].tolist()),  # type: ignore[arg-type]
            tool_position_covariance_m2=tuple(est.tool_covariance[:3, :3].ravel().tolist()),
            tool_quaternion_xyzw=matrix_to_quaternion_xyzw(tool[:3, :3]),
            **common,
        )
    return ArmEstimate(source="none", **common)


class ArmTrackerNode(Node):
    """Runs :class:`ArmTrackerCore` on the bus."""

    kernel_modules = ("perception.arm_tracker.", "kinematics.")

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: ArmTrackerServiceSettings = ctx.settings
        arm = ArmModel.from_config(load_robot_config(ctx.resolve(self.settings.robot)))
        files = {f.camera: f for f in self.settings.calibration}
        unknown = set(files) - {c.name for c in self.settings.cameras}
        if unknown:
            raise CalibrationError(f"calibration: no camera called {', '.join(sorted(unknown))}")
        cameras = [
            tracker_camera_from_files(c, files.get(c.name), ctx.resolve)
            for c in self.settings.cameras
        ]
        self.core = ArmTrackerCore(
            arm, cameras, np.asarray(self.settings.q_start_rad, dtype=float), self.settings.tracker
        )
        self._out = bus.key("tracking/arm")
        self._joint_key = bus.key("robot/joint_state")
        self._frame_keys: dict[str, tuple[str, str]] = {}
        for c in self.settings.cameras:
            self._frame_keys[bus.key(f"camera/{c.name}/rgb")] = (c.name, "rgb")
            self._frame_keys[bus.key(f"camera/{c.name}/depth")] = (c.name, "depth")
        self._pending: dict[str, dict[str, RawImage]] = {c.name: {} for c in self.settings.cameras}
        self._last_frame_ns: dict[str, int | None] = {c.name: None for c in self.settings.cameras}
        self._pair_tolerance_ns = int(self.settings.pair_tolerance_s * 1e9)
        self.published = 0
        self.rejected: dict[str, int] = {}

    def inputs(self) -> dict[str, type[Message]]:
        keys: dict[str, type[Message]] = {k: RawImage for k in self._frame_keys}
        keys[self._joint_key] = JointState
        return keys

    def queue_depths(self) -> dict[str, int]:
        # Only each camera's newest rgb and depth: a busy tracker skips stale frames
        # (the pair it works on is the newest) instead of working through a backlog.
        return dict.fromkeys(self._frame_keys, 1)

    def _reject(self, key: str, problem: str) -> None:
        self.rejected[key] = self.rejected.get(key, 0) + 1
        if self.rejected[key] == 1 or self.rejected[key] % 100 == 0:
            self.log.warning(f"{key}: {problem} ({self.rejected[key]} rejected)")

    def on_message(self, key: str, msg: Message) -> Outputs:
        if isinstance(msg, JointState):
            try:
                self.core.joint_state(msg.stamp_ns, np.asarray(msg.position_rad))
            except KinematicsError as exc:
                self._reject(key, str(exc))
            return ()
        assert isinstance(msg, RawImage)
        camera, which = self._frame_keys[key]
        spec = next(c for c in self.settings.cameras if c.name == camera)
        k = spec.rgb if which == "rgb" else spec.depth
        encoding = "rgb8" if which == "rgb" else "16UC1"
        if (msg.width, msg.height, msg.encoding) != (k.width, k.height, encoding):
            self._reject(
                key,
                f"image {msg.width}x{msg.height} {msg.encoding}, expected "
                f"{k.width}x{k.height} {encoding}",
            )
            return ()
        pending = self._pending[camera]
        pending[which] = msg
        other = pending.get("depth" if which == "rgb" else "rgb")
        if other is None or abs(other.stamp_ns - msg.stamp_ns) > self._pair_tolerance_ns:
            return ()
        rgb_msg, depth_msg = pending.pop("rgb"), pending.pop("depth")
        self._last_frame_ns[camera] = time.monotonic_ns()
        rgb = rgb_pixels(rgb_msg)
        depth = depth_m(depth_msg, self.core.cameras[camera].depth_shift_m)
        est = self.core.step(camera, depth_msg.stamp_ns, rgb, depth)
        if est is None:
            self._reject(key, "frame too far out of order")
            return ()
        self.published += 1
        return [(self._out, estimate_message(est, self.core))]

    def status(self) -> tuple[str, str]:
        now = time.monotonic_ns()
        if self.published == 0:
            waiting = [n for n, t in self._last_frame_ns.items() if t is None]
            if waiting:
                return "starting", f"waiting for the first frames from {', '.join(waiting)}"
            return "starting", "waiting for the first estimate"
        silent = [
            name
            for name, t in self._last_frame_ns.items()
            if t is None or now - t > self.settings.camera_timeout_s * 1e9
        ]
        if silent:
            return "degraded", f"no frames from {', '.join(silent)}"
        return "ok", f"{self.published} estimates"
