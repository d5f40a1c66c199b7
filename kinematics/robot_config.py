"""Robot description loaded from ``configs/robots/<name>.toml``: DH table, limits, tool, capsules.

The DH table uses the **standard** (distal) convention: the transform from
frame i-1 to frame i is ``Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha)``.
Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bus import load_toml
from kinematics.transforms import make_transform, rpy_to_matrix

__all__ = ["CapsuleSpec", "DHJoint", "MarkerSpec", "Placement", "RobotConfig", "load_robot_config"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class _Strict(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class DHJoint(_Strict, frozen=True, kw_only=True):
    """One revolute joint, standard DH.

    Attributes:
        name: Joint name.
        theta_offset_rad: Added to the joint variable.
        d_m: Offset along the previous z axis.
        a_m: Length along the new x axis.
        alpha_rad: Twist about the new x axis.
        lower_rad: Lowest joint value (of the joint variable, before the offset).
        upper_rad: Highest joint value.
        velocity_rad_s: Velocity limit.
        acceleration_rad_s2: Acceleration limit.
    """

    name: str
    theta_offset_rad: float = 0.0
    d_m: float = 0.0
    a_m: float = 0.0
    alpha_rad: float = 0.0
    lower_rad: float
    upper_rad: float
    velocity_rad_s: Positive
    acceleration_rad_s2: Positive = 10.0

    def __post_init__(self) -> None:
        if not self.lower_rad < self.upper_rad:
            raise ValueError(
                f"joint {self.name}: lower_rad = {self.lower_rad} "
                f"must be < upper_rad = {self.upper_rad}"
            )
        for field in ("theta_offset_rad", "d_m", "a_m", "alpha_rad", "lower_rad", "upper_rad"):
            if not math.isfinite(getattr(self, field)):
                raise ValueError(f"joint {self.name}: {field} is not finite")


class Placement(_Strict, frozen=True, kw_only=True):
    """A fixed transform: translation then roll-pitch-yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> NDArray[np.float64]:
        """The 4x4 transform."""
        return make_transform(rpy_to_matrix(*self.rpy_rad), np.asarray(self.xyz_m, dtype=float))


class CapsuleSpec(_Strict, frozen=True, kw_only=True):
    """A collision capsule fixed to a frame of the arm.

    Attributes:
        name: Capsule name.
        frame: Frame the endpoints are expressed in (``base``, ``dh_1`` .. ``dh_6``,
            ``flange``, ``tool``).
        p0_m: First end of the segment, in ``frame``.
        p1_m: Second end.
        radius_m: Radius.
    """

    name: str
    frame: str
    p0_m: tuple[float, float, float]
    p1_m: tuple[float, float, float]
    radius_m: Positive


class MarkerSpec(_Strict, frozen=True, kw_only=True):
    """The three end-effector markers, in the tool frame (seed 002 tracks three points)."""

    p1_m: tuple[float, float, float]
    p2_m: tuple[float, float, float]
    p3_m: tuple[float, float, float]


class RobotConfig(_Strict, frozen=True, kw_only=True):
    """A robot arm description.

    Attributes:
        name: Config name.
        description: Where the numbers come from.
        joints: The DH table, base to wrist.
        flange: ``dh6_T_flange``, the flange relative to the last DH frame.
        tool: ``flange_T_tool``, the gripper's tool centre point.
        capsules: Collision geometry.
        markers: Marker positions on the tool, if tracked.
    """

    name: str
    description: str = ""
    joints: tuple[DHJoint, ...]
    flange: Placement = Placement()
    tool: Placement = Placement()
    capsules: tuple[CapsuleSpec, ...] = ()
    markers: MarkerSpec | None = None

    def __post_init__(self) -> None:
        if not self.joints:
            raise ValueError("joints is empty; a robot needs at least one [[joints]] table")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joint names repeat: {names}")
        frames = {"base", "flange", "tool", *(f"dh_{i + 1}" for i in range(len(self.joints)))}
        for c in self.capsules:
            if c.frame not in frames:
                allowed = ", ".join(sorted(frames))
                raise ValueError(f"capsule {c.name}: frame {c.frame!r} unknown; frames: {allowed}")

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joints)

    def lower(self) -> NDArray[np.float64]:
        """Lower joint limits, rad."""
        return np.array([j.lower_rad for j in self.joints])

    def upper(self) -> NDArray[np.float64]:
        """Upper joint limits, rad."""
        return np.array([j.upper_rad for j in self.joints])

    def velocity_limits(self) -> NDArray[np.float64]:
        """Joint velocity limits, rad/s."""
        return np.array([j.velocity_rad_s for j in self.joints])


def load_robot_config(path: str | Path) -> RobotConfig:
    """Load ``configs/robots/<name>.toml``.

    Raises:
        bus.ConfigError: ``file:field: problem`` for any bad field.
    """
    return load_toml(path, RobotConfig)
