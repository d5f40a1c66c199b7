"""Joint-space EKF: the encoders predict, the cameras' markers correct.

[EKF-MARKERS]'s structure (prediction from odometry, correction from markers) on an
arm: the encoders are the odometry. The state is what the encoders do not know:

* ``dq`` (n joints, rad): true link angles minus the encoders' (gravity sag,
  backlash, a slipped joint or a wrong zero), a slow random walk;
* ``b_c, theta_c`` (6 per camera, m and rad): the residual of each camera's
  calibration in the base frame (what the calibration got wrong, or a bump
  since): a shift and a small turn about the camera, a slower random walk.

A marker ``i`` at ``p_i = FK_i(q_enc + dq)`` seen by camera ``c`` (at ``o_c``) is
``h = p_i + b_c + theta_c x (p_i - o_c)``, so its Jacobian is
``[J_i(q), 0 .. I, -[p_i - o_c]x .. 0]`` with ``J_i = J_v - [p_i - p_tool]x J_w``
(the small second-order term ``theta_c x J_i`` is left out).
Markers are fused one at a time (a 3x3 inverse each), each gated by the
chi-square test on its innovation; a gated-out marker is a disagreement between
vision and the encoders beyond both covariances. A camera whose markers are all
gated out ``reset_after`` frames in a row has moved: its offset block is reset
to the prior, so it is re-estimated rather than distrusted forever.

With no camera the estimate continues from the encoders, its covariance
growing with the random walks; with one camera it continues on that one.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics import ArmModel
from perception.arm_tracker.ekf_kernels import ACCEPTED, GATED, fuse_marker

__all__ = ["EkfSettings", "FusedEstimate", "JointSpaceEKF"]

Array = NDArray[np.float64]


class EkfSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Noise of the joint-space EKF.

    Attributes:
        joint_bias_prior_rad: Std of ``dq`` at start (sag and backlash are ~1e-3 rad).
        joint_bias_walk_rad_s: Random walk of ``dq``, rad/sqrt(s) (sag changes with the pose).
        offset_prior_m: Std of each camera's shift at start (what calibration leaves).
        offset_walk_m_s: Random walk of the shifts, m/sqrt(s).
        rotation_prior_rad: Std of each camera's turn at start.
        rotation_walk_rad_s: Random walk of the turns, rad/sqrt(s).
        gate_chi2: Innovation gate per marker (3 dof; 11.34 = 99 %).
        reset_after: Frames of a camera with every marker gated out before its offset
            is re-estimated from the prior.
    """

    joint_bias_prior_rad: float = 0.001
    joint_bias_walk_rad_s: float = 0.0003
    offset_prior_m: float = 0.02
    offset_walk_m_s: float = 0.001
    rotation_prior_rad: float = 0.005
    rotation_walk_rad_s: float = 0.0001
    gate_chi2: float = 11.345
    reset_after: int = 10


@dataclass(frozen=True)
class FusedEstimate:
    """The EKF's estimate after a camera frame.

    Attributes:
        q_rad: Joint angles, encoders + ``dq``.
        q_covariance: Their covariance (n x n, rad²).
        tool_pose: ``base_T_tool`` at ``q_rad``.
        tool_position_covariance: 3x3, m² (from ``J_v P_q J_v^T``).
        offsets_m: Per camera shift, (C, 3).
        rotations_rad: Per camera turn (rotation vector), (C, 3).
        accepted: Markers accepted this frame.
        rejected: Markers gated out this frame (disagreement).
    """

    q_rad: Array
    q_covariance: Array
    tool_pose: Array
    tool_position_covariance: Array
    offsets_m: Array
    rotations_rad: Array
    accepted: int
    rejected: int


class JointSpaceEKF:
    """Joint biases and camera offsets from encoder-predicted, camera-corrected markers.

    Args:
        arm: Arm model.
        markers_tool_m: The markers in the tool frame, (M, 3).
        camera_origins_m: Each camera's position in the base frame, (C, 3).
        settings: Noise settings.
    """

    def __init__(
        self, arm: ArmModel, markers_tool_m: Array, camera_origins_m: Array, settings: EkfSettings
    ) -> None:
        self.arm = arm
        self.n = arm.dof
        self.origins = np.asarray(camera_origins_m, dtype=float).reshape(-1, 3)
        self.cameras = cameras = len(self.origins)
        self.settings = settings
        self.markers_tool = np.asarray(markers_tool_m, dtype=float)
        dim = self.n + 6 * cameras
        self.x = np.zeros(dim)
        self.P = np.zeros((dim, dim))
        self.P[: self.n, : self.n] = np.eye(self.n) * settings.joint_bias_prior_rad**2
        for c in range(cameras):
            self._reset_offset(c)
        self.stamp_ns: int | None = None
        self.rejected_total = 0
        self.resets = 0
        self._all_rejected = np.zeros(cameras, dtype=np.int64)

    def _block(self, c: int) -> slice:
        """Camera ``c``'s shift and turn in the state."""
        return slice(self.n + 6 * c, self.n + 6 * c + 6)

    def _reset_offset(self, c: int) -> None:
        s = self._block(c)
        self.P[s, :] = 0.0
        self.P[:, s] = 0.0
        st = self.settings
        self.P[s, s] = np.diag([st.offset_prior_m**2] * 3 + [st.rotation_prior_rad**2] * 3)
        self._walk = np.array(
            [st.joint_bias_walk_rad_s**2] * self.n
            + ([st.offset_walk_m_s**2] * 3 + [st.rotation_walk_rad_s**2] * 3) * self.cameras
        )

    def seen_by(self, c: int, points_m: Array) -> Array:
        """Where camera ``c`` (with its estimated residual) sees base-frame ``points_m``."""
        s = self._block(c)
        b, theta = self.x[s][:3], self.x[s][3:]
        r = points_m - self.origins[c]
        # theta x r written out (np.cross costs more than the whole update on 3-vectors),
        # into one array (np.stack of the three cost as much again).
        seen: Array = points_m + b
        seen[..., 0] += theta[1] * r[..., 2] - theta[2] * r[..., 1]
        seen[..., 1] += theta[2] * r[..., 0] - theta[0] * r[..., 2]
        seen[..., 2] += theta[0] * r[..., 1] - theta[1] * r[..., 0]
        return seen

    def predict(self, stamp_ns: int) -> None:
        """Random-walk both parts of the state to ``stamp_ns`` (never backwards)."""
        if self.stamp_ns is not None and stamp_ns > self.stamp_ns:
            dt = (stamp_ns - self.stamp_ns) / 1e9
            idx = np.arange(len(self.x))
            self.P[idx, idx] += self._walk * dt
        if self.stamp_ns is None or stamp_ns > self.stamp_ns:
            self.stamp_ns = stamp_ns

    def update(
        self,
        camera: int,
        stamp_ns: int,
        q_encoder_rad: Array,
        points_m: Array,
        covariances_m2: Array,
        valid: NDArray[np.bool_],
    ) -> FusedEstimate:
        """Fuse one camera frame's marker measurements (base frame) taken at ``stamp_ns``.

        Args:
            camera: Camera index.
            stamp_ns: Exposure time.
            q_encoder_rad: The encoders at that time.
            points_m: Measured markers, (M, 3), NaN where unseen.
            covariances_m2: Their covariances, (M, 3, 3).
            valid: Which were measured.
        """
        self.predict(stamp_ns)
        q_enc = np.asarray(q_encoder_rad, dtype=float)
        s = self._block(camera)
        accepted = rejected = 0
        gate = float(self.settings.gate_chi2)
        for i in np.nonzero(valid)[0]:
            # Relinearise at the current estimate: each accepted marker moves it.
            q = q_enc + self.x[: self.n]
            tool = self.arm.fk(q)
            p = self.markers_tool[i] @ tool[:3, :3].T + tool[:3, 3]
            innov = points_m[i] - self.seen_by(camera, p)
            verdict = fuse_marker(
                self.x,
                self.P,
                np.ascontiguousarray(self.arm.jacobian(q), dtype=float),
                self.n,
                s.start,
                p - tool[:3, 3],
                p - self.origins[camera],
                np.ascontiguousarray(innov, dtype=float),
                np.ascontiguousarray(covariances_m2[i], dtype=float),
                gate,
            )
            if verdict == ACCEPTED:
                accepted += 1
            elif verdict == GATED:
                rejected += 1
        self.rejected_total += rejected
        if rejected and not accepted:
            self._all_rejected[camera] += 1
            if self._all_rejected[camera] >= self.settings.reset_after:
                # The camera moved (or its calibration is wrong): learn its offset anew.
                self._reset_offset(camera)
                self._all_rejected[camera] = 0
                self.resets += 1
        elif accepted:
            self._all_rejected[camera] = 0
        return self.estimate(q_enc, accepted, rejected)

    def estimate(self, q_encoder_rad: Array, accepted: int = 0, rejected: int = 0) -> FusedEstimate:
        """The current estimate given the encoders (after :meth:`predict` to their time)."""
        q = np.asarray(q_encoder_rad, dtype=float) + self.x[: self.n]
        p_q = self.P[: self.n, : self.n].copy()
        tool = self.arm.fk(q)
        j_v = self.arm.jacobian(q)[:3]
        return FusedEstimate(
            q,
            p_q,
            tool,
            j_v @ p_q @ j_v.T,
            self.x[self.n :].reshape(self.cameras, 6)[:, :3].copy(),
            self.x[self.n :].reshape(self.cameras, 6)[:, 3:].copy(),
            accepted,
            rejected,
        )
