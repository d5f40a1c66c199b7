"""Camera intrinsics from ChArUco views, with per-view reprojection errors and outlier rejection."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from bus.errors import CalibrationError
from sensors.calibration.board import Detection

__all__ = ["IntrinsicsResult", "calibrate_intrinsics"]

MIN_VIEWS = 4


@dataclass(frozen=True)
class IntrinsicsResult:
    """A calibrated camera.

    Attributes:
        fx: Focal length along x, px.
        fy: Focal length along y, px.
        cx: Principal point x, px.
        cy: Principal point y, px.
        dist: OpenCV distortion (k1, k2, p1, p2, k3).
        rms_px: Overall reprojection RMS of the views used.
        views_used: How many views the final fit used.
        per_view_rms_px: Reprojection RMS of each view used, in input order.
        used: Names of the views used.
        rejected: View name -> why it was left out.
        image_size: (width, height).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    dist: list[float]
    rms_px: float
    views_used: int
    per_view_rms_px: list[float]
    used: list[str]
    rejected: dict[str, str] = field(default_factory=dict)
    image_size: tuple[int, int] = (0, 0)

    def to_json(self) -> dict[str, object]:
        """The documented JSON fields."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": self.dist,
            "rms_px": self.rms_px,
            "views_used": self.views_used,
            "per_view_rms_px": self.per_view_rms_px,
            "used": self.used,
            "rejected": self.rejected,
            "image_size": list(self.image_size),
        }


def _fit(
    views: Sequence[Detection], size: tuple[int, int]
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    rms, k, d, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        [v.object_points for v in views], [v.image_points for v in views], size, None, None
    )
    return float(rms), k, d.ravel(), per_view.ravel()


def calibrate_intrinsics(
    views: Sequence[Detection],
    rejected: dict[str, str] | None = None,
    outlier_factor: float = 3.0,
    outlier_floor_px: float = 1.0,
) -> IntrinsicsResult:
    """Fit the pinhole + plumb-bob model to board views, dropping outlier views.

    A view whose RMS exceeds ``max(outlier_floor_px, outlier_factor x median)`` is
    dropped and the fit repeated, one view at a time, worst first.

    Args:
        views: Detections, all from images of the same size.
        rejected: Views already rejected (e.g. board not found), kept in the result.
        outlier_factor: Multiple of the median per-view RMS that marks an outlier.
        outlier_floor_px: Views below this RMS are never outliers.

    Raises:
        CalibrationError: Fewer than 4 usable views, or images of different sizes.
    """
    rejected = dict(rejected or {})
    sizes = {v.image_size for v in views}
    if len(sizes) > 1:
        raise CalibrationError(
            f"images have different sizes: {sorted(sizes)}; calibrate one camera at a time"
        )
    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"{len(views)} usable views; need at least {MIN_VIEWS}")
    size = next(iter(sizes))
    current = list(views)
    while True:
        rms, k, d, per_view = _fit(current, size)
        limit = max(outlier_floor_px, outlier_factor * float(np.median(per_view)))
        worst = int(np.argmax(per_view))
        if per_view[worst] <= limit or len(current) <= MIN_VIEWS:
            break
        rejected[current[worst].name] = (
            f"reprojection RMS {per_view[worst]:.2f} px > {limit:.2f} px (outlier)"
        )
        current.pop(worst)
    return IntrinsicsResult(
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        dist=[float(x) for x in d[:5]],
        rms_px=rms,
        views_used=len(current),
        per_view_rms_px=[float(x) for x in per_view],
        used=[v.name for v in current],
        rejected=rejected,
        image_size=size,
    )
