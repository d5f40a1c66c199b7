"""Arm tracker on the simulator: markers found where the truth projects, measured in 3D
within millimetres, the tracker's outputs, the EKF with the encoders, a bumped camera,
and two cameras with one covered for 5 s."""

from __future__ import annotations

import numpy as np
import pytest

from configs import CONFIGS_DIR
from kinematics.transforms import apply_transform, invert_transform
from perception.arm_tracker import find_marker_blobs, measure_markers
from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB
from sensors.pinhole import project
from sim.run import run
from tools.bench.arm_tracker_evaluate import (
    TrackerScenario,
    run_tracker_on_sim,
    sim_with_cameras,
    tracker_for,
)


@pytest.fixture(scope="module")
def frames():  # type: ignore[no-untyped-def]
    sim, cams = sim_with_cameras(
        CONFIGS_DIR, (((1.2, -0.6, 1.3), (0.45, 0.0, 0.2)),), effects="ideal"
    )
    cam = cams[0]
    out: dict[int, dict[str, object]] = {}
    for o in run(sim, 2.0) or []:
        if o.stream in ("camera/cam0/depth", "camera/cam0/rgb", "sim/truth/markers"):
            out.setdefault(o.msg.stamp_ns, {})[o.stream.rsplit("/", 1)[1]] = o.msg
    return sim, cam, [out[k] for k in sorted(out) if len(out[k]) == 3]


def _images(f: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    d = np.frombuffer(f["depth"].data, "<u2").reshape(480, 640) / 1000  # type: ignore[attr-defined]
    rgb = np.frombuffer(f["rgb"].data, np.uint8).reshape(480, 640, 3)  # type: ignore[attr-defined]
    return d, rgb


def _whole(blob) -> bool:  # type: ignore[no-untyped-def]
    """A round, unoccluded marker: its blob's box is square."""
    return blob.pixels >= 40 and abs(blob.box[2] - blob.box[3]) <= 1


def test_markers_are_found_where_the_truth_projects(frames) -> None:  # type: ignore[no-untyped-def]
    _, cam, fs = frames
    rgb_T_base = cam.rgb_from_depth().matrix() @ invert_transform(cam.base_T_depth())
    checked = 0
    for f in fs:
        _, rgb = _images(f)
        truth = np.array(f["markers"].positions_m)
        for blob, p in zip(find_marker_blobs(rgb), truth, strict=True):
            if blob is None or not _whole(blob):
                continue
            u, v = project(KINECT_V1_RGB, apply_transform(rgb_T_base, p))
            assert abs(blob.u - u) < 1.5 and abs(blob.v - v) < 1.5
            checked += 1
    assert checked > 50


def test_marker_centres_measured_within_millimetres(frames) -> None:  # type: ignore[no-untyped-def]
    _, cam, fs = frames
    errors = []
    for f in fs:
        d, rgb = _images(f)
        blobs = find_marker_blobs(rgb)
        m = measure_markers(
            blobs,
            d,
            KINECT_V1_DEPTH,
            KINECT_V1_RGB,
            cam.rgb_from_depth().matrix(),
            cam.base_T_depth(),
            0.015,
        )
        truth = np.array(f["markers"].positions_m)
        full = np.array([b is not None and _whole(b) for b in blobs]) & m.valid
        errors += list(np.linalg.norm(m.points_m[full] - truth[full], axis=1))
        assert np.all(np.linalg.eigvalsh(m.covariances_m2[m.valid]) > 0)
    assert len(errors) > 50
    assert np.sqrt(np.mean(np.square(errors))) < 0.006


def test_tracker_reports_pose_joints_and_fusion(frames) -> None:  # type: ignore[no-untyped-def]
    sim, cam, fs = frames
    core = tracker_for(sim, cam)
    poses = 0
    for f in fs:
        d, rgb = _images(f)
        truth = np.array(f["markers"].positions_m)
        est = core.step("cam0", f["depth"].stamp_ns, rgb, d)  # type: ignore[attr-defined]
        assert est is not None
        if est.tool_pose is not None:
            poses += 1
            assert est.tool_covariance is not None
            assert np.linalg.eigvalsh(est.tool_covariance).min() > -1e-12
            tool_truth = core.pose_from_points.tool_pose(truth)
            assert np.linalg.norm(est.tool_pose[:3, 3] - tool_truth[:3, 3]) < 0.1
    assert poses > 10


VIEW_A = ((1.3, 0.9, 1.3), (0.35, 0.0, 0.35))
VIEW_B = ((1.2, -0.6, 1.3), (0.45, 0.0, 0.2))


def test_fusion_with_encoders_beats_raw_and_keeps_encoder_accuracy() -> None:
    result = run_tracker_on_sim(CONFIGS_DIR, TrackerScenario(views=(VIEW_A,), seconds=6.0))
    assert len(result.raw) > 50
    assert result.rms("fused") <= 0.5 * result.rms("raw"), (result.rms("raw"), result.rms("fused"))
    # Vision with 3 mm / 0.15 deg calibration errors must not spoil good encoders: the EKF
    # puts them into the camera's residual, not into the joints.
    assert result.rms("fused") <= 2 * result.rms("encoders") + 0.001


def test_a_bumped_camera_is_reported_and_relearnt() -> None:
    scenario = TrackerScenario(views=(VIEW_A,), seconds=4.0, bump_at_s=2.0)
    result = run_tracker_on_sim(CONFIGS_DIR, scenario)
    flags = result.flags
    before = [f for t, f in flags if t < 2.0e9]
    after = [f for t, f in flags if 2.0e9 <= t < 2.5e9]
    late = [f for t, f in flags if t >= 3.0e9]
    assert sum(before) <= 0.1 * len(before)  # rare false alarms before the bump
    assert any(after)  # flagged within half a second of it
    assert result.resets >= 1  # the camera's residual was learnt anew ...
    assert sum(late) <= 0.2 * len(late)  # ... and vision agrees with the encoders again
    assert max(e for t, e in result.fused_all if t >= 2.0e9) < 0.005  # the arm never jumped


def test_two_cameras_survive_one_covered_for_five_seconds() -> None:
    scenario = TrackerScenario(views=(VIEW_A, VIEW_B), seconds=9.0, occluded=(1, 2.0, 7.0))
    result = run_tracker_on_sim(CONFIGS_DIR, scenario)
    assert result.rms("fused") <= 0.5 * result.rms("raw")
    assert result.max_step_sigma() <= 3.0, result.steps
    during = [n for t, c, n in result.accepted if c == "cam1" and 2.2e9 <= t < 7.0e9]
    after = [n for t, c, n in result.accepted if c == "cam1" and 7.0e9 <= t < 7.5e9]
    assert during and sum(during) == 0  # the covered camera contributes nothing ...
    assert sum(after) > 0  # ... and is taken again once uncovered
    outage = [e for t, e in result.fused_all if 2.0e9 <= t < 7.0e9]
    assert len(outage) > 140 and max(outage) < 0.005  # carried on by the other camera


def test_the_aruco_plate_is_tracked_like_the_markers() -> None:
    scenario = TrackerScenario(views=(VIEW_A, VIEW_B), seconds=5.0, targets="aruco_plate")
    result = run_tracker_on_sim(CONFIGS_DIR, scenario)
    assert len(result.raw) > 0.5 * result.frames  # the plate is seen in most frame times
    assert result.rms("raw") < 0.015
    assert result.rms("fused") <= 0.5 * result.rms("raw")


def _centre_with_numpy(points: np.ndarray, c: float) -> tuple[np.ndarray | None, int]:
    """What ``measure_markers`` computed before the compiled kernel (the reference)."""
    z = points[:, 2]
    zm = float(np.median(z))
    near = np.abs(z - zm) < max(0.03, 4 * c * zm * zm)
    if near.sum() < 3:
        return None, int(near.sum())
    return np.median(points[near], axis=0), int(near.sum())


def test_marker_centre_is_numpys_median_of_the_points_near_the_median_depth() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from perception.arm_tracker.marker_kernels import marker_centre

    @settings(max_examples=200, deadline=None)
    @given(st.integers(1, 80), st.integers(0, 2**32 - 1), st.integers(0, 10))
    def check(n: int, seed: int, flying: int) -> None:
        rng = np.random.default_rng(seed)
        pts = rng.normal([0.1, -0.2, 1.5], [0.02, 0.02, 0.004], (n, 3))
        pts[: min(flying, n), 2] += rng.uniform(-1.0, 1.0, min(flying, n))  # flying pixels
        want, n_want = _centre_with_numpy(pts, 1.425e-3)
        got, n_got = marker_centre(pts, 1.425e-3)
        assert n_got == n_want
        if want is None:
            assert np.isnan(got).all()
        else:
            np.testing.assert_array_equal(got, want)  # the same selection: bit for bit

    check()


def test_a_joint_state_beyond_the_limits_is_refused_and_extrapolation_stays_finite() -> None:
    from kinematics import KinematicsError

    sim, cams = sim_with_cameras(CONFIGS_DIR, (((1.2, -0.6, 1.3), (0.45, 0.0, 0.2)),))
    core, arm = tracker_for(sim, cams[0]), sim.arm
    core.joint_state(1_000, np.zeros(arm.dof))
    huge = np.zeros(arm.dof)
    huge[2] = 1e300  # finite, but no arm's angle
    with pytest.raises(KinematicsError, match=r"joint 3 at 1e\+300 rad, outside its limits"):
        core.joint_state(2_000, huge)
    core.joint_state(3_000, arm.upper())
    ahead = core.encoders_at(4_000)
    assert ahead is not None and np.isfinite(ahead).all()
