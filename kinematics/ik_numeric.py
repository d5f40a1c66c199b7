"""Numerical inverse kinematics: Levenberg-Marquardt on Pinocchio, for any serial arm.

The fallback for tools or DH tables the closed form does not cover. Damping
adapts to the residual (small near the solution, so convergence is quadratic;
large far away, so steps stay bounded); joints are clamped to their limits;
if a start does not converge, it restarts from seeded random configurations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from kinematics.errors import UnreachableError
from kinematics.model import ArmModel

__all__ = ["NumericIK", "NumericIKResult"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NumericIKResult:
    """A converged solution.

    Attributes:
        q: Joint angles, rad.
        iterations: Iterations used, over all restarts.
        restarts: Restarts needed (0 = converged from the initial guess).
        position_error_m: Final position error.
        rotation_error_rad: Final rotation error.
    """

    q: Array
    iterations: int
    restarts: int
    position_error_m: float
    rotation_error_rad: float


class NumericIK:
    """Levenberg-Marquardt IK of ``frame`` of ``arm``.

    Args:
        arm: The arm model (its ``pin.Data`` is used; not thread-safe).
        frame: The frame to place (default ``tool``).
        tol_m: Position tolerance.
        tol_rad: Rotation tolerance.
        max_iterations: Iterations per start.
        restarts: Extra starts from random configurations.
        seed: Seed of the restart generator (results are repeatable).
    """

    def __init__(
        self,
        arm: ArmModel,
        frame: str = "tool",
        tol_m: float = 1e-10,
        tol_rad: float = 1e-10,
        max_iterations: int = 60,
        restarts: int = 8,
        seed: int = 0,
    ) -> None:
        self.arm = arm
        self.fid = arm.frame_id(frame)
        self.tol_m, self.tol_rad = tol_m, tol_rad
        self.max_iterations = max_iterations
        self.restarts = restarts
        self.rng = np.random.default_rng(seed)
        self.lower, self.upper = arm.lower(), arm.upper()

    def _descend(self, target: pin.SE3, q: Array) -> tuple[Array, int, float, float, bool]:
        model, data, fid = self.arm.model, self.arm.data, self.fid
        err_p = err_r = float("inf")
        for it in range(1, self.max_iterations + 1):
            pin.forwardKinematics(model, data, q)
            current = pin.updateFramePlacement(model, data, fid)
            delta = current.actInv(target)  # error in the frame's local axes
            e = pin.log6(delta).vector
            err_p, err_r = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if err_p < self.tol_m and err_r < self.tol_rad:
                return q, it, err_p, err_r, True
            jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            jac = pin.Jlog6(delta) @ jac
            lam = 1e-3 * float(e @ e) + 1e-12
            step = np.linalg.solve(jac.T @ jac + lam * np.eye(jac.shape[1]), jac.T @ e)
            q = np.clip(q + step, self.lower, self.upper)
        return q, self.max_iterations, err_p, err_r, False

    def solve(self, base_T_tool: Array, q_init: Array) -> NumericIKResult:
        """Joint angles placing the frame at ``base_T_tool``, starting from ``q_init``.

        Raises:
            UnreachableError: No start converged; the target is probably out of
                reach or only reachable outside the joint limits.
        """
        target = pin.SE3(np.ascontiguousarray(base_T_tool[:3, :3]), base_T_tool[:3, 3].copy())
        q = np.clip(np.asarray(q_init, dtype=float), self.lower, self.upper)
        total = 0
        best = (float("inf"), float("inf"))
        for attempt in range(self.restarts + 1):
            q, its, ep, er, ok = self._descend(target, q)
            total += its
            if ok:
                return NumericIKResult(q, total, attempt, ep, er)
            best = min(best, (ep, er))
            q = self.rng.uniform(self.lower, self.upper)
        raise UnreachableError(
            f"numerical IK did not converge in {self.restarts + 1} starts x "
            f"{self.max_iterations} iterations; best residual {best[0]:.2e} m, {best[1]:.2e} rad "
            "(target out of reach or only reachable outside the joint limits)"
        )
