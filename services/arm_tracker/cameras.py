"""The tracker's cameras: from the cell config's camera tables, corrected by the files
``hricell calibrate`` writes.

A camera table (the same as the simulator's) gives a first placement and
intrinsics; for a real cell, calibration files replace them: an ``intrinsics``
file per sensor, a ``registration`` file (``rgb_T_depth`` and both sensors'
intrinsics) and a ``camera-robot`` or ``handeye`` file (``base_T_camera`` of the
depth or the colour camera, as its ``camera_frame`` says).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.calibration_file import read_calibration
from bus.errors import CalibrationError
from perception.arm_tracker.core import TrackerCamera
from sensors.camera import CameraMount
from sensors.pinhole import Intrinsics

__all__ = ["CameraCalibration", "tracker_camera", "tracker_camera_from_files"]

Array = NDArray[np.float64]


class CameraCalibration(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Calibration files of one camera (paths relative to the cell config; "" = none).

    Attributes:
        camera: The camera's name.
        depth_intrinsics: An ``intrinsics`` file of the depth/IR sensor.
        rgb_intrinsics: An ``intrinsics`` file of the colour sensor.
        registration: A ``registration`` file (``rgb_T_depth``; its intrinsics are used
            where no intrinsics file is given).
        camera_robot: A ``camera-robot`` or ``handeye`` file with ``base_T_camera``.
    """

    camera: str
    depth_intrinsics: str = ""
    rgb_intrinsics: str = ""
    registration: str = ""
    camera_robot: str = ""


def tracker_camera(cam: CameraMount, base_T_depth: Array | None = None) -> TrackerCamera:
    """A tracker camera for ``cam``, as placed in its table unless ``base_T_depth`` is given."""
    return TrackerCamera(
        cam.name,
        cam.depth,
        cam.rgb,
        cam.rgb_from_depth().matrix(),
        cam.base_T_depth() if base_T_depth is None else base_T_depth,
    )


def _intrinsics(path: Path, r: dict[str, Any], field: str) -> Intrinsics:
    try:
        if "image_size" in r:
            w, h = r["image_size"]
        else:
            w, h = r["width"], r["height"]
        return Intrinsics(
            width=int(w),
            height=int(h),
            fx=float(r["fx"]),
            fy=float(r["fy"]),
            cx=float(r["cx"]),
            cy=float(r["cy"]),
            dist=tuple((list(r.get("dist", [])) + [0.0] * 5)[:5]),
        )
    except (KeyError, TypeError, ValueError, msgspec.ValidationError) as exc:
        raise CalibrationError(f"{path}:{field}: not intrinsics ({exc})") from None


def _matrix(path: Path, r: dict[str, Any], field: str) -> Array:
    try:
        m = np.asarray(r[field], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}:result.{field}: missing or not numbers ({exc})") from None
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise CalibrationError(f"{path}:result.{field}: expected a finite 4x4, got {m.shape}")
    if abs(np.linalg.det(m[:3, :3]) - 1) > 1e-3 or not np.allclose(m[3], [0, 0, 0, 1]):
        raise CalibrationError(f"{path}:result.{field}: not a rigid transform")
    return m


def _depth_shift(path: Path, r: dict[str, Any]) -> float:
    """The registration's ``depth_shift_m`` (0 when it has none)."""
    value = r.get("depth_shift_m", 0.0)
    if not isinstance(value, (int, float)) or not np.isfinite(value) or abs(value) > 0.2:
        raise CalibrationError(
            f"{path}:result.depth_shift_m: {value!r}, expected metres within +-0.2"
        )
    return float(value)


def tracker_camera_from_files(
    cam: CameraMount, files: CameraCalibration | None, resolve: Callable[[str], Path]
) -> TrackerCamera:
    """The tracker camera for ``cam`` with whatever ``files`` calibrate.

    Raises:
        CalibrationError: A file is missing, of the wrong kind or its result is bad,
            or its intrinsics do not fit the camera's image size (``file:field: ...``).
    """
    base = tracker_camera(cam)
    if files is None:
        return base
    k_depth, k_rgb, rgb_T_depth = base.k_depth, base.k_rgb, base.rgb_T_depth
    base_T_depth = base.base_T_depth
    shift_m = 0.0
    if files.registration:
        path = resolve(files.registration)
        r = read_calibration(path, "registration")
        rgb_T_depth = _matrix(path, r, "rgb_T_depth")
        shift_m = _depth_shift(path, r)
        if "depth_intrinsics" in r:
            k_depth = _intrinsics(path, r["depth_intrinsics"], "result.depth_intrinsics")
        if "rgb_intrinsics" in r:
            k_rgb = _intrinsics(path, r["rgb_intrinsics"], "result.rgb_intrinsics")
    for name, which in (("depth_intrinsics", "depth"), ("rgb_intrinsics", "rgb")):
        ref = getattr(files, name)
        if ref:
            path = resolve(ref)
            k = _intrinsics(path, read_calibration(path, "intrinsics"), "result")
            if which == "depth":
                k_depth = k
            else:
                k_rgb = k
    for k, spec_k, what in ((k_depth, cam.depth, "depth"), (k_rgb, cam.rgb, "rgb")):
        if (k.width, k.height) != (spec_k.width, spec_k.height):
            raise CalibrationError(
                f"{cam.name}: calibrated {what} intrinsics are for {k.width}x{k.height}, "
                f"the camera gives {spec_k.width}x{spec_k.height}"
            )
    if files.camera_robot:
        path = resolve(files.camera_robot)
        doc = None
        for kind in ("camera-robot", "handeye"):
            try:
                doc = read_calibration(path, kind)
                break
            except CalibrationError as exc:
                if "kind" not in str(exc):
                    raise
        if doc is None:
            raise CalibrationError(f"{path}:kind: expected 'camera-robot' or 'handeye'")
        base_T_camera = _matrix(path, doc, "base_T_camera")
        frame = str(doc.get("camera_frame", f"{cam.name}_depth"))
        # A colour camera's pose becomes the depth camera's through the registration.
        base_T_depth = base_T_camera @ rgb_T_depth if frame.endswith("_rgb") else base_T_camera
    return TrackerCamera(cam.name, k_depth, k_rgb, rgb_T_depth, base_T_depth, shift_m)
