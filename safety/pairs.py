"""The all-pairs pass of the safety core as Python sees it: the kernel's parameters from
a safety config (:class:`PairParams`), the checked call (:func:`evaluate_pairs`) and its
result (:class:`PairsResult`). The compiled kernel and the model it computes are
:mod:`safety.pair_kernel`."""

from __future__ import annotations

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.arm_geometry import PlacedArm
from safety.braking import BrakingTable
from safety.config import SafetyConfig
from safety.pair_kernel import (
    N_PARAMS,
    R_LIM_SEP,
    R_MIN_SEP,
    R_O,
    R_O_MARGIN,
    R_V_A,
    R_V_H,
    R_V_M,
    R_V_REF,
    R_Z_D,
    pairs_kernel,
)
from safety.skeleton_capsules import BodyCapsules

__all__ = ["ArmMotion", "PairParams", "PairsResult", "evaluate_pairs"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class PairsResult(msgspec.Struct, frozen=True):
    """The outcome of one all-pairs pass.

    Attributes:
        min_separation_m: Smallest surface distance over all pairs, metres.
        closest: (robot capsule, body capsule) indices of that pair.
        override: Smallest per-pair safe override (-1: some pair needs a stop).
        override_with_margin: The limiting pair's override with its separation
            reduced by the resume margin (for hysteresis).
        limiting: (robot capsule, body capsule) indices of the pair that sets ``override``.
        limiting_separation_m: That pair's separation, metres.
        human_speed_m_s: That pair's ``v_h``.
        human_uncertainty_m: That pair's ``Z_d``.
        robot_reference_speed_m_s: That pair's ``v_ref``.
        robot_measured_speed_m_s: That pair's ``v_m``.
        robot_measured_speed_bound_m_s: That pair's ``v_a``.
    """

    min_separation_m: float
    closest: tuple[int, int]
    override: float
    override_with_margin: float
    limiting: tuple[int, int]
    limiting_separation_m: float
    human_speed_m_s: float
    human_uncertainty_m: float
    robot_reference_speed_m_s: float
    robot_measured_speed_m_s: float
    robot_measured_speed_bound_m_s: float


class PairParams(msgspec.Struct, frozen=True):
    """The all-pairs pass's parameters, named as in ISO/TS 15066, 5.5.4.

    Attributes:
        reaction_time_s: ``T_r``, the system's reaction time, s.
        program_speed_fraction: ``f``, the programs' highest speed fraction.
        default_human_speed_m_s: ``v_h`` for a joint whose velocity is not known, m/s.
        min_human_speed_m_s: The smallest ``v_h`` used, m/s.
        intrusion_distance_m: ``C``, m.
        uncertainty_sigmas: ``k``: a joint's position uncertainty is ``k`` sigmas.
        unknown_position_uncertainty_m: ``Z_d`` for a joint without covariance, m.
        robot_position_uncertainty_m: ``Z_r``, m.
        resume_margin_m: Separation added before a slowed robot speeds up again, m.
        human_speed_margin_m_s: Added to a tracked joint's approach speed for the
            skeleton's age (the core sets it each cycle), m/s.
    """

    reaction_time_s: float
    program_speed_fraction: float
    default_human_speed_m_s: float
    min_human_speed_m_s: float
    intrusion_distance_m: float
    uncertainty_sigmas: float
    unknown_position_uncertainty_m: float
    robot_position_uncertainty_m: float
    resume_margin_m: float
    human_speed_margin_m_s: float = 0.0

    @classmethod
    def from_config(cls, config: SafetyConfig) -> PairParams:
        """The parameters of a safety config, the speed margin at 0."""
        ssm = config.ssm
        return cls(
            reaction_time_s=ssm.reaction_time_at(0.0),
            program_speed_fraction=ssm.max_program_speed_fraction,
            default_human_speed_m_s=ssm.default_human_speed_m_s,
            min_human_speed_m_s=ssm.min_human_speed_m_s,
            intrusion_distance_m=ssm.intrusion_distance_m,
            uncertainty_sigmas=ssm.uncertainty_sigmas,
            unknown_position_uncertainty_m=ssm.unknown_position_uncertainty_m,
            robot_position_uncertainty_m=ssm.robot_position_uncertainty_m,
            resume_margin_m=config.hysteresis.resume_margin_m,
        )

    def as_array(self) -> Array:
        """The kernel's flat parameter vector, in the order of the ``P_*`` indices."""
        return np.array(
            [
                self.reaction_time_s,
                self.program_speed_fraction,
                self.default_human_speed_m_s,
                self.min_human_speed_m_s,
                self.intrusion_distance_m,
                self.uncertainty_sigmas,
                self.unknown_position_uncertainty_m,
                self.robot_position_uncertainty_m,
                self.resume_margin_m,
                self.human_speed_margin_m_s,
            ]
        )


class ArmMotion(msgspec.Struct, frozen=True):
    """How fast the arm may and does move at one tick.

    Attributes:
        velocity_limits_rad_s: Joint velocity limits (n,), rad/s.
        qd_rad_s: Measured joint velocities (n,), rad/s, or None if not reported.
        speed_fraction: ``phi_m = max_i |qd_i| / vmax_i``.
    """

    velocity_limits_rad_s: Array
    qd_rad_s: Array | None
    speed_fraction: float


def evaluate_pairs(
    arm: PlacedArm,
    motion: ArmMotion,
    body: BodyCapsules,
    params: PairParams | Array,
    braking: BrakingTable,
) -> PairsResult:
    """All pairs of robot and body capsules (at least one of each); see the module doc.

    Args:
        arm: The robot's capsules and joint axes, metres, base frame.
        motion: Its velocity limits and measured velocities.
        body: The people's capsules, metres, base frame, with per-joint velocities and
            covariances.
        params: The parameters, or their flat vector (:meth:`PairParams.as_array`) when
            a caller keeps one to update in place each tick.
        braking: The braking table.

    Returns:
        The minimum separation, the limiting override and its pair.

    Raises:
        ValueError: ``params`` is a vector of the wrong shape.
    """
    flat = params.as_array() if isinstance(params, PairParams) else params
    if flat.shape != (N_PARAMS,):
        # The compiled kernel does not check bounds: a short array would be read past.
        raise ValueError(
            f"params has shape {flat.shape}, expected ({N_PARAMS},): see PairParams.as_array"
        )
    out_f = np.zeros(9)
    out_i = np.zeros(4, dtype=np.int64)
    qd = motion.qd_rad_s
    vmax = motion.velocity_limits_rad_s
    pairs_kernel(
        arm.p0,
        arm.p1,
        arm.radius,
        arm.moved_by,
        arm.axis_origin,
        arm.axis,
        vmax,
        qd if qd is not None else np.zeros(len(vmax)),
        qd is not None,
        motion.speed_fraction,
        body.p0,
        body.p1,
        body.radius,
        body.joint_a,
        body.joint_b,
        body.velocity_m_s,
        body.velocity_known,
        body.covariance_m2,
        body.covariance_known,
        flat,
        braking.phis,
        braking.times_s,
        braking.dists_m,
        out_f,
        out_i,
    )
    return PairsResult(
        min_separation_m=float(out_f[R_MIN_SEP]),
        closest=(int(out_i[0]), int(out_i[1])),
        override=float(out_f[R_O]),
        override_with_margin=float(out_f[R_O_MARGIN]),
        limiting=(int(out_i[2]), int(out_i[3])),
        limiting_separation_m=float(out_f[R_LIM_SEP]),
        human_speed_m_s=float(out_f[R_V_H]),
        human_uncertainty_m=float(out_f[R_Z_D]),
        robot_reference_speed_m_s=float(out_f[R_V_REF]),
        robot_measured_speed_m_s=float(out_f[R_V_M]),
        robot_measured_speed_bound_m_s=float(out_f[R_V_A]),
    )
