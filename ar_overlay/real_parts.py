"""Real parts on the table, from one depth camera ([HRI-3D] section 6.1).

The depth image is back-projected into the base frame; the points over the table's
top (higher than ``min_height_m``, lower than ``max_height_m``) and not inside the
robot's capsules are the parts' tops and sides. They are grouped by connected
components of the corresponding pixels (so two parts a few centimetres apart stay
two), and each group with enough points is a part: its top face is the points
within ``top_band_m`` of the group's highest; its centre is the top face's centroid
moved down by half the measured height; its yaw is the minimum-area rectangle of
the top face (so 0-90°, a box's symmetry); its footprint that rectangle's sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ar_overlay.config import FixedBox
from sensors.pinhole import Intrinsics, pixel_rays

__all__ = ["RealPart", "RealPartDetector"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RealPart:
    """A part found on the table.

    Attributes:
        position_m: Centre, base frame.
        yaw_rad: Turn about z, in [0, pi/2) (a box looks the same turned by 90°).
        size_m: Footprint (x, y along its yaw) and height, metres.
        points: Points seen on it.
    """

    position_m: Array
    yaw_rad: float
    size_m: Array
    points: int


class RealPartDetector:
    """Finds parts on a table in one depth camera's frames.

    Args:
        k_depth: Depth camera intrinsics.
        base_T_depth: Its pose in the base frame.
        table: The table's box.
        min_height_m: Lowest point over the table top that counts (noise, the table's
            own depth noise).
        max_height_m: Highest (a hand or the gripper above the table is no part).
        min_points: Smallest group taken for a part.
        top_band_m: Depth of the top face's band.
        min_footprint_m: Narrowest top face taken for a part: a sliver (a part's side
            seen past the gripper holding it, a marker ball on the tool, what the arm
            leaves of the fixture) is none, and a program sent to it would pick at
            nothing.
    """

    def __init__(
        self,
        k_depth: Intrinsics,
        base_T_depth: Array,
        table: FixedBox,
        min_height_m: float = 0.012,
        max_height_m: float = 0.15,
        min_points: int = 30,
        top_band_m: float = 0.008,
        min_footprint_m: float = 0.03,
    ) -> None:
        rays = pixel_rays(k_depth)
        self.rays_z1 = rays / rays[..., 2:3]
        self.base_T_depth = base_T_depth
        self.table = table
        self.top_z = table.center_m[2] + table.size_m[2] / 2
        self.min_h, self.max_h = min_height_m, max_height_m
        self.min_points = min_points
        self.top_band = top_band_m
        self.min_footprint = min_footprint_m
        c, s = np.cos(table.yaw_rad), np.sin(table.yaw_rad)
        self._table_R = np.array([[c, -s], [s, c]])
        # A pixel at depth z lies at z * ray + t in the base frame, and at
        # z * (ray's xy in the table's frame) + offset over the table: the rays in
        # those frames are the same every frame, one (H, W) plane per coordinate.
        r, t = base_T_depth[:3, :3], base_T_depth[:3, 3]
        self._t = t
        self._ray_base = np.ascontiguousarray(self.rays_z1 @ r.T)
        self._ray_z = np.ascontiguousarray(self._ray_base[..., 2])
        ray_local = self._ray_base[..., :2] @ self._table_R
        self._ray_lx = np.ascontiguousarray(ray_local[..., 0])
        self._ray_ly = np.ascontiguousarray(ray_local[..., 1])
        self._local0 = (t[:2] - np.asarray(table.center_m[:2])) @ self._table_R

    def detect(
        self,
        depth_m: Array,
        robot_p0: Array | None = None,
        robot_p1: Array | None = None,
        robot_radius: Array | None = None,
    ) -> list[RealPart]:
        """The parts in one depth frame (metres, 0 = no data), robot capsules excluded."""
        valid = depth_m > 0
        h = depth_m * self._ray_z + (self._t[2] - self.top_z)
        half = np.asarray(self.table.size_m[:2]) / 2
        on = valid & (h > self.min_h) & (h < self.max_h)
        on &= np.abs(depth_m * self._ray_lx + self._local0[0]) < half[0]
        on &= np.abs(depth_m * self._ray_ly + self._local0[1]) < half[1]
        if robot_p0 is not None and robot_p1 is not None and robot_radius is not None:
            rows, cols = np.nonzero(on)
            pts = self._ray_base[rows, cols] * depth_m[rows, cols][:, None] + self._t
            inside = _inside_capsules(pts, robot_p0, robot_p1, robot_radius + 0.01)
            on[rows[inside], cols[inside]] = False
        n, labels, stats, _ = cv2.connectedComponentsWithStats(on.astype(np.uint8), connectivity=8)
        # Depth noise over the table makes hundreds of specks: the groups are cut out of
        # one sort of the labelled pixels, and only those big enough, instead of one
        # full-image comparison per label. Within a group the pixels keep their row-major
        # order (a stable sort of row-major pixels), as a boolean mask would give them.
        big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= self.min_points]
        if not big:
            return []
        rows, cols = np.nonzero(labels)
        order = np.argsort(labels[rows, cols], kind="stable")
        rows, cols = rows[order], cols[order]
        pixels = self._ray_base[rows, cols] * depth_m[rows, cols][:, None] + self._t
        ends = np.cumsum(stats[:, cv2.CC_STAT_AREA])  # label k's pixels end at ends[k] - ends[0]
        parts = []
        for k in big:
            group = pixels[ends[k - 1] - ends[0] : ends[k] - ends[0]]
            top = group[:, 2].max()
            face = group[group[:, 2] > top - self.top_band]
            if len(face) < max(8, self.min_points // 4):
                continue
            _, (side_a, side_b), angle = cv2.minAreaRect(face[:, :2].astype(np.float32))
            if min(side_a, side_b) < self.min_footprint:
                continue
            yaw = np.radians(angle) % (np.pi / 2)
            height = float(np.median(face[:, 2])) - self.top_z
            centre = np.array([float(np.mean(face[:, 0])), float(np.mean(face[:, 1]))])
            parts.append(
                RealPart(
                    np.array([centre[0], centre[1], self.top_z + height / 2]),
                    float(yaw),
                    np.array([side_a, side_b, height]),
                    len(group),
                )
            )
        return parts


def _inside_capsules(pts: Array, p0: Array, p1: Array, radius: Array) -> NDArray[np.bool_]:
    """Which points (N, 3) lie inside any capsule."""
    inside = np.zeros(len(pts), dtype=bool)
    for a, b, rad in zip(p0, p1, radius, strict=True):
        ab = b - a
        denom = float(ab @ ab)
        s = np.clip(((pts - a) @ ab) / denom, 0, 1) if denom > 0 else np.zeros(len(pts))
        d = np.linalg.norm(pts - (a + s[:, None] * ab), axis=1)
        inside |= d < rad
    return inside
