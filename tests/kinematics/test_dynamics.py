"""The arm's rigid-body dynamics from the identified inertial parameters in its config
(the Panda's, [GAZ-PANDA]): gravity torque as the gradient of the links' potential
energy, a symmetric positive mass matrix, and inertias that are not a body's refused."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config

G_M_S2 = 9.81


@pytest.fixture(scope="module")
def panda() -> ArmModel:
    return ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots" / "franka_panda.toml"))


def _tz_rz(d: float, theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, d], [0, 0, 0, 1]])


def _potential_j(arm: ArmModel, q: np.ndarray) -> float:
    """sum m g z of every link's centre of mass, its joint frame composed from the DH
    frames by hand (not through Pinocchio's bodies)."""
    v = 0.0
    frames = arm.fk_all(q)
    for i, j in enumerate(arm.config.joints, start=1):
        before = frames["base"] if i == 1 else frames[f"dh_{i - 1}"]
        joint = before @ _tz_rz(j.d_m, q[i - 1] + j.theta_offset_rad)
        com = joint @ np.array([*j.link_com_m, 1.0])
        assert j.link_mass_kg is not None
        v += j.link_mass_kg * G_M_S2 * com[2]
    return v


def test_the_panda_is_identified_the_lr_mate_estimated_and_the_table_arm_stand_ins(panda) -> None:  # type: ignore[no-untyped-def]
    assert panda.has_dynamics
    lr = ArmModel.from_config(load_robot_config(CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"))
    assert lr.has_dynamics  # scripts/estimate_link_inertia.py's estimate
    assert sum(j.link_mass_kg for j in lr.config.joints) == pytest.approx(28.5)  # type: ignore[misc]
    table = load_robot_config(CONFIGS_DIR / "robots" / "lrmate200ib_table1_dh.toml")
    assert not ArmModel.from_config(table).has_dynamics
    assert sum(j.link_mass_kg for j in panda.config.joints) == pytest.approx(16.06, abs=0.01)  # type: ignore[misc]


def test_gravity_torque_is_the_gradient_of_the_potential_energy(panda) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(20):
        q = rng.uniform(panda.lower(), panda.upper())
        grad = np.array(
            [
                (_potential_j(panda, q + h * e) - _potential_j(panda, q - h * e)) / (2 * h)
                for e in np.eye(panda.dof)
            ]
        )
        np.testing.assert_allclose(panda.gravity_torque(q), grad, atol=1e-5)
        np.testing.assert_allclose(
            panda.inverse_dynamics(q, np.zeros(7), np.zeros(7)), grad, atol=1e-5
        )


def test_the_mass_matrix_from_inverse_dynamics_is_symmetric_and_positive(panda) -> None:  # type: ignore[no-untyped-def]
    q = np.array([0.3, -0.5, 0.2, -1.8, 0.1, 1.4, 0.6])
    g = panda.gravity_torque(q)
    m = np.column_stack([panda.inverse_dynamics(q, np.zeros(7), e) - g for e in np.eye(panda.dof)])
    np.testing.assert_allclose(m, m.T, atol=1e-10)
    assert np.linalg.eigvalsh(m).min() > 0


def test_an_inertia_that_is_no_body_is_refused_by_name() -> None:
    text = (CONFIGS_DIR / "robots" / "franka_panda.toml").read_text()
    bad = text.replace(
        "link_inertia_kg_m2 = [0.70337, -0.000139, 0.006772, 0.70661, 0.019169, 0.009117]",
        "link_inertia_kg_m2 = [0.01, 0.0, 0.0, 0.01, 0.0, 0.5]",
    )
    assert bad != text
    from kinematics.robot_config import RobotConfig

    with pytest.raises(msgspec.ValidationError, match="panda_joint1: link_inertia_kg_m2"):
        msgspec.toml.decode(bad.encode(), type=RobotConfig)
