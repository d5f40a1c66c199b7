"""The mechanical and servo effects a simulated controller applies between the
trajectory and what the encoders and the world see (``[services.sim.robot_effects]``
of a cell config; ``hricell diagnose --write-effects`` writes them)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

__all__ = ["COULOMB_SMOOTHING_RAD_S", "NonNegative", "RobotEffects"]

Array = NDArray[np.float64]

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]

#: Joint speed over which Coulomb friction changes sign (``f_c tanh(qd / this)``), rad/s.
COULOMB_SMOOTHING_RAD_S = 0.01


class RobotEffects(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Mechanical and servo effects between the trajectory and what the encoders and the
    world see. All off = ideal.

    Attributes:
        servo_lag_s: First-order tracking lag of the motors (0 = none): one value for
            every joint, or one per joint.
        gravity_compliance_rad_per_nm: Link deflection per N·m of gravity torque on the
            ``gravity_sag_joints`` (the encoders on the motors do not see it): one value
            for them all, or one per joint.
        backlash_rad: Dead band on direction reversal (link side): one width for every
            joint, or one per joint.
        encoder_resolution_rad: Quantisation of the measured angles (0 = none).
        gravity_sag_joints: Which joints (1-based) sag under gravity (default 2 and 3).
        joint_offset_rad: Encoder zero error per joint, added to what the encoders
            report (empty = none). Written by ``hricell diagnose --write-effects``.
        torque_scale: Gain of each joint's torque reading (``effort_nm``) on the
            rigid-body torque (empty = 1 for all).
        torque_offset_nm: Zero error of each joint's torque reading, N·m (empty = none).
        coulomb_friction_nm: Coulomb friction per joint, ``f_c tanh(qd /
            COULOMB_SMOOTHING_RAD_S)``, N·m (empty = none).
        viscous_friction_nm_s_per_rad: Viscous friction per joint, ``f_v qd``,
            N·m·s/rad (empty = none).
    """

    servo_lag_s: NonNegative | tuple[NonNegative, ...] = 0.0
    gravity_compliance_rad_per_nm: NonNegative | tuple[NonNegative, ...] = 0.0
    backlash_rad: NonNegative | tuple[NonNegative, ...] = 0.0
    encoder_resolution_rad: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    gravity_sag_joints: tuple[int, ...] = (2, 3)
    joint_offset_rad: tuple[float, ...] = ()
    torque_scale: tuple[Annotated[float, msgspec.Meta(gt=0.0)], ...] = ()
    torque_offset_nm: tuple[float, ...] = ()
    coulomb_friction_nm: tuple[float, ...] = ()
    viscous_friction_nm_s_per_rad: tuple[float, ...] = ()

    def per_joint(self, name: str, n: int) -> Array:
        """``servo_lag_s``, ``backlash_rad`` or ``gravity_compliance_rad_per_nm`` as one
        value per joint (n,).

        Raises:
            ValueError: A per-joint tuple does not have ``n`` values.
        """
        value = getattr(self, name)
        if isinstance(value, tuple):
            if len(value) != n:
                raise ValueError(f"robot_effects.{name}: {len(value)} values for {n} joints")
            return np.asarray(value, dtype=float)
        return np.full(n, float(value))

    def measured_torque(self, tau_nm: Array, qd_rad_s: Array) -> Array:
        """What a joint torque reading shows for the rigid-body torque ``tau_nm`` at
        joint speeds ``qd_rad_s``: gain, friction and zero error applied, N·m.

        Raises:
            ValueError: A per-joint tuple does not have one value per joint.
        """
        n = len(tau_nm)

        def terms(name: str, default: float) -> Array:
            value: tuple[float, ...] = getattr(self, name)
            if not value:
                return np.full(n, default)
            if len(value) != n:
                raise ValueError(f"robot_effects.{name}: {len(value)} values for {n} joints")
            return np.asarray(value, dtype=float)

        out: Array = (
            terms("torque_scale", 1.0) * tau_nm
            + terms("coulomb_friction_nm", 0.0) * np.tanh(qd_rad_s / COULOMB_SMOOTHING_RAD_S)
            + terms("viscous_friction_nm_s_per_rad", 0.0) * qd_rad_s
            + terms("torque_offset_nm", 0.0)
        )
        return out
