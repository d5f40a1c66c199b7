"""Camera <-> robot base from the arm's markers seen at the robot's joint states
([HRI-3D] section 3.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from bus.messages import CameraInfo, JointState, Message, RawImage
from kinematics.model import ArmModel
from sensors.calibration.frames import depth_m, rgb_image
from sensors.calibration.rigid import affine_fit, ransac_rigid_fit
from sensors.pinhole import Intrinsics
from services.calibration.procedures.procedure import (
    KnownIntrinsics,
    RobotFrames,
    Solution,
    check_size,
    pose_text,
)

__all__ = [
    "CameraRobotProcedure",
    "MarkerObservation",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MarkerObservation:
    """One marker centre measured in the depth camera frame at a frame's stamp."""

    stamp_ns: int
    marker: int
    p_camera_m: Array


class CameraRobotProcedure(RobotFrames):
    """Camera <-> robot base from the tool's markers: seen in RGB-D frames, known from the
    joint states through forward kinematics. Rigid + RANSAC and [HRI-3D]'s affine fit (eqs. 9-12).

    Args:
        camera: Camera name.
        arm: The robot; its config's ``[markers]`` are the points.
        marker_radius_m: Marker sphere radius.
        rgb_T_depth: Registration of the colour and depth cameras (a registration
            calibration's result; identity for a depth stream aligned to the colour one).
        k_depth: Depth intrinsics (else from ``camera_info``).
        k_rgb: Colour intrinsics (else from ``rgb_camera_info``).
        threshold_m: RANSAC inlier threshold.
        max_joint_speed_rad_s: Frames while a joint moves faster are left out.
        still_window_s: ... within this time of the frame's stamp.
        max_pair_gap_s: A colour and a depth frame further apart are not one frame.
    """

    kind = "camera-robot"

    def __init__(
        self,
        camera: str,
        arm: ArmModel,
        marker_radius_m: float,
        rgb_T_depth: Array | None = None,
        k_depth: Intrinsics | None = None,
        k_rgb: Intrinsics | None = None,
        threshold_m: float = 0.01,
        max_joint_speed_rad_s: float = 0.05,
        still_window_s: float = 0.1,
        max_pair_gap_s: float = 0.02,
    ) -> None:
        super().__init__(camera, arm, max_joint_speed_rad_s, still_window_s)
        m = arm.config.markers
        if m is None:
            raise CalibrationError(
                f"robot config {arm.config.name}:markers: none; the procedure needs the "
                "markers' positions on the tool"
            )
        self.tool_markers = np.array([m.p1_m, m.p2_m, m.p3_m])
        self.radius = marker_radius_m
        self.rgb_T_depth = np.eye(4) if rgb_T_depth is None else np.asarray(rgb_T_depth)
        self.k_depth = KnownIntrinsics(self.stream("camera_info"), k_depth)
        self.k_rgb = KnownIntrinsics(self.stream("rgb_camera_info"), k_rgb)
        self.threshold_m = threshold_m
        self.max_pair_gap_ns = int(max_pair_gap_s * 1e9)
        self._pending: dict[str, list[RawImage]] = {"rgb": [], "depth": []}
        self._waiting: list[tuple[RawImage, RawImage]] = []
        self.frames = 0
        self.observations: list[MarkerObservation] = []

    def inputs(self) -> dict[str, type[Message]]:
        return {
            self.stream("rgb"): RawImage,
            self.stream("depth"): RawImage,
            self.stream("camera_info"): CameraInfo,
            self.stream("rgb_camera_info"): CameraInfo,
            "robot/joint_state": JointState,
        }

    def _add(self, stream: str, msg: Message) -> None:
        if isinstance(msg, JointState):
            self.track.add(msg)
        elif isinstance(msg, CameraInfo):
            (self.k_rgb if stream.endswith("rgb_camera_info") else self.k_depth).update(msg)
            self._drain()
        elif isinstance(msg, RawImage):
            which = "depth" if stream.endswith("/depth") else "rgb"
            other = self._pending["rgb" if which == "depth" else "depth"]
            match = min(other, key=lambda m: abs(m.stamp_ns - msg.stamp_ns), default=None)
            if match is not None and abs(match.stamp_ns - msg.stamp_ns) <= self.max_pair_gap_ns:
                other.remove(match)
                rgb, depth = (msg, match) if which == "rgb" else (match, msg)
                self._waiting.append((rgb, depth))
                del self._waiting[:-8]
                self._drain()
            else:
                mine = self._pending[which]
                mine.append(msg)
                del mine[:-4]  # a frame whose partner never comes is not kept forever

    def _drain(self) -> None:
        # A frame can come before its camera_info: measure it once both are known.
        if self._waiting and self.k_depth.known and self.k_rgb.known:
            for rgb, depth in self._waiting:
                self._measure(rgb, depth)
            self._waiting.clear()

    def _measure(self, rgb: RawImage, depth: RawImage) -> None:
        from services.calibration.markers import marker_centres

        k_depth, k_rgb = self.k_depth.get(), self.k_rgb.get()
        check_size(self.stream("depth"), (depth.width, depth.height), k_depth)
        check_size(self.stream("rgb"), (rgb.width, rgb.height), k_rgb)
        self.frames += 1
        centres = marker_centres(
            rgb_image(rgb, self.stream("rgb")),
            depth_m(depth, self.stream("depth")),
            k_depth,
            k_rgb,
            self.rgb_T_depth,
            self.radius,
        )
        seen = [(i, c) for i, c in enumerate(centres) if c is not None]
        if not seen:
            self.counts.reject("no marker seen")
        for i, c in seen:
            self.observations.append(MarkerObservation(depth.stamp_ns, i, c))

    def samples(self) -> int:
        return len(self.observations)

    def point_pairs(self) -> tuple[Array, Array, list[MarkerObservation]]:
        """(camera points, base points, their observations) of the still frames."""
        cam, base, used = [], [], []
        by_stamp: dict[int, list[MarkerObservation]] = {}
        for ob in self.observations:
            by_stamp.setdefault(ob.stamp_ns, []).append(ob)
        for stamp, obs in by_stamp.items():
            q = self.joints_at(stamp)
            if q is None:
                continue
            tool = self.arm.fk(q, "tool")
            markers = self.tool_markers @ tool[:3, :3].T + tool[:3, 3]
            for ob in obs:
                cam.append(ob.p_camera_m)
                base.append(markers[ob.marker])
                used.append(ob)
        return np.array(cam).reshape(-1, 3), np.array(base).reshape(-1, 3), used

    def solve(self) -> Solution:
        self.require("robot/joint_state", self.stream("rgb"), self.stream("depth"))
        if self.frames == 0:
            raise CalibrationError(
                f"{self.stream('rgb')} and {self.stream('depth')}: no colour and depth frames "
                "close enough in time to pair"
            )
        cam, base, _ = self.point_pairs()
        if len(cam) < 4:
            raise CalibrationError(
                f"{len(cam)} marker points from still robot poses ({self.frames} frames, "
                f"{len(self.observations)} markers seen); need at least 4"
            )
        rigid = ransac_rigid_fit(cam, base, threshold_m=self.threshold_m)
        out: dict[str, object] = {
            "base_T_camera": rigid.matrix.tolist(),
            "camera_frame": f"{self.camera}_depth",
            "rigid_rms_m": rigid.rms_m,
            "inliers": int(rigid.inliers.sum()),
            "points": len(cam),
            "rigid_residuals_m": rigid.residuals_m.tolist(),
        }
        report = [
            f"camera-robot from {len(cam)} marker points ({self.frames} frames): rigid (RANSAC) "
            f"{int(rigid.inliers.sum())}/{len(cam)} inliers, RMS {rigid.rms_m * 1000:.2f} mm",
            f"  depth camera at {pose_text(rigid.matrix)} in the base frame",
        ]
        try:
            aff = affine_fit(cam, base)
            rms = float(np.sqrt(np.mean(aff.residuals_m**2)))
            out |= {
                "affine_M": aff.matrix.tolist(),
                "affine_rms_m": rms,
                "affine_orthonormality_error": aff.orthonormality_error,
            }
            report.append(
                f"  affine ([HRI-3D] eqs. 9-12): RMS {rms * 1000:.2f} mm, |M^T M - I| = "
                f"{aff.orthonormality_error:.4f} (0 for a rotation)"
            )
            if aff.orthonormality_error > 0.01:
                report.append("  warning: the affine fit is far from a rotation; use the rigid fit")
        except CalibrationError as exc:
            report.append(f"  affine ([HRI-3D] eqs. 9-12): not computed: {exc.problem}")
        return Solution(self.kind, out, report + self.counts.lines("frames"))
