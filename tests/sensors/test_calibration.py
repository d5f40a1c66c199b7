"""Calibration: intrinsics and hand-eye on the real ChArUco data, camera <-> robot fits
with outliers on simulated points, [HRI-3D]'s affine matrix, the depth error model, and a
plane fit on a real Kinect depth frame."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinematics import make_transform, rpy_to_matrix
from sensors.calibration import (
    BoardSpec,
    CalibrationError,
    affine_fit,
    handeye,
    load_pose_pairs,
    orthonormality_error,
    ransac_rigid_fit,
    rigid_fit,
)
from sensors.calibration.handeye import METHODS
from sensors.depth_error import point_covariance
from sensors.pinhole import Intrinsics, backproject_depth

from ..conftest import REPO_ROOT

BOARD = "squares_x=7,squares_y=5,square_m=0.030,marker_m=0.022,dict=DICT_4X4_50"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_intrinsics_from_the_real_charuco_images(shared_data: Path, tmp_path: Path) -> None:
    folder = shared_data / "charuco_realsense_doosan_handeye"
    out = tmp_path / "intrinsics.json"
    r = _cli(
        "calibrate",
        "intrinsics",
        "--images",
        str(folder / "intrinsics_images"),
        "--board",
        BOARD,
        "--json",
        str(out),
        "--out",
        str(tmp_path / "cal.json"),
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["views_used"] == 28 and not res["rejected"]  # the board is found in every image
    assert res["rms_px"] < 1.0
    assert len(res["per_view_rms_px"]) == 28 and len(res["dist"]) == 5
    ref = np.load(folder / "camera_intrinsics.npz")["cameraMatrix"]
    assert res["fx"] == pytest.approx(ref[0, 0], rel=0.01)
    assert res["fy"] == pytest.approx(ref[1, 1], rel=0.01)
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert cal["schema"] == "hricell.calibration/1" and cal["kind"] == "intrinsics"


def test_handeye_on_the_real_pose_pairs(shared_data: Path) -> None:
    a, b, names = load_pose_pairs(
        shared_data / "charuco_realsense_doosan_handeye" / "handeye_poses"
    )
    assert len(names) == 31
    res = handeye(a, b)
    # The static board lands at the same place in the base frame from every pose.
    assert np.all(res.spread_std_m < 0.003), res.spread_std_m
    assert np.linalg.norm(res.flange_T_camera[:3, 3]) < 0.1  # a camera beside the flange


def test_handeye_recovers_a_known_mount() -> None:
    rng = np.random.default_rng(4)
    flange_T_cam = make_transform(rpy_to_matrix(0.1, -0.2, 1.4), np.array([0.03, -0.02, 0.05]))
    base_T_board = make_transform(rpy_to_matrix(3.1, 0.0, 0.3), np.array([0.5, 0.1, 0.0]))
    a, b = [], []
    for _ in range(12):
        base_T_flange = make_transform(
            rpy_to_matrix(*(rng.uniform(-0.5, 0.5, 3) + np.array([np.pi, 0, 0]))),
            rng.uniform([0.3, -0.2, 0.3], [0.6, 0.2, 0.5]),
        )
        a.append(base_T_flange)
        b.append(np.linalg.inv(base_T_flange @ flange_T_cam) @ base_T_board)
    res = handeye(a, b)
    np.testing.assert_allclose(res.flange_T_camera, flange_T_cam, atol=1e-9)
    for method in METHODS:  # OpenCV's other solvers, from noiseless poses
        got = handeye(a, b, method).flange_T_camera
        np.testing.assert_allclose(got, flange_T_cam, atol=1e-6, err_msg=method)
    with pytest.raises(CalibrationError, match="allowed: park, tsai"):
        handeye(a, b, "parks")
    # Rotations about one axis only leave the mount's position along it unknown.
    spins = [make_transform(rpy_to_matrix(np.pi, 0, yaw), np.array([0.4, 0, 0.4])) for yaw in
             np.linspace(-1, 1, 6)]  # fmt: skip
    with pytest.raises(CalibrationError, match="enough independent axes"):
        handeye(spins, [np.linalg.inv(t @ flange_T_cam) @ base_T_board for t in spins])
    with pytest.raises(CalibrationError, match="need >= 3 pairs"):
        handeye(a[:2], b[:2])
    with pytest.raises(CalibrationError, match="rotated by at most"):
        handeye([a[0]] * 4, [b[0]] * 4)


def _camera_robot_points(n: int, outliers: float, seed: int):  # type: ignore[no-untyped-def]
    """TCP positions in the base frame, seen by a Kinect with its depth error model."""
    rng = np.random.default_rng(seed)
    base_T_cam = make_transform(rpy_to_matrix(-2.0, 0.05, 1.6), np.array([1.6, 0.2, 1.2]))
    p_base = rng.uniform([0.2, -0.4, 0.05], [0.7, 0.4, 0.6], size=(n, 3))
    cam_T_base = np.linalg.inv(base_T_cam)
    p_cam = p_base @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
    k = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5)
    u = k.fx * p_cam[:, 0] / p_cam[:, 2] + k.cx
    v = k.fy * p_cam[:, 1] / p_cam[:, 2] + k.cy
    covs = point_covariance(k, u, v, p_cam[:, 2], coeff_per_m=0.5e-3, sigma_px=0.2)
    noisy = np.array([rng.multivariate_normal(p, c) for p, c in zip(p_cam, covs, strict=True)])
    bad = np.zeros(n, dtype=bool)
    bad[rng.choice(n, round(n * outliers), replace=False)] = True
    noisy[bad] += rng.normal(0, 0.15, (int(bad.sum()), 3))  # wrong detections
    return noisy, p_base, base_T_cam, bad


def _pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    dr = a[:3, :3].T @ b[:3, :3]
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(
        np.degrees(np.arccos(np.clip((np.trace(dr) - 1) / 2, -1, 1)))
    )


def test_rigid_fit_with_ransac_rejects_outliers_and_is_accurate() -> None:
    cam, base, truth, bad = _camera_robot_points(60, 0.05, seed=11)
    assert bad.any()
    fit = ransac_rigid_fit(cam, base, threshold_m=0.01)
    dt, dr = _pose_error(fit.matrix, truth)
    assert dt < 0.002 and dr < 0.1, (dt, dr)
    assert not np.any(fit.inliers & bad)  # every injected outlier rejected
    # Side by side: [HRI-3D]'s affine least squares on the same points.
    aff = affine_fit(cam, base)
    da, _ = _pose_error(aff.matrix, truth)
    assert aff.orthonormality_error > 0.01  # outliers bend it away from a rotation
    assert da > dt


def test_affine_and_rigid_agree_on_clean_points() -> None:
    cam, base, truth, _ = _camera_robot_points(30, 0.0, seed=2)
    np.testing.assert_allclose(rigid_fit(cam, base).matrix, truth, atol=2e-3)
    aff = affine_fit(cam, base)
    assert aff.orthonormality_error < 0.05


def test_the_seeds_eq_11_matrix_is_not_a_rotation() -> None:
    m = np.array(
        [[-0.0004, 1.0026, -0.0627], [1.0076, 0.0203, -0.0146], [-0.0052, -0.0445, -0.9311]]
    )
    err = orthonormality_error(m)
    assert 0.1 < err < 0.2  # |M^T M - I| reaches 0.13: the fit absorbed scale and shear


def test_bad_point_sets_are_refused_with_a_reason() -> None:
    pts = np.random.default_rng(0).uniform(size=(10, 3))
    with pytest.raises(CalibrationError, match="need at least 4"):
        affine_fit(pts[:3], pts[:3])
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(CalibrationError, match="collinear"):
        rigid_fit(line, line)
    plane = pts.copy()
    plane[:, 2] = 0.0
    with pytest.raises(CalibrationError, match="coplanar"):
        affine_fit(plane, plane)
    with pytest.raises(CalibrationError, match="shapes"):
        rigid_fit(pts, pts[:, :2])
    with pytest.raises(CalibrationError, match="no three points agree"):
        ransac_rigid_fit(pts, np.random.default_rng(1).uniform(size=(10, 3)) * 10, threshold_m=1e-6)


def test_board_spec_errors() -> None:
    assert BoardSpec.parse(BOARD).squares_x == 7
    with pytest.raises(CalibrationError, match="missing"):
        BoardSpec.parse("squares_x=7,squares_y=5")
    with pytest.raises(CalibrationError, match="marker_m"):
        BoardSpec.parse(BOARD.replace("marker_m=0.022", "marker_m=0.05"))
    with pytest.raises(CalibrationError, match="unknown ArUco dictionary"):
        BoardSpec.parse(BOARD.replace("DICT_4X4_50", "DICT_9X9"))


def test_cli_reports_bad_input_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "blank.png").write_bytes(b"not a png")
    r = _cli("calibrate", "intrinsics", "--images", str(tmp_path), "--board", BOARD)
    assert r.returncode == 2 and "usable views" in r.stderr and "Traceback" not in r.stderr
    pts = tmp_path / "p.csv"
    pts.write_text("cam_x_m,cam_y_m,cam_z_m,base_x_m,base_y_m,base_z_m\n1,2,x,1,2,3\n")
    r = _cli("calibrate", "camera-robot", "--points", str(pts))
    assert r.returncode == 2 and f"{pts}:2: a value is not a number" in r.stderr


def test_point_covariance_matches_monte_carlo() -> None:
    k = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=319.5, cy=239.5)
    u, v, z = 500.0, 120.0, 2.5
    cov = point_covariance(k, np.array([u]), np.array([v]), np.array([z]), sigma_px=0.5)[0]
    rng = np.random.default_rng(0)
    n = 200_000
    uu, vv = u + rng.normal(0, 0.5, n), v + rng.normal(0, 0.5, n)
    zz = z + rng.normal(0, 1.425e-3 * z**2, n)
    pts = np.stack([(uu - k.cx) / k.fx * zz, (vv - k.cy) / k.fy * zz, zz], axis=1)
    np.testing.assert_allclose(cov, np.cov(pts.T), rtol=0.05, atol=1e-8)
    assert np.linalg.eigvalsh(cov).min() > 0


def test_plane_fit_on_real_kinect_depth_matches_the_error_model(shared_data: Path) -> None:
    from PIL import Image

    files = sorted((shared_data / "urfd_fall01_cam0_depth" / "depth").glob("*.png"))
    assert len(files) == 98
    k = Intrinsics(width=640, height=480, fx=580.0, fy=580.0, cx=320.0, cy=240.0)  # nominal
    ratios = []
    for f in files[::10]:
        d = (
            np.asarray(Image.open(f), dtype=float) * 6000 / 65535 / 1000
        )  # URFD: mm = 6000 P / 65535
        pts = backproject_depth(k, d)  # no error on any frame
        region = pts[30:180, 60:330].reshape(-1, 3)  # the back wall
        region = region[region[:, 2] > 0]
        keep = np.ones(len(region), dtype=bool)
        for _ in range(4):  # plane by SVD, trimming 3-sigma outliers
            c = region[keep].mean(axis=0)
            n = np.linalg.svd(region[keep] - c, full_matrices=False)[2][2]
            r = (region - c) @ n
            keep = np.abs(r) < 3 * np.std(r[keep])
        rays = region / np.linalg.norm(region, axis=1, keepdims=True)
        along = np.abs(rays @ n) / rays[:, 2]  # depth error seen along the plane normal
        z = region[:, 2]
        # Noise (1.425e-3 z^2) plus the disparity quantisation measured on this sensor
        # (step 2.9e-3 z^2, SOURCE.txt), uniform within a step.
        model = np.sqrt(np.mean(along**2 * ((1.425e-3 * z**2) ** 2 + (2.9e-3 * z**2) ** 2 / 12)))
        ratios.append(np.std(r[keep]) / model)
    assert 0.7 < float(np.median(ratios)) < 1.6, ratios


@pytest.fixture(scope="module")
def board_images():  # type: ignore[no-untyped-def]
    spec = BoardSpec.parse(BOARD)
    return spec, spec.board().generateImage((7 * 120, 5 * 120), marginSize=0), (0.21, 0.15)


def test_intrinsics_recovered_from_rendered_board_views(board_images) -> None:  # type: ignore[no-untyped-def]
    from sensors.calibration import calibrate_intrinsics, detect
    from sim.board_views import BoardViewRenderer, random_board_poses

    spec, image, size = board_images
    k = Intrinsics(
        width=640,
        height=480,
        fx=525.0,
        fy=527.0,
        cx=322.0,
        cy=236.5,
        dist=(0.06, -0.12, 0.0, 0.0, 0.0),
    )
    renderer = BoardViewRenderer(k)
    poses = random_board_poses(np.random.default_rng(5), 18, size, (0.35, 0.7))
    views = [detect(spec, renderer.render(t, image, size), f"v{i}") for i, t in enumerate(poses)]
    res = calibrate_intrinsics(views)
    assert res.fx == pytest.approx(k.fx, rel=0.005) and res.fy == pytest.approx(k.fy, rel=0.005)
    assert abs(res.cx - k.cx) < 1.0 and abs(res.cy - k.cy) < 1.0
    assert res.rms_px < 0.5


def test_rgb_depth_extrinsic_and_registration_gap(board_images) -> None:  # type: ignore[no-untyped-def]
    from sensors.calibration import detect
    from sensors.calibration.registration import depth_to_rgb_pixels, estimate_rgb_T_depth
    from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB, kinect_rgb_T_depth
    from sim.board_views import BoardViewRenderer, random_board_poses

    spec, image, size = board_images
    rgb_T_depth = kinect_rgb_T_depth().matrix()  # [HRI-3D] eq. 5, as a rotation
    r_rgb, r_ir = BoardViewRenderer(KINECT_V1_RGB), BoardViewRenderer(KINECT_V1_DEPTH)
    rgb_views, ir_views = [], []
    for i, depth_T_board in enumerate(
        random_board_poses(np.random.default_rng(8), 12, size, (0.5, 0.9))
    ):
        rgb_views.append(
            detect(spec, r_rgb.render(rgb_T_depth @ depth_T_board, image, size), f"{i}")
        )
        ir_views.append(detect(spec, r_ir.render(depth_T_board, image, size), f"{i}"))
    res = estimate_rgb_T_depth(rgb_views, ir_views, KINECT_V1_RGB, KINECT_V1_DEPTH)
    dt, dr = _pose_error(res.rgb_T_depth, rgb_T_depth)
    assert dt < 0.002 and dr < 0.2, (dt, dr)
    # Pixel gap between where a board corner is in the RGB image and where its depth
    # pixel maps: before (same pixel coordinates) and after registration.
    depth_T_board = random_board_poses(np.random.default_rng(99), 1, size, (0.8, 0.8))[0]
    corners_b = rgb_views[0].object_points.reshape(-1, 3).astype(float)
    p_depth = corners_b @ depth_T_board[:3, :3].T + depth_T_board[:3, 3]
    u_d = KINECT_V1_DEPTH.fx * p_depth[:, 0] / p_depth[:, 2] + KINECT_V1_DEPTH.cx
    v_d = KINECT_V1_DEPTH.fy * p_depth[:, 1] / p_depth[:, 2] + KINECT_V1_DEPTH.cy
    p_rgb = p_depth @ rgb_T_depth[:3, :3].T + rgb_T_depth[:3, 3]
    u_r = KINECT_V1_RGB.fx * p_rgb[:, 0] / p_rgb[:, 2] + KINECT_V1_RGB.cx
    v_r = KINECT_V1_RGB.fy * p_rgb[:, 1] / p_rgb[:, 2] + KINECT_V1_RGB.cy
    depth = np.zeros((480, 640))
    iu, iv = np.round(u_d).astype(int), np.round(v_d).astype(int)
    depth[iv, iu] = p_depth[:, 2]
    mu, mv = depth_to_rgb_pixels(depth, KINECT_V1_DEPTH, KINECT_V1_RGB, res.rgb_T_depth)
    after = np.hypot(
        mu[iv, iu] - (u_r + (iu - u_d) * 525 / 580), mv[iv, iu] - (v_r + (iv - v_d) * 525 / 580)
    )
    before = np.hypot(u_d - u_r, v_d - v_r)
    assert np.mean(after) < 1.0 < np.mean(before), (np.mean(before), np.mean(after))


def test_intrinsics_from_a_recorded_image_stream(board_images, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The same procedure on frames read from an MCAP recording (a camera's rgb stream)."""
    from bus import Codec, RawSample, encoding_for
    from bus.mcap_writer import McapRecorder
    from sensors.camera_frames import frame_messages
    from sim.board_views import BoardViewRenderer, random_board_poses

    _, image, size = board_images
    k = Intrinsics(width=640, height=480, fx=530.0, fy=530.0, cx=318.0, cy=241.0)
    renderer = BoardViewRenderer(k)
    codec = Codec()
    rec = McapRecorder(tmp_path / "cam.mcap")
    for i, pose in enumerate(random_board_poses(np.random.default_rng(2), 16, size, (0.35, 0.7))):
        grey = renderer.render(pose, image, size)
        rgb = np.repeat(grey[..., None], 3, axis=2)
        for stream, msg in frame_messages("front", 1000 + i, None, None, rgb, k):
            rec.write(
                RawSample(
                    key=f"hricell/c/{stream}",
                    payload=codec.encode(msg),
                    encoding=encoding_for(type(msg)),
                    received_ns=10 + i,
                )
            )
    rec.close()
    out = tmp_path / "intr.json"
    r = _cli(
        "calibrate",
        "intrinsics",
        "--mcap",
        str(tmp_path / "cam.mcap"),
        "--every",
        "1",
        "--board",
        BOARD,
        "--json",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["views_used"] == 16
    assert res["fx"] == pytest.approx(530.0, rel=0.005) and abs(res["cx"] - 318.0) < 1.0
