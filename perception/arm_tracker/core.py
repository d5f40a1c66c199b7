"""Arm tracker core: markers in each camera -> filtered points -> tool pose -> joints,
and the joint-space EKF with the encoders.

Per camera frame: find the three coloured markers, measure them in 3D with their
depth-error covariances, fuse each into its own constant-velocity Kalman filter
([HRI-3D] eqs. 13-17; innovations outside a chi-square gate are rejected and
counted: [HRI-3D] Fig. 8's wrong depths), build the tool pose and its 6x6
covariance from the three filtered points ([KINECT-ERR]), and solve the joints by
closed-form IK nearest the last estimate. A point without an accepted
measurement for ``lost_after_s`` is lost: no pose is reported rather than an
extrapolation. Several cameras feed the same filters, each measurement weighted
by its own covariance ([LCNS-VIO]'s loose fusion), so when one camera is hidden
the others carry on.

With the controller's joint states the tracker also runs the joint-space EKF
(:mod:`perception.arm_tracker.joint_ekf`): the encoders predict, every camera's
markers correct, and it estimates the joints' residuals and each camera's offset.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics import (
    ArmModel,
    ClosedFormIK,
    DegeneratePointsError,
    JointHistory,
    KalmanBank,
    KinematicsError,
    ThreePointPose,
)
from kinematics.transforms import apply_transform, invert_transform
from perception.arm_tracker.aruco_target import ArucoPlateFinder, measure_plate
from perception.arm_tracker.joint_ekf import EkfSettings, FusedEstimate, JointSpaceEKF
from perception.arm_tracker.markers import MarkerMeasurement, find_marker_blobs, measure_markers
from sensors.pinhole import Intrinsics, project

__all__ = ["ArmTrackerCore", "ArmTrackerSettings", "TrackerCamera", "TrackerEstimate"]

Array = NDArray[np.float64]

#: After this many frames without a marker its window is abandoned for the whole image.
WHOLE_IMAGE_AFTER = 3
#: ... and then searched for in the whole image once in this many frames.
WHOLE_IMAGE_EVERY = 2
#: A prediction that means "do not search this frame".
SKIP = (float("nan"), float("nan"), -1)


class ArmTrackerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Tracker settings.

    Attributes:
        marker_radius_m: Marker sphere radius.
        sigma_accel_m_s2: Marker acceleration noise of the per-point filters (the
            tool reaches ~10 m/s² at the arm's joint acceleration limits).
        lost_after_s: Time without data before a point is lost.
        adopt_after_n: Gated-out measurements that agree with each other (a candidate)
            before they can replace a point's filter, and then only with a referee:
            the encoders' prediction backs them and not the filter, or two cameras
            agree on them while none confirmed the filter.
        adopt_after_s: With no referee (no encoders, one camera), how long a candidate
            must last before it replaces the filter: longer than ``lost_after_s``, so
            the point is reported lost before a jump nothing confirms is taken.
        encoder_referee: Whether the encoders referee the per-point filters (off: the
            filters are vision only in their choices too, the cameras referee each
            other).
        encoder_referee_sigma_m: Std of the encoders' prediction of a marker as a
            camera sees it, beyond the joint-space EKF's own uncertainty of that
            camera's offset (calibration residual, servo lag, the marker's measured
            centre).
        noise_coeff_per_m: Depth noise model (sigma_z = c z^2).
        encoder_max_gap_s: Joint states further than this from a frame are not used.
        max_disorder_s: A frame older than the newest one by more than this is dropped
            (counted); a smaller disorder is taken as simultaneous.
        ekf: The joint-space EKF.
        targets: What to track: the robot config's coloured ``[markers]`` or its
            ``[aruco_plate]`` (three of its corners are then the tracked points).
    """

    marker_radius_m: float = 0.015
    sigma_accel_m_s2: float = 10.0
    lost_after_s: float = 0.5
    adopt_after_n: int = 3
    adopt_after_s: float = 0.6
    encoder_referee: bool = True
    encoder_referee_sigma_m: float = 0.01
    noise_coeff_per_m: float = 1.425e-3
    encoder_max_gap_s: float = 0.05
    max_disorder_s: float = 0.05
    ekf: EkfSettings = EkfSettings()
    targets: Literal["colour_markers", "aruco_plate"] = "colour_markers"


@dataclass(frozen=True)
class TrackerCamera:
    """One calibrated RGB-D camera.

    Attributes:
        name: Camera name (``camera/<name>/...``).
        k_depth: Depth camera intrinsics.
        k_rgb: RGB camera intrinsics.
        rgb_T_depth: RGB <-> depth registration.
        base_T_depth: Depth camera pose in the base frame.
        depth_shift_m: Added to every valid depth reading (a calibrated constant
            offset, e.g. a Kinect v2's iai_kinect2 ``depthShift``), metres.
    """

    name: str
    k_depth: Intrinsics
    k_rgb: Intrinsics
    rgb_T_depth: Array
    base_T_depth: Array
    depth_shift_m: float = 0.0


@dataclass(frozen=True)
class TrackerEstimate:
    """The result after one camera frame.

    Attributes:
        stamp_ns: Frame time.
        camera: Which camera's frame.
        raw_points_m: This frame's measured marker centres (NaN where unseen), (3, 3).
        raw_covariances_m2: Their covariances, (3, 3, 3).
        points_m: Filtered marker centres, (3, 3).
        accepted: Which measurements the filters took.
        lost: Which points are lost.
        raw_tool_pose: Tool pose from this frame's raw points (None if any is missing).
        tool_pose: Tool pose from the filtered points (None if any is lost).
        tool_covariance: Its 6x6 covariance ([x y z rx ry rz], m², rad²).
        q_rad: Joints from IK on ``tool_pose`` (None if lost or unreachable).
        fused: The EKF's estimate (None without encoder data).
        disagreement: A marker of this frame failed the EKF's gate.
    """

    stamp_ns: int
    camera: str
    raw_points_m: Array
    raw_covariances_m2: Array
    points_m: Array
    accepted: NDArray[np.bool_]
    lost: NDArray[np.bool_]
    raw_tool_pose: Array | None
    tool_pose: Array | None
    tool_covariance: Array | None
    q_rad: Array | None
    fused: FusedEstimate | None = None
    disagreement: bool = False


class ArmTrackerCore:
    """Arm tracking from one or more cameras, fused with the encoders when they are known.

    Args:
        arm: The arm model (its config's ``[markers]`` are the tracked points).
        cameras: The calibrated cameras.
        q_start: Joints to start the IK branch choice from, rad.
        settings: Tracker settings.
    """

    def __init__(
        self,
        arm: ArmModel,
        cameras: Sequence[TrackerCamera],
        q_start: Array,
        settings: ArmTrackerSettings | None = None,
    ) -> None:
        self.settings = s = settings or ArmTrackerSettings()
        self.plate: ArucoPlateFinder | None = None
        if s.targets == "aruco_plate":
            if arm.config.aruco_plate is None:
                raise KinematicsError(f"{arm.config.name} has no [aruco_plate] to track")
            self.plate = ArucoPlateFinder(arm.config.aruco_plate)
            markers = arm.config.aruco_plate.as_markers()
        else:
            if arm.config.markers is None:
                raise KinematicsError(f"{arm.config.name} has no [markers] to track")
            markers = arm.config.markers
        if not cameras:
            raise KinematicsError("the arm tracker needs at least one camera")
        self.arm = arm
        self.cameras = {c.name: c for c in cameras}
        self._index = {c.name: i for i, c in enumerate(cameras)}
        self.pose_from_points = ThreePointPose(markers)
        self.ik = ClosedFormIK(arm.config)
        self.bank = KalmanBank(
            3,
            3,
            sigma_accel=s.sigma_accel_m_s2,
            lost_after_s=s.lost_after_s,
            adopt_after_n=s.adopt_after_n,
            adopt_after_s=s.adopt_after_s,
        )
        self.markers_tool = np.array([markers.p1_m, markers.p2_m, markers.p3_m])
        origins = np.array([c.base_T_depth[:3, 3] for c in cameras])
        self.ekf = JointSpaceEKF(arm, self.markers_tool, origins, s.ekf)
        self._encoders = JointHistory(s.encoder_max_gap_s)
        self._last_points: Array | None = None
        self._last_tool = np.eye(4)
        self._misses = {c.name: np.zeros(3, dtype=np.int64) for c in cameras}
        self.q = np.asarray(q_start, dtype=float)
        self.frames_out_of_order = 0
        self._fused_recently = False

    # --- inputs -----------------------------------------------------------------------
    def joint_state(self, stamp_ns: int, q_rad: Array) -> None:
        """Record the controller's measured joints at ``stamp_ns`` (any order is fine)."""
        q = np.asarray(q_rad, dtype=float)
        # Beyond the limits it is not the arm: extrapolating from it would overflow.
        problem = self.arm.config.joints_problem(q)
        if problem is not None:
            raise KinematicsError(f"joint state: {problem}")
        self._encoders.add(stamp_ns, q)  # a late, superseded one is not kept

    def encoders_at(self, stamp_ns: int) -> Array | None:
        """The encoders at ``stamp_ns`` (:meth:`kinematics.JointHistory.at`, within
        ``encoder_max_gap_s``); None if none within that gap."""
        return self._encoders.at(stamp_ns)

    # --- per frame --------------------------------------------------------------------
    def measure(self, camera: str, rgb: NDArray[np.uint8], depth_m: Array) -> MarkerMeasurement:
        """The markers (or the plate's tracked corners) of one camera frame, base frame."""
        cam = self.cameras[camera]
        if self.plate is not None:
            return self._measure_plate(camera, rgb, depth_m)
        blobs = find_marker_blobs(rgb, self._predicted_pixels(camera))
        misses = self._misses[camera]
        # A marker missing for a few frames may have drifted out of its window.
        misses[:] = np.where([b is None for b in blobs], misses + 1, 0)
        return measure_markers(
            blobs,
            depth_m,
            cam.k_depth,
            cam.k_rgb,
            cam.rgb_T_depth,
            cam.base_T_depth,
            self.settings.marker_radius_m,
            self.settings.noise_coeff_per_m,
        )

    def _measure_plate(
        self, camera: str, rgb: NDArray[np.uint8], depth_m: Array
    ) -> MarkerMeasurement:
        assert self.plate is not None and self.arm.config.aruco_plate is not None
        cam = self.cameras[camera]
        misses = self._misses[camera]
        predicted = None
        if self._last_points is not None and misses[0] < WHOLE_IMAGE_AFTER:
            # The plate's four corners where this camera should see them.
            tool = self._last_tool
            corners = self.arm.config.aruco_plate.corners_tool_m() @ tool[:3, :3].T + tool[:3, 3]
            if self._fused_recently:
                corners = self.ekf.seen_by(self._index[camera], corners)
            rgb_T_base = cam.rgb_T_depth @ invert_transform(cam.base_T_depth)
            u, v = project(cam.k_rgb, apply_transform(rgb_T_base, corners))
            predicted = np.stack([u, v], axis=1)
        found = self.plate.find(rgb, predicted)
        if found is None and predicted is not None and misses[0] + 1 >= WHOLE_IMAGE_AFTER:
            found = self.plate.find(rgb)  # lost for a while: the whole image
        misses[:] = 0 if found is not None else misses + 1
        return measure_plate(
            found,
            depth_m,
            cam.k_depth,
            cam.k_rgb,
            cam.rgb_T_depth,
            cam.base_T_depth,
            self.settings.noise_coeff_per_m,
            spec=self.arm.config.aruco_plate,
        )

    def step(
        self, camera: str, stamp_ns: int, rgb: NDArray[np.uint8], depth_m: Array
    ) -> TrackerEstimate | None:
        """Process one registered RGB + depth frame of ``camera`` taken at ``stamp_ns``.

        Returns None for a frame too far out of order (counted).
        """
        meas = self.measure(camera, rgb, depth_m)
        return self.step_points(camera, stamp_ns, meas.points_m, meas.covariances_m2, meas.valid)

    def _predicted_pixels(self, camera: str) -> list[tuple[float, float, int] | None] | None:
        """Where the markers should be in this camera's RGB image, from the last estimate,
        with the half size of the window to search."""
        last = self._last_points
        if last is None:
            return None
        cam = self.cameras[camera]
        misses = self._misses[camera]
        trusted = self.ekf.stamp_ns is not None and self._fused_recently
        if trusted:
            # The EKF knows where this camera sees the markers: off by its residual. Its
            # prediction holds while a marker is hidden: widen the window, keep it.
            last = self.ekf.seen_by(self._index[camera], last)
        rgb_T_base = cam.rgb_T_depth @ invert_transform(cam.base_T_depth)
        u, v = project(cam.k_rgb, apply_transform(rgb_T_base, last))
        out: list[tuple[float, float, int] | None] = []
        for a, b, m in zip(u, v, misses, strict=True):
            if trusted:
                out.append((float(a), float(b), min(24 + 8 * int(m), 80)))
            else:
                out.append(
                    (float(a), float(b), 40)
                    if m < WHOLE_IMAGE_AFTER
                    # Lost: the whole image, but only every few frames (it costs ~3 ms).
                    else (None if (m - WHOLE_IMAGE_AFTER) % WHOLE_IMAGE_EVERY == 0 else SKIP)
                )
        return out

    def _encoder_prior(
        self, camera: int, q_encoder: Array
    ) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Where ``camera`` should see the markers by the encoders (with the EKF's joint
        residuals and that camera's offset), and the covariance of that prediction:
        the referee between a point's filter and a run of gated-out measurements."""
        ekf = self.ekf
        tool = self.arm.fk(q_encoder + ekf.x[: ekf.n])
        seen = ekf.seen_by(camera, self.markers_tool @ tool[:3, :3].T + tool[:3, 3])
        block = slice(ekf.n + 6 * camera, ekf.n + 6 * camera + 3)  # its shift
        offset_var = float(np.trace(ekf.P[block, block])) / 3.0
        var = self.settings.encoder_referee_sigma_m**2 + offset_var
        return seen, np.broadcast_to(np.eye(3) * var, (len(seen), 3, 3)), np.ones(len(seen), bool)

    def step_points(
        self,
        camera: str,
        stamp_ns: int,
        points_m: Array,
        covs_m2: Array,
        valid: NDArray[np.bool_],
        q_encoder: Array | None = None,
    ) -> TrackerEstimate | None:
        """Fuse one camera's measured marker centres (base frame) taken at ``stamp_ns``.

        Args:
            camera: Camera name.
            stamp_ns: Exposure time.
            points_m: Marker centres, (3, 3), NaN where unseen.
            covs_m2: Their covariances, (3, 3, 3).
            valid: Which were measured.
            q_encoder: The encoders at ``stamp_ns``; by default from :meth:`joint_state`.
        """
        newest = self.bank.stamp_ns
        if newest is not None and stamp_ns < newest:
            if newest - stamp_ns > self.settings.max_disorder_s * 1e9:
                self.frames_out_of_order += 1
                return None
            stamp_ns = newest  # another camera's frame of about the same time
        if q_encoder is None:
            q_encoder = self.encoders_at(stamp_ns)
        index = self._index[camera]
        prior = None
        if q_encoder is not None and self.settings.encoder_referee:
            prior = self._encoder_prior(index, q_encoder)
        accepted = self.bank.update(points_m, covs_m2, valid, stamp_ns, index, prior)
        lost = self.bank.lost()
        raw_pose = None
        if valid.all():
            try:
                raw_pose = self.pose_from_points.tool_pose(points_m)
            except DegeneratePointsError:
                raw_pose = None
        pose = cov = q = None
        if not lost.any():
            try:
                pose, cov = self.pose_from_points.tool_pose_with_covariance(
                    self.bank.positions.copy(), self.bank.position_covariances.copy()
                )
                q = self.ik.nearest(pose, self.q).q
                self.q = q
            except KinematicsError:
                q = None
        self._fused_recently = q_encoder is not None
        fused = None
        if q_encoder is not None:
            fused = self.ekf.update(index, stamp_ns, q_encoder, points_m, covs_m2, valid)
            tool = fused.tool_pose
            self._last_tool = tool
            self._last_points = self.markers_tool @ tool[:3, :3].T + tool[:3, 3]
        elif not lost.any() and pose is not None:
            self._last_tool = pose
            self._last_points = self.bank.positions.copy()
        else:
            self._last_points = None
        return TrackerEstimate(
            stamp_ns,
            camera,
            points_m.copy(),
            covs_m2.copy(),
            self.bank.positions.copy(),
            accepted,
            lost,
            raw_pose,
            pose,
            cov,
            q,
            fused,
            bool(fused is not None and fused.rejected > 0),
        )
