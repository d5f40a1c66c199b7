"""Reading a Kinect v2's calibration in iai_kinect2's format (``kinect2_calibration``'s
output: ``calib_color.yaml``, ``calib_ir.yaml``, ``calib_pose.yaml``, ``calib_depth.yaml``,
OpenCV FileStorage YAML), for a cell that already calibrated its Kinects with it.

What each file holds, as iai_kinect2 writes and uses it (its kinect2_calibration and
kinect2_bridge sources):

- ``calib_color.yaml``, ``calib_ir.yaml``: ``cameraMatrix`` (3x3) and
  ``distortionCoefficients`` (1x5, OpenCV's k1, k2, p1, p2, k3) of the colour
  (1920x1080) and IR/depth (512x424) cameras.
- ``calib_pose.yaml``: ``rotation`` and ``translation`` (metres) from
  ``cv::stereoCalibrate(board, ir, color)``: a point ``p_ir`` in the IR camera's frame
  is ``R p_ir + t`` in the colour camera's, so ``[R | t]`` is hricell's ``rgb_T_depth``
  ([HRI-3D] eq. 5's transform, measured per unit instead of the paper's constants).
- ``calib_depth.yaml``: ``depthShift``, millimetres, a constant the bridge adds to every
  depth reading before it registers or rectifies depth (``depth.convertTo(..., 1,
  depthShift)``). hricell adds it to valid readings only: OpenCV's saturating add
  would turn a pixel without data (0) into a reading of ``depthShift`` mm when it is
  positive. A unit without the file gets no shift (as the bridge does).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus.errors import CalibrationError
from sensors.pinhole import Intrinsics

__all__ = ["KINECT2_COLOR_SIZE", "KINECT2_IR_SIZE", "Kinect2Calibration", "read_iai_kinect2"]

Array = NDArray[np.float64]
#: The image sizes the matrices are for (width, height), pixels.
KINECT2_COLOR_SIZE = (1920, 1080)
KINECT2_IR_SIZE = (512, 424)


@dataclass(frozen=True)
class Kinect2Calibration:
    """One Kinect v2's calibration.

    Attributes:
        serial: The folder's name (iai_kinect2 names it by the sensor's serial).
        k_rgb: Colour camera intrinsics (1920x1080).
        k_depth: IR/depth camera intrinsics (512x424).
        rgb_T_depth: The depth camera's pose in the colour camera's frame (4x4, m).
        depth_shift_m: Added to every valid depth reading, metres (0 without
            ``calib_depth.yaml``).
        notes: What was missing or assumed, one line each.
    """

    serial: str
    k_rgb: Intrinsics
    k_depth: Intrinsics
    rgb_T_depth: Array
    depth_shift_m: float
    notes: tuple[str, ...] = ()


def _read(path: Path, names: tuple[str, ...]) -> dict[str, Array]:
    import cv2

    if not path.is_file():
        raise CalibrationError(f"{path}: no such file (iai_kinect2 writes it)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise CalibrationError(f"{path}: not an OpenCV FileStorage YAML file ({exc})") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{path}: not an OpenCV FileStorage YAML file")
        out = {}
        for name in names:
            node = fs.getNode(name)
            if node.empty():
                raise CalibrationError(f"{path}:{name}: missing")
            value = node.mat() if node.isMap() else np.array([node.real()])
            if value is None or not np.isfinite(value).all():
                raise CalibrationError(f"{path}:{name}: not a finite matrix or number")
            out[name] = np.asarray(value, dtype=float)
        return out
    except Exception as exc:
        if isinstance(exc, CalibrationError):
            raise
        raise CalibrationError(f"{path}: cannot read it ({exc})") from None
    finally:
        fs.release()


def _intrinsics(path: Path, size: tuple[int, int]) -> Intrinsics:
    m = _read(path, ("cameraMatrix", "distortionCoefficients"))
    k, d = m["cameraMatrix"], m["distortionCoefficients"].ravel()
    if k.shape != (3, 3):
        raise CalibrationError(f"{path}:cameraMatrix: shape {k.shape}, expected 3x3")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f"{path}:cameraMatrix: focal lengths {k[0, 0]}, {k[1, 1]} <= 0")
    if len(d) < 5:
        raise CalibrationError(f"{path}:distortionCoefficients: {len(d)} values, expected 5")
    if len(d) > 5 and np.any(d[5:]):
        raise CalibrationError(
            f"{path}:distortionCoefficients: {len(d)} values with k4..k6 set; hricell's "
            "model is OpenCV's 5 (k1, k2, p1, p2, k3)"
        )
    return Intrinsics(
        width=size[0],
        height=size[1],
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        dist=(float(d[0]), float(d[1]), float(d[2]), float(d[3]), float(d[4])),
    )


def read_iai_kinect2(folder: Path) -> Kinect2Calibration:
    """The calibration in an iai_kinect2 calibration folder (``<serial>/calib_*.yaml``).

    Raises:
        CalibrationError: A file missing or unreadable, or a value of the wrong shape
            or not finite (``file:field: what is wrong``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder (iai_kinect2 keeps calib_*.yaml in one)")
    k_rgb = _intrinsics(folder / "calib_color.yaml", KINECT2_COLOR_SIZE)
    k_depth = _intrinsics(folder / "calib_ir.yaml", KINECT2_IR_SIZE)
    pose_path = folder / "calib_pose.yaml"
    pose = _read(pose_path, ("rotation", "translation"))
    r, t = pose["rotation"], pose["translation"].ravel()
    if r.shape != (3, 3) or t.shape != (3,):
        raise CalibrationError(
            f"{pose_path}:rotation/translation: shapes {r.shape}, {t.shape}, expected 3x3, 3"
        )
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise CalibrationError(f"{pose_path}:rotation: not a rotation matrix")
    if np.linalg.norm(t) > 0.5:
        raise CalibrationError(
            f"{pose_path}:translation: {np.linalg.norm(t):.3f} m between the cameras; "
            "iai_kinect2 writes metres and a Kinect's are about 0.05 m apart"
        )
    rgb_T_depth = np.eye(4)
    rgb_T_depth[:3, :3], rgb_T_depth[:3, 3] = r, t
    notes: list[str] = []
    depth_path = folder / "calib_depth.yaml"
    shift_m = 0.0
    if depth_path.is_file():
        shift_mm = float(_read(depth_path, ("depthShift",))["depthShift"].ravel()[0])
        if abs(shift_mm) > 200.0:
            raise CalibrationError(
                f"{depth_path}:depthShift: {shift_mm} mm; more than 200 mm is not a "
                "calibration offset"
            )
        shift_m = shift_mm / 1000.0
    else:
        notes.append(f"{depth_path.name} absent: no depth shift (as kinect2_bridge does)")
    return Kinect2Calibration(folder.name, k_rgb, k_depth, rgb_T_depth, shift_m, tuple(notes))
