"""Inverse kinematics: every closed-form branch is exact, the nearest branch tracks a
trajectory without jumps, errors say why, the numerical fallback works where the
closed form does not apply."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pinocchio as pin
import pytest

from configs import CONFIGS_DIR
from kinematics import (
    ArmModel,
    ClosedFormIK,
    ClosedFormNotApplicableError,
    JointLimitError,
    NumericIK,
    SingularityError,
    UnreachableError,
    load_robot_config,
)

ROBOTS = CONFIGS_DIR / "robots"


@pytest.fixture(scope="module", params=("lrmate200ib_table1_dh", "lrmate200ib_opw"))
def arm(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel.from_config(load_robot_config(ROBOTS / f"{request.param}.toml"))


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    dp = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    dr = float(np.linalg.norm(pin.log3(a[:3, :3].T @ b[:3, :3])))
    return dp, dr


def test_every_branch_is_exact_on_10000_random_reachable_poses(arm: ArmModel) -> None:
    ik = ClosedFormIK(arm.config)
    rng = np.random.default_rng(2026)
    worst_p = worst_r = 0.0
    branches = 0
    for q in rng.uniform(arm.lower(), arm.upper(), size=(10_000, 6)):
        target = arm.fk(q)
        sols = ik.solve(target, q)
        assert any(np.allclose(s.q, q, atol=1e-7) for s in sols), "true joints not among branches"
        assert sols[0].distance_rad <= 1e-7  # nearest branch = the configuration itself
        for s in sols:
            assert arm.within_limits(s.q)
            dp, dr = pose_error(arm.fk(s.q), target)
            worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
        branches += len(sols)
    assert worst_p <= 1e-9 and worst_r <= 1e-9, (worst_p, worst_r)
    assert branches > 30_000  # several branches per pose, as a 6R arm has


def test_up_to_eight_distinct_branches(arm: ArmModel) -> None:
    ik = ClosedFormIK(arm.config)
    q = np.array([0.3, 0.2, -0.4, 0.5, 0.8, 0.3])
    sols = ik.solve(arm.fk(q), q)
    assert 2 <= len(sols) <= 8
    assert len({s.branch for s in sols}) == len(sols)


def test_nearest_branch_tracks_a_continuous_trajectory(arm: ArmModel) -> None:
    ik = ClosedFormIK(arm.config)
    t = np.linspace(0, 4 * math.pi, 2000)
    # Joint 4 and 6 sweep past +-pi: the tracker must unwrap, not jump by 2 pi.
    path = np.stack(
        [
            0.6 * np.sin(0.5 * t),
            0.3 + 0.3 * np.sin(t),
            -0.5 + 0.4 * np.cos(0.7 * t),
            0.8 * t / 4,
            0.6 + 0.3 * np.sin(1.3 * t),
            1.2 * t / 4,
        ],
        axis=1,
    )
    q = path[0].copy()
    worst = 0.0
    for qt in path[1:]:
        new = ik.nearest(arm.fk(qt), q).q
        worst = max(worst, float(np.abs(new - q).max()))
        np.testing.assert_allclose(new, qt, atol=1e-7)
        q = new
    step = float(np.abs(np.diff(path, axis=0)).max())
    assert worst <= step + 1e-7, f"largest joint step {worst} rad vs path step {step} rad"


def test_unreachable_target_says_why(arm: ArmModel) -> None:
    ik = ClosedFormIK(arm.config)
    target = np.eye(4)
    target[:3, 3] = [2.0, 0.0, 0.5]
    with pytest.raises(UnreachableError, match="outside the arm's reach"):
        ik.solve(target, np.zeros(6))


def test_joint_limits_are_respected_and_reported() -> None:
    cfg = load_robot_config(ROBOTS / "lrmate200ib_opw.toml")
    arm = ArmModel.from_config(cfg)
    # A copy whose joint 1 may only move within +-10 degrees.
    j1 = msgspec.structs.replace(cfg.joints[0], lower_rad=-0.17, upper_rad=0.17)
    tight = msgspec.structs.replace(cfg, joints=(j1, *cfg.joints[1:]))
    target = arm.fk(np.array([1.5, 0.2, -0.3, 0.1, 0.5, 0.0]))
    with pytest.raises(JointLimitError, match="violates a joint limit"):
        ClosedFormIK(tight).solve(target, np.zeros(6))


def test_wrist_singularity_is_flagged_and_strict_mode_raises(arm: ArmModel) -> None:
    ik = ClosedFormIK(arm.config)
    # q5 such that joints 4 and 6 align: sin(t5) = 0 with t5 = q5 + offset5.
    q = np.array([0.2, 0.3, -0.2, 0.4, -arm.config.joints[4].theta_offset_rad, 0.1])
    target = arm.fk(q)
    best = ik.nearest(target, q)
    assert best.singular.startswith("wrist")
    dp, dr = pose_error(arm.fk(best.q), target)
    assert dp < 1e-9 and dr < 1e-9
    assert best.q[3] == pytest.approx(q[3])  # q4 kept at the current value
    with pytest.raises(SingularityError, match="wrist singularity"):
        ik.nearest(target, q, strict=True)


def test_closed_form_refuses_other_geometry() -> None:
    cfg = load_robot_config(ROBOTS / "lrmate200ib_opw.toml")
    j5 = msgspec.structs.replace(cfg.joints[4], a_m=0.02)  # wrist no longer spherical
    bent = msgspec.structs.replace(cfg, joints=(*cfg.joints[:4], j5, cfg.joints[5]))
    with pytest.raises(ClosedFormNotApplicableError, match="spherical wrist"):
        ClosedFormIK(bent)
    # The numerical solver handles it.
    arm = ArmModel.from_config(bent)
    solver = NumericIK(arm)
    rng = np.random.default_rng(4)
    for q in rng.uniform(arm.lower() * 0.8, arm.upper() * 0.8, size=(50, 6)):
        target = arm.fk(q)
        res = solver.solve(target, q + rng.normal(0, 0.2, 6))
        dp, dr = pose_error(arm.fk(res.q), target)
        assert dp < 1e-9 and dr < 1e-9
        assert arm.within_limits(res.q)


def test_numeric_ik_reports_unreachable(arm: ArmModel) -> None:
    target = np.eye(4)
    target[:3, 3] = [3.0, 0.0, 0.0]
    with pytest.raises(UnreachableError, match="did not converge"):
        NumericIK(arm, restarts=2).solve(target, np.zeros(6))
