"""The arm's capsules and joint axes at joint angles ``q``, by a compiled DH forward
kinematics (numba), for the safety cycle's budget.

Pinocchio through :class:`kinematics.ArmCapsules` places the capsules with mostly
Python overhead per frame; this kernel does the same far faster (docs/bench.md) from
the same DH table (``kinematics/robot_config.py``, standard DH: frame i-1 -> i is
``Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``). Joint i turns about the z axis of
DH frame i-1 through its origin, so the velocity of a point ``p`` carried by joints
1..k is ``sum_i (z_{i-1} x (p - o_{i-1})) qd_i``: the Jacobian's linear rows without
building it.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from kinematics.robot_config import RobotConfig

__all__ = ["ArmGeometry", "PlacedArm"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@njit(cache=True, inline="always")
def _compose(frames: Array, i: int, m: Array, out: int) -> None:  # pragma: no cover
    """``frames[out] = frames[i] @ m`` for homogeneous 4x4 transforms, written out:
    numba's ``@`` calls BLAS and allocates, several times the arithmetic here."""
    for r in range(3):
        f0, f1, f2, f3 = frames[i, r, 0], frames[i, r, 1], frames[i, r, 2], frames[i, r, 3]
        for c in range(4):
            frames[out, r, c] = f0 * m[0, c] + f1 * m[1, c] + f2 * m[2, c] + f3 * m[3, c]
    frames[out, 3, 0], frames[out, 3, 1], frames[out, 3, 2], frames[out, 3, 3] = (
        0.0,
        0.0,
        0.0,
        1.0,
    )


@njit(cache=True)
def _place_kernel(
    q: Array,
    offset: Array,
    d: Array,
    a: Array,
    alpha: Array,
    flange: Array,
    tool: Array,
    frame_index: IntArray,
    local_p0: Array,
    local_p1: Array,
    frames: Array,
    p0: Array,
    p1: Array,
) -> None:  # pragma: no cover - compiled
    n = q.shape[0]
    for r in range(4):
        for c in range(4):
            frames[0, r, c] = 1.0 if r == c else 0.0
    link = np.empty((4, 4))
    for i in range(n):
        ct, st = math.cos(q[i] + offset[i]), math.sin(q[i] + offset[i])
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        link[0, 0], link[0, 1], link[0, 2], link[0, 3] = ct, -st * ca, st * sa, a[i] * ct
        link[1, 0], link[1, 1], link[1, 2], link[1, 3] = st, ct * ca, -ct * sa, a[i] * st
        link[2, 0], link[2, 1], link[2, 2], link[2, 3] = 0.0, sa, ca, d[i]
        link[3, 0], link[3, 1], link[3, 2], link[3, 3] = 0.0, 0.0, 0.0, 1.0
        _compose(frames, i, link, i + 1)
    _compose(frames, n, flange, n + 1)
    _compose(frames, n + 1, tool, n + 2)
    for k in range(frame_index.shape[0]):
        f = frames[frame_index[k]]
        for r in range(3):
            p0[k, r] = (
                f[r, 0] * local_p0[k, 0] + f[r, 1] * local_p0[k, 1] + f[r, 2] * local_p0[k, 2]
            ) + f[r, 3]
            p1[k, r] = (
                f[r, 0] * local_p1[k, 0] + f[r, 1] * local_p1[k, 1] + f[r, 2] * local_p1[k, 2]
            ) + f[r, 3]


class PlacedArm(msgspec.Struct, frozen=True):
    """The arm at one configuration, in the base frame.

    Attributes:
        p0: First capsule ends (K, 3), metres.
        p1: Second capsule ends (K, 3), metres.
        radius: Capsule radii (K,), metres.
        moved_by: Number of joints (1..k) that move each capsule (K,).
        axis_origin: Point on each joint axis, ``o_{i-1}`` (n, 3), metres.
        axis: Unit axis of each joint, ``z_{i-1}`` (n, 3).
        base_T_tool: The tool frame (4, 4).
    """

    p0: Array
    p1: Array
    radius: Array
    moved_by: IntArray
    axis_origin: Array
    axis: Array
    base_T_tool: Array

    def point_velocity_m_s(self, capsule: int, point_m: Array, qd_rad_s: Array) -> Array:
        """Velocity of a point carried by capsule ``capsule`` (Jacobian times ``qd``).

        Args:
            capsule: Capsule index.
            point_m: The point (3,), base frame, metres.
            qd_rad_s: Joint velocities (n,), rad/s.

        Returns:
            (3,) m/s in the base frame.
        """
        v = np.zeros(3)
        for i in range(int(self.moved_by[capsule])):
            v += np.cross(self.axis[i], point_m - self.axis_origin[i]) * qd_rad_s[i]
        return v


class ArmGeometry:
    """The arm's DH table, capsules and joint limits as arrays, placed by a compiled FK.

    Args:
        robot: The robot description (DH table, flange, tool, capsules).

    Raises:
        ValueError: The robot has no capsules.
    """

    def __init__(self, robot: RobotConfig) -> None:
        if not robot.capsules:
            raise ValueError(f"robot {robot.name} has no capsules; the safety core needs them")
        self.robot = robot
        self.dof = robot.dof
        self.joint_names = tuple(j.name for j in robot.joints)
        self.offset = np.array([j.theta_offset_rad for j in robot.joints])
        self.d = np.array([j.d_m for j in robot.joints])
        self.a = np.array([j.a_m for j in robot.joints])
        self.alpha = np.array([j.alpha_rad for j in robot.joints])
        self.flange = np.ascontiguousarray(robot.flange.matrix())
        self.tool = np.ascontiguousarray(robot.tool.matrix())
        self.velocity_limits_rad_s = robot.velocity_limits()
        self.names = tuple(c.name for c in robot.capsules)
        index = {"base": 0, "flange": self.dof + 1, "tool": self.dof + 2}
        index.update({f"dh_{i}": i for i in range(1, self.dof + 1)})
        self.frame_index = np.array([index[c.frame] for c in robot.capsules], dtype=np.int64)
        self.moved_by = np.minimum(self.frame_index, self.dof).astype(np.int64)
        self.local_p0 = np.array([c.p0_m for c in robot.capsules], dtype=float)
        self.local_p1 = np.array([c.p1_m for c in robot.capsules], dtype=float)
        self.radius = np.array([c.radius_m for c in robot.capsules], dtype=float)
        self._frames = np.empty((self.dof + 3, 4, 4))
        centres: list[tuple[float, float, float]] = []
        radii: list[float] = []
        if robot.markers is not None:
            m = robot.markers
            centres += [m.p1_m, m.p2_m, m.p3_m]
            radii += [m.radius_m] * 3
        if robot.aruco_plate is not None:
            plate = robot.aruco_plate
            centres.append(tuple(plate.tool_T_plate.matrix()[:3, 3].tolist()))  # type: ignore[arg-type]
            radii.append(plate.bounding_radius_m())
        self._target_centres_tool = np.array(centres, dtype=float).reshape(-1, 3)
        self._target_radii = np.array(radii, dtype=float)

    def place(self, q_rad: Array) -> PlacedArm:
        """The capsules and joint axes at joint angles ``q_rad`` (n,), radians.

        Raises:
            ValueError: ``q_rad`` is not n joint angles (the kernel would read past it).
        """
        q = np.ascontiguousarray(q_rad, dtype=np.float64)
        if q.shape != (self.dof,):
            raise ValueError(f"q_rad of shape {q.shape}, expected ({self.dof},) joint angles")
        k = len(self.radius)
        p0, p1 = np.empty((k, 3)), np.empty((k, 3))
        frames = self._frames
        _place_kernel(
            q,
            self.offset,
            self.d,
            self.a,
            self.alpha,
            self.flange,
            self.tool,
            self.frame_index,
            self.local_p0,
            self.local_p1,
            frames,
            p0,
            p1,
        )
        return PlacedArm(
            p0=p0,
            p1=p1,
            radius=self.radius,
            moved_by=self.moved_by,
            axis_origin=frames[: self.dof, :3, 3].copy(),
            axis=frames[: self.dof, :3, 2].copy(),
            base_T_tool=frames[self.dof + 2].copy(),
        )

    def target_spheres(self, placed: PlacedArm) -> tuple[Array, Array]:
        """What the tool carries for the cameras (the config's ``markers``, its
        ``aruco_plate``) as spheres at ``placed``: centres (M, 3) and radii (M,), base
        frame, metres. They are not in the capsules (the safety geometry): a depth
        consumer that leaves the robot out of its points leaves these out too."""
        t = placed.base_T_tool
        return self._target_centres_tool @ t[:3, :3].T + t[:3, 3], self._target_radii
