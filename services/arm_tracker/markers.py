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
from sim.depth_error import point_covariance
from sim.pinhole import Intrinsics, project

__all__ = ["CHANNELS", "MarkerBlob", "MarkerMeasurement", "find_marker_blobs", "measure_markers"]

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
    img = rgb.astype(np.int32)
    total = img.sum(axis=2)
    mask = (
        (img[..., ch] * 1000 > min_chroma * 1000 * np.maximum(total, 1)) & (total >= min_sum)
    ).astype(np.uint8)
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


def find_marker_blobs(
    rgb: NDArray[np.uint8],
    predicted: list[tuple[float, float] | None] | None = None,
    roi_px: int = 40,
    min_chroma: float = 0.7,
    min_sum: int = 60,
    min_pixels: int = 30,
) -> list[MarkerBlob | None]:
    """The largest blob of each marker colour (None where a colour is not seen).

    Args:
        rgb: Colour image.
        predicted: Where each marker is expected (pixels), e.g. from the last estimate:
            only a window of +-``roi_px`` around it is searched (a hidden marker
            reappears near its prediction); without one, the whole image.
        roi_px: Half size of that window.
        min_chroma: Channel / sum a marker pixel must exceed.
        min_sum: Darkest pixel (sum of channels) considered.
        min_pixels: Smallest blob taken for a whole marker.
    """
    h, w = rgb.shape[:2]
    out: list[MarkerBlob | None] = []
    for i, ch in enumerate(CHANNELS):
        blob = None
        guess = predicted[i] if predicted is not None and i < len(predicted) else None
        if guess is not None and np.isfinite(guess).all():
            x0 = int(np.clip(guess[0] - roi_px, 0, w - 1))
            y0 = int(np.clip(guess[1] - roi_px, 0, h - 1))
            x1, y1 = int(np.clip(guess[0] + roi_px, 1, w)), int(np.clip(guess[1] + roi_px, 1, h))
            if x1 > x0 and y1 > y0:
                blob = _largest_blob(rgb[y0:y1, x0:x1], ch, x0, y0, min_chroma, min_sum, min_pixels)
        else:  # nothing to go by: search the whole image
            blob = _largest_blob(rgb, ch, 0, 0, min_chroma, min_sum, min_pixels)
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
    roi_px: int = 45,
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
        roi_px: Half size of the depth-image window searched around each marker.
    """
    n = len(blobs)
    pts = np.full((n, 3), np.nan)
    covs = np.tile(np.eye(3), (n, 1, 1))
    valid = np.zeros(n, dtype=bool)
    depth_T_rgb = invert_transform(rgb_T_depth)
    h, w = depth_m.shape
    for i, blob in enumerate(blobs):
        if blob is None:
            continue
        # Where the blob's ray meets the depth image at a mid-range depth: search around it.
        ray = np.array([(blob.u - k_rgb.cx) / k_rgb.fx, (blob.v - k_rgb.cy) / k_rgb.fy, 1.0]) * 1.5
        ud, vd = project(k_depth, apply_transform(depth_T_rgb, ray))
        u0, u1 = max(0, int(ud) - roi_px), min(w, int(ud) + roi_px)
        v0, v1 = max(0, int(vd) - roi_px), min(h, int(vd) + roi_px)
        if u0 >= u1 or v0 >= v1:
            continue
        z = depth_m[v0:v1, u0:u1]
        vv, uu = np.nonzero(z > 0)
        if len(vv) == 0:
            continue
        z = z[vv, uu]
        # Back-project only the window (nominal pinhole; the depth camera is undistorted).
        cam_pts = np.stack(
            [(uu + u0 - k_depth.cx) / k_depth.fx * z, (vv + v0 - k_depth.cy) / k_depth.fy * z, z],
            axis=1,
        )
        ur, vr = project(k_rgb, apply_transform(rgb_T_depth, cam_pts))
        x, y, bw, bh = blob.box
        iu, iv = np.floor(ur).astype(int) - x, np.floor(vr).astype(int) - y
        inside = (iu >= 0) & (iu < bw) & (iv >= 0) & (iv < bh)
        inside[inside] = blob.mask[iv[inside], iu[inside]]
        if inside.sum() < 3:
            continue
        sel = cam_pts[inside]
        zsel = z[inside]
        zm = float(np.median(zsel))
        near = np.abs(zsel - zm) < max(0.03, 4 * noise_coeff_per_m * zm * zm)  # drop flying pixels
        if near.sum() < 3:
            continue
        centre = np.median(sel[near], axis=0)
        # The median visible point of a sphere lies r / sqrt(2) in front of its centre.
        centre += centre / np.linalg.norm(centre) * marker_radius_m / np.sqrt(2)
        cov = point_covariance(
            k_depth, np.array([ud]), np.array([vd]), np.array([centre[2]]), noise_coeff_per_m
        )[0]
        # The median of N independent pixels: variance ~ (pi / 2) / N; capped at 9 pixels
        # because real depth noise is correlated between neighbours.
        # The median of N independent pixels: variance ~ (pi / 2) / N, capped at 9 pixels
        # because real depth noise is correlated between neighbours; plus what averaging
        # cannot remove: the disparity quantisation (step z^2 |c1|, uniform) and the spread
        # of the surface-to-centre offset of a partly seen sphere.
        cov *= (np.pi / 2) / min(int(near.sum()), 9)
        step = centre[2] ** 2 * 0.0030711016
        cov += np.eye(3) * (step**2 / 12 + (marker_radius_m / 4) ** 2)
        rot = base_T_depth[:3, :3]
        pts[i] = apply_transform(base_T_depth, centre)
        covs[i] = rot @ cov @ rot.T
        valid[i] = True
    return MarkerMeasurement(pts, covs, valid)
