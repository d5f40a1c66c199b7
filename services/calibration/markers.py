"""Marker centres for calibration: a sphere of known radius fitted to the depth pixels of
each coloured marker the RGB image shows.

The arm tracker's fast estimate (the median visible point moved back by r / sqrt(2))
is biased by a few millimetres depending on the view; a calibration wants the
centre itself, so here the visible cap is fitted with a sphere of the marker's
radius (Gauss-Newton, trimmed). Blobs come from the tracker's colour detector.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics.transforms import apply_transform, invert_transform
from sensors.pinhole import Intrinsics, project, undistort

__all__ = ["marker_centres"]

Array = NDArray[np.float64]

#: Fewest depth pixels on a marker for a sphere fit.
MIN_PIXELS = 12


def _window(
    box: tuple[int, int, int, int], k_depth: Intrinsics, k_rgb: Intrinsics, depth_T_rgb: Array
) -> tuple[int, int, int, int]:
    """The depth-image rectangle that can hold an RGB box (its rays between 0.3 and 8 m)."""
    x, y, w, h = box
    corners = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=float)
    rays = np.column_stack(
        [(corners[:, 0] - k_rgb.cx) / k_rgb.fx, (corners[:, 1] - k_rgb.cy) / k_rgb.fy, np.ones(4)]
    )
    pts = np.vstack([rays * 0.3, rays * 8.0])
    u, v = project(k_depth, apply_transform(depth_T_rgb, pts))
    margin = 4
    u0 = int(np.clip(np.floor(u.min()) - margin, 0, k_depth.width))
    u1 = int(np.clip(np.ceil(u.max()) + margin, 0, k_depth.width))
    v0 = int(np.clip(np.floor(v.min()) - margin, 0, k_depth.height))
    v1 = int(np.clip(np.ceil(v.max()) + margin, 0, k_depth.height))
    return u0, u1, v0, v1


def _fit_sphere(points: Array, radius_m: float) -> Array | None:
    """Centre of a sphere of known radius through points on its visible cap (camera frame)."""
    c = np.median(points, axis=0)
    c = c + c / np.linalg.norm(c) * radius_m * 0.7  # the centre lies behind the cap
    keep = np.ones(len(points), dtype=bool)
    for _ in range(15):
        diff = points - c
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
        res = dist - radius_m
        keep = np.abs(res) < max(0.004, 3.0 * float(np.std(res[keep])))
        if keep.sum() < MIN_PIXELS:
            return None
        jac = -diff[keep] / dist[keep, None]
        step, *_ = np.linalg.lstsq(jac, -res[keep], rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-7:
            break
    return c


def marker_centres(
    rgb: NDArray[np.uint8],
    depth_m: Array,
    k_depth: Intrinsics,
    k_rgb: Intrinsics,
    rgb_T_depth: Array,
    radius_m: float,
) -> list[Array | None]:
    """Each marker's centre in the depth camera frame (metres), None where it is not seen.

    Args:
        rgb: Colour image (RGB order).
        depth_m: Depth image, metres (0 = no data).
        k_depth: Depth camera intrinsics.
        k_rgb: Colour camera intrinsics.
        rgb_T_depth: Registration between the two (identity for an aligned stream).
        radius_m: Marker sphere radius.
    """
    from perception.arm_tracker.markers import find_marker_blobs

    depth_T_rgb = invert_transform(rgb_T_depth)
    out: list[Array | None] = []
    for blob in find_marker_blobs(rgb):
        if blob is None:
            out.append(None)
            continue
        u0, u1, v0, v1 = _window(blob.box, k_depth, k_rgb, depth_T_rgb)
        z = depth_m[v0:v1, u0:u1]
        vv, uu = np.nonzero(z > 0)
        if len(vv) < MIN_PIXELS:
            out.append(None)
            continue
        zz = z[vv, uu]
        xn = ((uu + u0 - k_depth.cx) / k_depth.fx).astype(np.float64)
        yn = ((vv + v0 - k_depth.cy) / k_depth.fy).astype(np.float64)
        if k_depth.distorted:
            xn, yn = undistort(xn, yn, k_depth.dist)
        pts = np.column_stack([xn * zz, yn * zz, zz])
        # Keep the depth pixels that land on the blob's own pixels in the colour image.
        ur, vr = project(k_rgb, apply_transform(rgb_T_depth, pts))
        x, y, bw, bh = blob.box
        iu, iv = np.floor(ur).astype(int) - x, np.floor(vr).astype(int) - y
        inside = (iu >= 0) & (iu < bw) & (iv >= 0) & (iv < bh)
        inside[inside] = blob.mask[iv[inside], iu[inside]]
        cap = pts[inside]
        if len(cap) < MIN_PIXELS:
            out.append(None)
            continue
        # What lies behind the marker also maps into its blob (the RGB camera cannot see it,
        # the depth camera can): keep the nearest layer, one sphere deep.
        front = float(np.percentile(cap[:, 2], 5))
        cap = cap[cap[:, 2] < front + 1.5 * radius_m]
        out.append(_fit_sphere(cap, radius_m) if len(cap) >= MIN_PIXELS else None)
    return out
