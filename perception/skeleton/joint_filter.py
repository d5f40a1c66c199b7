"""Per-joint constant-velocity Kalman filters of one person (velocities for the safety
supervisor's human speed), on the compiled ``kinematics.kalman_bank``.

A fitted joint's measurement noise is the depth error model's covariance of a point
at the joint ([KINECT-ERR]: depth sigma growing with z^2, ``sensors.depth_error``) divided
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

from kinematics.jit import njit
from kinematics.kalman_bank import KalmanBank
from sensors.depth_error import PIXEL_SIGMA_PX
from sensors.pinhole import Intrinsics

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


@njit(cache=True)
def _measurement_covariances(
    z_m: Array,
    support: Array,
    cam_T_base: Array,
    base_T_cam: Array,
    intrinsics: tuple[float, float, float, float],
    sigma_px: float,
    noise_coeff_per_m: float,
    model_sigma_m: float,
    unseen_sigma_m: float,
    min_support: float,
) -> Array:  # pragma: no cover - compiled
    """(n, 3, 3) base-frame covariances of fitted joints ``z_m`` (n, 3): the depth error
    model's covariance at each joint (``sensors.depth_error.point_covariance``, written out
    for a 3x3 Jacobian), rotated to the base, divided by the joint's support, plus the
    model's own error; a joint under ``min_support`` gets ``unseen_sigma_m``."""
    fx, fy, cx, cy = intrinsics
    n = z_m.shape[0]
    out = np.zeros((n, 3, 3))
    p = np.empty(3)
    c = np.empty((3, 3))
    rc = np.empty((3, 3))
    sp2 = sigma_px * sigma_px
    model2, unseen2 = model_sigma_m * model_sigma_m, unseen_sigma_m * unseen_sigma_m
    for i in range(n):
        if not support[i] >= min_support:
            # An unseen joint follows the tree (held at its bones' lengths from the seen
            # ones) with a loose covariance, rather than coasting on its last velocity.
            for a in range(3):
                out[i, a, a] = unseen2
            continue
        for a in range(3):
            p[a] = (
                z_m[i, 0] * cam_T_base[a, 0]
                + z_m[i, 1] * cam_T_base[a, 1]
                + z_m[i, 2] * cam_T_base[a, 2]
                + cam_T_base[a, 3]
            )
        zc = max(p[2], 0.3)
        # Through the pixel, as point_covariance takes it: the same numbers as numpy's.
        xn = (fx * p[0] / zc + cx - cx) / fx
        yn = (fy * p[1] / zc + cy - cy) / fy
        sz = noise_coeff_per_m * (zc * zc)
        sz2 = sz * sz
        jx, jy = zc / fx, zc / fy
        c[0, 0] = jx * jx * sp2 + xn * xn * sz2
        c[1, 1] = jy * jy * sp2 + yn * yn * sz2
        c[2, 2] = sz2
        c[0, 1] = c[1, 0] = xn * yn * sz2
        c[0, 2] = c[2, 0] = xn * sz2
        c[1, 2] = c[2, 1] = yn * sz2
        w = max(support[i], 1.0)
        for a in range(3):  # base_R_cam c
            for b in range(3):
                rc[a, b] = (
                    base_T_cam[a, 0] * c[0, b]
                    + base_T_cam[a, 1] * c[1, b]
                    + base_T_cam[a, 2] * c[2, b]
                )
        for a in range(3):  # (base_R_cam c) base_R_cam^T / support + model
            for b in range(3):
                v = rc[a, 0] * base_T_cam[b, 0] + rc[a, 1] * base_T_cam[b, 1]
                v += rc[a, 2] * base_T_cam[b, 2]
                out[i, a, b] = v / w + (model2 if a == b else 0.0)
    return out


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
        measured = support >= self.s.min_support
        # One compiled pass: at a person's 21 joints the numpy calls of the same sums
        # cost far more than the sums (docs/bench.md, `JointFilter.update`).
        cov = _measurement_covariances(
            np.ascontiguousarray(z_m, dtype=float),
            np.ascontiguousarray(support, dtype=float),
            self._cam_T_base,
            self._base_T_cam,
            (k.fx, k.fy, k.cx, k.cy),
            PIXEL_SIGMA_PX,  # an argument: numba's cache would keep an imported global
            self.s.noise_coeff_per_m,
            self.s.model_sigma_m,
            self.s.unseen_sigma_m,
            self.s.min_support,
        )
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
        self.bank.permute(perm)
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
