"""The safety check's own judgement of one cycle (:mod:`tools.safety_check.core`): the
true separation of the person's and the robot's capsules, the protective distance at
the robot's actual motion, and the margin between them."""

from __future__ import annotations

import dataclasses

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.messages import Skeletons
from kinematics.arm_geometry import ArmGeometry
from kinematics.robot_config import RobotConfig
from safety import (
    ArmMotion,
    BrakingTable,
    PairParams,
    PairsResult,
    SafetyConfig,
    capsules_from_skeletons,
    evaluate_pairs,
)
from safety.skeleton_capsules import BodyCapsules

__all__ = ["Checker"]

Array = NDArray[np.float64]


class Checker:
    """The independent check of one cycle: true separation, margin, violation.

    Args:
        config: The safety configuration (the same S_p parameters as the supervisor).
        robot: The robot description.
        exact_truth: The truth is the simulator's, exact: its joints' ``Z_d`` is 0.
            The configured ``Z_d`` of a joint without a covariance is a tracker's
            uncertainty; a recorded skeleton stream (``hricell safety-check``) has
            it, the simulator's people do not, and charging it to them would call
            the supervisor's correct decisions violations.
    """

    def __init__(self, config: SafetyConfig, robot: RobotConfig, exact_truth: bool = False) -> None:
        self.config = config
        self.arm = ArmGeometry(robot)
        self.braking = BrakingTable.from_points(config.braking)
        self.params = PairParams.from_config(config)
        if exact_truth:
            self.params = msgspec.structs.replace(self.params, unknown_position_uncertainty_m=0.0)

    def pairs(
        self,
        body: BodyCapsules,
        q: Array,
        qd: Array,
        inflate_m: float = 0.0,
        reaction_time_s: float | None = None,
    ) -> PairsResult:
        """The all-pairs pass on the truth, every body capsule inflated by ``inflate_m``,
        with ``T_r`` replaced by ``reaction_time_s`` if given."""
        params = self.params
        if reaction_time_s is not None:
            params = msgspec.structs.replace(params, reaction_time_s=reaction_time_s)
        vmax = self.arm.velocity_limits_rad_s
        motion = ArmMotion(vmax, qd, float(np.max(np.abs(qd) / vmax)))
        if inflate_m:
            body = dataclasses.replace(body, radius=body.radius + inflate_m)
        return evaluate_pairs(self.arm.place(q), motion, body, params, self.braking)

    def body(self, truth: Skeletons) -> BodyCapsules:
        """The true people as capsules."""
        return capsules_from_skeletons(truth, self.config.ssm)

    def margin(
        self,
        body: BodyCapsules,
        q: Array,
        qd: Array,
        below: float,
        reaction_time_s: float | None = None,
        tol_m: float = 1e-4,
    ) -> float | None:
        """The smallest ``S - S_p`` over all pairs if it is below ``below``, else None.

        ``S - S_p(0) >= m`` for every pair exactly when the pass with every body
        capsule inflated by ``m`` needs no stop (inflating lowers every separation by
        ``m`` and leaves the closest points and directions as they were); the
        override falls as separations fall, so bisection finds ``m``.
        """

        def ok(m: float) -> bool:
            return self.pairs(body, q, qd, m, reaction_time_s).override >= 0.0

        if ok(below):
            return None
        hi = below  # fails
        lo = min(below, 0.0) - 1.0
        while not ok(lo):
            step = hi - lo
            hi, lo = lo, lo - 2.0 * step
            if lo < -1e3:
                return lo
        while hi - lo > tol_m:
            mid = 0.5 * (lo + hi)
            if ok(mid):
                lo = mid
            else:
                hi = mid
        return lo
