"""Arms re-posed on the cloud's geodesic extremities (as NITE found head, hands and
feet: the points farthest from the torso along the surface graph).

A new person's arms are seeded so (an arm held far from the template's is found
from the first frame), and so is an arm unseen for a while (turned away, lost), and
every arm now and then: each by two-bone IK to reach the farthest extremity it can
(0.5-1.1 arm lengths from its own shoulder, not the head, not below the knees). The
caller keeps a re-seeded fit only if it explains the cloud better. (Legs re-seeded
the same way on the low extremities measured no better: the feet's error is not a
leg caught in a wrong pose.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from perception.skeleton.body_model import MODEL_JOINTS

__all__ = ["geodesic_extremities", "place_arm", "reseed_arms"]

Array = NDArray[np.float64]
_J = {n: i for i, n in enumerate(MODEL_JOINTS)}


def geodesic_extremities(
    points_m: Array, start_m: Array, edge_m: float = 0.09, count: int = 8, spread_m: float = 0.3
) -> Array:
    """The cloud's extremities by geodesic distance from ``start_m`` (the torso): the
    point farthest along the surface graph (edges between points within ``edge_m``),
    then the farthest of those more than ``spread_m`` (geodesic) from every one found,
    up to ``count``. Returns (E, 3), farthest first."""
    n = len(points_m)
    if n < 2:
        return np.zeros((0, 3))
    tree = cKDTree(points_m)
    pairs = tree.query_pairs(edge_m, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 3))
    w = np.linalg.norm(points_m[pairs[:, 0]] - points_m[pairs[:, 1]], axis=1) + 1e-6
    graph = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    src = int(tree.query(start_m)[1])
    reach = dijkstra(graph, directed=False, indices=src)
    reach[~np.isfinite(reach)] = -1.0
    out = []
    for _ in range(count):
        i = int(np.argmax(reach))
        if reach[i] < spread_m:
            break
        out.append(points_m[i])
        near = dijkstra(graph, directed=False, indices=i, limit=spread_m)
        reach[np.isfinite(near)] = -1.0
    return np.array(out).reshape(-1, 3)


def _two_bone(root: Array, target: Array, l1: float, l2: float, bend: Array) -> Array | None:
    """The middle joint of a two-bone chain from ``root`` reaching toward ``target``,
    bent toward ``bend`` (None if the target is on the root)."""
    d_vec = target - root
    dist = float(np.linalg.norm(d_vec))
    if dist < 1e-6:
        return None
    u = d_vec / dist
    d = min(dist, 0.999 * (l1 + l2))
    cos_a = float(np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0))
    pole = bend - u * float(np.dot(bend, u))
    if np.linalg.norm(pole) < 1e-6:
        pole = np.cross(u, np.array([0.0, 1.0, 0.0]))
    pole /= np.linalg.norm(pole)
    mid: Array = root + l1 * (cos_a * u + math.sqrt(1.0 - cos_a * cos_a) * pole)
    return mid


def place_arm(x: Array, side: str, target_m: Array, lengths: Array) -> Array:
    """The arm on ``side`` re-posed (two-bone IK) to put its hand at ``target_m``, the
    elbow bending down."""
    sh, el, wr, hd = (_J[f"{n}_{side}"] for n in ("shoulder", "elbow", "wrist", "hand"))
    l1, l2 = lengths[el], lengths[wr] + lengths[hd]
    mid = _two_bone(x[sh], target_m, l1, l2, np.array([0.0, 0.0, -1.0]))
    if mid is None:
        return x
    out = x.copy()
    out[el] = mid
    reach = min(float(np.linalg.norm(target_m - x[sh])), 0.999 * (l1 + l2))
    u = (target_m - x[sh]) / np.linalg.norm(target_m - x[sh])
    f = x[sh] + reach * u - mid
    f /= np.linalg.norm(f) + 1e-12
    out[wr] = mid + lengths[wr] * f
    out[hd] = out[wr] + lengths[hd] * f
    return out


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


def reseed_arms(
    x: Array, points_m: Array, lengths: Array, arms: tuple[str, ...] = ("left", "right")
) -> Array:
    """Each arm on ``arms`` re-posed to reach the farthest (geodesic) extremity it can
    (half to 1.1 arm lengths away, nearer its own shoulder than the other, not the head
    nor below the knees); an arm already there is left alone."""
    ext = geodesic_extremities(points_m, x[0])
    if len(ext) == 0:
        return x
    out = x.copy()
    head, knee = x[_J["head"]], 0.5 * (x[_J["knee_left"]] + x[_J["knee_right"]])
    used: list[int] = []

    def pick(root: int, other: int, lo: float, hi: float, ok: NDArray[np.bool_]) -> int:
        for k, e in enumerate(ext):
            d = float(np.linalg.norm(e - out[root]))
            if k in used or not ok[k] or not lo <= d <= hi:
                continue
            if np.linalg.norm(e - out[other]) < d:  # nearer the other side's root
                continue
            return k
        return -1

    high = (ext[:, 2] >= knee[2]) & (np.linalg.norm(ext - head, axis=1) >= 0.15)
    for side in arms:
        sh, hd = _J[f"shoulder_{side}"], _J[f"hand_{side}"]
        reach = lengths[_J[f"elbow_{side}"]] + lengths[_J[f"wrist_{side}"]] + lengths[hd]
        best = pick(sh, _J[f"shoulder_{_other(side)}"], 0.5 * reach, 1.1 * reach, high)
        if best >= 0 and np.linalg.norm(ext[best] - out[hd]) > 0.08:
            used.append(best)
            out = place_arm(out, side, ext[best], lengths)
    return out
