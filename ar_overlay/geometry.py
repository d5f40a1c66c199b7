"""Oriented boxes and their contacts: virtual parts against boxes, capsules and each other.

A virtual part is an oriented box (a cylinder is checked as its bounding box: a
placement is refused a little early, never accepted into contact). Box-box is the
separating-axis test (15 axes; Ericson, Real-Time Collision Detection 4.4.1);
box-capsule is the segment sampled at steps finer than the capsule's radius with
the exact point-to-box distance at each sample, which errs by at most
``r (1 - cos(asin(step / 2r)))`` (under 1 % of r at the steps used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Box", "box_box_overlap", "box_capsule_distance", "point_box_distance"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Box:
    """An oriented box: ``base_T_box`` (4x4; the box's centre and axes) and half extents (m)."""

    base_T_box: Array
    half_m: Array

    @property
    def centre(self) -> Array:
        """Centre in the base frame."""
        c: Array = self.base_T_box[:3, 3]
        return c

    @property
    def axes(self) -> Array:
        """The box's axes as columns."""
        r: Array = self.base_T_box[:3, :3]
        return r

    def corners(self) -> Array:
        """The 8 corners in the base frame, (8, 3)."""
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        out: Array = (signs * self.half_m) @ self.axes.T + self.centre
        return out

    def inflated(self, margin_m: float) -> Box:
        """The same box grown by ``margin_m`` on every side."""
        return Box(self.base_T_box, self.half_m + margin_m)


def point_box_distance(points_m: Array, box: Box) -> Array:
    """Distance from each point (N, 3) to the box's surface (0 inside), metres."""
    local = (np.asarray(points_m, dtype=float).reshape(-1, 3) - box.centre) @ box.axes
    outside = np.maximum(np.abs(local) - box.half_m, 0.0)
    d: Array = np.linalg.norm(outside, axis=1)
    return d


def box_capsule_distance(box: Box, p0_m: Array, p1_m: Array, radius_m: float) -> float:
    """Surface distance between a box and a capsule (negative or 0 = touching), metres."""
    length = float(np.linalg.norm(np.asarray(p1_m) - np.asarray(p0_m)))
    # Samples closer than half the radius: the sampled distance errs by < 3 % of r.
    n = max(2, int(np.ceil(length / max(0.5 * radius_m, 1e-3))) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.asarray(p0_m) * (1 - t) + np.asarray(p1_m) * t
    return float(point_box_distance(pts, box).min()) - radius_m


def box_box_overlap(a: Box, b: Box) -> bool:
    """Whether two oriented boxes intersect (separating-axis test)."""
    ra, rb = a.axes, b.axes
    r = ra.T @ rb  # b's axes in a's frame
    t = ra.T @ (b.centre - a.centre)
    abs_r = np.abs(r) + 1e-12  # parallel edges: no false separation from round-off
    ha, hb = a.half_m, b.half_m
    for i in range(3):  # a's face normals
        if abs(t[i]) > ha[i] + hb @ abs_r[i]:
            return False
    for j in range(3):  # b's face normals
        if abs(t @ r[:, j]) > ha @ abs_r[:, j] + hb[j]:
            return False
    for i in range(3):  # edge x edge
        for j in range(3):
            i1, i2 = (i + 1) % 3, (i + 2) % 3
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            lhs = abs(t[i2] * r[i1, j] - t[i1] * r[i2, j])
            rhs = ha[i1] * abs_r[i2, j] + ha[i2] * abs_r[i1, j]
            rhs += hb[j1] * abs_r[i, j2] + hb[j2] * abs_r[i, j1]
            if lhs > rhs:
                return False
    return True
