"""Arm tracker building blocks on the simulator: markers found where the truth projects,
measured in 3D within millimetres, and the tracker's outputs wired through."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinematics.transforms import apply_transform, invert_transform
from services.arm_tracker import find_marker_blobs, measure_markers
from services.arm_tracker.evaluate import run_tracker_on_sim, sim_with_camera, tracker_for
from sim.engine import run
from sim.pinhole import project
from sim.scene import KINECT_V1_DEPTH, KINECT_V1_RGB

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def frames():  # type: ignore[no-untyped-def]
    sim, cam = sim_with_camera(CONFIGS, (1.2, -0.6, 1.3), (0.45, 0.0, 0.2), effects="ideal")
    out: dict[int, dict[str, object]] = {}
    for o in run(sim, 2.0) or []:
        if o.stream in ("camera/cam/depth", "camera/cam/rgb", "sim/truth/markers"):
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
        est = core.step(f["depth"].stamp_ns, rgb, d)  # type: ignore[attr-defined]
        if est.tool_pose is not None:
            poses += 1
            assert est.tool_covariance is not None
            assert np.linalg.eigvalsh(est.tool_covariance).min() > -1e-12
            tool_truth = core.pose_from_points.tool_pose(truth)
            assert np.linalg.norm(est.tool_pose[:3, 3] - tool_truth[:3, 3]) < 0.1
    assert poses > 10


def test_fusion_with_encoders_halves_the_raw_error() -> None:
    result = run_tracker_on_sim(CONFIGS, (1.3, 0.9, 1.3), (0.35, 0.0, 0.35), 6.0)
    assert len(result.raw) > 50
    assert result.rms("fused") <= 0.5 * result.rms("raw"), (result.rms("raw"), result.rms("fused"))


def test_a_bumped_camera_is_reported_as_disagreement() -> None:
    flags = run_tracker_on_sim(
        CONFIGS, (1.3, 0.9, 1.3), (0.35, 0.0, 0.35), 4.0, bump_at_s=2.0
    ).flags
    before = [f for t, f in flags if t < 2.0e9]
    after = [f for t, f in flags if 2.0e9 <= t < 2.5e9]
    assert sum(before) <= 0.1 * len(before)  # rare false alarms before the bump
    assert any(after)  # flagged within half a second of it
