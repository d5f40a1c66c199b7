"""The compiled kernels of :class:`kinematics.kalman_bank.KalmanBank`.

Written for any dimension ``d`` and inlined into one compiled entry per dimension
(:func:`kernels`): with ``d`` a constant the loops unroll, which makes the update
faster with bit-identical results (docs/bench.md, "Our Kalman bank, not filterpy").
The distance, the update and the start of a filter are compiled once as functions of
their own instead: called from several places in the rules, inlined copies at each
multiplied a cold process's compile time.

The rules of :func:`_fuse`, per point with a valid measurement ``z`` (the *main*
filter M is what the bank reports; the *candidate* C is the run of measurements M
did not take that agree with each other, in its own constant-velocity filter).
Every comparison is the chi-square gate on the squared Mahalanobis distance.

1. Which takes ``z``. With a prior (the encoders' prediction of the point), M takes
   ``z`` only if the prior agrees with ``z``, and then if ``z`` is inside M's gate,
   or M is lost or further from the prior than ``z`` is (M lagged a manoeuvre): M
   restarts at ``z``. Without one, C takes ``z`` when it explains it better
   than M (inside C's gate and closer to C, or outside M's); else M takes it when
   inside M's gate; a lost M takes nothing but through C (step 3), and one never
   started starts at ``z``. A measurement M takes that C cannot explain drops C: M
   was confirmed.
2. A measurement M does not take is a rejection; C takes it if inside C's gate, or
   C starts afresh at it.
3. C replaces M (``reacquired``) once it holds ``adopt_n`` measurements and: with a
   prior, the prior agrees with C and not with M (or M is lost); without one, two
   sources fed C, or C began after M was lost (the point reappeared), or, with
   nothing to tell M and C apart, C has lasted ``adopt_after_ns``: without a prior
   or a second source, a burst of wrong readings is ridden through for that long and
   no longer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.sym3 import inverse3

__all__ = ["Book", "Candidates", "Prior", "kernels"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: The main filters' bookkeeping, per point and updated in place: initialised,
#: last_update_ns, rejected, rejected_in_row, reacquired, last_nis; then
#: lost_after_ns, adopt_n, adopt_after_ns and the gate.
Book = tuple[NDArray[np.bool_], IntArray, IntArray, IntArray, IntArray, Array, int, int, int, float]
#: The candidates, per point and updated in place: state, covariance, measurements
#: held (0: none), the stamps of the first and last measurement and of the state, and
#: a bit mask of the sources that fed it.
Candidates = tuple[Array, Array, IntArray, IntArray, IntArray, IntArray, IntArray]
#: The prior (the encoders' prediction of each point): positions, covariances, which.
Prior = tuple[Array, Array, NDArray[np.bool_]]

#: Fast-math flags that reorder arithmetic but keep NaN and infinity semantics.
_FAST = False


@njit(inline="always", fastmath=_FAST)
def _predict_row(
    x: Array, p: Array, k: int, dt: float, q: float, d: int
) -> None:  # pragma: no cover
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
    for i in range(d):
        p[k, i, i] += q * dt**4 / 4.0
        p[k, i, d + i] += q * dt**3 / 2.0
        p[k, d + i, i] += q * dt**3 / 2.0
        p[k, d + i, d + i] += q * dt * dt


@njit(inline="always", fastmath=_FAST)
def _predict(x: Array, p: Array, dt: float, q_acc: Array, d: int) -> None:  # pragma: no cover
    for k in range(x.shape[0]):
        _predict_row(x, p, k, dt, q_acc[k], d)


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


@njit(cache=True, fastmath=_FAST)
def _nis(
    a: Array, ka: int, pa: Array, b: Array, kb: int, pb: Array, d: int, s: Array, si: Array
) -> float:  # pragma: no cover - compiled
    """Squared Mahalanobis distance between the points ``a[ka, :d]`` and ``b[kb, :d]``
    with covariances ``pa[ka, :d, :d] + pb[kb, :d, :d]``."""
    for i in range(d):
        for j in range(d):
            s[i, j] = pa[ka, i, j] + pb[kb, i, j]
    _inverse(s, d, si)
    out = 0.0
    for i in range(d):
        for j in range(d):
            out += (a[ka, i] - b[kb, i]) * si[i, j] * (a[ka, j] - b[kb, j])
    return out


@njit(cache=True, fastmath=_FAST)
def _update_row(
    x: Array, p: Array, k: int, z: Array, r: Array, d: int, si: Array, work: Array
) -> None:  # pragma: no cover - compiled
    """Kalman update of filter ``x[k], p[k]`` with ``z[k]`` (covariance ``r[k]``), given
    ``si``, the inverse of its innovation covariance (from :func:`_nis`); covariance in
    Joseph form (as filterpy does) so it stays symmetric and PSD."""
    m = 2 * d
    kg, kr, tmp = work[2, :m, :d], work[3, :m, :d], work[4, :m, :m]  # y: tmp's first row
    # K = P H^T S^-1 = P[:, :d] S^-1
    for i in range(m):
        for j in range(d):
            acc = 0.0
            for c in range(d):
                acc += p[k, i, c] * si[c, j]
            kg[i, j] = acc
    y = work[4, 0, :d]
    for j in range(d):
        y[j] = z[k, j] - x[k, j]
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


@njit(cache=True, fastmath=_FAST)
def _start_row(x: Array, p: Array, k: int, z: Array, r: Array, d: int) -> None:  # pragma: no cover
    """Filter ``k`` at ``z[k]`` (covariance ``r[k]``), at rest (velocity variance 1)."""
    for i in range(2 * d):
        x[k, i] = 0.0
        for j in range(2 * d):
            p[k, i, j] = 0.0
    for i in range(d):
        x[k, i] = z[k, i]
        p[k, d + i, d + i] = 1.0
        for j in range(d):
            p[k, i, j] = r[k, i, j]


@njit(inline="always", fastmath=_FAST)
def _sources(mask: int) -> int:  # pragma: no cover - compiled
    n = 0
    while mask:
        n += mask & 1
        mask >>= 1
    return n


@njit(inline="always", fastmath=_FAST)
def _fuse(
    x: Array,
    p: Array,
    z: Array,
    r: Array,
    valid_in: NDArray[np.bool_],
    stamp_ns: int,
    source: int,
    q_acc: Array,
    prior: Prior,
    book: Book,
    cand: Candidates,
    d: int,
) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """The rules of the module docstring after the main filters' predict; returns
    which measurements the main filters took (a restart or an adoption included)."""
    n = x.shape[0]
    initialised, last_ns, rejected, in_row, reacquired, nis_out = book[:6]
    lost_after_ns, adopt_n, adopt_after_ns, gate = book[6:]
    xc, pc, c_n, c_first, c_fed, c_at, c_src = cand
    pz, pr, p_valid = prior
    work = np.empty((7, 2 * d, 2 * d))
    s, si = work[0, :d, :d], work[1, :d, :d]
    si_m, si_c = work[5, :d, :d], work[6, :d, :d]  # kept for the update that follows
    accepted = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        nis_out[k] = np.nan
        ok = valid_in[k]
        for i in range(d):
            ok = ok and np.isfinite(z[k, i])
        if not ok:
            continue
        has_prior = p_valid[k]
        lost = not initialised[k] or stamp_ns - last_ns[k] > lost_after_ns
        nis_m = _nis(z, k, r, x, k, p, d, s, si_m) if initialised[k] else np.inf
        nis_out[k] = nis_m if initialised[k] else np.nan
        live = c_n[k] > 0 and stamp_ns - c_fed[k] <= lost_after_ns
        nis_c = np.inf
        if live:
            if stamp_ns > c_at[k]:
                _predict_row(xc, pc, k, (stamp_ns - c_at[k]) / 1e9, q_acc[k], d)
            c_at[k] = stamp_ns
            nis_c = _nis(z, k, r, xc, k, pc, d, s, si_c)
        fit_m, fit_c = nis_m <= gate, nis_c <= gate
        m_prior = np.inf
        if has_prior:
            # The encoders referee: a measurement they reject is never taken; one they
            # back is taken inside the filter's gate, or outside it when the filter is
            # further from them than the measurement (the filter lagged, not the sensor).
            z_prior = _nis(z, k, r, pz, k, pr, d, s, si)
            if initialised[k]:
                m_prior = _nis(x, k, p, pz, k, pr, d, s, si)
            take = z_prior <= gate and (lost or fit_m or m_prior > z_prior)
            to_c = not take and fit_c
        elif lost:
            # Nothing to judge a lost point by but the readings' agreement over time:
            # it restarts from a candidate (step 3), never from one reading.
            to_c = fit_c
            take = not initialised[k]
        else:
            to_c = fit_c and (not fit_m or nis_c < nis_m)
            take = not to_c and fit_m
        if take:
            if lost or not fit_m:
                # Lost, or outside the gate but backed by the prior: the filter, not
                # the sensor, is wrong; it starts again here.
                if initialised[k] and not lost:
                    reacquired[k] += 1
                _start_row(x, p, k, z, r, d)
                initialised[k] = True
            else:
                _update_row(x, p, k, z, r, d, si_m, work)
            accepted[k] = True
            in_row[k] = 0
            last_ns[k] = stamp_ns
            if not fit_c:
                c_n[k] = 0  # M confirmed by what C cannot explain: C was wrong
            continue
        if initialised[k]:
            rejected[k] += 1
            in_row[k] += 1
        if to_c:
            _update_row(xc, pc, k, z, r, d, si_c, work)
            c_n[k] += 1
            c_fed[k] = stamp_ns
            c_src[k] |= 1 << source
        else:
            _start_row(xc, pc, k, z, r, d)
            c_n[k], c_first[k], c_fed[k], c_at[k] = 1, stamp_ns, stamp_ns, stamp_ns
            c_src[k] = 1 << source
        if c_n[k] < adopt_n:
            continue
        if has_prior:
            adopt = _nis(xc, k, pc, pz, k, pr, d, s, si) <= gate and (lost or m_prior > gate)
        else:
            adopt = (
                _sources(c_src[k]) >= 2
                or c_first[k] - last_ns[k] > lost_after_ns  # begun after M was lost
                or stamp_ns - c_first[k] >= adopt_after_ns
            )
        if adopt:
            for i in range(2 * d):
                x[k, i] = xc[k, i]
                for j in range(2 * d):
                    p[k, i, j] = pc[k, i, j]
            if initialised[k]:
                reacquired[k] += 1
            initialised[k] = True
            accepted[k] = True
            in_row[k] = 0
            last_ns[k] = stamp_ns
            c_n[k] = 0
    return accepted


def kernels(d: int) -> tuple[Any, Any]:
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
        source: int,
        q_acc: Array,
        prior: Prior,
        book: Book,
        cand: Candidates,
    ) -> NDArray[np.bool_]:  # pragma: no cover - compiled
        return _fuse(x, p, z, r, valid, stamp_ns, source, q_acc, prior, book, cand, d)

    return predict, update
