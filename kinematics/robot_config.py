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
from bus.configfile import StrictConfig
from kinematics.transforms import make_transform, rpy_to_matrix

__all__ = [
    "JOINT_LIMIT_TOLERANCE_RAD",
    "ArucoPlateSpec",
    "CapsuleSpec",
    "DHJoint",
    "MarkerSpec",
    "Placement",
    "RobotConfig",
    "load_robot_config",
]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]

#: Measured joints may sit this far outside their limits (servo overshoot, backlash)
#: before a joint state counts as implausible.
JOINT_LIMIT_TOLERANCE_RAD = 0.05


class DHJoint(StrictConfig, frozen=True, kw_only=True):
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
        link_mass_kg: Mass of the link this joint moves (None: a 1 kg stand-in at the
            joint, for a model without identified dynamics).
        link_com_m: Its centre of mass in the joint's frame: z along this joint's axis,
            origin on it, x along the previous link's common normal (the modified DH
            frame of Craig's convention, which is how ``kinematics.model`` places the
            joint), metres.
        link_inertia_kg_m2: Its inertia about the centre of mass, axes of that frame:
            ``(Ixx, Ixy, Ixz, Iyy, Iyz, Izz)``, kg m².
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
    link_mass_kg: Positive | None = None
    link_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    link_inertia_kg_m2: tuple[float, float, float, float, float, float] = (0.0,) * 6

    def __post_init__(self) -> None:
        if not self.lower_rad < self.upper_rad:
            raise ValueError(
                f"joint {self.name}: lower_rad = {self.lower_rad} "
                f"must be < upper_rad = {self.upper_rad}"
            )
        for field in ("theta_offset_rad", "d_m", "a_m", "alpha_rad", "lower_rad", "upper_rad"):
            if not math.isfinite(getattr(self, field)):
                raise ValueError(f"joint {self.name}: {field} is not finite")
        if self.link_mass_kg is not None:
            xx, xy, xz, yy, yz, zz = self.link_inertia_kg_m2
            inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
            values = np.linalg.eigvalsh(inertia) if np.isfinite(inertia).all() else [-1.0]
            # A physical body: principal moments >= 0, each at most the sum of the others.
            if min(values) < 0 or max(values) > sum(values) - max(values) + 1e-12:
                raise ValueError(
                    f"joint {self.name}: link_inertia_kg_m2 = {self.link_inertia_kg_m2} "
                    f"has principal moments {[round(float(v), 9) for v in values]}: not a body's"
                )


class Placement(StrictConfig, frozen=True, kw_only=True):
    """A fixed transform: translation then roll-pitch-yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> NDArray[np.float64]:
        """The 4x4 transform."""
        return make_transform(rpy_to_matrix(*self.rpy_rad), np.asarray(self.xyz_m, dtype=float))


class CapsuleSpec(StrictConfig, frozen=True, kw_only=True):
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


class MarkerSpec(StrictConfig, frozen=True, kw_only=True):
    """The three end-effector markers, in the tool frame ([HRI-3D] tracks three points).

    Attributes:
        p1_m: First marker's centre, tool frame, metres (also ``p2_m``, ``p3_m``).
        radius_m: The markers' radius (balls), metres.
    """

    p1_m: tuple[float, float, float]
    p2_m: tuple[float, float, float]
    p3_m: tuple[float, float, float]
    radius_m: Positive = 0.015


class ArucoPlateSpec(StrictConfig, frozen=True, kw_only=True):
    """A flat ArUco marker on the tool ([EKF-MARKERS] tracks ArUco markers).

    The plate frame has its origin at the marker's centre, x along the marker
    image's columns, y along its rows and z into the plate: the printed face is
    seen from the -z side.

    Attributes:
        dictionary: OpenCV predefined dictionary name (``DICT_4X4_50``, ...).
        marker_id: The marker's id in it.
        marker_m: Side of the black square, metres.
        border_m: White margin around it, metres (the detector needs contrast).
        tool_T_plate: The plate's placement in the tool frame.
    """

    dictionary: str = "DICT_4X4_50"
    marker_id: Annotated[int, msgspec.Meta(ge=0)] = 7
    marker_m: Positive = 0.08
    border_m: Annotated[float, msgspec.Meta(ge=0.0)] = 0.012
    tool_T_plate: Placement = Placement()

    def corners_tool_m(self) -> NDArray[np.float64]:
        """The marker's corners in the tool frame, (4, 3), in OpenCV's order (top-left,
        top-right, bottom-right, bottom-left of the marker image)."""
        h = self.marker_m / 2
        plate = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
        t = self.tool_T_plate.matrix()
        corners: NDArray[np.float64] = plate @ t[:3, :3].T + t[:3, 3]
        return corners

    def bounding_radius_m(self) -> float:
        """Radius of the sphere about the plate's centre that holds the plate, metres."""
        return float(np.sqrt(2.0) * (self.marker_m / 2 + self.border_m))

    def as_markers(self) -> MarkerSpec:
        """Three of the corners (top-left, top-right, bottom-left) as tracked points."""
        c = self.corners_tool_m()
        return MarkerSpec(
            p1_m=tuple(c[0].tolist()),  # type: ignore[arg-type]
            p2_m=tuple(c[1].tolist()),  # type: ignore[arg-type]
            p3_m=tuple(c[3].tolist()),  # type: ignore[arg-type]
        )


class RobotConfig(StrictConfig, frozen=True, kw_only=True):
    """A robot arm description.

    Attributes:
        name: Config name.
        description: Where the numbers come from.
        joints: The DH table, base to wrist.
        flange: ``dh6_T_flange``, the flange relative to the last DH frame.
        tool: ``flange_T_tool``, the gripper's tool centre point.
        capsules: Collision geometry.
        markers: Marker positions on the tool, if tracked.
        aruco_plate: An ArUco plate on the tool, if tracked that way.
    """

    name: str
    description: str = ""
    joints: tuple[DHJoint, ...]
    flange: Placement = Placement()
    tool: Placement = Placement()
    capsules: tuple[CapsuleSpec, ...] = ()
    markers: MarkerSpec | None = None
    aruco_plate: ArucoPlateSpec | None = None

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

    def joints_problem(self, q_rad: NDArray[np.float64]) -> str | None:
        """What makes ``q_rad`` no configuration of this arm (a count other than
        :attr:`dof`, a value not finite, a joint beyond its limits by more than
        :data:`JOINT_LIMIT_TOLERANCE_RAD`), or None: it is one."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (self.dof,):
            return f"{q.size} joint values, the robot {self.name} has {self.dof}"
        if not np.isfinite(q).all():
            return f"joint values not finite: {q.tolist()}"
        lo = self.lower() - JOINT_LIMIT_TOLERANCE_RAD
        hi = self.upper() + JOINT_LIMIT_TOLERANCE_RAD
        out = np.flatnonzero((q < lo) | (q > hi))
        if len(out):
            j = int(out[0])
            return (
                f"joint {j + 1} at {q[j]:.6g} rad, outside its limits "
                f"[{lo[j]:.4g}, {hi[j]:.4g}] rad (with {JOINT_LIMIT_TOLERANCE_RAD} rad tolerance)"
            )
        return None


def load_robot_config(path: str | Path) -> RobotConfig:
    """Load ``configs/robots/<name>.toml``.

    Raises:
        bus.ConfigError: ``file:field: problem`` for any bad field.
    """
    return load_toml(path, RobotConfig)
