"""The people stage's compiled per-blob measurements against numpy: a blob's extent
and mean (to the bit), its image footprint through the lens, and DBSCAN's
neighbour sweep whatever axis it runs along."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.skeleton.blob_kernels import blob_extent, footprint_margin_px
from perception.skeleton.voxel_clusters import dbscan
from sensors.pinhole import Intrinsics, project
from sim.scene import CameraSpec

_CAM = CameraSpec(name="c", look_from_m=(-3.0, 0.0, 1.0), look_at_m=(2.0, 0.0, 0.9))
DEPTH_T_BASE = np.linalg.inv(_CAM.base_T_depth())


def _blob(seed: int, n: int, scale_m: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * scale_m + rng.uniform(-3.0, 3.0, size=3)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 3000), scale_m=st.floats(1e-3, 3.0))
def test_the_extent_and_mean_are_numpys_to_the_bit(seed: int, n: int, scale_m: float) -> None:
    pts = _blob(seed, n, scale_m)
    lo, hi, mean = blob_extent(pts)
    assert np.array_equal(lo, pts.min(axis=0))
    assert np.array_equal(hi, pts.max(axis=0))
    assert np.array_equal(mean, pts.mean(axis=0))
    # find_blobs merges on the floor's centroid: the first two columns' mean.
    assert np.array_equal(mean[:2], pts[:, :2].mean(axis=0))


def test_an_empty_blob_has_no_extent() -> None:
    with pytest.raises(ValueError, match=r"points_m: no points"):
        blob_extent(np.zeros((0, 3)))


def _margin_numpy(pts: np.ndarray, depth_T_base: np.ndarray, k: Intrinsics) -> float:
    cam = pts @ depth_T_base[:3, :3].T + depth_T_base[:3, 3]
    if float(cam[:, 2].min()) <= 1e-6:
        return -np.inf
    u, v = project(k, cam)
    return float(
        min(u.min() + 0.5, v.min() + 0.5, k.width - 0.5 - u.max(), k.height - 0.5 - v.max())
    )


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 800),
    distorted=st.booleans(),
)
def test_the_footprint_margin_is_the_projections(seed: int, n: int, distorted: bool) -> None:
    rng = np.random.default_rng(seed)
    # People 1-5 m in front of the camera, some cut by the image's edges.
    centre = rng.uniform([0.0, -2.5, 0.0], [3.0, 2.5, 1.5])
    pts = centre + rng.uniform([-0.25, -0.25, 0.0], [0.25, 0.25, 1.8], size=(n, 3))
    dist = tuple(rng.uniform(-0.1, 0.1, 5)) if distorted else (0.0,) * 5
    k = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5, dist=dist)
    ours = footprint_margin_px(pts, DEPTH_T_BASE, k)
    assert ours == pytest.approx(_margin_numpy(pts, DEPTH_T_BASE, k), rel=1e-9, abs=1e-9)


def test_a_point_behind_the_camera_or_no_points_have_no_footprint() -> None:
    k = _CAM.depth
    behind = np.array([[2.0, 0.0, 1.0], [-4.0, 0.0, 1.0]])
    assert footprint_margin_px(behind, DEPTH_T_BASE, k) == -np.inf
    assert footprint_margin_px(np.zeros((0, 3)), DEPTH_T_BASE, k) == -np.inf


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 1200), axis=st.integers(0, 2))
def test_dbscan_labels_do_not_depend_on_the_sweeps_axis(seed: int, n: int, axis: int) -> None:
    # Clouds long along each axis in turn (people side by side, in a row, a pole):
    # the sweep picks a different axis for each, the labels are the same clusters.
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, 1.0, size=(n, 3)) * np.array([0.4, 0.4, 0.4])
    pts[:, axis] *= 8.0
    pts[: n // 2, (axis + 1) % 3] += 2.0
    labels = dbscan(pts, 0.12, 3)
    for perm in ([1, 2, 0], [2, 0, 1]):
        assert np.array_equal(dbscan(pts[:, perm], 0.12, 3), labels)
