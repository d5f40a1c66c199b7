"""The bench row that weighs the compiled voxel grid and DBSCAN against open3d's: its
clouds are the ones the tracker clusters, and both sides see the same ones."""

from __future__ import annotations

import numpy as np
import pytest

import perception.skeleton.core as skeleton_core
from perception.skeleton.people import PeopleSettings
from tools.bench.clusters_evaluate import captured_clouds, compare_with_open3d

pytest.importorskip("open3d")


def _two_bodies(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    body = np.array([0.15, 0.15, 0.45])
    return np.vstack(
        [rng.normal([1.0, 0.0, 0.9], body, (2500, 3)), rng.normal([2.2, 0.8, 0.9], body, (2500, 3))]
    )


def test_the_clouds_are_what_the_tracker_hands_find_blobs_and_the_wrap_is_undone() -> None:
    original = skeleton_core.find_blobs
    cloud = _two_bodies(0)
    with captured_clouds() as clouds:
        skeleton_core.find_blobs(cloud, PeopleSettings())
        skeleton_core.find_blobs(np.empty((0, 3)), PeopleSettings())  # empty: not kept
    assert skeleton_core.find_blobs is original
    assert len(clouds) == 1 and np.array_equal(clouds[0], cloud) and clouds[0] is not cloud


def test_both_sides_time_and_agree_on_two_bodies() -> None:
    s = PeopleSettings()
    c = compare_with_open3d([_two_bodies(1), _two_bodies(2)], s, repeats=1)
    assert c.clouds == 2 and c.same_voxels == 2 and c.same_clusters == 2
    assert c.ours_ms > 0 and c.ours_plain_ms > 0 and c.open3d_ms > 0
