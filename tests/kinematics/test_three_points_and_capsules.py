"""Pose from three markers with propagated covariance; capsule distances; URDF round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from configs import CONFIGS_DIR
from kinematics import (
    ArmCapsules,
    ArmModel,
    CapsuleSet,
    DegeneratePointsError,
    ThreePointPose,
    closest_pair,
    load_robot_config,
    segment_distances,
    to_urdf,
)

ROBOTS = CONFIGS_DIR / "robots"


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_config(load_robot_config(ROBOTS / "lrmate200ib_opw.toml"))


def _markers_in_base(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    m = arm.config.markers
    assert m is not None
    t = arm.fk(q)
    pts = np.array([m.p1_m, m.p2_m, m.p3_m])
    return pts @ t[:3, :3].T + t[:3, 3]


def test_three_points_give_the_tool_pose_exactly(arm: ArmModel) -> None:
    assert arm.config.markers is not None
    est = ThreePointPose(arm.config.markers)
    for q in np.random.default_rng(1).uniform(arm.lower(), arm.upper(), size=(200, 6)):
        np.testing.assert_allclose(est.tool_pose(_markers_in_base(arm, q)), arm.fk(q), atol=1e-12)


def test_covariance_matches_monte_carlo(arm: ArmModel) -> None:
    assert arm.config.markers is not None
    est = ThreePointPose(arm.config.markers)
    q = np.array([0.2, 0.3, -0.3, 0.4, 0.7, -0.2])
    pts = _markers_in_base(arm, q)
    rng = np.random.default_rng(9)
    # Kinect-like: depth (here the x axis of the base, the camera's view) noisier than lateral.
    covs = np.array([np.diag([9e-6, 1e-6, 1e-6])] * 3)
    pose, cov = est.tool_pose_with_covariance(pts, covs)
    samples = []
    for _ in range(4000):
        noisy = pts + np.stack([rng.multivariate_normal(np.zeros(3), c) for c in covs])
        t = est.tool_pose(noisy)
        samples.append(
            np.concatenate([t[:3, 3] - pose[:3, 3], pin.log3(t[:3, :3] @ pose[:3, :3].T)])
        )
    emp = np.cov(np.array(samples).T)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), np.sqrt(np.diag(emp)), rtol=0.1)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=9, max_size=9),
    st.lists(st.floats(1e-8, 1e-4), min_size=9, max_size=9),
)
def test_pose_covariance_is_positive_semidefinite(
    offsets: list[float], variances: list[float]
) -> None:
    spec = load_robot_config(ROBOTS / "lrmate200ib_opw.toml").markers
    assert spec is not None
    est = ThreePointPose(spec)
    pts = np.array([spec.p1_m, spec.p2_m, spec.p3_m]) + np.array(offsets).reshape(3, 3) * 0.01
    covs = np.array([np.diag(variances[3 * i : 3 * i + 3]) for i in range(3)])
    _, cov = est.tool_pose_with_covariance(pts, covs)
    assert np.allclose(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() >= -1e-12 * max(1.0, np.abs(cov).max())


def test_degenerate_markers_are_refused(arm: ArmModel) -> None:
    assert arm.config.markers is not None
    est = ThreePointPose(arm.config.markers)
    p = np.array([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    with pytest.raises(DegeneratePointsError, match="collinear"):
        est.tool_pose(p)
    with pytest.raises(DegeneratePointsError, match="coincide"):
        est.tool_pose(np.array([[0.1, 0, 0], [0.1, 0, 0], [0.3, 0, 0.1]]))


def _brute(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    s = np.linspace(0, 1, 601)
    pa = a0 + np.outer(s, a1 - a0)
    pb = b0 + np.outer(s, b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1)))


coords = st.lists(st.floats(-1, 1), min_size=12, max_size=12)


@settings(max_examples=300, deadline=None)
@given(coords, st.sampled_from(["general", "a_point", "b_point", "parallel", "two_points"]))
def test_segment_distance_matches_brute_force(c: list[float], case: str) -> None:
    a0, a1, b0, b1 = (np.array(c[i : i + 3]) for i in range(0, 12, 3))
    if case == "a_point":
        a1 = a0.copy()
    elif case == "b_point":
        b1 = b0.copy()
    elif case == "parallel":
        b1 = b0 + 0.7 * (a1 - a0)
    elif case == "two_points":
        a1, b1 = a0.copy(), b0.copy()
    d, s, t = segment_distances(a0[None], a1[None], b0[None], b1[None])
    pa, pb = a0 + s[0, 0] * (a1 - a0), b0 + t[0, 0] * (b1 - b0)
    assert np.linalg.norm(pa - pb) == pytest.approx(d[0, 0], abs=1e-9)
    brute = _brute(a0, a1, b0, b1)
    assert d[0, 0] <= brute + 1e-9
    assert d[0, 0] >= brute - 5e-3  # the brute force is sampled


def test_arm_to_body_closest_pair(arm: ArmModel) -> None:
    caps = ArmCapsules(arm).at(np.zeros(6))
    assert len(caps) == len(arm.config.capsules)
    # A 'body' capsule standing 1 m in front of the robot, and one touching the tool.
    tool = arm.fk(np.zeros(6))[:3, 3]
    body = CapsuleSet(
        np.array([[1.5, 0, 0.2], tool + np.array([0.0, 0.0, 0.3])]),
        np.array([[1.5, 0, 1.6], tool + np.array([0.0, 0.0, 0.5])]),
        np.array([0.15, 0.05]),
        ("torso", "hand"),
    )
    pair = closest_pair(caps, body)
    assert body.names[pair.index_b] == "hand"
    # Surface points are radius away from the segments and the gap equals the distance.
    assert np.linalg.norm(pair.point_b - pair.point_a) == pytest.approx(
        abs(pair.distance_m), abs=1e-9
    )
    assert pair.all_distances_m.shape == (len(caps), 2)


def test_urdf_round_trips_through_pinocchio(arm: ArmModel, tmp_path: Path) -> None:
    text = to_urdf(arm)
    model = pin.buildModelFromXML(text)
    data = model.createData()
    fid = model.getFrameId("tool")
    for q in np.random.default_rng(0).uniform(arm.lower(), arm.upper(), size=(200, 6)):
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(data.oMf[fid].homogeneous, arm.fk(q), atol=1e-10)
    np.testing.assert_allclose(model.lowerPositionLimit, arm.lower(), atol=1e-10)
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    _, collision, visual = pin.buildModelsFromUrdf(str(path))
    # Each capsule is two spheres and a cylinder, in both geometry models.
    assert collision.ngeoms == visual.ngeoms == 3 * len(arm.config.capsules)


# meshcat's ViewerWindow opens a second zmq socket in connect_zmq() and never closes
# the first; its __del__ then warns. That leak is meshcat's, not ours.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_urdf_loads_into_meshcat(arm: ArmModel, tmp_path: Path) -> None:
    meshcat = pytest.importorskip("meshcat")
    from pinocchio.visualize import MeshcatVisualizer

    path = tmp_path / "arm.urdf"
    path.write_text(to_urdf(arm))
    model, collision, visual = pin.buildModelsFromUrdf(str(path))
    vis = meshcat.Visualizer(zmq_url=None)  # its own server, on loopback
    try:
        empty = len(vis.static_html())
        viz = MeshcatVisualizer(model, collision, visual)
        viz.initViewer(viewer=vis)
        viz.loadViewerModel(rootNodeName="arm")
        viz.display(np.zeros(6))
        assert len(vis.static_html()) > empty  # the scene now holds the arm's geometry
    finally:
        vis.window.zmq_socket.close()
        vis.window.server_proc.kill()
        vis.window.server_proc.wait()


def test_nearly_parallel_segments_meeting_at_the_far_end() -> None:
    # Found by hypothesis on a fresh clone: s = 0 alone gave 1e-7 m for segments
    # that touch at their far ends.
    a0, a1 = np.array([0.0, 0.0, 1e-7]), np.array([1.0, 0.0, 0.0])
    b0, b1 = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    d, s, t = segment_distances(a0[None], a1[None], b0[None], b1[None])
    assert d[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert s[0, 0] == pytest.approx(1.0) and t[0, 0] == pytest.approx(1.0)
