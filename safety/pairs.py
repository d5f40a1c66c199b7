"""The all-pairs pass of the safety core as Python sees it: the kernel's parameters from
a safety config (:func:`pair_params`), the checked call (:func:`evaluate_pairs`) and its
result (:class:`PairsResult`). The compiled kernel and the model it computes are
:mod:`safety.pair_kernel`."""

from __future__ import annotations

import msgspec
import numpy as np
from numpy.typing import NDArray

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

__all__ = ["PairsResult", "evaluate_pairs", "pair_params"]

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


def pair_params(config: SafetyConfig) -> Array:
    """The kernel's parameters from a safety config, the speed margin at 0 (the core sets
    it each cycle from the skeleton's age)."""
    ssm = config.ssm
    return np.array(
        [
            ssm.reaction_time_s,
            ssm.max_program_speed_fraction,
            ssm.default_human_speed_m_s,
            ssm.min_human_speed_m_s,
            ssm.intrusion_distance_m,
            ssm.uncertainty_sigmas,
            ssm.unknown_position_uncertainty_m,
            ssm.robot_position_uncertainty_m,
            config.hysteresis.resume_margin_m,
            0.0,
        ]
    )


def evaluate_pairs(
    arm_p0: Array,
    arm_p1: Array,
    arm_radius: Array,
    moved_by: IntArray,
    axis_origin: Array,
    axis: Array,
    vmax_rad_s: Array,
    qd_rad_s: Array | None,
    measured_speed_fraction: float,
    body_p0: Array,
    body_p1: Array,
    body_radius: Array,
    joint_a: IntArray,
    joint_b: IntArray,
    joint_velocity_m_s: Array,
    joint_velocity_known: BoolArray,
    joint_covariance_m2: Array,
    joint_covariance_known: BoolArray,
    params: Array,
    phis: Array,
    times_s: Array,
    dists_m: Array,
) -> PairsResult:
    """All pairs of robot and body capsules (at least one of each); see the module doc.

    Args:
        arm_p0: Robot capsule first ends (K, 3), metres, base frame.
        arm_p1: Second ends (K, 3), metres.
        arm_radius: Radii (K,), metres.
        moved_by: Joints moving each robot capsule (K,).
        axis_origin: Joint axis points (n, 3), metres.
        axis: Joint unit axes (n, 3).
        vmax_rad_s: Joint velocity limits (n,), rad/s.
        qd_rad_s: Measured joint velocities (n,), rad/s, or None if not reported.
        measured_speed_fraction: ``phi_m = max_i |qd_i| / vmax_i``.
        body_p0: Body capsule first ends (B, 3), metres, base frame.
        body_p1: Second ends (B, 3), metres.
        body_radius: Radii (B,), metres.
        joint_a: Joint index of each body capsule's first end (B,).
        joint_b: Joint index of its second end (B,).
        joint_velocity_m_s: Per joint velocity (J, 3), m/s.
        joint_velocity_known: Per joint, the velocity is usable (J,).
        joint_covariance_m2: Per joint covariance (J, 3, 3), m².
        joint_covariance_known: Per joint, the covariance is usable (J,).
        params: ``[T_r s, f, v_h default m/s, v_h min m/s, C m, k, Z_d unknown m,
            Z_r m, resume margin m, tracked human speed margin m/s]``.
        phis: Braking table speed fractions.
        times_s: Braking table stopping times, s.
        dists_m: Braking table stopping distances, m.

    Returns:
        The minimum separation, the limiting override and its pair.
    """
    if params.shape != (N_PARAMS,):
        # The compiled kernel does not check bounds: a short array would be read past.
        raise ValueError(
            f"params has shape {params.shape}, expected ({N_PARAMS},): see pair_params"
        )
    out_f = np.zeros(9)
    out_i = np.zeros(4, dtype=np.int64)
    known = qd_rad_s is not None
    pairs_kernel(
        arm_p0,
        arm_p1,
        arm_radius,
        moved_by,
        axis_origin,
        axis,
        vmax_rad_s,
        qd_rad_s if qd_rad_s is not None else np.zeros(len(vmax_rad_s)),
        known,
        measured_speed_fraction,
        body_p0,
        body_p1,
        body_radius,
        joint_a,
        joint_b,
        joint_velocity_m_s,
        joint_velocity_known,
        joint_covariance_m2,
        joint_covariance_known,
        params,
        phis,
        times_s,
        dists_m,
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
