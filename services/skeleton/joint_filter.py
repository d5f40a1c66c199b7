"""Per-joint constant-velocity Kalman filters of one person (velocities for the safety
supervisor's human speed), on the compiled ``kinematics.kalman_bank``.

A fitted joint's measurement noise is the depth error model's covariance of a point
at the joint (seed 000: depth sigma growing with z^2, ``sim.depth_error``) divided
by the number of points supporting it, plus the body model's own error
(``model_sigma_m``). A joint with too little support is not measured: the filter
predicts it, its covariance grows, and its confidence falls with the time since it
was last measured. Rather than coasting away on its last velocity, an unmeasured
joint is fed the tree's placement of it (held at its bones' lengths from the seen
joints) with a loose covariance (``unseen_sigma_m``).
"""

from __future__ import annotations

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.kalman_bank import KalmanBank
from sim.depth_error import point_covariance
from sim.pinhole import Intrinsics

__all__ = ["JointFilter", "JointFilterSettings"]

Array = NDArray[np.float64]


class JointFilterSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[services.<name>.tracker.filter]``.

    Attributes:
        sigma_accel_m_s2: White-noise acceleration of a joint.
        model_sigma_m: The body model's error at a joint (it is not exactly the body).
        noise_coeff_per_m: Depth noise coefficient (``sigma_z = coeff z^2``).
        min_support: Points below which a joint is not measured (the tree places it).
        confidence_decay_s: Time constant of a predicted joint's confidence.
        lost_after_s: Passed to the filter bank.
        unseen_sigma_m: Measurement sigma of a joint placed by the tree alone.
        full_support: Points for a confidence of 1.
    """

    sigma_accel_m_s2: float = 8.0
    model_sigma_m: float = 0.02
    noise_coeff_per_m: float = 1.425e-3
    min_support: float = 3.0
    confidence_decay_s: float = 0.3
    lost_after_s: float = 2.0
    unseen_sigma_m: float = 0.15
    full_support: float = 10.0


class JointFilter:
    """Filters for ``n`` joints of one person."""

    def __init__(self, n: int, settings: JointFilterSettings) -> None:
        self.s = settings
        self.bank = KalmanBank(
            n,
            3,
            sigma_accel=settings.sigma_accel_m_s2,
            lost_after_s=settings.lost_after_s,
            gate=1e9,  # the body fit already rejects outliers; a joint never jumps the gate
        )
        self.n = n
        self.last_measured_ns = np.full(n, -(10**18), dtype=np.int64)
        self.support = np.zeros(n)
        self._base_T_cam: Array | None = None
        self._cam_T_base: Array = np.eye(4)

    def update(
        self,
        stamp_ns: int,
        z_m: Array,
        support: Array,
        base_T_cam: Array,
        k: Intrinsics,
    ) -> None:
        """Fuse fitted joints ``z_m`` (n, 3, base frame) with their support (n,)."""
        if self._base_T_cam is None or not np.array_equal(self._base_T_cam, base_T_cam):
            # The camera rarely moves: invert its pose once, not per frame.
            self._base_T_cam = np.array(base_T_cam, dtype=float)
            self._cam_T_base = np.asarray(np.linalg.inv(self._base_T_cam), dtype=float)
        cam_T_base = self._cam_T_base
        pc = z_m @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
        zc = np.maximum(pc[:, 2], 0.3)
        u = k.fx * pc[:, 0] / zc + k.cx
        v = k.fy * pc[:, 1] / zc + k.cy
        cov_cam = point_covariance(k, u, v, zc, self.s.noise_coeff_per_m)
        rot = base_T_cam[:3, :3]
        cov = rot @ cov_cam @ rot.T / np.maximum(support, 1.0)[:, None, None]
        cov += np.eye(3) * self.s.model_sigma_m**2
        measured = support >= self.s.min_support
        # An unseen joint follows the tree (held at its bones' lengths from the seen ones)
        # with a loose covariance, rather than coasting away on its last velocity.
        cov[~measured] = np.eye(3) * self.s.unseen_sigma_m**2
        self.bank.update(z_m, cov, np.ones(self.n, dtype=bool), stamp_ns)
        self.last_measured_ns[measured] = stamp_ns
        self.support = np.asarray(support, dtype=float).copy()

    def predict(self, stamp_ns: int) -> None:
        """Propagate to ``stamp_ns`` without measurements."""
        self.bank.predict(stamp_ns)

    def shift(self, delta_m: Array) -> None:
        """Move the filtered positions by ``delta_m`` (n, 3), velocities and covariances
        kept: the body fit jumped to a better hypothesis, which is not motion."""
        b = self.bank
        b.x[:, :3] += np.where(b.initialised[:, None], delta_m, 0.0)

    def swap(self, perm: NDArray[np.int64]) -> None:
        """Relabel the joints (a person found to face the other way)."""
        b = self.bank
        for a in ("x", "p", "initialised", "last_update_ns", "rejected", "rejected_in_row"):
            setattr(b, a, getattr(b, a)[perm].copy())
        self.last_measured_ns = self.last_measured_ns[perm].copy()

    def confidence(self) -> Array:
        """Up to 1 for a joint measured now (by its support), decaying with the time since
        it was last measured."""
        b = self.bank
        if b.stamp_ns is None:
            return np.zeros(self.n)
        age = np.maximum(b.stamp_ns - self.last_measured_ns, 0) / 1e9
        seen = np.clip(self.support / self.s.full_support, 0.3, 1.0)
        c = np.where(b.initialised, seen * np.exp(-age / self.s.confidence_decay_s), 0.0)
        return np.asarray(np.clip(c, 0.0, 1.0))

    @property
    def positions(self) -> Array:
        """Filtered positions (n, 3)."""
        return self.bank.positions

    @property
    def velocities(self) -> Array:
        """Filtered velocities (n, 3)."""
        return self.bank.x[:, 3:]

    @property
    def covariances(self) -> Array:
        """Position covariances (n, 3, 3)."""
        return self.bank.position_covariances
