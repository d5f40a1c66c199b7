"""Safety core geometry: the compiled DH placement against Pinocchio, body capsules from
skeletons, and the pruned all-pairs pass against a brute-force evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from bus.messages import Person, SkeletonJoint, Skeletons
from configs import CONFIGS_DIR
from kinematics import ArmCapsules, ArmModel, load_robot_config, segment_distances
from kinematics.arm_geometry import ArmGeometry
from kinematics.body import BONES, standing_pose
from safety import (
    ArmMotion,
    BrakingTable,
    PairParams,
    SafetyConfig,
    SsmConfig,
    capsules_from_skeletons,
    evaluate_pairs,
    largest_safe_override,
)

ROBOT = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")


def _person(track_id: int, offset_m: tuple[float, float, float], velocity=(0.0, 0.0, 0.0), cov=()):
    return Person(
        track_id=track_id,
        joints=tuple(
            SkeletonJoint(
                name=n,  # type: ignore[arg-type]
                position_m=tuple((p + np.array(offset_m)).tolist()),  # type: ignore[arg-type]
                velocity_m_s=velocity,
                covariance_m2=cov,
            )
            for n, p in standing_pose().items()
        ),
    )


def test_compiled_placement_matches_pinocchio() -> None:
    geom = ArmGeometry(ROBOT)
    arm = ArmModel.from_config(ROBOT)
    reference = ArmCapsules(arm)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(ROBOT.lower(), ROBOT.upper())
        placed = geom.place(q)
        expected = reference.at(q)
        np.testing.assert_allclose(placed.p0, expected.p0, atol=1e-12)
        np.testing.assert_allclose(placed.p1, expected.p1, atol=1e-12)
        # Point velocity = Pinocchio's frame Jacobian (linear rows) times qd.
        qd = rng.normal(size=ROBOT.dof)
        tool_origin = arm.fk(q, "tool")[:3, 3]
        k = geom.names.index("finger_left")  # a capsule on the tool frame
        v = placed.point_velocity_m_s(k, tool_origin, qd)
        np.testing.assert_allclose(v, arm.jacobian(q, "tool")[:3] @ qd, atol=1e-12)


def test_a_full_skeleton_gives_15_body_capsules_and_spheres_for_the_rest() -> None:
    sk = Skeletons(stamp_ns=1, frame_id="base", people=(_person(7, (1.0, 0.0, 0.0)),))
    body = capsules_from_skeletons(sk, SsmConfig())
    assert body.names[:15] == tuple(b[0] for b in BONES)
    assert set(body.names[15:]) == {"spine_mid", "neck", "foot_left", "foot_right"}
    assert set(body.track_ids) == {7}
    # Zero velocities are "not estimated"; no covariance is "unknown".
    assert not body.velocity_known.any() and not body.covariance_known.any()
    moving = Skeletons(
        stamp_ns=1,
        frame_id="base",
        people=(
            _person(7, (1.0, 0.0, 0.0), (-0.3, 0.0, 0.0), (1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4)),
        ),
    )
    body = capsules_from_skeletons(moving, SsmConfig())
    assert body.velocity_known.all() and body.covariance_known.all()
    standard = capsules_from_skeletons(moving, SsmConfig(human_speed_source="standard"))
    assert not standard.velocity_known.any()


def _brute_force(placed, body, qd, vmax, ssm: SsmConfig, table: BrakingTable):
    """Every pair with plain numpy and the public one-pair solver."""
    dist, s, t = segment_distances(placed.p0, placed.p1, body.p0, body.p1)
    sep = dist - placed.radius[:, None] - body.radius[None, :]
    phi_m = float(np.max(np.abs(qd) / vmax))
    best = np.inf
    for i in range(sep.shape[0]):
        for j in range(sep.shape[1]):
            cr = placed.p0[i] + s[i, j] * (placed.p1[i] - placed.p0[i])
            ch = body.p0[j] + t[i, j] * (body.p1[j] - body.p0[j])
            u = (ch - cr) / np.linalg.norm(ch - cr)
            cols = [
                np.cross(placed.axis[q], cr - placed.axis_origin[q]) @ u
                for q in range(placed.moved_by[i])
            ]
            v_ref = sum(abs(c) * vm for c, vm in zip(cols, vmax, strict=False))
            v_m = max(0.0, sum(c * w for c, w in zip(cols, qd, strict=False)))
            v_a = sum(abs(c * w) for c, w in zip(cols, qd, strict=False))
            v_h, z_d = 0.0, 0.0
            for k in (body.joint_a[j], body.joint_b[j]):
                v_h = max(v_h, float(-body.velocity_m_s[k] @ u))
                z_d = max(z_d, 3.0 * float(np.sqrt(u @ body.covariance_m2[k] @ u)))
            o = largest_safe_override(
                float(sep[i, j]),
                human_speed_m_s=v_h,
                human_uncertainty_m=z_d,
                robot_reference_speed_m_s=v_ref,
                robot_measured_speed_m_s=v_m,
                robot_measured_speed_bound_m_s=v_a,
                measured_speed_fraction=phi_m,
                ssm=ssm,
                braking=table,
            )
            best = min(best, -1.0 if o is None else o)
    return float(sep.min()), best


@pytest.mark.parametrize("seed", range(6))
def test_pruned_pairs_pass_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    config = SafetyConfig()
    table = BrakingTable.from_points(config.braking)
    geom = ArmGeometry(ROBOT)
    q = rng.uniform(ROBOT.lower() * 0.5, ROBOT.upper() * 0.5)
    qd = rng.normal(scale=0.5, size=ROBOT.dof)
    placed = geom.place(q)
    cov = (4e-4, 0, 0, 0, 1e-4, 0, 0, 0, 9e-4)
    people = tuple(
        _person(
            k,
            (float(rng.uniform(0.4, 1.6)), float(rng.uniform(-1, 1)), 0.0),
            tuple(rng.normal(scale=0.5, size=3).tolist()),  # type: ignore[arg-type]
            cov,
        )
        for k in range(2)
    )
    body = capsules_from_skeletons(
        Skeletons(stamp_ns=1, frame_id="base", people=people), config.ssm
    )
    ssm = config.ssm
    motion = ArmMotion(
        geom.velocity_limits_rad_s, qd, float(np.max(np.abs(qd) / geom.velocity_limits_rad_s))
    )
    res = evaluate_pairs(placed, motion, body, PairParams.from_config(config), table)
    min_sep, best = _brute_force(placed, body, qd, geom.velocity_limits_rad_s, ssm, table)
    assert res.min_separation_m == pytest.approx(min_sep, abs=1e-12)
    assert res.override == pytest.approx(best, abs=1e-9)
    assert res.override_with_margin <= res.override + 1e-12
