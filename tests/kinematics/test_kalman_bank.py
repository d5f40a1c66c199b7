"""The filter bank: same numbers as filterpy, gating of wrong depths ([HRI-3D] Fig. 8),
lost points, reacquisition, and a positive semi-definite covariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematics import KalmanBank

#: 31.25 ms: a whole number of nanoseconds, so the stamps carry exactly the dt of the reference.
DT = 1 / 32


def _filterpy_reference(
    z: np.ndarray, r: np.ndarray, q_acc: float
) -> tuple[np.ndarray, np.ndarray]:
    from filterpy.kalman import KalmanFilter

    n, d = z.shape[1], z.shape[2]
    f = np.eye(2 * d)
    f[:d, d:] = np.eye(d) * DT
    q = np.zeros((2 * d, 2 * d))
    q[:d, :d] = np.eye(d) * q_acc * DT**4 / 4
    q[:d, d:] = q[d:, :d] = np.eye(d) * q_acc * DT**3 / 2
    q[d:, d:] = np.eye(d) * q_acc * DT**2
    xs, ps = [], []
    for i in range(n):
        kf = KalmanFilter(dim_x=2 * d, dim_z=d)
        kf.x = np.r_[z[0, i], np.zeros(d)]
        kf.P = np.zeros((2 * d, 2 * d))
        kf.P[:d, :d] = r[i]
        kf.P[d:, d:] = np.eye(d)
        kf.F, kf.Q, kf.R = f, q, r[i]
        kf.H = np.hstack([np.eye(d), np.zeros((d, d))])
        for s in range(1, len(z)):
            kf.predict()
            kf.update(z[s, i])
        xs.append(kf.x.ravel())
        ps.append(kf.P)
    return np.array(xs), np.array(ps)


@pytest.mark.parametrize("dim", [1, 3])
def test_bank_agrees_with_filterpy(dim: int) -> None:
    pytest.importorskip("filterpy")
    rng = np.random.default_rng(dim)
    n, steps = 40, 60
    truth = (
        rng.normal(size=(n, dim)) + np.outer(np.arange(steps), rng.normal(size=dim))[:, None] * DT
    )
    z = truth + rng.normal(size=(steps, n, dim)) * 0.01
    a = rng.normal(size=(n, dim, dim)) * 0.01
    r = a @ np.transpose(a, (0, 2, 1)) + np.eye(dim) * 1e-5  # full, positive definite
    bank = KalmanBank(n, dim, sigma_accel=2.0, gate=1e12)
    for s in range(steps):
        bank.update(z[s], r, np.ones(n, dtype=bool), round(s * DT * 1e9))
    x_ref, p_ref = _filterpy_reference(z, r, 4.0)
    np.testing.assert_allclose(bank.x, x_ref, atol=1e-9)
    np.testing.assert_allclose(bank.p, p_ref, atol=1e-9)


def test_wrong_depths_for_a_few_frames_are_rejected() -> None:
    """[HRI-3D] Fig. 8: the depth goes wrong for a few frames when the IR is not reflected."""
    rng = np.random.default_rng(0)
    bank = KalmanBank(1, 1, sigma_accel=1.0)
    r = np.array([[[0.004**2]]])
    estimates = []
    for k in range(200):
        z = 1.2 + 0.1 * np.sin(k * DT) + rng.normal(0, 0.004)
        if 100 <= k < 104:
            z = 0.55 + rng.uniform(0, 0.3)  # wrong values
        if 104 <= k < 107:
            z = 0.0  # no data: not a measurement
        valid = np.array([z > 0])
        bank.update(np.array([[z]]), r, valid, int(k * DT * 1e9))
        estimates.append(bank.positions[0, 0])
        if k == 99:
            before = int(bank.rejected[0])
        if k == 110:
            after = int(bank.rejected[0])
    assert after - before == 4  # exactly the four wrong values (the 99 % gate also drops ~1 %)
    truth = 1.2 + 0.1 * np.sin(np.arange(200) * DT)
    assert np.abs(np.array(estimates) - truth)[95:115].max() < 0.02


def test_points_get_lost_and_come_back() -> None:
    bank = KalmanBank(2, 3, lost_after_s=0.3)
    r = np.tile(np.eye(3) * 1e-6, (2, 1, 1))
    z = np.array([[0.1, 0.2, 1.0], [0.3, 0.1, 1.2]])
    bank.update(z, r, np.array([True, True]), 0)
    for k in range(1, 20):  # the second point stops being seen
        bank.update(z, r, np.array([True, False]), int(k * DT * 1e9))
    assert bank.lost().tolist() == [False, True]
    moved = z + np.array([[0, 0, 0], [0.5, 0, 0]])
    bank.update(moved, r, np.array([True, True]), int(20 * DT * 1e9))
    assert not bank.lost().any()
    np.testing.assert_allclose(bank.positions[1], moved[1])  # restarted where it is seen


def test_a_diverged_filter_is_reacquired() -> None:
    bank = KalmanBank(1, 3, sigma_accel=0.1, reacquire_after=5)
    r = np.eye(3)[None] * 1e-6
    bank.update(np.zeros((1, 3)), r, np.array([True]), 0)
    for k in range(1, 12):  # the target jumped 30 cm and stays there
        bank.update(np.array([[0.3, 0.0, 0.0]]), r, np.array([True]), int(k * DT * 1e9))
    assert bank.reacquired[0] == 1
    assert bank.positions[0, 0] == pytest.approx(0.3, abs=1e-3)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=30, max_size=30), st.floats(1e-6, 1e-2))
def test_covariance_stays_positive_semidefinite(zs: list[float], var: float) -> None:
    bank = KalmanBank(1, 3, sigma_accel=5.0, gate=1e12)
    r = np.eye(3)[None] * var
    for k in range(10):
        bank.update(np.array([zs[3 * k : 3 * k + 3]]), r, np.array([True]), int(k * DT * 1e9))
        p = bank.p[0]
        assert np.allclose(p, p.T, atol=1e-12)
        assert np.linalg.eigvalsh(p).min() >= -1e-12


class _ReferenceBank:
    """The bank's rules written plainly, one point at a time with numpy matrices: what
    the compiled update (bookkeeping included) must agree with."""

    def __init__(self, n: int, d: int, q_acc: float, gate: float, lost_ns: int, again: int):
        self.d, self.q, self.gate, self.lost_ns, self.again = d, q_acc, gate, lost_ns, again
        self.x = np.zeros((n, 2 * d))
        self.p = np.zeros((n, 2 * d, 2 * d))
        self.init = np.zeros(n, dtype=bool)
        self.last = np.full(n, -1, dtype=np.int64)
        self.rejected = np.zeros(n, dtype=np.int64)
        self.in_row = np.zeros(n, dtype=np.int64)
        self.reacquired = np.zeros(n, dtype=np.int64)
        self.stamp: int | None = None

    def update(self, z: np.ndarray, r: np.ndarray, valid: np.ndarray, stamp: int) -> np.ndarray:
        d, eye = self.d, np.eye(self.d)
        if self.stamp is not None and stamp > self.stamp:
            dt = (stamp - self.stamp) / 1e9
            f = np.block([[eye, dt * eye], [0 * eye, eye]])
            q = self.q * np.block(
                [[dt**4 / 4 * eye, dt**3 / 2 * eye], [dt**3 / 2 * eye, dt**2 * eye]]
            )
            self.x = self.x @ f.T
            self.p = f @ self.p @ f.T + q
        self.stamp = stamp
        h = np.hstack([eye, 0 * eye])
        accepted = np.zeros(len(z), dtype=bool)
        for k in range(len(z)):
            if not (valid[k] and np.isfinite(z[k]).all()):
                continue
            stuck = self.in_row[k] >= self.again
            lost = not self.init[k] or stamp - self.last[k] > self.lost_ns
            self.reacquired[k] += bool(self.init[k] and stuck)
            if lost or stuck:
                self.x[k] = np.r_[z[k], np.zeros(d)]
                self.p[k] = np.block([[r[k], 0 * eye], [0 * eye, eye]])
                self.init[k], accepted[k] = True, True
            else:
                y = z[k] - h @ self.x[k]
                s = h @ self.p[k] @ h.T + r[k]
                if y @ np.linalg.solve(s, y) <= self.gate:
                    gain = self.p[k] @ h.T @ np.linalg.inv(s)
                    self.x[k] = self.x[k] + gain @ y
                    ikh = np.eye(2 * d) - gain @ h
                    self.p[k] = ikh @ self.p[k] @ ikh.T + gain @ r[k] @ gain.T
                    accepted[k] = True
                else:
                    self.rejected[k] += 1
                    self.in_row[k] += 1
            if accepted[k]:
                self.in_row[k] = 0
                self.last[k] = stamp
        return accepted


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_update_follows_the_plain_rules_with_gaps_outliers_and_nans(dim: int) -> None:
    """Invalid and non-finite measurements, outliers past the gate, points lost and
    stuck filters restarting: the same accepted flags, counters and states as the rules
    written out one point at a time."""
    rng = np.random.default_rng(10 + dim)
    n = 25
    bank = KalmanBank(n, dim, sigma_accel=1.5, gate=9.0, lost_after_s=0.2, reacquire_after=3)
    ref = _ReferenceBank(n, dim, 1.5**2, 9.0, bank.lost_after_ns, 3)
    stamp, counts = 0, np.zeros(3, dtype=int)
    for step in range(150):
        stamp += int(rng.integers(0, 3)) * 31_250_000 + (125_000_000 if step % 40 == 39 else 0)
        z = rng.normal(size=(n, dim)) * 0.02 + 0.01 * step
        z[rng.random(n) < 0.08] += 3.0  # outliers
        z[rng.random(n) < 0.03, 0] = np.nan
        a = rng.normal(size=(n, dim, dim)) * 0.02
        r = a @ np.transpose(a, (0, 2, 1)) + np.eye(dim) * 1e-4
        valid = rng.random(n) > 0.15
        got = bank.update(z, r, valid, stamp)
        want = ref.update(z, r, valid, stamp)
        assert got.tolist() == want.tolist(), f"step {step}"
        counts += [int(want.sum()), int((~want & valid).sum()), int(ref.reacquired.sum())]
    np.testing.assert_allclose(bank.x, ref.x, atol=1e-9)
    np.testing.assert_allclose(bank.p, ref.p, atol=1e-9)
    assert bank.rejected.tolist() == ref.rejected.tolist()
    assert bank.rejected_in_row.tolist() == ref.in_row.tolist()
    assert bank.reacquired.tolist() == ref.reacquired.tolist()
    assert bank.last_update_ns.tolist() == ref.last.tolist()
    assert counts.min() > 0  # every path was taken: accepted, refused, restarted


def test_inverse3_is_the_inverse_and_leaves_out_alone_for_a_singular_matrix() -> None:
    from kinematics import inverse3

    rng = np.random.default_rng(5)
    for _ in range(50):
        m = rng.normal(size=(3, 3))
        out = np.empty((3, 3))
        det = inverse3(m, out)
        assert det == pytest.approx(np.linalg.det(m), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(out @ m, np.eye(3), atol=1e-8)
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    out = np.full((3, 3), 7.0)
    assert inverse3(singular, out) == 0.0
    assert np.all(out == 7.0)
