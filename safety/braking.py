"""The robot's braking model: stopping time ``T_s`` and stopping distance ``S_s`` as
functions of speed, from a table of stops (configured, or derived from the simulated
controller), interpolated so that it never under-estimates.

Speed is a *speed fraction* ``phi``: the robot's joint speeds as a fraction of their
limits, the way ISO 10218-1 Annex B reports stops (33 %, 66 %, 100 %). Between table
rows both quantities are interpolated linearly: exact for a stopping time that is
affine in speed (a delay, then constant deceleration), and an over-estimate (a
chord) for a stopping distance that is convex in speed (``v t_d + v^2 / 2a``); the
config check refuses concave tables. Below the first row the time is held at the
first row's value and the distance falls linearly to zero; above ``phi = 1`` (a
robot measured faster than its limits) time grows linearly and distance
quadratically, both over-estimates for the same model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from kinematics.jit import njit
from safety.config import BrakingPoint

if TYPE_CHECKING:
    from kinematics.robot_config import RobotConfig

__all__ = ["BrakingTable", "braking_points_for_controller", "worst_point_speeds_m_per_rad"]

Array = NDArray[np.float64]


@njit(cache=True, inline="always")
def table_time_s(phis: Array, times_s: Array, phi: float) -> float:  # pragma: no cover
    """Stopping time at speed fraction ``phi`` (compiled; see the module docstring)."""
    n = phis.shape[0]
    if phi >= phis[n - 1]:
        return float(times_s[n - 1] * phi / phis[n - 1])
    for i in range(1, n):
        if phi <= phis[i]:
            w = (phi - phis[i - 1]) / (phis[i] - phis[i - 1])
            return float(times_s[i - 1] + w * (times_s[i] - times_s[i - 1]))
    return float(times_s[n - 1])


@njit(cache=True, inline="always")
def table_distance_m(phis: Array, dists_m: Array, phi: float) -> float:  # pragma: no cover
    """Stopping distance at speed fraction ``phi`` (compiled)."""
    n = phis.shape[0]
    if phi >= phis[n - 1]:
        r = phi / phis[n - 1]
        return float(dists_m[n - 1] * r * r)
    for i in range(1, n):
        if phi <= phis[i]:
            w = (phi - phis[i - 1]) / (phis[i] - phis[i - 1])
            return float(dists_m[i - 1] + w * (dists_m[i] - dists_m[i - 1]))
    return float(dists_m[n - 1])


@dataclass(frozen=True)
class BrakingTable:
    """The braking table as arrays, with a row at ``phi = 0`` added if missing.

    Attributes:
        phis: Speed fractions, increasing from 0 to 1.
        times_s: Stopping times ``T_s``, seconds.
        dists_m: Stopping distances ``S_s``, metres.
    """

    phis: Array
    times_s: Array
    dists_m: Array

    @classmethod
    def from_points(cls, points: tuple[BrakingPoint, ...]) -> BrakingTable:
        """Build from checked config rows (see ``check_safety_config``).

        Args:
            points: Stops at increasing speed fractions, the last at 1.
        """
        phis = [p.speed_fraction for p in points]
        times = [p.stopping_time_s for p in points]
        dists = [p.stopping_distance_m for p in points]
        if phis[0] > 0.0:
            # At rest nothing needs stopping, but a stop still takes the first row's time.
            phis, times, dists = [0.0, *phis], [times[0], *times], [0.0, *dists]
        return cls(np.array(phis), np.array(times), np.array(dists))

    def stopping_time_s(self, speed_fraction: float) -> float:
        """``T_s`` at ``speed_fraction`` (joint speeds over their limits), seconds."""
        return float(table_time_s(self.phis, self.times_s, speed_fraction))

    def stopping_distance_m(self, speed_fraction: float) -> float:
        """``S_s`` at ``speed_fraction``, metres."""
        return float(table_distance_m(self.phis, self.dists_m, speed_fraction))


def worst_point_speeds_m_per_rad(robot: RobotConfig) -> Array:
    """A bound on how far any point of the robot's moving capsules lies from each
    joint axis.

    Joint j's axis is z of DH frame j-1; everything it carries lies within
    ``|a_j| + sum_{k>j} (|a_k| + |d_k|)`` of that axis, plus the flange and tool offsets
    and the largest extent of a capsule from its frame: loose, but valid in every
    configuration.

    Args:
        robot: The robot description.

    Returns:
        (n,) metres per radian: the surface speed per unit joint speed, per joint.
    """
    a = np.array([abs(j.a_m) for j in robot.joints])
    d = np.array([abs(j.d_m) for j in robot.joints])
    link = a + d
    outboard = np.cumsum(link[::-1])[::-1] - d  # a joint's own d_j runs along its axis
    moving = [c for c in robot.capsules if c.frame != "base"]
    extent = max(
        (
            max(float(np.linalg.norm(c.p0_m)), float(np.linalg.norm(c.p1_m))) + c.radius_m
            for c in moving
        ),
        default=0.0,
    )
    tail = float(np.linalg.norm(robot.flange.xyz_m) + np.linalg.norm(robot.tool.xyz_m))
    return np.asarray(outboard + tail + extent, dtype=float)


def braking_points_for_controller(
    reaction_s: float, brake_decel_factor: float, robot: RobotConfig, samples: int = 11
) -> tuple[BrakingPoint, ...]:
    """The braking table of a controller that stops along its path (stop category 1),
    as the simulated one does (``sim/controller.py``, its ``ControllerSettings``).

    The controller holds its speed for ``reaction_s``, then brings the path speed to
    zero so that the joint nearest its braking limit (``brake_decel_factor`` times its
    acceleration limit) decelerates at that limit. At speed fraction ``phi`` every
    joint runs at most ``phi vmax_j``, so the braking lasts at most
    ``tau = phi max_j vmax_j / b_j`` and the stopping time is ``reaction_s + tau``. Any
    robot point moves at most ``V = phi sum_j r_j vmax_j`` (``r_j`` from
    :func:`worst_point_speeds_m_per_rad`) and slows linearly, so it travels at most
    ``V reaction_s + V tau / 2``: quadratic in ``phi``, sampled at ``samples`` speeds.

    Args:
        reaction_s: Time at the old speed before the braking starts (s).
        brake_decel_factor: Braking deceleration as a fraction of each joint's
            acceleration limit.
        robot: The robot description (velocity and acceleration limits, geometry).
        samples: Number of table rows, from ``phi = 0`` to 1 (>= 2).

    Returns:
        Config rows for ``[[braking]]``.
    """
    if samples < 2:
        raise ValueError(f"samples = {samples}, need at least 2")
    vmax = robot.velocity_limits()
    brake = np.array([j.acceleration_rad_s2 for j in robot.joints]) * brake_decel_factor
    tau_full = float(np.max(vmax / brake))
    v_full = float(np.sum(worst_point_speeds_m_per_rad(robot) * vmax))
    points = []
    for phi in np.linspace(0.0, 1.0, samples):
        tau = phi * tau_full
        v = phi * v_full
        points.append(
            BrakingPoint(
                speed_fraction=float(phi),
                stopping_time_s=float(reaction_s + tau),
                stopping_distance_m=float(v * reaction_s + v * tau / 2.0),
            )
        )
    return tuple(points)
