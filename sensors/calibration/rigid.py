"""Camera <-> robot base from points known in both frames ([HRI-3D] section 3.2).

Two fits side by side: [HRI-3D]'s linear least squares for a general 3x4 affine
``M`` (eqs. 9-12), and a proper rigid fit (Kabsch/Umeyama, optionally with scale)
wrapped in RANSAC. The affine fit absorbs noise into shear and scale, so its
rotation part is not orthonormal ([HRI-3D]'s eq. 11 matrix is off by ~7 %:
``|M^T M - I|``); the report says by how much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError

__all__ = [
    "AffineFit",
    "RigidFit",
    "affine_fit",
    "orthonormality_error",
    "ransac_rigid_fit",
    "rigid_fit",
]

Array = NDArray[np.float64]


def orthonormality_error(m: Array) -> float:
    """Largest entry of ``|M^T M - I|`` of a 3x3 block (0 for a rotation)."""
    return float(np.abs(m.T @ m - np.eye(3)).max())


def _check_points(p_src: Array, p_dst: Array, minimum: int, need_volume: bool) -> None:
    if p_src.shape != p_dst.shape or p_src.ndim != 2 or p_src.shape[1] != 3:
        raise CalibrationError(
            f"point sets have shapes {p_src.shape} and {p_dst.shape}; need (N, 3) each"
        )
    n = len(p_src)
    if n < minimum:
        raise CalibrationError(f"{n} point pairs; need at least {minimum}")
    if not (np.isfinite(p_src).all() and np.isfinite(p_dst).all()):
        raise CalibrationError("points contain NaN or infinite values")
    centred = p_src - p_src.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    scale = max(float(s[0]), 1e-12)
    if s[1] / scale < 1e-3:
        raise CalibrationError(
            "points are collinear: the rotation about their line is undetermined"
        )
    if need_volume and s[2] / scale < 1e-3:
        raise CalibrationError(
            "points are coplanar: an affine fit needs points off one plane (use the rigid fit)"
        )


@dataclass(frozen=True)
class AffineFit:
    """[HRI-3D]'s affine least squares: ``p_dst = M [p_src; 1]``.

    Attributes:
        matrix: 4x4 with the 3x4 ``M`` on top.
        residuals_m: Per-point residual norm.
        orthonormality_error: ``max |A^T A - I|`` of its 3x3 part.
    """

    matrix: Array
    residuals_m: Array
    orthonormality_error: float


def affine_fit(p_src: Array, p_dst: Array) -> AffineFit:
    """Solve ``A x = b`` by least squares for the 12 entries of M ([HRI-3D] eqs. 9-10).

    Raises:
        CalibrationError: Fewer than 4 pairs, or degenerate (collinear/coplanar) points.
    """
    p_src, p_dst = np.asarray(p_src, dtype=float), np.asarray(p_dst, dtype=float)
    _check_points(p_src, p_dst, 4, need_volume=True)
    a = np.hstack([p_src, np.ones((len(p_src), 1))])
    x, *_ = np.linalg.lstsq(a, p_dst, rcond=None)
    m = np.eye(4)
    m[:3, :] = x.T
    res = np.linalg.norm(a @ x - p_dst, axis=1)
    return AffineFit(m, res, orthonormality_error(m[:3, :3]))


@dataclass(frozen=True)
class RigidFit:
    """``p_dst = s R p_src + t``.

    Attributes:
        matrix: ``dst_T_src`` (4x4; the rotation block is ``s R`` when scaled).
        scale: s (1 unless fitted).
        residuals_m: Per-point residual norm (all points, inliers or not).
        inliers: Mask of the points used.
    """

    matrix: Array
    scale: float
    residuals_m: Array
    inliers: NDArray[np.bool_]

    @property
    def rms_m(self) -> float:
        """Residual RMS of the inliers."""
        return float(np.sqrt(np.mean(self.residuals_m[self.inliers] ** 2)))


def _umeyama(p_src: Array, p_dst: Array, with_scale: bool) -> tuple[Array, float]:
    ms, md = p_src.mean(axis=0), p_dst.mean(axis=0)
    xs, xd = p_src - ms, p_dst - md
    cov = xd.T @ xs / len(p_src)
    u, d, vt = np.linalg.svd(cov)
    s_fix = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s_fix[2, 2] = -1.0  # a reflection would fit better: take the best rotation
    r = u @ s_fix @ vt
    scale = (
        float(np.trace(np.diag(d) @ s_fix) / np.mean(np.sum(xs**2, axis=1))) if with_scale else 1.0
    )
    t = md - scale * r @ ms
    m = np.eye(4)
    m[:3, :3] = scale * r
    m[:3, 3] = t
    return m, scale


def rigid_fit(p_src: Array, p_dst: Array, with_scale: bool = False) -> RigidFit:
    """Least-squares rotation + translation (+ scale) mapping ``p_src`` onto ``p_dst``.

    Raises:
        CalibrationError: Fewer than 3 pairs, or collinear points.
    """
    p_src, p_dst = np.asarray(p_src, dtype=float), np.asarray(p_dst, dtype=float)
    _check_points(p_src, p_dst, 3, need_volume=False)
    m, scale = _umeyama(p_src, p_dst, with_scale)
    res = np.linalg.norm(p_src @ m[:3, :3].T + m[:3, 3] - p_dst, axis=1)
    return RigidFit(m, scale, res, np.ones(len(p_src), dtype=bool))


def ransac_rigid_fit(
    p_src: Array,
    p_dst: Array,
    threshold_m: float = 0.01,
    iterations: int = 500,
    seed: int = 0,
    with_scale: bool = False,
) -> RigidFit:
    """Rigid fit robust to outlier pairs: the largest consensus of 3-point fits, refitted.

    Args:
        p_src: Points in the source frame (e.g. camera), (N, 3).
        p_dst: The same points in the target frame (e.g. robot base), (N, 3).
        threshold_m: A pair within this residual is an inlier.
        iterations: Random minimal samples tried.
        seed: Seed of the sampler.
        with_scale: Also fit a scale.

    Raises:
        CalibrationError: Too few points, degenerate points, or no consensus of at least 3.
    """
    p_src, p_dst = np.asarray(p_src, dtype=float), np.asarray(p_dst, dtype=float)
    _check_points(p_src, p_dst, 4, need_volume=False)
    rng = np.random.default_rng(seed)
    n = len(p_src)
    best = np.zeros(n, dtype=bool)
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        sample = p_src[idx] - p_src[idx].mean(axis=0)
        if np.linalg.svd(sample, compute_uv=False)[1] < 1e-6:
            continue  # a collinear sample fixes nothing
        m, _ = _umeyama(p_src[idx], p_dst[idx], with_scale)
        res = np.linalg.norm(p_src @ m[:3, :3].T + m[:3, 3] - p_dst, axis=1)
        inliers = res < threshold_m
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 3:
        raise CalibrationError(
            f"no three points agree within {threshold_m} m: "
            "wrong correspondences or threshold too tight"
        )
    m, scale = _umeyama(p_src[best], p_dst[best], with_scale)
    res = np.linalg.norm(p_src @ m[:3, :3].T + m[:3, 3] - p_dst, axis=1)
    return RigidFit(m, scale, res, res < threshold_m)
