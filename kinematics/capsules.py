"""Capsule collision geometry and vectorised segment-segment distances.

A capsule is a segment with a radius; the distance between two capsules is
the segment distance minus both radii (negative = penetration). All pairs of
two capsule sets are computed in one compiled loop (numba; Ericson,
Real-Time Collision Detection, 5.1.9, with the degenerate cases handled):
the safety supervisor runs this for every pair of arm and body capsules on
every cycle, where numpy's per-call overhead alone would exceed its budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.transforms import apply_transform

if TYPE_CHECKING:
    from kinematics.model import ArmModel

__all__ = ["ArmCapsules", "CapsuleSet", "ClosestPair", "closest_pair", "segment_distances"]

Array = NDArray[np.float64]
#: Squared length below which a segment is a point (1e-10 m: far below any tolerance).
_EPS = 1e-20


@dataclass(frozen=True)
class CapsuleSet:
    """Capsules in one frame: ends ``p0``, ``p1`` (K, 3) in metres, radii (K,), names."""

    p0: Array
    p1: Array
    radius: Array
    names: tuple[str, ...]

    @classmethod
    def points(
        cls, points: Array, radius_m: float | Array = 0.0, names: tuple[str, ...] = ()
    ) -> CapsuleSet:
        """Spheres (zero-length capsules) at ``points`` (K, 3)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        r = np.broadcast_to(np.asarray(radius_m, dtype=float), (len(pts),)).copy()
        return cls(pts, pts.copy(), r, names or tuple(f"p{i}" for i in range(len(pts))))

    def __len__(self) -> int:
        return len(self.radius)


@njit(cache=True)
def _parallel_pair(
    a: float,
    b: float,
    c: float,
    e: float,
    f: float,
    rx: float,
    ry: float,
    rz: float,
    d1x: float,
    d1y: float,
    d1z: float,
    d2x: float,
    d2y: float,
    d2z: float,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """``(s, t)`` of the closest pair of two (nearly) parallel segments: the best of each
    segment's ends against the other segment."""
    best, bs, bt = math.inf, 0.0, 0.0
    for k in range(4):
        if k == 0:
            s, t = 0.0, min(max(f / e, 0.0), 1.0)
        elif k == 1:
            s, t = 1.0, min(max((b + f) / e, 0.0), 1.0)
        elif k == 2:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
        px = rx + s * d1x - t * d2x
        py = ry + s * d1y - t * d2y
        pz = rz + s * d1z - t * d2z
        d2 = px * px + py * py + pz * pz
        if d2 < best:
            best, bs, bt = d2, s, t
    return bs, bt


@njit(cache=True)
def _segments_kernel(
    a0: Array, a1: Array, b0: Array, b1: Array, dist: Array, s_out: Array, t_out: Array
) -> None:  # pragma: no cover - compiled
    n, m = a0.shape[0], b0.shape[0]
    for i in range(n):
        d1x, d1y, d1z = a1[i, 0] - a0[i, 0], a1[i, 1] - a0[i, 1], a1[i, 2] - a0[i, 2]
        a = d1x * d1x + d1y * d1y + d1z * d1z
        for j in range(m):
            d2x, d2y, d2z = b1[j, 0] - b0[j, 0], b1[j, 1] - b0[j, 1], b1[j, 2] - b0[j, 2]
            rx, ry, rz = a0[i, 0] - b0[j, 0], a0[i, 1] - b0[j, 1], a0[i, 2] - b0[j, 2]
            e = d2x * d2x + d2y * d2y + d2z * d2z
            f = d2x * rx + d2y * ry + d2z * rz
            if a <= _EPS and e <= _EPS:  # two points
                s, t = 0.0, 0.0
            elif a <= _EPS:  # A is a point
                s, t = 0.0, min(max(f / e, 0.0), 1.0)
            else:
                c = d1x * rx + d1y * ry + d1z * rz
                if e <= _EPS:  # B is a point
                    s, t = min(max(-c / a, 0.0), 1.0), 0.0
                else:
                    b = d1x * d2x + d1y * d2y + d1z * d2z
                    denom = a * e - b * b
                    if denom > 1e-12 * a * e:
                        s = min(max((b * f - c * e) / denom, 0.0), 1.0)
                        t = (b * s + f) / e
                        if t < 0.0:
                            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
                        elif t > 1.0:
                            t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
                    else:
                        # (Nearly) parallel: the closest pair has an end of one segment;
                        # try all four ends (s = 0 alone misses a pair closer at s = 1
                        # when the two are not exactly parallel).
                        s, t = _parallel_pair(
                            a, b, c, e, f, rx, ry, rz, d1x, d1y, d1z, d2x, d2y, d2z
                        )
            px = rx + s * d1x - t * d2x
            py = ry + s * d1y - t * d2y
            pz = rz + s * d1z - t * d2z
            dist[i, j] = math.sqrt(px * px + py * py + pz * pz)
            s_out[i, j] = s
            t_out[i, j] = t


def segment_distances(a0: Array, a1: Array, b0: Array, b1: Array) -> tuple[Array, Array, Array]:
    """Distances between every segment of A (N, 3) and every segment of B (M, 3).

    The closest points are ``a0 + s (a1 - a0)`` on A and ``b0 + t (b1 - b0)`` on B.

    Returns:
        ``(distance (N, M) in metres, s (N, M), t (N, M))``, s and t in [0, 1].
    """
    n, m = len(a0), len(b0)
    dist, s, t = np.empty((n, m)), np.empty((n, m)), np.empty((n, m))
    _segments_kernel(
        np.ascontiguousarray(a0, dtype=np.float64),
        np.ascontiguousarray(a1, dtype=np.float64),
        np.ascontiguousarray(b0, dtype=np.float64),
        np.ascontiguousarray(b1, dtype=np.float64),
        dist,
        s,
        t,
    )
    return dist, s, t


@dataclass(frozen=True)
class ClosestPair:
    """The closest pair of capsules between two sets.

    Attributes:
        distance_m: Surface distance (segment distance minus radii; < 0 overlaps).
        index_a: Capsule index in set A.
        index_b: Capsule index in set B.
        point_a: Closest point on A's surface, metres.
        point_b: Closest point on B's surface.
        all_distances_m: Surface distance of every pair, (N, M).
    """

    distance_m: float
    index_a: int
    index_b: int
    point_a: Array
    point_b: Array
    all_distances_m: Array


def closest_pair(a: CapsuleSet, b: CapsuleSet) -> ClosestPair:
    """Minimum surface distance between capsule sets ``a`` and ``b`` and where it is."""
    dist, s, t = segment_distances(a.p0, a.p1, b.p0, b.p1)
    surface = dist - a.radius[:, None] - b.radius[None, :]
    k = int(np.argmin(surface))
    i, j = divmod(k, surface.shape[1])
    ca = a.p0[i] + s[i, j] * (a.p1[i] - a.p0[i])
    cb = b.p0[j] + t[i, j] * (b.p1[j] - b.p0[j])
    axis = cb - ca
    n = float(np.linalg.norm(axis))
    u = axis / n if n > _EPS else np.array([0.0, 0.0, 1.0])
    return ClosestPair(
        distance_m=float(surface[i, j]),
        index_a=i,
        index_b=j,
        point_a=ca + u * a.radius[i],
        point_b=cb - u * b.radius[j],
        all_distances_m=surface,
    )


class ArmCapsules:
    """The arm's collision capsules (from its config) placed at joint angles ``q``.

    Args:
        arm: The arm model.
    """

    def __init__(self, arm: ArmModel) -> None:
        self.arm = arm
        specs = arm.config.capsules
        self.names = tuple(c.name for c in specs)
        self.frames = tuple(c.frame for c in specs)
        self.local_p0 = np.array([c.p0_m for c in specs], dtype=float).reshape(-1, 3)
        self.local_p1 = np.array([c.p1_m for c in specs], dtype=float).reshape(-1, 3)
        self.radius = np.array([c.radius_m for c in specs], dtype=float)

    def at(self, q: Array) -> CapsuleSet:
        """The capsules in the base frame at joint angles ``q``."""
        poses = self.arm.fk_all(q)
        p0 = np.empty_like(self.local_p0)
        p1 = np.empty_like(self.local_p1)
        for k, frame in enumerate(self.frames):
            t = poses[frame]
            p0[k] = apply_transform(t, self.local_p0[k])
            p1[k] = apply_transform(t, self.local_p1[k])
        return CapsuleSet(p0, p1, self.radius, self.names)
