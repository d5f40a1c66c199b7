"""The tracker's compiled point-cloud kernels against references: voxel downsampling
and DBSCAN against open3d (the library they replace), the grid cell means against
numpy, and the foreground's robot cut (with its bounding-sphere skip) against a
plain capsule test."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.skeleton.foreground import foreground_points
from perception.skeleton.people import PeopleSettings, find_blobs
from perception.skeleton.voxel_clusters import cell_means, dbscan, voxel_down_sample
from sensors.pinhole import Intrinsics


def _cloud(seed: int, n: int, spread_m: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Clumps (people-like) and a few stray points, so DBSCAN has clusters, borders, noise.
    centres = rng.uniform(-2.0, 2.0, size=(3, 3))
    pts = centres[rng.integers(0, 3, n)] + rng.normal(size=(n, 3)) * spread_m
    return np.vstack([pts, rng.uniform(-3.0, 3.0, size=(max(n // 20, 1), 3))])


def _o3d(pts: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))


def _rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T)]


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 2500),
    spread_m=st.floats(0.02, 0.8),
    voxel_m=st.floats(0.01, 0.25),
)
def test_voxel_means_are_open3ds_to_the_bit(
    seed: int, n: int, spread_m: float, voxel_m: float
) -> None:
    pts = _cloud(seed, n, spread_m)
    ours = voxel_down_sample(pts, voxel_m)
    theirs = np.asarray(_o3d(pts).voxel_down_sample(voxel_m).points)
    assert ours.shape == theirs.shape
    assert np.array_equal(_rows(ours), _rows(theirs))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 1500),
    spread_m=st.floats(0.02, 0.5),
    eps_m=st.floats(0.02, 0.4),
    min_points=st.integers(1, 8),
)
def test_dbscan_labels_are_open3ds(
    seed: int, n: int, spread_m: float, eps_m: float, min_points: int
) -> None:
    # Same labels, numbering and border points included: same algorithm, same order.
    pts = _cloud(seed, n, spread_m)
    theirs = np.asarray(_o3d(pts).cluster_dbscan(eps_m, min_points))
    assert np.array_equal(dbscan(pts, eps_m, min_points), theirs)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 2000), cell_m=st.floats(0.02, 0.3))
def test_cell_means_are_the_bincount_means(seed: int, n: int, cell_m: float) -> None:
    pts = _cloud(seed, n, 0.3)
    cell = np.floor(pts / cell_m).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]
    _, inv = np.unique(key, return_inverse=True)
    count = np.bincount(inv).astype(float)
    means = np.stack([np.bincount(inv, weights=pts[:, a]) for a in range(3)], axis=1)
    got, got_inv = cell_means(pts, cell_m)
    assert np.array_equal(got_inv, inv.ravel())
    assert np.array_equal(got, means / count[:, None])


def test_the_kernels_refuse_bad_sizes_and_take_empty_clouds() -> None:
    with pytest.raises(ValueError, match=r"voxel_m = 0.0, must be > 0"):
        voxel_down_sample(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match=r"cell_m = -1.0, must be > 0"):
        cell_means(np.zeros((3, 3)), -1.0)
    with pytest.raises(ValueError, match=r"eps_m = nan, must be > 0"):
        dbscan(np.zeros((3, 3)), float("nan"), 2)
    with pytest.raises(ValueError, match=r"min_points = 0, must be >= 1"):
        dbscan(np.zeros((3, 3)), 0.1, 0)
    assert voxel_down_sample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    assert dbscan(np.zeros((0, 3)), 0.1, 2).shape == (0,)
    means, inv = cell_means(np.zeros((0, 3)), 0.1)
    assert means.shape == (0, 3) and inv.shape == (0,)
    bad = np.zeros((4, 3))
    bad[2, 1] = np.nan
    for f in (lambda p: voxel_down_sample(p, 0.1), lambda p: cell_means(p, 0.1)):
        with pytest.raises(ValueError, match=r"points_m: a point is not finite"):
            f(bad)
    with pytest.raises(ValueError, match=r"points_m: a point is not finite"):
        dbscan(bad, 0.1, 2)
    # Cells an int64 key cannot number: refused, not wrapped round.
    far = np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]])
    with pytest.raises(ValueError, match=r"too many cells of 1e-05 m to number"):
        voxel_down_sample(far, 1e-5)
    with pytest.raises(ValueError, match=r"too many cells of 1e-05 m to number"):
        cell_means(far, 1e-5)
    # One point: its own voxel, and noise unless one point makes a core.
    assert np.array_equal(voxel_down_sample(np.ones((1, 3)), 0.1), np.ones((1, 3)))
    assert dbscan(np.ones((1, 3)), 0.1, 2).tolist() == [-1]
    assert dbscan(np.ones((1, 3)), 0.1, 1).tolist() == [0]


def test_two_bodies_are_two_blobs_on_both_grids() -> None:
    rng = np.random.default_rng(3)
    body = rng.uniform([-0.2, -0.15, 0.0], [0.2, 0.15, 1.75], size=(3000, 3))
    pts = np.vstack([body, body + np.array([2.0, 0.0, 0.0])])
    for s in (PeopleSettings(), PeopleSettings(cluster_voxel_m=0.0)):
        blobs, rejected = find_blobs(pts, s)
        assert rejected == 0 and len(blobs) == 2
        xs = sorted(float(b.centroid_m[0]) for b in blobs)
        assert xs == pytest.approx([0.0, 2.0], abs=0.05)


K = Intrinsics(width=64, height=48, fx=58.0, fy=58.0, cx=31.5, cy=23.5)


def _inside_any(
    pts: np.ndarray, p0: np.ndarray, p1: np.ndarray, r: np.ndarray, m: float
) -> np.ndarray:
    inside = np.zeros(len(pts), bool)
    for a, b, rad in zip(p0, p1, r, strict=True):
        d = b - a
        ll = float(d @ d)
        t = np.clip((pts - a) @ d / ll, 0.0, 1.0) if ll > 0 else np.zeros(len(pts))
        e = pts - a - t[:, None] * d
        inside |= np.sqrt((e * e).sum(axis=1)) < rad + m
    return inside


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), k=st.integers(0, 9), margin_m=st.floats(0.0, 0.2))
def test_the_robot_cut_keeps_exactly_the_points_outside_every_capsule(
    seed: int, k: int, margin_m: float
) -> None:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 4.0, size=(48, 64))
    depth[rng.random((48, 64)) < 0.1] = 0.0  # no data
    mask = rng.random((48, 64)) < 0.7
    base_T_cam = np.eye(4)
    # Capsules in the view, some degenerate (a sphere), some huge.
    p0 = rng.uniform([-1.0, -1.0, 0.5], [1.0, 1.0, 4.0], size=(k, 3))
    p1 = p0 + rng.normal(size=(k, 3)) * rng.choice([0.0, 0.3, 1.0], size=(k, 1))
    r = rng.uniform(0.02, 0.6, size=k)
    every = foreground_points(depth, mask, K, base_T_cam, stride=1)
    cut = foreground_points(depth, mask, K, base_T_cam, p0, p1, r, margin_m, stride=1)
    keep = ~_inside_any(every.points_m, p0, p1, r, margin_m)
    assert np.array_equal(cut.points_m, every.points_m[keep])
    assert np.array_equal(cut.pixels, every.pixels[keep])
    assert cut.robot_pixels == int((~keep).sum())
