"""The tracker's voxel grid and DBSCAN (``perception.skeleton.voxel_clusters``, compiled)
against open3d's own ``voxel_down_sample`` and ``cluster_dbscan`` on the clouds the
tracker clusters in a run: the bench row that decides whether the hand-written kernels
stay ([HRI-3D]'s people stage; docs/bench.md).

The clouds are the foreground clouds ``find_blobs`` receives while the tracker follows
people in the simulated cell (captured by wrapping it for one run), so both sides see
what a cell gives them.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

import perception.skeleton.core as skeleton_core
from perception.skeleton.people import PeopleSettings
from perception.skeleton.voxel_clusters import cell_means, dbscan, voxel_down_sample

__all__ = ["ClustersComparison", "captured_clouds", "compare_with_open3d", "import_rss_mb"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: What the tracker's core calls with each frame's foreground cloud.
_WRAPPED = "find_blobs"


@contextmanager
def captured_clouds() -> Iterator[list[Array]]:
    """Collects a copy of every cloud the skeleton tracker hands ``find_blobs`` inside
    the block (one process, the tracker's own module patched for the block only)."""
    clouds: list[Array] = []
    original = getattr(skeleton_core, _WRAPPED)

    def recording(points_m: Array, *args: Any, **kw: Any) -> Any:
        if len(points_m):
            clouds.append(np.array(points_m, dtype=np.float64))
        return original(points_m, *args, **kw)

    setattr(skeleton_core, _WRAPPED, recording)
    try:
        yield clouds
    finally:
        setattr(skeleton_core, _WRAPPED, original)


@dataclass(frozen=True)
class ClustersComparison:
    """Median milliseconds per cloud, and how far the two agree.

    Attributes:
        clouds: Clouds timed.
        points_median: Their median size, points.
        ours_ms: Ours as the tracker runs it: 4 cm voxels, DBSCAN on the 8 cm grid.
        ours_plain_ms: Ours the way open3d is run here: DBSCAN on the 4 cm voxels.
        open3d_ms: open3d: ``voxel_down_sample`` then ``cluster_dbscan`` on the voxels,
            building its point cloud from the array included.
        same_voxels: Clouds whose voxel means are open3d's (as sets, to 1e-9 m).
        same_clusters: Clouds whose plain DBSCAN gives open3d's number of clusters.
    """

    clouds: int
    points_median: float
    ours_ms: float
    ours_plain_ms: float
    open3d_ms: float
    same_voxels: int
    same_clusters: int


def _median_ms(f: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e3


def _rows(a: Array) -> Array:
    return a[np.lexsort(a.T[::-1])]


def compare_with_open3d(
    clouds: list[Array], s: PeopleSettings, repeats: int = 5
) -> ClustersComparison:
    """Time both on every cloud, interleaved, after one untimed call of each (open3d's
    first call and our kernels' load are not a frame's cost)."""
    import open3d as o3d

    def ours(pts: Array) -> IntArray:
        vox = voxel_down_sample(pts, s.voxel_m)
        cents, inv = cell_means(vox, s.cluster_voxel_m)
        return dbscan(cents, s.dbscan_eps_m, s.coarse_min_points)[inv]

    def ours_plain(pts: Array) -> tuple[Array, IntArray]:
        vox = voxel_down_sample(pts, s.voxel_m)
        return vox, dbscan(vox, s.dbscan_eps_m, s.dbscan_min_points)

    def theirs(pts: Array) -> tuple[Array, IntArray]:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        vox = pcd.voxel_down_sample(s.voxel_m)
        labels = vox.cluster_dbscan(s.dbscan_eps_m, s.dbscan_min_points)
        return np.asarray(vox.points), np.asarray(labels, dtype=np.int64)

    ours(clouds[0]), ours_plain(clouds[0]), theirs(clouds[0])
    t_ours, t_plain, t_theirs = [], [], []
    same_voxels = same_clusters = 0
    for pts in clouds:
        t_ours.append(_median_ms(partial(ours, pts), repeats))
        t_theirs.append(_median_ms(partial(theirs, pts), repeats))
        t_plain.append(_median_ms(partial(ours_plain, pts), repeats))
        (v1, l1), (v2, l2) = ours_plain(pts), theirs(pts)
        if v1.shape == v2.shape and np.allclose(_rows(v1), _rows(v2), atol=1e-9, rtol=0):
            same_voxels += 1
        if int(l1.max(initial=-1)) == int(l2.max(initial=-1)):
            same_clusters += 1
    return ClustersComparison(
        clouds=len(clouds),
        points_median=float(np.median([len(c) for c in clouds])),
        ours_ms=float(np.median(t_ours)),
        ours_plain_ms=float(np.median(t_plain)),
        open3d_ms=float(np.median(t_theirs)),
        same_voxels=same_voxels,
        same_clusters=same_clusters,
    )


#: Prints the interpreter's peak resident set, kB: VmHWM, which starts again at exec
#: (``getrusage``'s maximum keeps the forking parent's).
_PEAK = (
    "{}; print(next(line.split()[1] for line in open('/proc/self/status') "
    "if line.startswith('VmHWM:')))"
)


def import_rss_mb(module: str, base: str = "numpy") -> float:
    """The resident set importing ``module`` adds to a process that has ``base``, MB
    (peak resident sets of two fresh interpreters; Linux)."""

    def peak(imports: str) -> float:
        out = subprocess.run(
            [sys.executable, "-c", _PEAK.format(imports)],
            capture_output=True, text=True, timeout=120, check=True,
        ).stdout  # fmt: skip
        return int(out.split()[-1]) / 1024.0

    return peak(f"import {base}; import {module}") - peak(f"import {base}")
