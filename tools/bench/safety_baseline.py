"""The baseline of ``safety.step_us``: the same decision the plain way.

Every pair of arm capsule and body capsule: numpy segment distances, then per pair
in Python the closest points, the direction, the robot's speeds along it, the
human's speed and uncertainty, and the public one-pair solver
(:func:`safety.largest_safe_override`). No pruning, no compiled pass. It returns
the minimum separation and the override before the limiter, which the benchmark
checks against the core's (so both do the same work).
"""

from __future__ import annotations

import numpy as np

from kinematics import segment_distances
from kinematics.arm_geometry import PlacedArm
from safety import BodyCapsules, BrakingTable, SafetyConfig, largest_safe_override

__all__ = ["brute_force_decision"]


def brute_force_decision(
    placed: PlacedArm,
    body: BodyCapsules,
    qd_rad_s: np.ndarray,
    vmax_rad_s: np.ndarray,
    age_s: float,
    config: SafetyConfig,
    braking: BrakingTable,
) -> tuple[float, float]:
    """``(min separation m, override in [0, 1] or -1 for a stop)`` over every pair.

    Args:
        placed: The arm's capsules at the measured joints.
        body: Every tracked person's capsules.
        qd_rad_s: Measured joint velocities.
        vmax_rad_s: Joint velocity limits.
        age_s: Age of the skeleton message at the tick (raises the human speed).
        config: Safety configuration (``ssm`` mode).
        braking: The braking table.
    """
    ssm = config.ssm
    dist, s, t = segment_distances(placed.p0, placed.p1, body.p0, body.p1)
    sep = dist - placed.radius[:, None] - body.radius[None, :]
    phi_m = float(np.max(np.abs(qd_rad_s) / vmax_rad_s))
    accel = ssm.human_accel_m_s2 * (age_s + ssm.reaction_time_s)
    f = ssm.max_program_speed_fraction
    best = np.inf
    for i in range(sep.shape[0]):
        for j in range(sep.shape[1]):
            cr = placed.p0[i] + s[i, j] * (placed.p1[i] - placed.p0[i])
            ch = body.p0[j] + t[i, j] * (body.p1[j] - body.p0[j])
            d = ch - cr
            norm = float(np.linalg.norm(d))
            u = d / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
            cols = [
                float(np.cross(placed.axis[q], cr - placed.axis_origin[q]) @ u)
                for q in range(placed.moved_by[i])
            ]
            v_ref = f * sum(abs(c) * vm for c, vm in zip(cols, vmax_rad_s, strict=False))
            v_m = max(0.0, sum(c * w for c, w in zip(cols, qd_rad_s, strict=False)))
            v_a = sum(abs(c * w) for c, w in zip(cols, qd_rad_s, strict=False))
            v_h, z_d = ssm.min_human_speed_m_s, 0.0
            for k in (body.joint_a[j], body.joint_b[j]):
                if body.velocity_known[k]:
                    v_h = max(v_h, float(-body.velocity_m_s[k] @ u) + accel)
                else:
                    v_h = max(v_h, ssm.default_human_speed_m_s)
                if body.covariance_known[k]:
                    quad = float(u @ body.covariance_m2[k] @ u)
                    z_d = max(z_d, ssm.uncertainty_sigmas * float(np.sqrt(max(quad, 0.0))))
                else:
                    z_d = max(z_d, ssm.unknown_position_uncertainty_m)
            o = largest_safe_override(
                float(sep[i, j]),
                human_speed_m_s=v_h,
                human_uncertainty_m=z_d,
                robot_reference_speed_m_s=v_ref,
                robot_measured_speed_m_s=v_m,
                robot_measured_speed_bound_m_s=v_a,
                measured_speed_fraction=phi_m,
                ssm=ssm,
                braking=braking,
            )
            best = min(best, -1.0 if o is None else o)
    return float(sep.min()), float(best)
