"""Coloured end-effector markers: found in the RGB image, measured in 3D from the depth image.

Colour segmentation (seeds 000 and 002 use colour markers): a pixel belongs to a
marker when its chromaticity (channel / sum) in the marker's channel exceeds a
threshold and it is bright enough; the marker is the largest blob, and a blob
too small to be a whole marker (partly hidden: the depth camera, 3 cm away,
may see something else there) is no measurement. Its depth is
the median of the depth pixels that map into the blob (depth -> RGB registration),
so a few wrong depth pixels do not move it; the measured point is moved back by
the marker's radius along the ray, to its centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from kinematics.transforms import apply_transform, invert_transform
from perception.arm_tracker.marker_kernels import blob_depth_points, colour_mask, marker_centre
from sensors.depth_error import point_covariance
from sensors.pinhole import Intrinsics

__all__ = [
    "CHANNELS",
    "MarkerBlob",
    "MarkerMeasurement",
    "combine_measurements",
    "find_marker_blobs",
    "measure_markers",
]

Array = NDArray[np.float64]

#: Marker colours in order (marker 1 red, 2 green, 3 blue), as RGB channel indices.
CHANNELS = (0, 1, 2)


@dataclass(frozen=True)
class MarkerBlob:
    """A marker found in the RGB image: centroid (px), pixel count, bounding box, and the
    blob's own pixels (a mask over the box), so depth is only taken where the marker is."""

    u: float
    v: float
    pixels: int
    box: tuple[int, int, int, int]
    mask: NDArray[np.bool_]


def _largest_blob(
    rgb: NDArray[np.uint8],
    ch: int,
    x0: int,
    y0: int,
    min_chroma: float,
    min_sum: int,
    min_pixels: int,
) -> MarkerBlob | None:
    """The largest blob of colour ``ch`` in ``rgb`` (a crop whose corner is (x0, y0))."""
    mask = colour_mask(np.ascontiguousarray(rgb), ch, min_chroma, min_sum)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = int(stats[best, cv2.CC_STAT_AREA])
    if area < min_pixels:
        return None
    x, y, w, h = (int(v) for v in stats[best, :4])
    blob_mask = labels[y : y + h, x : x + w] == best
    return MarkerBlob(
        float(cents[best, 0]) + x0,
        float(cents[best, 1]) + y0,
        area,
        (x + x0, y + y0, w, h),
        blob_mask,
    )


def _window(
    rgb: NDArray[np.uint8], u: float, v: float, half_px: int
) -> tuple[NDArray[np.uint8], int, int] | None:
    """The crop of ``rgb`` within +-``half_px`` of (u, v), and its corner; None if outside."""
    h, w = rgb.shape[:2]
    # Builtin min / max: np.clip on scalars costs more than the crop.
    x0, y0 = int(min(max(u - half_px, 0), w - 1)), int(min(max(v - half_px, 0), h - 1))
    x1, y1 = int(min(max(u + half_px, 1), w)), int(min(max(v + half_px, 1), h))
    if x1 <= x0 or y1 <= y0:
        return None
    return rgb[y0:y1, x0:x1], x0, y0


def find_marker_blobs(
    rgb: NDArray[np.uint8],
    predicted: list[tuple[float, float, int] | None] | None = None,
    roi_px: int = 40,
    min_chroma: float = 0.7,
    min_sum: int = 60,
    min_pixels: int = 30,
) -> list[MarkerBlob | None]:
    """The largest blob of each marker colour (None where a colour is not seen).

    Args:
        rgb: Colour image.
        predicted: Where each marker is expected: ``(u, v, half_px)`` pixels, e.g.
            from the last estimate; only that window is searched (a hidden marker
            reappears near its prediction); with ``half_px`` 0, ``roi_px``. Without a
            prediction the whole image is searched at half resolution, then the
            window around the coarse blob at full resolution. A negative ``half_px``
            means: do not search for this marker in this frame.
        roi_px: Default half size of the window.
        min_chroma: Channel / sum a marker pixel must exceed.
        min_sum: Darkest pixel (sum of channels) considered.
        min_pixels: Smallest blob taken for a whole marker.
    """
    out: list[MarkerBlob | None] = []
    for i, ch in enumerate(CHANNELS):
        guess = predicted[i] if predicted is not None and i < len(predicted) else None
        if guess is not None and guess[2] < 0:
            out.append(None)  # told not to look this frame
            continue
        if guess is None or not np.isfinite(guess[:2]).all():
            # Nothing to go by: a coarse search (a quarter of the pixels) for where to look.
            coarse = _largest_blob(
                rgb[::2, ::2], ch, 0, 0, min_chroma, min_sum, max(min_pixels // 4, 1)
            )
            if coarse is None:
                out.append(None)
                continue
            guess = (2 * coarse.u, 2 * coarse.v, max(coarse.box[2], coarse.box[3]) + 8)
        crop = _window(rgb, guess[0], guess[1], int(guess[2]) or roi_px)
        blob = None
        if crop is not None:
            blob = _largest_blob(crop[0], ch, crop[1], crop[2], min_chroma, min_sum, min_pixels)
        out.append(blob)
    return out


@dataclass(frozen=True)
class MarkerMeasurement:
    """Three marker centres in the base frame, their covariances, and which were seen."""

    points_m: Array
    covariances_m2: Array
    valid: NDArray[np.bool_]


def measure_markers(
    blobs: list[MarkerBlob | None],
    depth_m: Array,
    k_depth: Intrinsics,
    k_rgb: Intrinsics,
    rgb_T_depth: Array,
    base_T_depth: Array,
    marker_radius_m: float,
    noise_coeff_per_m: float = 1.425e-3,
    near_m: float = 0.4,
    far_m: float = 4.5,
) -> MarkerMeasurement:
    """3D marker centres (base frame) from blobs in the RGB image and the depth image.

    Args:
        blobs: From :func:`find_marker_blobs`.
        depth_m: Depth image, metres (0 = no data).
        k_depth: Depth camera intrinsics.
        k_rgb: RGB camera intrinsics.
        rgb_T_depth: Registration (calibration).
        base_T_depth: Depth camera pose in the robot base frame (calibration).
        marker_radius_m: Marker sphere radius.
        noise_coeff_per_m: Depth noise model (sigma_z = c z^2).
        near_m: Nearest depth the sensor measures (bounds the search along the ray).
        far_m: Farthest depth it measures.
    """
    n = len(blobs)
    pts = np.full((n, 3), np.nan)
    covs = np.tile(np.eye(3), (n, 1, 1))
    valid = np.zeros(n, dtype=bool)
    depth_T_rgb = invert_transform(rgb_T_depth)
    h, w = depth_m.shape
    kd = np.array([k_depth.fx, k_depth.fy, k_depth.cx, k_depth.cy])
    kr = np.array([k_rgb.fx, k_rgb.fy, k_rgb.cx, k_rgb.cy])
    dist = np.zeros(5)
    dist[: len(k_rgb.dist)] = k_rgb.dist
    rot = base_T_depth[:3, :3]
    found: list[tuple[int, Array, int]] = []
    for i, blob in enumerate(blobs):
        if blob is None:
            continue
        # The blob's ray from the depth sensor's range limits: its epipolar segment in the
        # depth image, widened by the blob's size, is where its depth pixels can be.
        ray = np.array([(blob.u - k_rgb.cx) / k_rgb.fx, (blob.v - k_rgb.cy) / k_rgb.fy, 1.0])
        ends = apply_transform(depth_T_rgb, np.stack([ray * near_m, ray * far_m]))
        ud, vd = ends[:, 0] / ends[:, 2] * kd[0] + kd[2], ends[:, 1] / ends[:, 2] * kd[1] + kd[3]
        bw, bh = blob.box[2], blob.box[3]
        margin = max(bw, bh) // 2 + 4
        u0, u1 = max(0, int(ud.min()) - margin), min(w, int(ud.max()) + margin + 1)
        v0, v1 = max(0, int(vd.min()) - margin), min(h, int(vd.max()) + margin + 1)
        if u0 >= u1 or v0 >= v1:
            continue
        sel = blob_depth_points(
            depth_m,
            np.array([u0, u1, v0, v1], dtype=np.int64),
            kd,
            kr,
            dist,
            np.ascontiguousarray(rgb_T_depth, dtype=float),
            np.array(blob.box, dtype=np.int64),
            np.ascontiguousarray(blob.mask),
        )
        if len(sel) < 3:
            continue
        centre, n_near = marker_centre(sel, noise_coeff_per_m)  # flying pixels dropped
        if n_near < 3:
            continue
        # The median visible point of a sphere lies r / sqrt(2) in front of its centre.
        centre += centre / np.linalg.norm(centre) * marker_radius_m / np.sqrt(2)
        found.append((i, centre, n_near))
    if not found:
        return MarkerMeasurement(pts, covs, valid)
    centres = np.array([c for _, c, _ in found])
    # One call for every marker found: its per-call cost is most of what it costs.
    cov_all = point_covariance(
        k_depth,
        centres[:, 0] / centres[:, 2] * kd[0] + kd[2],
        centres[:, 1] / centres[:, 2] * kd[1] + kd[3],
        centres[:, 2],
        noise_coeff_per_m,
    )
    for (i, centre, n_near), cov in zip(found, cov_all, strict=True):
        # The median of N independent pixels: variance ~ (pi / 2) / N, capped at 9 pixels
        # because real depth noise is correlated between neighbours; plus what averaging
        # cannot remove: the disparity quantisation (step z^2 |c1|, uniform) and the spread
        # of the surface-to-centre offset of a partly seen sphere.
        cov *= (np.pi / 2) / min(n_near, 9)
        step = centre[2] ** 2 * 0.0030711016
        cov += np.eye(3) * (step**2 / 12 + (marker_radius_m / 4) ** 2)
        pts[i] = rot @ centre + base_T_depth[:3, 3]
        covs[i] = rot @ cov @ rot.T
        valid[i] = True
    return MarkerMeasurement(pts, covs, valid)


def combine_measurements(measurements: list[MarkerMeasurement]) -> MarkerMeasurement:
    """Several cameras' measurements of the same markers at one time, each point the
    information-weighted mean of the cameras that saw it (no filtering: the raw baseline
    of a multi-camera cell)."""
    n = len(measurements[0].valid)
    pts = np.full((n, 3), np.nan)
    covs = np.tile(np.eye(3), (n, 1, 1))
    valid = np.zeros(n, dtype=bool)
    for i in range(n):
        infos = [
            (np.linalg.inv(m.covariances_m2[i]), m.points_m[i]) for m in measurements if m.valid[i]
        ]
        if not infos:
            continue
        info = sum(a for a, _ in infos)
        covs[i] = np.linalg.inv(info)
        pts[i] = covs[i] @ sum(a @ p for a, p in infos)
        valid[i] = True
    return MarkerMeasurement(pts, covs, valid)
