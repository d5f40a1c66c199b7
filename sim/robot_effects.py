"""The mechanical and servo effects a simulated controller applies between the
trajectory and what the encoders and the world see (``[services.sim.robot_effects]``
of a cell config; ``hricell diagnose --write-effects`` writes them)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

__all__ = ["NonNegative", "RobotEffects"]

Array = NDArray[np.float64]

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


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
    """

    servo_lag_s: NonNegative | tuple[NonNegative, ...] = 0.0
    gravity_compliance_rad_per_nm: NonNegative | tuple[NonNegative, ...] = 0.0
    backlash_rad: NonNegative | tuple[NonNegative, ...] = 0.0
    encoder_resolution_rad: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    gravity_sag_joints: tuple[int, ...] = (2, 3)
    joint_offset_rad: tuple[float, ...] = ()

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
