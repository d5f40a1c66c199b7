"""A bank of independent constant-velocity Kalman filters, all updated in one compiled pass.

Each filter tracks one point (dimension d = 1 for a depth, 3 for a position):
state ``[p, v]`` (2d), ``F = [[I, dt I], [0, I]]``, ``H = [I, 0]``, white-noise
acceleration ``Q = sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] (x) I``.
These are [HRI-3D]'s eqs. 13-17 (one filter per end-effector point), with the
covariance update in Joseph form (as filterpy does) so it stays symmetric and
positive semi-definite. Measurements whose normalised innovation squared
exceeds a chi-square gate are rejected (counted, the filter only predicts) and
gather in a candidate that replaces the filter only on evidence; points without
an accepted measurement for ``lost_after_s`` are reported lost.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.kalman_kernels import Book, Candidates, Prior, kernels

__all__ = ["CHI2_99", "KalmanBank"]

Array = NDArray[np.float64]

#: 99 % chi-square quantiles by degrees of freedom (the innovation gate).
CHI2_99 = {1: 6.635, 2: 9.210, 3: 11.345}

_KERNELS = {d: kernels(d) for d in CHI2_99}
#: Sources a candidate can tell apart (bits of its mask).
MAX_SOURCES = 63


class KalmanBank:
    """``n`` independent constant-velocity filters of dimension ``dim``.

    A measurement outside a filter's gate is not thrown away: the gated-out
    measurements that agree with each other gather in a *candidate* filter per point,
    and the candidate replaces the filter only on evidence (the rules are in
    :mod:`kinematics.kalman_kernels`): the prior (the encoders' prediction) backs it
    and not the filter, or two sources (cameras) agree on it while none confirmed
    the filter, or, with no referee at all, it has lasted ``adopt_after_s``. A burst
    of wrong depths ([HRI-3D] Fig. 8) is ridden through however long it lasts when a
    referee contradicts it; a track that lost its target recovers.

    Args:
        n: Number of points.
        dim: 1 (depth) or 3 (position).
        sigma_accel: Acceleration noise per point, m/s² (scalar or (n,)).
        gate: Chi-square gate on the innovation (default: 99 % for ``dim``).
        lost_after_s: A point without an accepted measurement this long is lost; a
            candidate without a measurement this long is dropped.
        adopt_after_n: Measurements a candidate needs before it can replace its filter.
        adopt_after_s: How long a candidate must last to replace its filter when
            nothing else tells the two apart, s.
    """

    def __init__(
        self,
        n: int,
        dim: int,
        sigma_accel: float | Array = 2.0,
        gate: float | None = None,
        lost_after_s: float = 0.5,
        adopt_after_n: int = 3,
        adopt_after_s: float = 0.15,
    ) -> None:
        if dim not in CHI2_99:
            raise ValueError(f"dim = {dim}; allowed: {sorted(CHI2_99)}")
        if adopt_after_n < 1:
            raise ValueError(f"adopt_after_n = {adopt_after_n}; it must be >= 1")
        self.n, self.dim = n, dim
        self.x = np.zeros((n, 2 * dim))
        self.p = np.zeros((n, 2 * dim, 2 * dim))
        self.q_acc = np.broadcast_to(np.square(np.asarray(sigma_accel, dtype=float)), (n,)).copy()
        self.gate = CHI2_99[dim] if gate is None else gate
        self.lost_after_ns = int(lost_after_s * 1e9)
        self.adopt_after_n = adopt_after_n
        self.adopt_after_ns = int(adopt_after_s * 1e9)
        self.initialised = np.zeros(n, dtype=bool)
        self.last_update_ns = np.full(n, -1, dtype=np.int64)
        self.stamp_ns: int | None = None
        self.rejected = np.zeros(n, dtype=np.int64)
        self.rejected_in_row = np.zeros(n, dtype=np.int64)
        self.reacquired = np.zeros(n, dtype=np.int64)
        self.last_nis = np.full(n, np.nan)
        self.candidate_x = np.zeros((n, 2 * dim))
        self.candidate_p = np.zeros((n, 2 * dim, 2 * dim))
        self.candidate_n = np.zeros(n, dtype=np.int64)
        self.candidate_first_ns = np.zeros(n, dtype=np.int64)
        self.candidate_last_ns = np.zeros(n, dtype=np.int64)
        self.candidate_state_ns = np.zeros(n, dtype=np.int64)
        self.candidate_sources = np.zeros(n, dtype=np.int64)
        self._no_prior: Prior = (
            np.zeros((n, dim)),
            np.zeros((n, dim, dim)),
            np.zeros(n, dtype=bool),
        )

    #: The per-point arrays, in the order :meth:`permute` moves them.
    PER_POINT = (
        "x",
        "p",
        "initialised",
        "last_update_ns",
        "rejected",
        "rejected_in_row",
        "reacquired",
        "last_nis",
        "candidate_x",
        "candidate_p",
        "candidate_n",
        "candidate_first_ns",
        "candidate_last_ns",
        "candidate_state_ns",
        "candidate_sources",
    )

    def permute(self, perm: NDArray[np.int64]) -> None:
        """Relabel the points: point ``i`` becomes what point ``perm[i]`` was."""
        for a in self.PER_POINT:
            setattr(self, a, getattr(self, a)[perm].copy())

    def initialise(
        self, i: int, z: Array, r: Array, stamp_ns: int, velocity_var: float = 1.0
    ) -> None:
        """Start filter ``i`` at measurement ``z`` (covariance ``r``), at rest."""
        d = self.dim
        self.x[i] = 0.0
        self.x[i, :d] = z
        self.p[i] = 0.0
        self.p[i, :d, :d] = r
        self.p[i, d:, d:] = np.eye(d) * velocity_var
        self.initialised[i] = True
        self.last_update_ns[i] = stamp_ns
        self.candidate_n[i] = 0

    def predict(self, stamp_ns: int) -> None:
        """Propagate every filter to ``stamp_ns`` (no-op for the first call)."""
        if self.stamp_ns is not None:
            dt = (stamp_ns - self.stamp_ns) / 1e9
            if dt < 0:
                raise ValueError(f"time went backwards by {-dt:.6f} s")
            if dt > 0:
                _KERNELS[self.dim][0](self.x, self.p, dt, self.q_acc)
        self.stamp_ns = stamp_ns

    def update(
        self,
        z: Array,
        r: Array,
        valid: NDArray[np.bool_],
        stamp_ns: int,
        source: int = 0,
        prior: tuple[Array, Array, NDArray[np.bool_]] | None = None,
    ) -> NDArray[np.bool_]:
        """Predict to ``stamp_ns``, then fuse measurements ``z`` (n, dim) with covariances
        ``r`` (n, dim, dim) where ``valid``, by the rules of
        :mod:`kinematics.kalman_kernels`.

        Args:
            z: Measurements, (n, dim); non-finite rows count as invalid.
            r: Their covariances, (n, dim, dim).
            valid: Which were measured, (n,).
            stamp_ns: Their time.
            source: Which sensor measured them (0 to 63): two sources agreeing on a
                candidate are evidence for it.
            prior: ``(positions, covariances, which)``: an independent prediction of
                the points (the encoders'), the referee between a filter and its
                candidate, and required of a point's first measurement.

        Returns:
            Which measurements the filters took (a restart or an adopted candidate
            included); the others were rejected.
        """
        if not 0 <= source <= MAX_SOURCES:
            raise ValueError(f"source = {source}; allowed: 0 to {MAX_SOURCES}")
        self.predict(stamp_ns)
        n, d = self.n, self.dim
        z = np.ascontiguousarray(z, dtype=float).reshape(n, d)
        r = np.ascontiguousarray(r, dtype=float).reshape(n, d, d)
        valid = np.ascontiguousarray(np.broadcast_to(np.asarray(valid, dtype=bool), (n,)))
        if prior is None:
            use_prior = self._no_prior
        else:
            pz, pr, which = prior
            use_prior = (
                np.ascontiguousarray(pz, dtype=float).reshape(n, d),
                np.ascontiguousarray(pr, dtype=float).reshape(n, d, d),
                np.ascontiguousarray(np.broadcast_to(np.asarray(which, dtype=bool), (n,))),
            )
        # One compiled call for the bookkeeping too: at the few points of a tracker the
        # numpy calls around the filters would cost more than the filters
        # (docs/bench.md, `filters.bank_us_per_point_3`).
        book: Book = (
            self.initialised,
            self.last_update_ns,
            self.rejected,
            self.rejected_in_row,
            self.reacquired,
            self.last_nis,
            self.lost_after_ns,
            self.adopt_after_n,
            self.adopt_after_ns,
            float(self.gate),
        )
        cand: Candidates = (
            self.candidate_x,
            self.candidate_p,
            self.candidate_n,
            self.candidate_first_ns,
            self.candidate_last_ns,
            self.candidate_state_ns,
            self.candidate_sources,
        )
        accepted: NDArray[np.bool_] = _KERNELS[d][1](
            self.x, self.p, z, r, valid, stamp_ns, source, self.q_acc, use_prior, book, cand
        )
        return accepted

    def lost(self) -> NDArray[np.bool_]:
        """Points never initialised or without an accepted measurement for too long."""
        if self.stamp_ns is None:
            return np.ones(self.n, dtype=bool)
        return ~self.initialised | (self.stamp_ns - self.last_update_ns > self.lost_after_ns)

    @property
    def positions(self) -> Array:
        """Filtered positions (n, dim)."""
        return self.x[:, : self.dim]

    @property
    def position_covariances(self) -> Array:
        """Their covariances (n, dim, dim)."""
        return self.p[:, : self.dim, : self.dim]
