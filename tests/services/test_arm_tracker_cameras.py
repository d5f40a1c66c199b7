"""The arm tracker's cameras from calibration files: registration, intrinsics and
camera-robot files replace the table's values; bad files name the file and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bus import CalibrationError, write_calibration
from services.arm_tracker.cameras import CameraCalibration, tracker_camera_from_files
from sim.scene import CameraSpec

CAM = CameraSpec(name="k", look_from_m=(1.3, 0.9, 1.3), look_at_m=(0.35, 0.0, 0.35))


def _pose(t: tuple[float, float, float], yaw: float) -> np.ndarray:
    m = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def _k(fx: float) -> dict[str, object]:
    return {"width": 640, "height": 480, "fx": fx, "fy": fx, "cx": 320.0, "cy": 240.0,
            "dist": [0.01, 0, 0, 0, 0]}  # fmt: skip


def test_files_replace_the_tables_values(tmp_path: Path) -> None:
    rgb_T_depth = _pose((0.025, 0.001, 0.0), 0.002)
    base_T_rgb = _pose((1.2, 0.8, 1.3), 2.5)
    write_calibration(
        tmp_path / "reg.json",
        "registration",
        {
            "rgb_T_depth": rgb_T_depth.tolist(),
            "depth_intrinsics": _k(575.0),
            "rgb_intrinsics": _k(520.0),
        },
        {},
    )
    write_calibration(
        tmp_path / "cr.json",
        "camera-robot",
        {"base_T_camera": base_T_rgb.tolist(), "camera_frame": "k_rgb"},
        {},
    )
    files = CameraCalibration(camera="k", registration="reg.json", camera_robot="cr.json")
    cam = tracker_camera_from_files(CAM, files, lambda p: tmp_path / p)
    np.testing.assert_allclose(cam.rgb_T_depth, rgb_T_depth)
    assert cam.k_depth.fx == 575.0 and cam.k_rgb.fx == 520.0 and cam.k_rgb.dist[0] == 0.01
    # The colour camera's pose, through the registration, is the depth camera's.
    np.testing.assert_allclose(cam.base_T_depth, base_T_rgb @ rgb_T_depth)
    # An intrinsics file wins over the registration's copy.
    write_calibration(
        tmp_path / "ir.json",
        "intrinsics",
        {
            "fx": 580.5,
            "fy": 580.5,
            "cx": 319.0,
            "cy": 239.0,
            "dist": [0] * 5,
            "image_size": [640, 480],
        },
        {},
    )
    files = CameraCalibration(camera="k", registration="reg.json", depth_intrinsics="ir.json")
    assert tracker_camera_from_files(CAM, files, lambda p: tmp_path / p).k_depth.fx == 580.5


def test_bad_files_name_the_file_and_field(tmp_path: Path) -> None:
    def cam(**kw: str) -> None:
        tracker_camera_from_files(CAM, CameraCalibration(camera="k", **kw), lambda p: tmp_path / p)

    with pytest.raises(CalibrationError, match="no such calibration file"):
        cam(registration="missing.json")
    write_calibration(tmp_path / "i.json", "intrinsics", {"fx": 1.0}, {})
    with pytest.raises(CalibrationError, match="kind: 'intrinsics', expected 'registration'"):
        cam(registration="i.json")
    with pytest.raises(CalibrationError, match=r"i\.json:result: not intrinsics"):
        cam(rgb_intrinsics="i.json")
    write_calibration(tmp_path / "r.json", "registration", {"rgb_T_depth": [[1, 0], [0, 1]]}, {})
    with pytest.raises(CalibrationError, match=r"r\.json:result\.rgb_T_depth: expected a finite"):
        cam(registration="r.json")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    write_calibration(tmp_path / "c.json", "camera-robot", {"base_T_camera": bad.tolist()}, {})
    with pytest.raises(CalibrationError, match="not a rigid transform"):
        cam(camera_robot="c.json")
    small = _k(300.0) | {"width": 320, "height": 240}
    write_calibration(tmp_path / "s.json", "intrinsics", small, {})
    with pytest.raises(CalibrationError, match="for 320x240, the camera gives 640x480"):
        cam(rgb_intrinsics="s.json")
