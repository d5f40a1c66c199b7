"""Kinect v2 calibrations in iai_kinect2's format (../shared/data, 9 real units): read,
mapped depth -> colour exactly as OpenCV maps them, imported by `hricell calibrate
import` into a registration file the arm tracker reads, the depth shift applied to
valid readings only; bad folders named with the file and field."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from bus.errors import CalibrationError
from bus.messages import FoxgloveTime, RawImage
from sensors.calibration.iai_kinect2 import read_iai_kinect2
from sensors.camera import CameraMount
from sensors.camera_frames import depth_m
from sensors.pinhole import distort, project, undistort
from services.arm_tracker.cameras import CameraCalibration, tracker_camera_from_files

from ..conftest import REPO_ROOT, SHARED_DATA

IAI = SHARED_DATA / "kinect2_rgbd_calibrations_iai"


@pytest.fixture
def units() -> list[Path]:
    found = sorted(p for p in IAI.glob("*") if p.is_dir())
    if not found:
        pytest.skip(f"{IAI} is absent: no iai_kinect2 calibrations to read")
    return found


def test_every_unit_maps_depth_pixels_into_colour_as_opencv_does(units: list[Path]) -> None:
    """OpenCV's undistortPoints and hricell's undistort are the same fixed-point
    iteration; compared at the same 20 iterations (OpenCV's default is 5), at every
    pixel of a grid where the inverse converges (one unit's IR distortion has none at
    its far corner: both return points far off there, counted and left out)."""
    worst, default_gap, diverged, total = 0.0, 0.0, 0, 0
    shifts = []
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.0)
    for folder in units:
        cal = read_iai_kinect2(folder)
        kd, kc, T = cal.k_depth, cal.k_rgb, cal.rgb_T_depth
        v, u = np.mgrid[10:424:37, 12:512:41].astype(float)
        z = (1.0 + (u + v) / 1000.0).ravel()
        xd, yd = ((u - kd.cx) / kd.fx).ravel(), ((v - kd.cy) / kd.fy).ravel()
        xn, yn = undistort(xd, yd, kd.dist)
        rx, ry = distort(xn, yn, kd.dist)
        ok = np.hypot(rx - xd, ry - yd) * kd.fx < 1e-3  # px
        p_rgb = np.stack([xn * z, yn * z, z], axis=-1) @ T[:3, :3].T + T[:3, 3]
        ours = np.stack(project(kc, p_rgb), axis=-1)
        pix = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(
            pix, kd.matrix(), np.array(kd.dist), None, None, criteria=criteria
        ).reshape(-1, 2)
        pts = np.column_stack([norm * z[:, None], z])
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        theirs, _ = cv2.projectPoints(pts, rvec, T[:3, 3], kc.matrix(), np.array(kc.dist))
        worst = max(worst, float(np.abs(ours - theirs.reshape(-1, 2))[ok].max()))
        # OpenCV's default undistortPoints (5 iterations), for the docs' comparison
        norm5 = cv2.undistortPoints(pix, kd.matrix(), np.array(kd.dist)).reshape(-1, 2)
        pts5 = np.column_stack([norm5 * z[:, None], z])
        theirs5, _ = cv2.projectPoints(pts5, rvec, T[:3, 3], kc.matrix(), np.array(kc.dist))
        default_gap = max(default_gap, float(np.abs(ours - theirs5.reshape(-1, 2))[ok].max()))
        diverged += int((~ok).sum())
        total += len(ok)
        shifts.append(cal.depth_shift_m)
    print(f"{len(units)} units: largest gap to OpenCV {worst:.2e} px over {total - diverged} "
          f"pixels ({default_gap:.2f} px at OpenCV's default 5 iterations); {diverged} "
          f"where the distortion has no inverse; depth shifts "
          f"{min(shifts) * 1000:.1f} .. {max(shifts) * 1000:.1f} mm")  # fmt: skip
    assert worst < 1e-3
    assert diverged / total < 0.01  # the far corners (307004735147's most)
    assert -0.07 < min(shifts) < max(shifts) < 0.02


def test_import_writes_a_registration_the_arm_tracker_reads_with_its_depth_shift(
    units: list[Path], tmp_path: Path
) -> None:
    folder = next(u for u in units if (u / "calib_depth.yaml").is_file())
    out = tmp_path / "reg.json"
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "calibrate", "import", "--format", "iai_kinect2",
         str(folder), "--out", str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "depth shift" in r.stdout
    cal = read_iai_kinect2(folder)
    doc = json.loads(out.read_text())
    assert doc["kind"] == "registration" and doc["result"]["depth_shift_m"] == cal.depth_shift_m
    mount = CameraMount(name="k2", depth=cal.k_depth, rgb=cal.k_rgb)
    cam = tracker_camera_from_files(
        mount, CameraCalibration(camera="k2", registration=str(out)), Path
    )
    np.testing.assert_allclose(cam.rgb_T_depth, cal.rgb_T_depth)
    assert cam.k_depth == cal.k_depth and cam.depth_shift_m == cal.depth_shift_m
    # a unit without calib_depth.yaml: no shift, and it says so
    if (IAI / "299150235147").is_dir():
        r = subprocess.run(
            [sys.executable, "-m", "tools.cli", "calibrate", "import", "--format",
             "iai_kinect2", str(IAI / "299150235147")],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 0 and "calib_depth.yaml absent" in r.stdout


def test_the_shift_moves_valid_readings_only() -> None:
    mm = np.array([[0, 1000], [20, 3000]], dtype="<u2")
    msg = RawImage(
        stamp_ns=1, timestamp=FoxgloveTime.from_ns(1), frame_id="k_depth", width=2, height=2,
        encoding="16UC1", step=4, data=mm.tobytes(),
    )  # fmt: skip
    np.testing.assert_allclose(depth_m(msg), [[0.0, 1.0], [0.02, 3.0]])
    # 0 stays no data; a reading the shift takes to 0 or below becomes no data
    np.testing.assert_allclose(depth_m(msg, -0.0236), [[0.0, 0.9764], [0.0, 2.9764]])
    np.testing.assert_allclose(depth_m(msg, 0.0174), [[0.0, 1.0174], [0.0374, 3.0174]])


def test_bad_folders_name_the_file_and_field(units: list[Path], tmp_path: Path) -> None:
    import shutil

    with pytest.raises(CalibrationError, match="not a folder"):
        read_iai_kinect2(tmp_path / "absent")
    bad = tmp_path / "unit"
    shutil.copytree(units[0], bad)
    (bad / "calib_pose.yaml").unlink()
    with pytest.raises(CalibrationError, match=r"calib_pose.yaml: no such file"):
        read_iai_kinect2(bad)
    shutil.copy(units[0] / "calib_pose.yaml", bad / "calib_pose.yaml")
    text = (bad / "calib_pose.yaml").read_text()
    # the translation written in millimetres instead of metres
    fs = cv2.FileStorage(str(bad / "calib_pose.yaml"), cv2.FILE_STORAGE_READ)
    t = fs.getNode("translation").mat()
    r = fs.getNode("rotation").mat()
    fs.release()
    out = cv2.FileStorage(str(bad / "calib_pose.yaml"), cv2.FILE_STORAGE_WRITE)
    out.write("rotation", r)
    out.write("translation", t * 1000)
    out.release()
    with pytest.raises(CalibrationError, match=r"calib_pose.yaml:translation: .* m between"):
        read_iai_kinect2(bad)
    (bad / "calib_pose.yaml").write_text(text.replace("rotation", "rot"))
    with pytest.raises(CalibrationError, match=r"calib_pose.yaml:rotation: missing"):
        read_iai_kinect2(bad)
    (bad / "calib_color.yaml").write_text("not yaml: [")
    with pytest.raises(CalibrationError, match=r"calib_color\.yaml"):
        read_iai_kinect2(bad)
