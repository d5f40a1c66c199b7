"""``hricell bench kinematics``: FK, Jacobian, closed-form and numerical IK against a plain
Pinocchio damped-least-squares loop on the same targets, and capsule distances."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from configs import CONFIGS_DIR
from kinematics import (
    ArmCapsules,
    ArmModel,
    CapsuleSet,
    ClosedFormIK,
    KinematicsError,
    NumericIK,
    closest_pair,
    load_robot_config,
)
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric

__all__ = ["pinocchio_dls", "run"]

ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"
#: Success = the returned joints put the tool within this of the target (m and rad),
#: the tolerance of Pinocchio's documented IK example; ours converge far tighter.
SUCCESS_TOL = 1e-4


def pinocchio_dls(arm: ArmModel, target: np.ndarray, q0: np.ndarray) -> np.ndarray | None:
    """Pinocchio's documented damped-least-squares IK loop, on the tool frame (the baseline)."""
    model, data = arm.model, arm.data
    fid = arm.frame_id("tool")
    o_m_des = pin.SE3(np.ascontiguousarray(target[:3, :3]), target[:3, 3].copy())
    q = q0.copy()
    eps, it_max, dt, damp = 1e-4, 1000, 1e-1, 1e-12
    for _ in range(it_max):
        pin.forwardKinematics(model, data, q)
        i_m_d = pin.updateFramePlacement(model, data, fid).actInv(o_m_des)
        err = pin.log(i_m_d).vector
        if np.linalg.norm(err) < eps:
            return q
        jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        jac = -pin.Jlog6(i_m_d.inverse()) @ jac
        v = -jac.T @ np.linalg.solve(jac @ jac.T + damp * np.eye(6), err)
        q = pin.integrate(model, q, v * dt)
    return None


def _pose_ok(arm: ArmModel, q: np.ndarray | None, target: np.ndarray) -> bool:
    if q is None:
        return False
    t = arm.fk(q)
    dr = float(np.linalg.norm(pin.log3(t[:3, :3].T @ target[:3, :3])))
    return bool(np.linalg.norm(t[:3, 3] - target[:3, 3]) <= SUCCESS_TOL and dr <= SUCCESS_TOL)


def _time_each(
    fn: Callable[[int], np.ndarray | None], n: int
) -> tuple[float, list[np.ndarray | None]]:
    out: list[np.ndarray | None] = []
    t0 = time.perf_counter()
    for i in range(n):
        out.append(fn(i))
    return (time.perf_counter() - t0) / n * 1e6, out


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the kinematics metrics to ``report``."""
    quick = opts.quick
    arm = ArmModel.from_config(load_robot_config(ROBOT))
    n = 1_000 if quick else 10_000
    rng = np.random.default_rng(2026)
    qs = rng.uniform(arm.lower(), arm.upper(), size=(n, arm.dof))
    targets = [arm.fk(q) for q in qs]
    # Every solver starts from the same guess: the true joints disturbed by up to 0.3 rad.
    q0s = np.clip(qs + rng.uniform(-0.3, 0.3, size=qs.shape), arm.lower(), arm.upper())

    fk_us, _ = _time_each(lambda i: arm.fk(qs[i]), n)
    jac_us, _ = _time_each(lambda i: arm.jacobian(qs[i]), n)

    closed = ClosedFormIK(arm.config)

    def closed_form(i: int) -> np.ndarray | None:
        try:
            return closed.nearest(targets[i], q0s[i]).q
        except KinematicsError:
            return None

    numeric = NumericIK(arm)

    def numerical(i: int) -> np.ndarray | None:
        try:
            return numeric.solve(targets[i], q0s[i]).q
        except KinematicsError:
            return None

    closed_form(0)  # compile the kernels before timing
    cf_us, cf_q = _time_each(closed_form, n)
    num_us, num_q = _time_each(numerical, n)
    dls_us, dls_q = _time_each(lambda i: pinocchio_dls(arm, targets[i], q0s[i]), n)
    cf_ok = np.mean([_pose_ok(arm, q, t) for q, t in zip(cf_q, targets, strict=True)])
    num_ok = np.mean([_pose_ok(arm, q, t) for q, t in zip(num_q, targets, strict=True)])
    dls_ok = np.mean([_pose_ok(arm, q, t) for q, t in zip(dls_q, targets, strict=True)])

    # 10 arm capsules against 15 body capsules (a person: head, torso, limbs).
    arm_caps = ArmCapsules(arm)
    assert len(arm_caps.names) == 10, "the benchmark expects the 10-capsule arm of the config"
    body_p0 = rng.uniform([0.3, -0.5, 0.0], [1.2, 0.5, 1.8], size=(15, 3))
    body = CapsuleSet(
        body_p0,
        body_p0 + rng.normal(0, 0.2, (15, 3)),
        np.full(15, 0.06),
        tuple(f"b{i}" for i in range(15)),
    )
    placed = [arm_caps.at(q) for q in qs[:1000]]
    closest_pair(placed[0], body)  # compile before timing
    m = len(placed)
    t0 = time.perf_counter()
    for caps in placed:
        closest_pair(caps, body)
    dist_us = (time.perf_counter() - t0) / m * 1e6
    t0 = time.perf_counter()
    for q in qs[:m]:
        arm_caps.at(q)
    place_us = (time.perf_counter() - t0) / m * 1e6

    note = f"{n} random reachable targets, start = truth +- 0.3 rad"
    report.add(Metric("kinematics.fk_us", fk_us, "us", note="tool frame, pinocchio via Python"))
    report.add(Metric("kinematics.jacobian_us", jac_us, "us"))
    report.add(
        Metric(
            "kinematics.ik_closed_form_us",
            cf_us,
            "us",
            goal=Goal(20.0),
            note=note + "; baseline plain Pinocchio DLS",
            baseline=dls_us,
        )
    )
    report.add(
        Metric(
            "kinematics.ik_closed_form_success",
            float(cf_ok),
            "fraction",
            goal=Goal(1.0, higher_is_better=True),
        )
    )
    report.add(
        Metric(
            "kinematics.ik_numeric_us",
            num_us,
            "us",
            note="ours: Levenberg-Marquardt",
            baseline=dls_us,
        )
    )
    report.add(Metric("kinematics.ik_numeric_success", float(num_ok), "fraction"))
    report.add(Metric("kinematics.ik_pinocchio_dls_us", dls_us, "us", note="baseline: plain DLS"))
    report.add(Metric("kinematics.ik_pinocchio_dls_success", float(dls_ok), "fraction"))
    report.add(
        Metric(
            "kinematics.ik_speedup_vs_dls",
            dls_us / cf_us,
            "ratio",
            goal=Goal(7.0, higher_is_better=True),
            note="closed form vs baseline",
        )
    )
    report.add(
        Metric(
            "kinematics.distance_10x15_us",
            dist_us,
            "us",
            goal=Goal(50.0),
            note="min distance + closest points, capsules placed",
        )
    )
    report.add(Metric("kinematics.capsules_place_us", place_us, "us", note="FK of 10 capsules"))
