"""Arm tracker core: markers in the camera images -> filtered points -> tool pose -> joints.

Per frame: find the three coloured markers, measure them in 3D with their
depth-error covariances, fuse each into its own constant-velocity Kalman filter
(seed 002 eqs. 13-17; innovations outside a chi-square gate are rejected and
counted: seed 002 Fig. 8's wrong depths), build the tool pose and its 6x6
covariance from the three filtered points (seed 000), and solve the joints by
closed-form IK nearest the last estimate. A point without an accepted
measurement for ``lost_after_s`` is lost: no pose is reported rather than an
extrapolation.

With the controller's joint states the tracker also fuses (seed 001's structure:
prediction from the encoders, correction from the camera): each marker is where
FK of the measured joints puts it plus a slowly varying camera-robot offset,
which a filter per marker estimates from the camera. The offset is the online
camera-robot residual; an offset innovation outside its gate means vision and
encoders disagree beyond their covariances (a bumped camera, a slipped joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics import (
    ArmModel,
    ClosedFormIK,
    DegeneratePointsError,
    KalmanBank,
    KinematicsError,
    ThreePointPose,
)
from kinematics.transforms import apply_transform, invert_transform
from services.arm_tracker.markers import find_marker_blobs, measure_markers
from sim.pinhole import Intrinsics, project

__all__ = ["ArmTrackerCore", "TrackerEstimate"]

Array = NDArray[np.float64]

#: After this many frames without a marker its window is abandoned for the whole image.
WHOLE_IMAGE_AFTER = 3


@dataclass(frozen=True)
class TrackerEstimate:
    """One frame's result.

    Attributes:
        stamp_ns: Frame time.
        raw_points_m: Measured marker centres (NaN where unseen), base frame, (3, 3).
        points_m: Filtered marker centres, (3, 3).
        accepted: Which measurements the filters took.
        lost: Which points are lost.
        raw_tool_pose: Tool pose from the raw points (None if any is missing).
        tool_pose: Tool pose from the filtered points (None if any is lost).
        tool_covariance: Its 6x6 covariance ([x y z rx ry rz], m², rad²).
        q_rad: Joints from IK on ``tool_pose`` (None if lost or unreachable).
        fused_points_m: Encoders + filtered offset (None without encoder data).
        fused_tool_pose: Tool pose from the fused points.
        offset_m: The estimated camera-robot residual offset per marker, (3, 3).
        disagreement: An offset innovation failed its gate this frame.
    """

    stamp_ns: int
    raw_points_m: Array
    points_m: Array
    accepted: NDArray[np.bool_]
    lost: NDArray[np.bool_]
    raw_tool_pose: Array | None
    tool_pose: Array | None
    tool_covariance: Array | None
    q_rad: Array | None
    fused_points_m: Array | None = None
    fused_tool_pose: Array | None = None
    offset_m: Array | None = None
    disagreement: bool = False


class ArmTrackerCore:
    """Arm tracking from one camera, optionally fused with the encoders.

    Args:
        arm: The arm model (its config's ``[markers]`` are the tracked points).
        k_depth: Depth camera intrinsics.
        k_rgb: RGB camera intrinsics.
        rgb_T_depth: RGB <-> depth registration.
        base_T_depth: Depth camera pose in the base frame.
        q_start: Joints to start the IK branch choice from.
        marker_radius_m: Marker sphere radius.
        sigma_accel: Marker acceleration noise, m/s² (the tool reaches ~10 m/s² at the
            arm's joint acceleration limits).
        lost_after_s: Time without data before a point is lost.
        noise_coeff_per_m: Depth noise model (sigma_z = c z^2).
        offset_drift_m_s2: How fast the camera-robot offset may change.
        offset_prior_m: Standard deviation of the offset the calibration leaves.
    """

    def __init__(
        self,
        arm: ArmModel,
        k_depth: Intrinsics,
        k_rgb: Intrinsics,
        rgb_T_depth: Array,
        base_T_depth: Array,
        q_start: Array,
        marker_radius_m: float = 0.015,
        sigma_accel: float = 10.0,
        lost_after_s: float = 0.5,
        noise_coeff_per_m: float = 1.425e-3,
        offset_drift_m_s2: float = 0.02,
        offset_prior_m: float = 0.02,
    ) -> None:
        markers = arm.config.markers
        if markers is None:
            raise KinematicsError(f"{arm.config.name} has no [markers] to track")
        self.arm = arm
        self.pose_from_points = ThreePointPose(markers)
        self.ik = ClosedFormIK(arm.config)
        self.k_depth, self.k_rgb = k_depth, k_rgb
        self.rgb_T_depth, self.base_T_depth = rgb_T_depth, base_T_depth
        self.bank = KalmanBank(3, 3, sigma_accel=sigma_accel, lost_after_s=lost_after_s)
        self.offsets = KalmanBank(
            3, 3, sigma_accel=offset_drift_m_s2, lost_after_s=5.0, reacquire_after=15
        )
        self._markers_tool = np.array([markers.p1_m, markers.p2_m, markers.p3_m])
        self.offset_prior_m = offset_prior_m
        self._last_points: Array | None = None
        self._misses = np.zeros(3, dtype=np.int64)
        self.q = np.asarray(q_start, dtype=float)
        self.marker_radius_m = marker_radius_m
        self.noise_coeff = noise_coeff_per_m

    def step(
        self, stamp_ns: int, rgb: NDArray[np.uint8], depth_m: Array, q_encoder: Array | None = None
    ) -> TrackerEstimate:
        """Process one registered RGB + depth frame pair taken at ``stamp_ns``.

        Args:
            stamp_ns: Exposure time.
            rgb: Colour image.
            depth_m: Depth image, metres.
            q_encoder: The controller's measured joints at ``stamp_ns`` (for the fusion).
        """
        blobs = find_marker_blobs(rgb, self._predicted_pixels())
        # A marker missing for a few frames may have drifted out of its window.
        self._misses = np.where([b is None for b in blobs], self._misses + 1, 0)
        meas = measure_markers(
            blobs,
            depth_m,
            self.k_depth,
            self.k_rgb,
            self.rgb_T_depth,
            self.base_T_depth,
            self.marker_radius_m,
            self.noise_coeff,
        )
        return self.step_points(stamp_ns, meas.points_m, meas.covariances_m2, meas.valid, q_encoder)

    def _predicted_pixels(self) -> list[tuple[float, float] | None] | None:
        """Where the markers should be in the RGB image, from the last estimate."""
        last = self._last_points
        if last is None:
            return None
        rgb_T_base = self.rgb_T_depth @ invert_transform(self.base_T_depth)
        u, v = project(self.k_rgb, apply_transform(rgb_T_base, last))
        return [
            (float(a), float(b)) if m < WHOLE_IMAGE_AFTER else None
            for a, b, m in zip(u, v, self._misses, strict=True)
        ]

    def step_points(
        self,
        stamp_ns: int,
        points_m: Array,
        covs_m2: Array,
        valid: NDArray[np.bool_],
        q_encoder: Array | None = None,
    ) -> TrackerEstimate:
        """Fuse measured marker centres (base frame) taken at ``stamp_ns``."""
        accepted = self.bank.update(points_m, covs_m2, valid, stamp_ns)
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
        fused = fused_pose = offset = None
        disagreement = False
        if q_encoder is not None:
            fused, fused_pose, offset, disagreement = self._fuse(
                stamp_ns, points_m, covs_m2, valid, q_encoder
            )
        if fused is not None:
            self._last_points = fused.copy()
        elif not lost.any():
            self._last_points = self.bank.positions.copy()
        else:
            self._last_points = None
        return TrackerEstimate(
            stamp_ns,
            points_m.copy(),
            self.bank.positions.copy(),
            accepted,
            lost,
            raw_pose,
            pose,
            cov,
            q,
            fused,
            fused_pose,
            offset,
            disagreement,
        )

    def _fuse(
        self,
        stamp_ns: int,
        points_m: Array,
        covs_m2: Array,
        valid: NDArray[np.bool_],
        q_encoder: Array,
    ) -> tuple[Array, Array | None, Array, bool]:
        tool = self.arm.fk(np.asarray(q_encoder, dtype=float))
        predicted = self._markers_tool @ tool[:3, :3].T + tool[:3, 3]
        for i in np.nonzero(~self.offsets.initialised)[0]:
            # The calibration says the offset is about zero: start there, not at the first
            # (possibly half-hidden) measurement.
            self.offsets.initialise(
                int(i), np.zeros(3), np.eye(3) * self.offset_prior_m**2, stamp_ns, velocity_var=1e-6
            )
        before = self.offsets.rejected.copy()
        self.offsets.update(points_m - predicted, covs_m2, valid, stamp_ns)
        disagreement = bool((self.offsets.rejected > before).any())
        fused = predicted + self.offsets.positions
        pose = None
        if not self.offsets.lost().any():
            try:
                pose = self.pose_from_points.tool_pose(fused)
            except DegeneratePointsError:
                pose = None
        return fused, pose, self.offsets.positions.copy(), disagreement
