"""The joint-space EKF's compiled marker correction against the numpy algebra it
replaced (the same equations written with numpy calls)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.arm_tracker.ekf_kernels import ACCEPTED, GATED, SINGULAR, fuse_marker


def _numpy_fuse(
    x: np.ndarray,
    p: np.ndarray,
    jac: np.ndarray,
    n: int,
    block: int,
    lever: np.ndarray,
    r: np.ndarray,
    innov: np.ndarray,
    cov: np.ndarray,
    gate: float,
) -> tuple[int, np.ndarray, np.ndarray]:
    def skew(v: np.ndarray) -> np.ndarray:
        return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])

    dim = len(x)
    h = np.zeros((3, dim))
    h[:, :n] = jac[:3] - skew(lever) @ jac[3:]
    h[:, block : block + 6] = np.hstack([np.eye(3), -skew(r)])
    ph = p @ h.T
    s = h @ ph + cov
    try:
        s_inv = np.linalg.inv(s)
    except np.linalg.LinAlgError:
        return SINGULAR, x, p
    if float(innov @ s_inv @ innov) > gate:
        return GATED, x, p
    gain = ph @ s_inv
    ikh = np.eye(dim) - gain @ h
    return ACCEPTED, x + gain @ innov, ikh @ p @ ikh.T + gain @ cov @ gain.T


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31), cameras=st.integers(1, 3), gate=st.floats(0.5, 30.0))
def test_the_compiled_correction_is_the_numpy_algebra(seed: int, cameras: int, gate: float) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    dim = n + 6 * cameras
    a = rng.normal(size=(dim, dim)) * rng.uniform(1e-4, 1e-1)
    p = a @ a.T + np.eye(dim) * 1e-8
    x = rng.normal(size=dim) * 1e-3
    jac = rng.normal(size=(6, n))
    block = n + 6 * int(rng.integers(0, cameras))
    lever, r = rng.normal(size=3) * 0.1, rng.normal(size=3) * 2.0
    innov = rng.normal(size=3) * rng.choice([1e-4, 1e-2, 1.0])
    c = rng.normal(size=(3, 3)) * 3e-3
    cov = c @ c.T + np.eye(3) * 1e-6
    want, x_ref, p_ref = _numpy_fuse(x, p, jac, n, block, lever, r, innov, cov, gate)
    x_got, p_got = x.copy(), p.copy()
    got = fuse_marker(x_got, p_got, jac, n, block, lever, r, innov, cov, gate)
    assert got == want
    scale = float(np.abs(p_ref).max())
    assert np.allclose(x_got, x_ref, rtol=1e-9, atol=1e-12)
    assert np.allclose(p_got, p_ref, rtol=1e-7, atol=1e-9 * scale)
    # Joseph form: still symmetric positive semi-definite.
    assert np.allclose(p_got, p_got.T, atol=1e-12 * scale)
    assert float(np.linalg.eigvalsh(0.5 * (p_got + p_got.T)).min()) >= -1e-9 * scale


def test_a_singular_or_non_finite_innovation_covariance_leaves_the_state_alone() -> None:
    n, dim = 6, 12
    x, p = np.zeros(dim), np.zeros((dim, dim))
    jac = np.zeros((6, n))
    args = (jac, n, n, np.zeros(3), np.zeros(3), np.ones(3))
    assert fuse_marker(x, p, *args, np.zeros((3, 3)), 11.3) == SINGULAR
    assert fuse_marker(x, p, *args, np.full((3, 3), np.nan), 11.3) == SINGULAR
    assert not x.any() and not p.any()
