"""The Pinocchio model built from the DH table: FK against a plain DH product, Jacobians,
[HRI-3D]'s Table 1 versus the real (OPW) geometry, config errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bus import ConfigError
from configs import CONFIGS_DIR
from kinematics import ArmModel, load_robot_config

ROBOTS = CONFIGS_DIR / "robots"
NAMES = ("lrmate200ib_table1_dh", "lrmate200ib_opw")


def plain_dh_fk(table: list[tuple[float, float, float, float]], q: np.ndarray) -> np.ndarray:
    """Independent of the library: the product of standard DH matrices, written out here."""
    t = np.eye(4)
    for (off, d, a, alpha), qi in zip(table, q, strict=True):
        th = qi + off
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )
    return t


@pytest.fixture(scope="module", params=NAMES)
def arm(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel.from_config(load_robot_config(ROBOTS / f"{request.param}.toml"))


def test_fk_equals_plain_dh_product_on_10000_configurations(arm: ArmModel) -> None:
    cfg = arm.config
    table = [(j.theta_offset_rad, j.d_m, j.a_m, j.alpha_rad) for j in cfg.joints]
    rng = np.random.default_rng(12)
    worst = 0.0
    for q in rng.uniform(cfg.lower(), cfg.upper(), size=(10_000, cfg.dof)):
        frames = arm.fk_all(q)
        expected = plain_dh_fk(table, q)
        worst = max(worst, float(np.abs(frames["dh_6"] - expected).max()))
        tool = expected @ cfg.flange.matrix() @ cfg.tool.matrix()
        worst = max(worst, float(np.abs(frames["tool"] - tool).max()))
    assert worst <= 1e-12, worst


def test_every_dh_frame_matches_the_partial_products(arm: ArmModel) -> None:
    cfg = arm.config
    table = [(j.theta_offset_rad, j.d_m, j.a_m, j.alpha_rad) for j in cfg.joints]
    q = np.random.default_rng(3).uniform(cfg.lower(), cfg.upper())
    frames = arm.fk_all(q)
    for i in range(1, cfg.dof + 1):
        np.testing.assert_allclose(frames[f"dh_{i}"], plain_dh_fk(table[:i], q[:i]), atol=1e-12)


def test_jacobian_matches_finite_differences(arm: ArmModel) -> None:
    import pinocchio as pin

    rng = np.random.default_rng(5)
    for q in rng.uniform(arm.lower(), arm.upper(), size=(50, arm.dof)):
        jac = arm.jacobian(q)
        t0 = arm.fk(q)
        h = 1e-7
        for k in range(arm.dof):
            dq = np.zeros(arm.dof)
            dq[k] = h
            t1 = arm.fk(q + dq)
            np.testing.assert_allclose((t1[:3, 3] - t0[:3, 3]) / h, jac[:3, k], atol=1e-5)
            w = pin.log3(t1[:3, :3] @ t0[:3, :3].T) / h
            np.testing.assert_allclose(w, jac[3:, k], atol=1e-5)


def test_the_table1_dh_zero_pose_is_as_printed() -> None:
    arm = ArmModel.from_config(load_robot_config(ROBOTS / "lrmate200ib_table1_dh.toml"))
    f = arm.fk_all(np.zeros(6))
    # Upper arm up (a2 = 250 mm), elbow offset up (a3 = 75 mm), forearm forward (d4 = 290 mm).
    np.testing.assert_allclose(f["dh_2"][:3, 3], [0.15, 0, 0.25], atol=1e-12)
    np.testing.assert_allclose(f["dh_4"][:3, 3], [0.44, 0, 0.325], atol=1e-12)
    # As printed (alpha4 = alpha5 = +90 deg), the flange axis points back along the forearm.
    np.testing.assert_allclose(f["flange"][:3, 2], [-1, 0, 0], atol=1e-12)


def opw_fk(q: np.ndarray, a1=0.150, a2=-0.075, b=0.0, c1=0.350, c2=0.250, c3=0.290, c4=0.080):
    """OPW forward kinematics (Brandstoetter et al. 2014), as ROS-Industrial's opw_kinematics."""
    q1, q2, q3, q4, q5, q6 = q
    psi3 = math.atan2(a2, c3)
    k = math.hypot(a2, c3)
    cx1 = c2 * math.sin(q2) + k * math.sin(q2 + q3 + psi3) + a1
    cz1 = c2 * math.cos(q2) + k * math.cos(q2 + q3 + psi3)
    c = np.array(
        [cx1 * math.cos(q1) - b * math.sin(q1), cx1 * math.sin(q1) + b * math.cos(q1), cz1 + c1]
    )
    s1, co1 = math.sin(q1), math.cos(q1)
    s23, c23 = math.sin(q2 + q3), math.cos(q2 + q3)
    r0c = np.array([[co1 * c23, -s1, co1 * s23], [s1 * c23, co1, s1 * s23], [-s23, 0, c23]])
    s4, c4_ = math.sin(q4), math.cos(q4)
    s5, c5 = math.sin(q5), math.cos(q5)
    s6, c6 = math.sin(q6), math.cos(q6)
    rce = np.array(
        [
            [c4_ * c5 * c6 - s4 * s6, -c4_ * c5 * s6 - s4 * c6, c4_ * s5],
            [s4 * c5 * c6 + c4_ * s6, -s4 * c5 * s6 + c4_ * c6, s4 * s5],
            [-s5 * c6, s5 * s6, c5],
        ]
    )
    r = r0c @ rce
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, c + c4 * r[:, 2]
    return t


def test_opw_config_reproduces_the_ros_industrial_geometry() -> None:
    """The flange of lrmate200ib_opw equals OPW FK with q_opw = q + (0, 0, pi/2, 0, 0, 0)."""
    arm = ArmModel.from_config(load_robot_config(ROBOTS / "lrmate200ib_opw.toml"))
    offset = np.array([0, 0, math.pi / 2, 0, 0, 0])
    rng = np.random.default_rng(7)
    for q in rng.uniform(arm.lower(), arm.upper(), size=(2000, 6)):
        np.testing.assert_allclose(arm.fk(q, "flange"), opw_fk(q + offset), atol=1e-12)


def test_bad_robot_config_names_file_and_field(tmp_path: Path) -> None:
    text = (ROBOTS / "lrmate200ib_opw.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('frame = "dh_3"', 'frame = "elbow_frame"', 1))
    with pytest.raises(ConfigError, match=r"bad.toml:.*frame 'elbow_frame' unknown; frames: base"):
        load_robot_config(bad)
    bad.write_text(text.replace("a_m = 0.15", 'a_m = "0.15"', 1))
    with pytest.raises(ConfigError, match=r"bad.toml:joints\[0\].a_m: Expected `float`, got `str`"):
        load_robot_config(bad)
