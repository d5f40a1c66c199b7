"""The arm as a Pinocchio model built from its DH table: FK of every frame, Jacobians,
and its rigid-body dynamics (gravity torque, inverse dynamics) where the config gives
the links' inertial parameters.

Pinocchio's joint i sits where DH frame i-1 is displaced by ``Tz(d_i) Rz(offset_i)``
and turns about its local z (Craig's modified DH frame i); DH frame i is then
``joint_i * Tx(a_i) Rx(alpha_i)``, added as an operational frame ``dh_i``. ``flange``
and ``tool`` hang off ``dh_n``. A link's inertia is attached in its joint's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from kinematics.dh import static_part
from kinematics.robot_config import DHJoint, RobotConfig

__all__ = ["ArmModel"]

Array = NDArray[np.float64]


def _se3(t: Array) -> pin.SE3:
    return pin.SE3(np.ascontiguousarray(t[:3, :3]), np.ascontiguousarray(t[:3, 3]))


def _link_inertia(j: DHJoint) -> pin.Inertia:
    """The link's inertia in its joint's frame (the config's identified one), or, for a
    robot without identified dynamics, a 1 kg sphere at the joint so dynamics-based
    algorithms stay well posed."""
    if j.link_mass_kg is None:
        return pin.Inertia.FromSphere(1.0, 0.05)
    xx, xy, xz, yy, yz, zz = j.link_inertia_kg_m2
    about_com = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    return pin.Inertia(j.link_mass_kg, np.asarray(j.link_com_m, dtype=float), about_com)


def _tz_rz(d_m: float, theta_rad: float) -> Array:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, d_m], [0, 0, 0, 1.0]])


@dataclass
class ArmModel:
    """A serial arm: Pinocchio model and data, frame ids, limits.

    Build with :meth:`from_config`. Not thread-safe (one ``pin.Data`` per model).
    """

    config: RobotConfig
    model: pin.Model
    data: pin.Data
    frame_ids: dict[str, int]

    @classmethod
    def from_config(cls, config: RobotConfig) -> ArmModel:
        """Build the Pinocchio model from ``config``'s DH table."""
        model = pin.Model()
        model.name = config.name
        parent = 0
        before = np.eye(4)  # Tx(a_{i-1}) Rx(alpha_{i-1}) of the previous link
        frame_ids: dict[str, int] = {}
        base_frame = model.addFrame(
            pin.Frame("base", 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME)
        )
        frame_ids["base"] = base_frame
        prev_frame = base_frame
        for i, j in enumerate(config.joints, start=1):
            placement = before @ _tz_rz(j.d_m, j.theta_offset_rad)
            parent = model.addJoint(
                parent,
                pin.JointModelRZ(),
                _se3(placement),
                j.name,
                np.array([1e3]),
                np.array([j.velocity_rad_s]),
                np.array([j.lower_rad]),
                np.array([j.upper_rad]),
            )
            model.appendBodyToJoint(parent, _link_inertia(j), pin.SE3.Identity())
            body = model.addBodyFrame(f"link_{i}", parent, pin.SE3.Identity(), prev_frame)
            before = static_part(j.a_m, j.alpha_rad)
            frame_ids[f"dh_{i}"] = model.addFrame(
                pin.Frame(f"dh_{i}", parent, body, _se3(before), pin.FrameType.OP_FRAME)
            )
            prev_frame = body
        last_dh = frame_ids[f"dh_{config.dof}"]
        flange = before @ config.flange.matrix()
        frame_ids["flange"] = model.addFrame(
            pin.Frame("flange", parent, last_dh, _se3(flange), pin.FrameType.OP_FRAME)
        )
        tool = flange @ config.tool.matrix()
        frame_ids["tool"] = model.addFrame(
            pin.Frame("tool", parent, frame_ids["flange"], _se3(tool), pin.FrameType.OP_FRAME)
        )
        return cls(config=config, model=model, data=model.createData(), frame_ids=frame_ids)

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.model.nq)

    def frame_id(self, name: str) -> int:
        """Pinocchio id of frame ``name`` (``base``, ``dh_i``, ``flange``, ``tool``)."""
        try:
            return self.frame_ids[name]
        except KeyError:
            raise KeyError(f"no frame {name!r}; frames: {', '.join(self.frame_ids)}") from None

    def fk(self, q: Array, frame: str = "tool") -> Array:
        """``base_T_frame`` at joint angles ``q`` (rad), as a 4x4 matrix."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, q)
        placement: Array = pin.updateFramePlacement(self.model, self.data, fid).homogeneous
        return placement

    def fk_all(self, q: Array) -> dict[str, Array]:
        """``base_T_frame`` of every named frame at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return {n: self.data.oMf[i].homogeneous for n, i in self.frame_ids.items()}

    def jacobian(self, q: Array, frame: str = "tool") -> Array:
        """6xN Jacobian of ``frame`` at ``q``: [linear; angular] velocity in the base
        axes at the frame's origin (Pinocchio's LOCAL_WORLD_ALIGNED)."""
        jac: Array = pin.computeFrameJacobian(
            self.model, self.data, q, self.frame_id(frame), pin.LOCAL_WORLD_ALIGNED
        )
        return jac

    def lower(self) -> Array:
        """Lower joint limits, rad."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float)

    def upper(self) -> Array:
        """Upper joint limits, rad."""
        return np.asarray(self.model.upperPositionLimit, dtype=float)

    def within_limits(self, q: Array, tol_rad: float = 1e-9) -> bool:
        """True if every joint is inside its limits (with a small tolerance)."""
        return bool(np.all(q >= self.lower() - tol_rad) and np.all(q <= self.upper() + tol_rad))

    @property
    def has_dynamics(self) -> bool:
        """Every link has inertial parameters, identified or estimated (else 1 kg
        stand-ins at the joints)."""
        return all(j.link_mass_kg is not None for j in self.config.joints)

    def gravity_torque(self, q: Array) -> Array:
        """Joint torques holding the arm still against gravity at ``q``, N m (gravity
        along the base's -z, 9.81 m/s²)."""
        out: Array = np.asarray(pin.computeGeneralizedGravity(self.model, self.data, q)).copy()
        return out

    def inverse_dynamics(self, q: Array, qd: Array, qdd: Array) -> Array:
        """Joint torques for the motion ``(q, qd, qdd)`` (Pinocchio's recursive
        Newton-Euler), N m."""
        out: Array = np.asarray(pin.rnea(self.model, self.data, q, qd, qdd)).copy()
        return out
