"""A bank of independent constant-velocity Kalman filters, all updated in one compiled pass.

Each filter tracks one point (dimension d = 1 for a depth, 3 for a position):
state ``[p, v]`` (2d), ``F = [[I, dt I], [0, I]]``, ``H = [I, 0]``, white-noise
acceleration ``Q = sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] (x) I``.
These are [HRI-3D]'s eqs. 13-17 (one filter per end-effector point), with the
covariance update in Joseph form (as filterpy does) so it stays symmetric and
positive semi-definite. Measurements whose normalised innovation squared
exceeds a chi-square gate are rejected (counted, the filter only predicts);
points without a valid measurement for ``lost_after_s`` are reported lost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.sym3 import inverse3

__all__ = ["CHI2_99", "KalmanBank"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: A bank's bookkeeping as the compiled update takes it: initialised, last_update_ns,
#: rejected, rejected_in_row, reacquired, last_nis (all per point, updated in place),
#: then lost_after_ns, reacquire_after and the gate.
_Book = tuple[NDArray[np.bool_], IntArray, IntArray, IntArray, IntArray, Array, int, int, float]

#: Fast-math flags that reorder arithmetic but keep NaN and infinity semantics.
_FAST = False

#: 99 % chi-square quantiles by degrees of freedom (the innovation gate).
CHI2_99 = {1: 6.635, 2: 9.210, 3: 11.345}


# The kernels below are written for any ``d`` and inlined into one compiled entry per
# dimension (``_KERNELS``): with ``d`` a constant the loops unroll, which makes the
# update faster with bit-identical results (docs/bench.md, "Our Kalman bank, not
# filterpy").


@njit(inline="always", fastmath=_FAST)
def _predict(x: Array, p: Array, dt: float, q_acc: Array, d: int) -> None:  # pragma: no cover
    n = x.shape[0]
    for k in range(n):
        # x = F x
        for i in range(d):
            x[k, i] += dt * x[k, d + i]
        # P = F P F^T + Q, with F = [[I, dt I], [0, I]] written out by blocks.
        for i in range(2 * d):
            for j in range(d):
                p[k, i, j] += dt * p[k, i, d + j]
        for i in range(d):
            for j in range(2 * d):
                p[k, i, j] += dt * p[k, d + i, j]
        q = q_acc[k]
        for i in range(d):
            p[k, i, i] += q * dt**4 / 4.0
            p[k, i, d + i] += q * dt**3 / 2.0
            p[k, d + i, i] += q * dt**3 / 2.0
            p[k, d + i, d + i] += q * dt * dt


@njit(inline="always", fastmath=_FAST)
def _inverse(s: Array, d: int, out: Array) -> None:  # pragma: no cover - compiled
    """Inverse of a 1x1, 2x2 or 3x3 symmetric positive-definite matrix (no LAPACK)."""
    if d == 1:
        out[0, 0] = 1.0 / s[0, 0]
    elif d == 2:
        det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
        out[0, 0], out[1, 1] = s[1, 1] / det, s[0, 0] / det
        out[0, 1], out[1, 0] = -s[0, 1] / det, -s[1, 0] / det
    elif inverse3(s, out) == 0.0:
        raise ZeroDivisionError("the innovation covariance is singular")


@njit(inline="always", fastmath=_FAST)
def _update(
    x: Array,
    p: Array,
    z: Array,
    r: Array,
    valid: NDArray[np.bool_],
    gate: float,
    d: int,
    nis_out: Array,
    accepted: NDArray[np.bool_],
) -> None:  # pragma: no cover - compiled
    n = x.shape[0]
    m = 2 * d
    s = np.empty((d, d))
    si = np.empty((d, d))
    kg = np.empty((m, d))
    kr = np.empty((m, d))
    y = np.empty(d)
    tmp = np.empty((m, m))
    for k in range(n):
        accepted[k] = False
        nis_out[k] = np.nan
        if not valid[k]:
            continue
        for i in range(d):
            y[i] = z[k, i] - x[k, i]
            for j in range(d):
                s[i, j] = p[k, i, j] + r[k, i, j]
        _inverse(s, d, si)
        nis = 0.0
        for i in range(d):
            for j in range(d):
                nis += y[i] * si[i, j] * y[j]
        nis_out[k] = nis
        if nis > gate:
            continue
        accepted[k] = True
        # K = P H^T S^-1 = P[:, :d] S^-1
        for i in range(m):
            for j in range(d):
                acc = 0.0
                for c in range(d):
                    acc += p[k, i, c] * si[c, j]
                kg[i, j] = acc
        for i in range(m):
            acc = 0.0
            for j in range(d):
                acc += kg[i, j] * y[j]
            x[k, i] += acc
        # Joseph form P = (I - K H) P (I - K H)^T + K R K^T, using H = [I 0]:
        # T = P - K P[:d, :], then P = T - T[:, :d] K^T + (K R) K^T.
        for i in range(m):
            for j in range(m):
                acc = p[k, i, j]
                for c in range(d):
                    acc -= kg[i, c] * p[k, c, j]
                tmp[i, j] = acc
        for i in range(m):
            for j in range(d):
                acc = 0.0
                for c in range(d):
                    acc += kg[i, c] * r[k, c, j]
                kr[i, j] = acc
        for i in range(m):
            for j in range(m):
                acc = tmp[i, j]
                for c in range(d):
                    acc += (kr[i, c] - tmp[i, c]) * kg[j, c]
                p[k, i, j] = acc


@njit(inline="always", fastmath=_FAST)
def _fuse(
    x: Array,
    p: Array,
    z: Array,
    r: Array,
    valid_in: NDArray[np.bool_],
    stamp_ns: int,
    book: _Book,
    d: int,
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """:meth:`KalmanBank.update` after the predict: which points start again, the
    update of the others, and the counters; returns which measurements were accepted."""
    n = x.shape[0]
    initialised, last_update_ns, rejected, in_row, reacquired, nis = book[:6]
    lost_after_ns, reacquire_after, gate = book[6:]
    use = np.zeros(n, dtype=np.bool_)
    fresh = np.zeros(n, dtype=np.bool_)
    valid = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        ok = valid_in[k]
        for i in range(d):
            ok = ok and np.isfinite(z[k, i])
        valid[k] = ok
        if not ok:
            continue
        # A lost point, or one whose filter keeps rejecting the sensor, starts again
        # from its next measurement instead of gating it away for ever.
        stuck = in_row[k] >= reacquire_after
        lost = not initialised[k] or stamp_ns - last_update_ns[k] > lost_after_ns
        if initialised[k] and stuck:
            reacquired[k] += 1
        if not initialised[k] or lost or stuck:
            fresh[k] = True
            for i in range(2 * d):
                x[k, i] = 0.0
                for j in range(2 * d):
                    p[k, i, j] = 0.0
            for i in range(d):
                x[k, i] = z[k, i]
                p[k, d + i, d + i] = 1.0  # the velocity's variance, at rest
                for j in range(d):
                    p[k, i, j] = r[k, i, j]
            initialised[k] = True
            last_update_ns[k] = stamp_ns
        else:
            use[k] = True
    accepted = np.zeros(n, dtype=np.bool_)
    _update(x, p, z, r, use, gate, d, nis, accepted)
    for k in range(n):
        if fresh[k]:
            accepted[k] = True
            in_row[k] = 0
        elif valid[k] and not accepted[k]:
            rejected[k] += 1
            in_row[k] += 1
        elif accepted[k]:
            in_row[k] = 0
        if accepted[k]:
            last_update_ns[k] = stamp_ns
    return accepted


def _kernels(d: int) -> tuple[Any, Any]:
    """The (predict, update) entries compiled for dimension ``d``."""

    @njit(cache=True, fastmath=_FAST)
    def predict(x: Array, p: Array, dt: float, q_acc: Array) -> None:  # pragma: no cover
        _predict(x, p, dt, q_acc, d)

    @njit(cache=True, fastmath=_FAST)
    def update(
        x: Array,
        p: Array,
        z: Array,
        r: Array,
        valid: NDArray[np.bool_],
        stamp_ns: int,
        book: _Book,
    ) -> NDArray[np.bool_]:  # pragma: no cover - compiled
        return _fuse(x, p, z, r, valid, stamp_ns, book, d)

    return predict, update


_KERNELS = {d: _kernels(d) for d in CHI2_99}


class KalmanBank:
    """``n`` independent constant-velocity filters of dimension ``dim``.

    Args:
        n: Number of points.
        dim: 1 (depth) or 3 (position).
        sigma_accel: Acceleration noise per point, m/s² (scalar or (n,)).
        gate: Chi-square gate on the innovation (default: 99 % for ``dim``).
        lost_after_s: A point without an accepted measurement this long is lost.
        reacquire_after: After this many gated-out measurements in a row the filter,
            not the sensor, is taken to be wrong: the point restarts at the next
            measurement (counted in ``reacquired``). A short burst of wrong depths
            ([HRI-3D] Fig. 8) is rejected; a track that lost the target recovers.
    """

    def __init__(
        self,
        n: int,
        dim: int,
        sigma_accel: float | Array = 2.0,
        gate: float | None = None,
        lost_after_s: float = 0.5,
        reacquire_after: int = 5,
    ) -> None:
        if dim not in CHI2_99:
            raise ValueError(f"dim = {dim}; allowed: {sorted(CHI2_99)}")
        self.n, self.dim = n, dim
        self.x = np.zeros((n, 2 * dim))
        self.p = np.zeros((n, 2 * dim, 2 * dim))
        self.q_acc = np.broadcast_to(np.square(np.asarray(sigma_accel, dtype=float)), (n,)).copy()
        self.gate = CHI2_99[dim] if gate is None else gate
        self.lost_after_ns = int(lost_after_s * 1e9)
        self.initialised = np.zeros(n, dtype=bool)
        self.last_update_ns = np.full(n, -1, dtype=np.int64)
        self.stamp_ns: int | None = None
        self.rejected = np.zeros(n, dtype=np.int64)
        self.reacquire_after = reacquire_after
        self.rejected_in_row = np.zeros(n, dtype=np.int64)
        self.reacquired = np.zeros(n, dtype=np.int64)
        self.last_nis = np.full(n, np.nan)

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
        self, z: Array, r: Array, valid: NDArray[np.bool_], stamp_ns: int
    ) -> NDArray[np.bool_]:
        """Predict to ``stamp_ns``, then fuse measurements ``z`` (n, dim) with covariances
        ``r`` (n, dim, dim) where ``valid``; uninitialised and lost points start again at
        their measurement.

        Returns:
            Which measurements were accepted (valid, and inside the gate).
        """
        self.predict(stamp_ns)
        z = np.ascontiguousarray(z, dtype=float).reshape(self.n, self.dim)
        r = np.ascontiguousarray(r, dtype=float).reshape(self.n, self.dim, self.dim)
        valid = np.ascontiguousarray(np.broadcast_to(np.asarray(valid, dtype=bool), (self.n,)))
        # One compiled call for the bookkeeping too: at the few points of a tracker the
        # numpy calls around the filters would cost more than the filters
        # (docs/bench.md, `filters.bank_us_per_point_3`).
        self.last_nis = np.full(self.n, np.nan)
        book: _Book = (
            self.initialised,
            self.last_update_ns,
            self.rejected,
            self.rejected_in_row,
            self.reacquired,
            self.last_nis,
            self.lost_after_ns,
            self.reacquire_after,
            float(self.gate),
        )
        accepted: NDArray[np.bool_] = _KERNELS[self.dim][1](
            self.x, self.p, z, r, valid, stamp_ns, book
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
