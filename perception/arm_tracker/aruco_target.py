"""The ArUco plate on the tool: found in the RGB image, measured in 3D from the depth image.

[EKF-MARKERS] tracks ArUco markers. The detector gives the marker's four corners to a
fraction of a pixel, but a corner's own depth pixel is half plate, half whatever
is behind it; so the plate's depth pixels (those that register inside the
marker, its outer 15 % left out) are fitted with a plane, and each corner is
where its RGB ray meets that plane. The three tracked points are the top-left,
top-right and bottom-left corners (:meth:`ArucoPlateSpec.as_markers`), so the
filters, the pose and the EKF are the same as for the coloured markers.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from kinematics.robot_config import ArucoPlateSpec
from kinematics.transforms import invert_transform
from perception.arm_tracker.marker_kernels import blob_depth_points
from perception.arm_tracker.markers import MarkerMeasurement
from sensors.pinhole import Intrinsics, undistort

__all__ = ["ArucoPlateFinder", "measure_plate"]

Array = NDArray[np.float64]

#: The corners tracked, in OpenCV's order (top-left, top-right, bottom-left).
TRACKED = (0, 1, 3)
#: Corner localisation, pixels (one sigma; OpenCV's subpixel refinement).
CORNER_SIGMA_PX = 0.3
#: Depth pixels of a plate are correlated: count at most this many as independent.
MAX_INDEPENDENT = 30


class ArucoPlateFinder:
    """Finds the plate's marker in RGB images.

    Args:
        spec: The plate.
    """

    def __init__(self, spec: ArucoPlateSpec) -> None:
        if not hasattr(cv2.aruco, spec.dictionary):
            raise ValueError(f"aruco_plate.dictionary: {spec.dictionary!r} is not an OpenCV one")
        self.spec = spec
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary)), params
        )

    def find(
        self, rgb: NDArray[np.uint8], predicted_px: Array | None = None, margin_px: int = 30
    ) -> Array | None:
        """The marker's four corners (4, 2) in pixels, or None if not seen.

        Args:
            rgb: Colour image.
            predicted_px: Where the corners should be (4, 2): only the box around them,
                widened by ``margin_px``, is searched; else the whole image.
            margin_px: That widening.
        """
        h, w = rgb.shape[:2]
        x0 = y0 = 0
        crop = rgb
        if predicted_px is not None and np.isfinite(predicted_px).all():
            x0 = int(np.clip(predicted_px[:, 0].min() - margin_px, 0, w - 1))
            y0 = int(np.clip(predicted_px[:, 1].min() - margin_px, 0, h - 1))
            x1 = int(np.clip(predicted_px[:, 0].max() + margin_px, 1, w))
            y1 = int(np.clip(predicted_px[:, 1].max() + margin_px, 1, h))
            if x1 - x0 < 16 or y1 - y0 < 16:
                return None
            crop = rgb[y0:y1, x0:x1]
        grey = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self.detector.detectMarkers(grey)
        if ids is None:
            return None
        for c, i in zip(corners, ids.ravel(), strict=True):
            if int(i) == self.spec.marker_id:
                found: Array = c.reshape(4, 2).astype(float) + np.array([x0, y0], dtype=float)
                return found
        return None


def _rgb_ray(k: Intrinsics, uv: Array) -> Array:
    """Undistorted rays (z = 1) of RGB pixels (N, 2)."""
    xd, yd = (uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy
    xn, yn = undistort(xd, yd, k.dist) if k.distorted else (xd, yd)
    return np.stack([xn, yn, np.ones_like(xn)], axis=1)


def measure_plate(
    corners_px: Array | None,
    depth_m: Array,
    k_depth: Intrinsics,
    k_rgb: Intrinsics,
    rgb_T_depth: Array,
    base_T_depth: Array,
    noise_coeff_per_m: float = 1.425e-3,
    near_m: float = 0.4,
    far_m: float = 4.5,
    spec: ArucoPlateSpec | None = None,
) -> MarkerMeasurement:
    """The tracked corners (base frame) and their covariances from the marker's corners.

    Args:
        corners_px: From :meth:`ArucoPlateFinder.find` (None = not seen).
        depth_m: Depth image, metres (0 = no data).
        k_depth: Depth camera intrinsics.
        k_rgb: RGB camera intrinsics.
        rgb_T_depth: Registration.
        base_T_depth: Depth camera pose in the base frame.
        noise_coeff_per_m: Depth noise model (sigma_z = c z^2).
        near_m: Nearest depth the sensor measures.
        far_m: Farthest.
        spec: The plate (its size).
    """
    h_m = 0.0 if spec is None else spec.marker_m / 2
    plate_corners_m = np.array(
        [[-h_m, -h_m, 0.0], [h_m, -h_m, 0.0], [h_m, h_m, 0.0], [-h_m, h_m, 0.0]]
    )
    pts = np.full((3, 3), np.nan)
    covs = np.tile(np.eye(3), (3, 1, 1))
    valid = np.zeros(3, dtype=bool)
    if corners_px is None or spec is None:
        return MarkerMeasurement(pts, covs, valid)
    # The marker's inner part as a mask over its box in the RGB image.
    centre = corners_px.mean(axis=0)
    inner = centre + 0.85 * (corners_px - centre)
    x, y = np.floor(inner.min(axis=0)).astype(int)
    x1, y1 = np.ceil(inner.max(axis=0)).astype(int) + 1
    bw, bh = max(x1 - x, 1), max(y1 - y, 1)
    mask = np.zeros((bh, bw), np.uint8)
    cv2.fillPoly(mask, [np.round(inner - [x, y]).astype(np.int32)], 1)
    # Its depth pixels lie along the epipolar segments of its box.
    depth_T_rgb = invert_transform(rgb_T_depth)
    rays = _rgb_ray(k_rgb, np.array([[x, y], [x1, y], [x, y1], [x1, y1]], dtype=float))
    ends = np.concatenate([rays * near_m, rays * far_m]) @ depth_T_rgb[:3, :3].T
    ends += depth_T_rgb[:3, 3]
    ud = ends[:, 0] / ends[:, 2] * k_depth.fx + k_depth.cx
    vd = ends[:, 1] / ends[:, 2] * k_depth.fy + k_depth.cy
    h, w = depth_m.shape
    u0, u1 = max(0, int(ud.min()) - 2), min(w, int(ud.max()) + 3)
    v0, v1 = max(0, int(vd.min()) - 2), min(h, int(vd.max()) + 3)
    if u0 >= u1 or v0 >= v1:
        return MarkerMeasurement(pts, covs, valid)
    dist = np.zeros(5)
    dist[: len(k_rgb.dist)] = k_rgb.dist
    sel = blob_depth_points(
        depth_m,
        np.array([u0, u1, v0, v1], dtype=np.int64),
        np.array([k_depth.fx, k_depth.fy, k_depth.cx, k_depth.cy]),
        np.array([k_rgb.fx, k_rgb.fy, k_rgb.cx, k_rgb.cy]),
        dist,
        np.ascontiguousarray(rgb_T_depth, dtype=float),
        np.array([x, y, bw, bh], dtype=np.int64),
        mask.astype(bool),
    )
    if len(sel) < 12:
        return MarkerMeasurement(pts, covs, valid)
    # Plane fit, then once more without the points far from it (flying pixels, edges).
    for _ in range(2):
        c = np.median(sel, axis=0)
        normal = np.linalg.svd(sel - c, full_matrices=False)[2][2]
        resid = (sel - c) @ normal
        mad = float(np.median(np.abs(resid))) + 1e-4
        keep = np.abs(resid) < 4 * 1.4826 * mad
        if keep.sum() < 12:
            return MarkerMeasurement(pts, covs, valid)
        sel = sel[keep]
    c = sel.mean(axis=0)
    normal = np.linalg.svd(sel - c, full_matrices=False)[2][2]
    # The marker's pose from its corners (planar PnP: good in rotation and across the
    # ray, poor along it), its distance from the depth plane (the reverse): both.
    k_mat = np.array([[k_rgb.fx, 0.0, k_rgb.cx], [0.0, k_rgb.fy, k_rgb.cy], [0.0, 0.0, 1.0]])
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        plate_corners_m, corners_px, k_mat, dist, flags=cv2.SOLVEPNP_IPPE
    )
    if not n_sol:
        return MarkerMeasurement(pts, covs, valid)
    # A plane seen from afar has two poses that fit its corners; the depth plane's normal
    # tells them apart.
    rgb_n = rgb_T_depth[:3, :3] @ normal
    rots = [cv2.Rodrigues(r)[0] for r in rvecs]
    best = int(np.argmax([abs(float(r[:, 2] @ rgb_n)) for r in rots]))
    rot_rgb, t_rgb = rots[best], np.asarray(tvecs[best], dtype=float).ravel()
    d_pnp = float(np.linalg.norm(t_rgb))
    # Where the ray through the marker's centre meets the depth plane (in the RGB frame).
    rgb_c = rgb_T_depth[:3, :3] @ c + rgb_T_depth[:3, 3]
    ray = t_rgb / d_pnp
    if abs(float(ray @ rgb_n)) < 1e-3:
        return MarkerMeasurement(pts, covs, valid)  # seen edge-on
    d_depth = float((rgb_c @ rgb_n) / (ray @ rgb_n))
    z = d_depth * ray[2]
    n_ind = min(len(sel), MAX_INDEPENDENT)
    var_depth = (noise_coeff_per_m * z * z) ** 2 * (np.pi / 2) / n_ind
    var_depth += (z * z * 0.0030711016) ** 2 / 12 / n_ind
    side_px = float(np.mean(np.linalg.norm(corners_px - np.roll(corners_px, 1, axis=0), axis=1)))
    var_pnp = (d_pnp * CORNER_SIGMA_PX * np.sqrt(2) / side_px) ** 2
    if (d_depth - d_pnp) ** 2 > 16 * (var_depth + var_pnp):
        # The depth plane is not the marker's (an arm link in front, a half-seen plate).
        return MarkerMeasurement(pts, covs, valid)
    d = (d_depth / var_depth + d_pnp / var_pnp) / (1 / var_depth + 1 / var_pnp)
    var_along = 1 / (1 / var_depth + 1 / var_pnp)
    corners_rgb = plate_corners_m[list(TRACKED)] @ rot_rgb.T + ray * d
    # Back into the depth frame: p_depth = R^T (p_rgb - t).
    corners_depth = (corners_rgb - rgb_T_depth[:3, 3]) @ rgb_T_depth[:3, :3]
    # Corners: across the ray the pixel error, plus what a tilt error moves them.
    tilt = (CORNER_SIGMA_PX * np.sqrt(2) / side_px) * float(np.linalg.norm(plate_corners_m[0]))
    rot = base_T_depth[:3, :3]
    for i, p in enumerate(corners_depth):
        lateral = (p[2] * CORNER_SIGMA_PX / k_rgb.fx) ** 2 + tilt**2
        u = p / np.linalg.norm(p)
        cov = np.eye(3) * lateral + np.outer(u, u) * var_along
        pts[i] = rot @ p + base_T_depth[:3, 3]
        covs[i] = rot @ cov @ rot.T
        valid[i] = True
    return MarkerMeasurement(pts, covs, valid)
