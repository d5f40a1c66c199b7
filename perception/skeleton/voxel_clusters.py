"""Voxel-grid downsampling and DBSCAN of a point cloud, compiled (numba).

They compute what open3d's ``PointCloud.voxel_down_sample`` and
``PointCloud.cluster_dbscan`` compute, for the tracker's few thousand points, without
building open3d clouds and without importing open3d into the tracker's process;
``hricell bench skeleton``'s ``skeleton.clusters_ms`` times both on the tracker's own
clouds (docs/bench.md, "Why it is built this way").

- :func:`voxel_down_sample`: the grid is anchored half a voxel below the cloud's
  lowest corner, as in open3d; each occupied voxel gives the mean of its points,
  summed in input order, so the means are open3d's to the bit. The voxels come in the
  order of their grid index (open3d's is its hash table's).
- :func:`dbscan`: neighbours closer than ``eps_m`` (strictly, as open3d's radius
  search), the point itself included in the count; clusters numbered in the order of
  their first core point, and a border point belongs to the first cluster that
  reaches it, as in open3d. Noise is -1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit

__all__ = ["cell_means", "dbscan", "voxel_down_sample"]

Array = NDArray[np.float64]


#: ``_grid_keys`` status: a point is NaN or infinite.
_NOT_FINITE = 1
#: ``_grid_keys`` status: the cloud spans more cells than an int64 key can number.
_TOO_MANY_CELLS = 2


@njit(cache=True, nogil=True)
def _grid_keys(
    points: Array, cell: float, anchored: bool
) -> tuple[NDArray[np.int64], int]:  # pragma: no cover - compiled
    """Each point's cell ``floor((p - origin) / cell)`` as one integer, ordered as the
    cells' (x, y, z) indices are; the origin is half a cell below the points' lowest
    corner if ``anchored``, else 0. Also a status: 0, or why there are no keys."""
    n = points.shape[0]
    keys = np.empty(n, np.int64)
    origin = np.zeros(3)
    if anchored:
        for a in range(3):
            origin[a] = points[:, a].min() - 0.5 * cell
    idx = np.empty((n, 3), np.int64)
    for i in range(n):
        for a in range(3):
            f = np.floor((points[i, a] - origin[a]) / cell)
            if not np.isfinite(f):
                return keys, _NOT_FINITE
            if abs(f) > 2.0**40:
                return keys, _TOO_MANY_CELLS
            idx[i, a] = np.int64(f)
    lo = np.empty(3, np.int64)
    span = np.empty(3, np.int64)
    cells = 1.0
    for a in range(3):
        lo[a] = idx[:, a].min()
        span[a] = idx[:, a].max() - lo[a] + 1
        cells *= span[a]
    if cells > 2.0**62:
        return keys, _TOO_MANY_CELLS
    for i in range(n):
        keys[i] = ((idx[i, 0] - lo[0]) * span[1] + idx[i, 1] - lo[1]) * span[2] + idx[i, 2] - lo[2]
    return keys, 0


@njit(cache=True, nogil=True)
def _cell_means(
    points: Array, keys: NDArray[np.int64]
) -> tuple[Array, NDArray[np.int64]]:  # pragma: no cover - compiled
    """The mean point of each distinct key, in key order, and each point's mean.

    The keys go into an open-addressed hash table in input order, so each cell's
    points are summed in input order (as a stable sort's runs would sum them); only
    the distinct keys are sorted after. A cloud has a few thousand points in a few
    hundred cells: sorting every point's key was most of the cost."""
    n = points.shape[0]
    size = 16
    while size < 2 * n:
        size *= 2
    shift = np.uint64(64 - int(np.log2(size)))
    slot_key = np.empty(size, np.int64)
    slot_cell = np.full(size, -1, np.int64)
    sums = np.zeros((n, 3))
    count = np.zeros(n, np.int64)
    first = np.empty(n, np.int64)  # each cell's key, by first appearance
    cell = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        k = keys[i]
        # Fibonacci hashing: the high bits of k * 2**64 / phi.
        h = np.int64((np.uint64(k) * np.uint64(11400714819323198485)) >> shift)
        while slot_cell[h] >= 0 and slot_key[h] != k:
            h = (h + 1) & (size - 1)
        c = slot_cell[h]
        if c < 0:
            c = m
            slot_key[h] = k
            slot_cell[h] = c
            first[c] = k
            m += 1
        for a in range(3):
            sums[c, a] += points[i, a]
        count[c] += 1
        cell[i] = c
    order = np.argsort(first[:m])
    rank = np.empty(m, np.int64)
    out = np.empty((m, 3))
    for r in range(m):
        c = order[r]
        rank[c] = r
        for a in range(3):
            out[r, a] = sums[c, a] / count[c]
    for i in range(n):
        cell[i] = rank[cell[i]]
    return out, cell


def _means(
    points_m: Array, cell_m: float, anchored: bool, name: str
) -> tuple[Array, NDArray[np.int64]]:
    """The cell means and each point's cell (see :func:`cell_means`); ``name`` is the
    cell size's, for the error."""
    if not cell_m > 0.0:
        raise ValueError(f"{name} = {cell_m}, must be > 0")
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.empty((0, 3)), np.empty(0, np.int64)
    keys, status = _grid_keys(pts, float(cell_m), anchored)
    if status == _NOT_FINITE:
        raise ValueError("points_m: a point is not finite")
    if status == _TOO_MANY_CELLS:
        extent = np.ptp(pts, axis=0)
        raise ValueError(
            f"points_m spans {extent.tolist()} m: too many cells of {cell_m} m to number"
        )
    # Within a cell the points are summed in input order, as open3d's voxels and
    # numpy's bincount sum them.
    return _cell_means(pts, keys)  # type: ignore[no-any-return]


def voxel_down_sample(points_m: Array, voxel_m: float) -> Array:
    """The mean point of each occupied voxel of side ``voxel_m`` (metres) of
    ``points_m`` (N, 3, metres); (M, 3), in grid-index order.

    Raises:
        ValueError: ``voxel_m`` is not positive, a point is not finite, or the points
            span more voxels than an int64 numbers.
    """
    # Anchored half a voxel below the lowest corner, as open3d's grid is.
    return _means(points_m, voxel_m, True, "voxel_m")[0]


def cell_means(points_m: Array, cell_m: float) -> tuple[Array, NDArray[np.int64]]:
    """The mean point of each occupied cell of side ``cell_m`` (metres) of the grid at
    the origin (``floor(p / cell_m)``), in grid-index order, and each point's cell.

    Args:
        points_m: (N, 3) points, metres.
        cell_m: Cell side, metres.

    Returns:
        ``(means (M, 3), cell (N,))``: ``means[cell[i]]`` holds point ``i``.

    Raises:
        ValueError: ``cell_m`` is not positive, a point is not finite, or the points
            span more cells than an int64 numbers.
    """
    return _means(points_m, cell_m, False, "cell_m")


@njit(cache=True, nogil=True)
def _sweep_axis(points: Array, eps: float) -> int:  # pragma: no cover - compiled
    """The axis along which the fewest pairs of ``points`` are within ``eps``, as
    slabs ``eps`` thick estimate it (the sum of their squared counts)."""
    best, best_pairs = 0, np.inf
    for a in range(3):
        lo = points[:, a].min()
        bins = min(int((points[:, a].max() - lo) / eps) + 1, 1 << 16)
        counts = np.zeros(bins, np.int64)
        for i in range(points.shape[0]):
            counts[min(int((points[i, a] - lo) / eps), bins - 1)] += 1
        pairs = 0.0
        for b in range(bins):
            pairs += counts[b] * counts[b]
        if pairs < best_pairs:
            best, best_pairs = a, pairs
    return best


@njit(cache=True, nogil=True)
def _neighbours(
    points: Array, eps: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover - compiled
    """CSR lists (start offsets, indices) of each point's neighbours, itself excluded:
    a sweep along one axis, so only pairs less than ``eps`` apart along it are
    measured. The axis is the one with the fewest such pairs, as slabs ``eps`` thick
    count them (two people side by side: z, a third of x's pairs). DBSCAN's labels do
    not depend on the order of a point's neighbours."""
    n = points.shape[0]
    s = _sweep_axis(points, eps)
    o1, o2 = (s + 1) % 3, (s + 2) % 3
    order = np.argsort(points[:, s], kind="mergesort")
    eps2 = eps * eps
    pairs_a = []
    pairs_b = []
    for r in range(n):
        i = order[r]
        for t in range(r + 1, n):
            j = order[t]
            d0 = points[j, s] - points[i, s]
            if d0 >= eps:
                break
            d1 = points[j, o1] - points[i, o1]
            d2 = points[j, o2] - points[i, o2]
            if d0 * d0 + d1 * d1 + d2 * d2 < eps2:
                pairs_a.append(i)
                pairs_b.append(j)
    counts = np.zeros(n + 1, np.int64)
    for p in range(len(pairs_a)):
        counts[pairs_a[p] + 1] += 1
        counts[pairs_b[p] + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    nbs = np.empty(2 * len(pairs_a), np.int64)
    for p in range(len(pairs_a)):
        a, b = pairs_a[p], pairs_b[p]
        nbs[fill[a]] = b
        fill[a] += 1
        nbs[fill[b]] = a
        fill[b] += 1
    return start, nbs


@njit(cache=True, nogil=True)
def _dbscan(
    points: Array, eps: float, min_points: int
) -> NDArray[np.int64]:  # pragma: no cover - compiled
    n = points.shape[0]
    start, nbs = _neighbours(points, eps)
    undefined = -2
    labels = np.full(n, undefined, np.int64)
    # Each point is labelled once and pushes its neighbours once: len(nbs) in all.
    stack = np.empty(len(nbs) + 1, np.int64)
    cluster = 0
    for idx in range(n):
        if labels[idx] != undefined:
            continue
        if start[idx + 1] - start[idx] + 1 < min_points:  # + 1: the point itself
            labels[idx] = -1
            continue
        labels[idx] = cluster
        top = 0
        for q in range(start[idx], start[idx + 1]):
            stack[top] = nbs[q]
            top += 1
        while top > 0:
            top -= 1
            nb = stack[top]
            if labels[nb] == -1:
                labels[nb] = cluster  # noise reached from a core point: a border point
            if labels[nb] != undefined:
                continue
            labels[nb] = cluster
            if start[nb + 1] - start[nb] + 1 >= min_points:
                for q in range(start[nb], start[nb + 1]):
                    if labels[nbs[q]] < 0:  # undefined or noise
                        stack[top] = nbs[q]
                        top += 1
        cluster += 1
    return labels


def dbscan(points_m: Array, eps_m: float, min_points: int) -> NDArray[np.int64]:
    """DBSCAN cluster labels of ``points_m`` (N, 3, metres), -1 = noise.

    Args:
        points_m: The points.
        eps_m: Neighbourhood radius, metres (neighbours are strictly nearer).
        min_points: Points within ``eps_m`` (the point itself included) that make a
            core point.

    Raises:
        ValueError: ``eps_m`` not positive, ``min_points`` below 1, or a point not
            finite.
    """
    if not eps_m > 0.0:
        raise ValueError(f"eps_m = {eps_m}, must be > 0")
    if min_points < 1:
        raise ValueError(f"min_points = {min_points}, must be >= 1")
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.empty(0, np.int64)
    if not np.isfinite(pts).all():
        raise ValueError("points_m: a point is not finite")
    labels: NDArray[np.int64] = _dbscan(pts, float(eps_m), int(min_points))
    return labels
