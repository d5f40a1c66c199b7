"""The filter bank: same numbers as filterpy, gating of wrong depths ([HRI-3D] Fig. 8),
candidates adopted only on evidence, lost points, and a positive semi-definite
covariance."""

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
    for k in range(20, 23):  # a lost point restarts from readings that agree, not from one
        assert bank.lost().tolist() == [False, True]
        bank.update(moved, r, np.array([True, True]), int(k * DT * 1e9))
    assert not bank.lost().any()
    np.testing.assert_allclose(bank.positions[1], moved[1], atol=1e-6)  # where it is seen
    with_prior = KalmanBank(1, 3, lost_after_s=0.3)
    with_prior.update(z[:1], r[:1], np.array([True]), 0)
    prior = (moved[1:], np.eye(3)[None] * 1e-4, np.array([True]))
    with_prior.update(moved[1:], r[:1], np.array([True]), int(20 * DT * 1e9), prior=prior)
    assert not with_prior.lost()[0]  # the encoders back the first reading: restarted at it
    np.testing.assert_allclose(with_prior.positions[0], moved[1])


def _still(bank: KalmanBank, k0: int, k1: int, at: float, r: np.ndarray, **kw: object) -> None:
    for k in range(k0, k1):
        bank.update(np.array([[at, 0.0, 0.0]]), r, np.array([True]), int(k * DT * 1e9), **kw)  # type: ignore[arg-type]


def test_a_jump_with_nothing_to_judge_it_is_adopted_after_adopt_after_s() -> None:
    """One source, no prior: a far jump that stays is ridden through for adopt_after_s,
    then taken to be the target (the filter started on the wrong thing)."""
    bank = KalmanBank(1, 3, sigma_accel=0.1, adopt_after_s=0.25)
    r = np.eye(3)[None] * 1e-6
    _still(bank, 0, 10, 0.0, r)
    _still(bank, 10, 17, 0.3, r)  # 0.22 s of it
    assert bank.reacquired[0] == 0 and bank.positions[0, 0] == pytest.approx(0.0, abs=1e-3)
    _still(bank, 17, 30, 0.3, r)
    assert bank.reacquired[0] == 1
    assert bank.positions[0, 0] == pytest.approx(0.3, abs=1e-3)


def test_two_sources_agreeing_on_a_jump_are_adopted_at_once() -> None:
    bank = KalmanBank(1, 3, sigma_accel=0.1, adopt_after_s=10.0)
    r = np.eye(3)[None] * 1e-6
    _still(bank, 0, 10, 0.0, r, source=0)
    for k in range(10, 12):
        for cam in (0, 1):
            bank.update(np.array([[0.3, 0.0, 0.0]]), r, np.array([True]), int(k * DT * 1e9), cam)
    assert bank.reacquired[0] == 1 and bank.positions[0, 0] == pytest.approx(0.3, abs=1e-3)


def test_one_source_contradicted_by_another_never_takes_over() -> None:
    bank = KalmanBank(1, 3, sigma_accel=0.1, adopt_after_s=0.1)
    r = np.eye(3)[None] * 1e-6
    for k in range(60):
        t = int(k * DT * 1e9)
        bank.update(np.array([[0.0, 0.0, 0.0]]), r, np.array([True]), t, 0)
        if k >= 10:  # camera 1 sees the wrong depth for 1.6 s
            bank.update(np.array([[0.3, 0.0, 0.0]]), r, np.array([True]), t, 1)
    assert bank.reacquired[0] == 0 and bank.rejected[0] == 50
    assert bank.positions[0, 0] == pytest.approx(0.0, abs=1e-4)


def test_a_prior_backing_the_filter_rides_out_any_burst_and_one_backing_the_jump_takes_it() -> None:
    r = np.eye(3)[None] * 1e-6
    at_zero = (np.zeros((1, 3)), np.eye(3)[None] * 1e-4, np.array([True]))
    bank = KalmanBank(1, 3, sigma_accel=0.1, lost_after_s=0.5, adopt_after_s=0.1)
    _still(bank, 0, 10, 0.0, r, prior=at_zero)
    _still(bank, 10, 70, 0.3, r, prior=at_zero)  # 2 s of wrong readings
    assert bank.reacquired[0] == 0 and bank.lost()[0]  # lost, not moved
    _still(bank, 70, 72, 0.001, r, prior=at_zero)
    assert not bank.lost()[0] and bank.positions[0, 0] == pytest.approx(0.001, abs=1e-4)
    at_jump = (np.array([[0.3, 0.0, 0.0]]), np.eye(3)[None] * 1e-4, np.array([True]))
    bank = KalmanBank(1, 3, sigma_accel=0.1, adopt_after_s=10.0)
    _still(bank, 0, 10, 0.0, r)
    _still(bank, 10, 11, 0.3, r, prior=at_jump)  # taken at once: the encoders back it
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
    """The bank's rules (kinematics.kalman_kernels) written plainly, one point at a time
    with numpy matrices: what the compiled update (bookkeeping included) must agree with."""

    def __init__(
        self, n: int, d: int, q_acc: float, gate: float, lost_ns: int, adopt_n: int, adopt_ns: int
    ):
        self.d, self.q, self.gate, self.lost_ns = d, q_acc, gate, lost_ns
        self.adopt_n, self.adopt_ns = adopt_n, adopt_ns
        self.x = np.zeros((n, 2 * d))
        self.p = np.zeros((n, 2 * d, 2 * d))
        self.init = np.zeros(n, dtype=bool)
        self.last = np.full(n, -1, dtype=np.int64)
        self.rejected = np.zeros(n, dtype=np.int64)
        self.in_row = np.zeros(n, dtype=np.int64)
        self.reacquired = np.zeros(n, dtype=np.int64)
        # The candidates: state, covariance, count, first/fed/state stamps, sources.
        self.cx = np.zeros((n, 2 * d))
        self.cp = np.zeros((n, 2 * d, 2 * d))
        self.cn = np.zeros(n, dtype=np.int64)
        self.cfirst = np.zeros(n, dtype=np.int64)
        self.cfed = np.zeros(n, dtype=np.int64)
        self.cat = np.zeros(n, dtype=np.int64)
        self.csrc: list[set[int]] = [set() for _ in range(n)]
        self.stamp: int | None = None

    def _f_q(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(self.d)
        f = np.block([[eye, dt * eye], [0 * eye, eye]])
        q = self.q * np.block([[dt**4 / 4 * eye, dt**3 / 2 * eye], [dt**3 / 2 * eye, dt**2 * eye]])
        return f, q

    def _dist(self, a: np.ndarray, pa: np.ndarray, b: np.ndarray, pb: np.ndarray) -> float:
        y = a - b
        return float(y @ np.linalg.solve(pa + pb, y))

    def _start(self, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(self.d)
        return np.r_[z, np.zeros(self.d)], np.block([[r, 0 * eye], [0 * eye, eye]])

    def _kalman(
        self, x: np.ndarray, p: np.ndarray, z: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        d = self.d
        h = np.hstack([np.eye(d), np.zeros((d, d))])
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        ikh = np.eye(2 * d) - gain @ h
        return x + gain @ (z - h @ x), ikh @ p @ ikh.T + gain @ r @ gain.T

    def update(self, z, r, valid, stamp, source, prior):  # type: ignore[no-untyped-def]
        d = self.d
        if self.stamp is not None and stamp > self.stamp:
            f, q = self._f_q((stamp - self.stamp) / 1e9)
            self.x = self.x @ f.T
            self.p = f @ self.p @ f.T + q
        self.stamp = stamp
        accepted = np.zeros(len(z), dtype=bool)
        for k in range(len(z)):
            if not (valid[k] and np.isfinite(z[k]).all()):
                continue
            pos, cov = self.x[k, :d], self.p[k, :d, :d]
            lost = not self.init[k] or stamp - self.last[k] > self.lost_ns
            nis_m = self._dist(z[k], r[k], pos, cov) if self.init[k] else np.inf
            live = self.cn[k] > 0 and stamp - self.cfed[k] <= self.lost_ns
            nis_c = np.inf
            if live:
                if stamp > self.cat[k]:
                    f, q = self._f_q((stamp - self.cat[k]) / 1e9)
                    self.cx[k], self.cp[k] = f @ self.cx[k], f @ self.cp[k] @ f.T + q
                self.cat[k] = stamp
                nis_c = self._dist(z[k], r[k], self.cx[k, :d], self.cp[k, :d, :d])
            fit_m, fit_c = nis_m <= self.gate, nis_c <= self.gate
            m_prior = np.inf
            if prior is not None:
                z_prior = self._dist(z[k], r[k], prior[0][k], prior[1][k])
                if self.init[k]:
                    m_prior = self._dist(pos, cov, prior[0][k], prior[1][k])
                take = z_prior <= self.gate and (lost or fit_m or m_prior > z_prior)
                to_c = not take and fit_c
            elif lost:
                to_c, take = fit_c, not self.init[k]
            else:
                to_c = fit_c and (not fit_m or nis_c < nis_m)
                take = not to_c and fit_m
            if take:
                if lost or not fit_m:
                    self.reacquired[k] += bool(self.init[k] and not lost)
                    self.x[k], self.p[k] = self._start(z[k], r[k])
                    self.init[k] = True
                else:
                    self.x[k], self.p[k] = self._kalman(self.x[k], self.p[k], z[k], r[k])
                accepted[k], self.in_row[k], self.last[k] = True, 0, stamp
                if not fit_c:
                    self.cn[k] = 0
                continue
            if self.init[k]:
                self.rejected[k] += 1
                self.in_row[k] += 1
            if to_c:
                self.cx[k], self.cp[k] = self._kalman(self.cx[k], self.cp[k], z[k], r[k])
                self.cn[k] += 1
                self.cfed[k] = stamp
                self.csrc[k].add(source)
            else:
                self.cx[k], self.cp[k] = self._start(z[k], r[k])
                self.cn[k], self.cfirst[k], self.cfed[k], self.cat[k] = 1, stamp, stamp, stamp
                self.csrc[k] = {source}
            if self.cn[k] < self.adopt_n:
                continue
            if prior is not None:
                c_prior = self._dist(self.cx[k, :d], self.cp[k, :d, :d], prior[0][k], prior[1][k])
                adopt = c_prior <= self.gate and (lost or m_prior > self.gate)
            else:
                adopt = (
                    len(self.csrc[k]) >= 2
                    or self.cfirst[k] - self.last[k] > self.lost_ns
                    or stamp - self.cfirst[k] >= self.adopt_ns
                )
            if adopt:
                self.x[k], self.p[k] = self.cx[k].copy(), self.cp[k].copy()
                self.reacquired[k] += bool(self.init[k])
                self.init[k], accepted[k], self.in_row[k], self.last[k] = True, True, 0, stamp
                self.cn[k] = 0
        return accepted


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_update_follows_the_plain_rules_with_gaps_outliers_bursts_and_nans(dim: int) -> None:
    """Invalid and non-finite measurements, outliers past the gate, bursts of wrong
    values from one of two sources, a prior on some frames, points lost and candidates
    adopted: the same accepted flags, counters and states as the rules written out."""
    rng = np.random.default_rng(10 + dim)
    n = 25
    bank = KalmanBank(
        n, dim, sigma_accel=1.5, gate=9.0, lost_after_s=0.2, adopt_after_n=3, adopt_after_s=0.1
    )
    ref = _ReferenceBank(n, dim, 1.5**2, 9.0, bank.lost_after_ns, 3, bank.adopt_after_ns)
    stamp = 0
    counts = np.zeros(4, dtype=int)
    burst = np.zeros(n, dtype=int)
    for step in range(200):
        stamp += int(rng.integers(0, 3)) * 31_250_000 + (125_000_000 if step % 40 == 39 else 0)
        truth = 0.01 * step + np.zeros((n, dim))
        for source in (0, 1):
            z = truth + rng.normal(size=(n, dim)) * 0.02
            z[rng.random(n) < 0.05] += 3.0  # outliers
            burst = np.where(rng.random(n) < 0.03, rng.integers(3, 12, n), np.maximum(burst - 1, 0))
            if source == 1:
                z[burst > 0] += 0.5  # source 1 reads wrong for a while
            z[rng.random(n) < 0.03, 0] = np.nan
            a = rng.normal(size=(n, dim, dim)) * 0.02
            r = a @ np.transpose(a, (0, 2, 1)) + np.eye(dim) * 1e-4
            valid = rng.random(n) > 0.15
            prior = None
            if step % 3 == 0:
                pz = truth + rng.normal(size=(n, dim)) * 0.01
                prior = (
                    pz,
                    np.broadcast_to(np.eye(dim) * 0.03**2, (n, dim, dim)),
                    np.ones(n, bool),
                )
            got = bank.update(z, r, valid, stamp, source, prior)
            want = ref.update(z, r, valid, stamp, source, prior)
            assert got.tolist() == want.tolist(), f"step {step} source {source}"
            counts += [
                int(want.sum()),
                int((~want & valid).sum()),
                int(ref.reacquired.sum()),
                int((ref.cn > 1).sum()),
            ]
    np.testing.assert_allclose(bank.x, ref.x, atol=1e-9)
    np.testing.assert_allclose(bank.p, ref.p, atol=1e-9)
    assert bank.rejected.tolist() == ref.rejected.tolist()
    assert bank.rejected_in_row.tolist() == ref.in_row.tolist()
    assert bank.reacquired.tolist() == ref.reacquired.tolist()
    assert bank.last_update_ns.tolist() == ref.last.tolist()
    assert bank.candidate_n.tolist() == ref.cn.tolist()
    assert counts.min() > 0  # every path was taken: accepted, refused, adopted, candidates
    print(f"dim {dim}: accepted, refused, adopted, candidate-frames = {counts.tolist()}")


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
