"""The joint-space EKF on synthetic markers (no images): it learns a camera's shift and
turn, corrects most of a joint's bias at the tool, keeps its covariance positive
semi-definite and gates out a wrong measurement; the encoder buffer; quaternions."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config
from kinematics.transforms import matrix_to_quaternion_xyzw
from perception.arm_tracker.core import ArmTrackerCore, TrackerCamera
from perception.arm_tracker.joint_ekf import EkfSettings, JointSpaceEKF
from sensors.kinect import KINECT_V1_DEPTH, KINECT_V1_RGB

ARM = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml"))
M = ARM.config.markers
assert M is not None
MARKERS = np.array([M.p1_m, M.p2_m, M.p3_m])
CAMERA_AT = np.array([1.3, 0.9, 1.3])


def _seen(q: np.ndarray, shift: np.ndarray, turn: np.ndarray) -> np.ndarray:
    tool = ARM.fk(q)
    pts = MARKERS @ tool[:3, :3].T + tool[:3, 3]
    return pts + shift + np.cross(turn, pts - CAMERA_AT)


def _run(
    shift: np.ndarray, turn: np.ndarray, bias: np.ndarray, seed: int = 0, frames: int = 300
) -> JointSpaceEKF:
    rng = np.random.default_rng(seed)
    ekf = JointSpaceEKF(ARM, MARKERS, CAMERA_AT[None, :], EkfSettings())
    cov = np.tile(np.eye(3) * 0.002**2, (3, 1, 1))
    for k in range(frames):
        q_enc = np.array([0.6 * np.sin(k / 40), 0.3 * np.sin(k / 23), 0.2, 0.4, -1.2, 0.1 * k / 50])
        z = _seen(q_enc + bias, shift, turn) + rng.normal(0, 0.002, (3, 3))
        ekf.update(0, k * 33_000_000, q_enc, z, cov, np.ones(3, dtype=bool))
    return ekf


def test_the_ekf_learns_a_camera_shift_and_turn() -> None:
    shift, turn = np.array([0.012, -0.006, 0.009]), np.array([0.002, -0.003, 0.001])
    ekf = _run(shift, turn, np.zeros(6))
    est = ekf.x[6:12]
    assert np.linalg.norm(est[:3] - shift) < 0.002
    assert np.linalg.norm(est[3:] - turn) < 0.0015
    assert np.abs(ekf.x[:6]).max() < 5e-4  # the joints are left alone


def test_the_ekf_corrects_most_of_a_joint_bias() -> None:
    # A 1.5 mrad error on joint 2 (a mastering error): 1.1 mm at the tool. One camera cannot
    # fully tell it from its own turn, so the figure is the tool, not the joint.
    bias = np.array([0.0, 0.0015, 0.0, 0.0, 0.0, 0.0])
    ekf = _run(np.zeros(3), np.zeros(3), bias, frames=400)
    errors = []
    for k in range(380, 400):
        q_enc = np.array([0.6 * np.sin(k / 40), 0.3 * np.sin(k / 23), 0.2, 0.4, -1.2, 0.1 * k / 50])
        truth = ARM.fk(q_enc + bias)[:3, 3]
        errors.append(
            (
                np.linalg.norm(ARM.fk(q_enc + ekf.x[:6])[:3, 3] - truth),
                np.linalg.norm(ARM.fk(q_enc)[:3, 3] - truth),
            )
        )
    fused, encoders = np.mean(errors, axis=0)
    assert fused < 0.5 * encoders, (fused, encoders)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), noise=st.floats(1e-4, 0.02))
def test_ekf_covariance_stays_symmetric_positive_semidefinite(seed: int, noise: float) -> None:
    rng = np.random.default_rng(seed)
    ekf = JointSpaceEKF(ARM, MARKERS, CAMERA_AT[None, :], EkfSettings())
    cov = np.tile(np.eye(3) * noise**2, (3, 1, 1))
    for k in range(20):
        q = rng.uniform(-1, 1, 6)
        z = _seen(q, np.zeros(3), np.zeros(3)) + rng.normal(0, noise, (3, 3))
        valid = rng.random(3) > 0.3
        ekf.update(0, k * 33_000_000, q, z, cov, valid)
        assert np.allclose(ekf.P, ekf.P.T, atol=1e-15)
        assert np.linalg.eigvalsh(ekf.P).min() > -1e-12


def test_a_wrong_measurement_is_gated_out_and_flagged() -> None:
    ekf = _run(np.zeros(3), np.zeros(3), np.zeros(6), frames=60)
    q = np.array([0.1, 0.2, 0.2, 0.4, -1.2, 0.0])
    z = _seen(q, np.zeros(3), np.zeros(3))
    z[1] += [0.0, 0.0, 0.25]  # IR not reflected: a depth 25 cm off ([HRI-3D] Fig. 8)
    before = ekf.x.copy()
    est = ekf.update(
        0, 61 * 33_000_000, q, z, np.tile(np.eye(3) * 4e-6, (3, 1, 1)), np.ones(3, bool)
    )
    assert est.rejected == 1 and est.accepted == 2
    assert np.abs(ekf.x - before).max() < 0.002


def test_encoders_are_interpolated_extrapolated_briefly_and_then_refused() -> None:
    cam = TrackerCamera("c", KINECT_V1_DEPTH, KINECT_V1_RGB, np.eye(4), np.eye(4))
    core = ArmTrackerCore(ARM, [cam], np.zeros(6))
    assert core.encoders_at(0) is None
    core.joint_state(0, np.zeros(6))
    core.joint_state(8_000_000, np.full(6, 0.8))
    np.testing.assert_allclose(core.encoders_at(4_000_000), np.full(6, 0.4))
    np.testing.assert_allclose(core.encoders_at(12_000_000), np.full(6, 1.2))
    assert core.encoders_at(8_000_000 + 60_000_000) is None  # too long after the last
    core.joint_state(4_000_000, np.ones(6))  # late and superseded: ignored
    np.testing.assert_allclose(core.encoders_at(4_000_000), np.full(6, 0.4))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_quaternion_matches_pinocchio(rotvec: list[float]) -> None:
    r = pin.exp3(np.array(rotvec))
    q = np.array(matrix_to_quaternion_xyzw(r))
    ref = pin.Quaternion(r).coeffs()  # x, y, z, w
    assert abs(abs(float(np.dot(q, ref))) - 1.0) < 1e-9
    assert q[3] >= 0
