"""The simulated robot's joint torque readings (``robot/joint_state.effort_nm``): the
arm's inverse dynamics (Pinocchio's RNEA, the robot config's link inertias) of the
link motion the encoders see, with the torque effects of
:class:`sim.robot_effects.RobotEffects` (gain, zero error, Coulomb and viscous
friction) applied.

Velocities and accelerations are backward differences over the joint-state instants
the torques are published at, so a replay of the same instants (a re-simulation)
gives the same torques.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from kinematics import ArmModel
from sim.robot_effects import RobotEffects

__all__ = ["JointTorques"]

Array = NDArray[np.float64]


class JointTorques:
    """Joint torques at successive joint-state instants (module doc).

    Args:
        arm: The arm; without link inertias (:attr:`ArmModel.has_dynamics`) no torques
            are reported.
        effects: The torque effects to apply.

    Raises:
        ValueError: A per-joint torque effect does not have one value per joint.
    """

    def __init__(self, arm: ArmModel, effects: RobotEffects) -> None:
        self.arm = arm
        self.effects = effects
        self.enabled = arm.has_dynamics
        self._t_ns: int | None = None
        self._qd = np.zeros(arm.dof)
        effects.measured_torque(np.zeros(arm.dof), np.zeros(arm.dof))  # check the lengths

    def at(self, t_ns: int, q_rad: Array, qd_rad_s: Array) -> tuple[float, ...]:
        """The torque reading at ``t_ns`` for link angles ``q_rad`` moving at
        ``qd_rad_s`` (N·m per joint), or ``()`` without link inertias. Call in time
        order, once per published state."""
        if not self.enabled:
            return ()
        qdd = np.zeros(self.arm.dof)
        if self._t_ns is not None and t_ns > self._t_ns:
            qdd = (qd_rad_s - self._qd) / ((t_ns - self._t_ns) / 1e9)
        self._t_ns, self._qd = t_ns, np.array(qd_rad_s, dtype=float)
        tau = self.effects.measured_torque(
            self.arm.inverse_dynamics(q_rad, qd_rad_s, qdd), qd_rad_s
        )
        return tuple(tau.tolist())
