"""A payload on the flange, found from the joint torques it adds: a point mass ``m`` at
``c`` (flange frame), the mass and centre of mass a robot controller asks for.

The torques of any rigid body on the last link are linear in its ten inertial
parameters through Pinocchio's joint torque regressor (``Y(q, qd, qdd)``, the last
joint's ten columns; Atkeson, An and Hollerbach's regressor form); a point mass has
``pi = m (1, c, |c|^2 I - c c^T)`` (inertia about the last joint's origin), so its
torques are ``m Y pi_1(c)``: linear in ``m``, quadratic in ``c``. For a given ``c``
the mass and every joint's linear torque terms (:mod:`diagnosis.torque`) are one
weighted least-squares problem (the mass shared by all joints); ``c`` is found by
least squares over that projection (variable projection), from the flange origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.optimize import least_squares

from diagnosis.locate import residual_correlation
from kinematics import ArmModel

__all__ = ["PayloadFit", "PayloadModel", "payload_parameters"]

Array = NDArray[np.float64]


def payload_parameters(c_m: Array) -> Array:
    """Pinocchio's dynamic parameters ``(m, m c, I about the origin)`` of a unit point
    mass at ``c_m`` (the frame's coordinates, m)."""
    c = np.asarray(c_m, dtype=float)
    inertia = float(c @ c) * np.eye(3) - np.outer(c, c)
    return np.array(
        [
            1.0,
            *c,
            inertia[0, 0],
            inertia[0, 1],
            inertia[1, 1],
            inertia[0, 2],
            inertia[1, 2],
            inertia[2, 2],
        ]
    )


@dataclass(frozen=True)
class PayloadFit:
    """A payload found.

    Attributes:
        mass_kg: ``(value, low, high)``, the 95 % interval.
        com_m: Centre of mass in the flange frame, ``(value, low, high)`` per axis, m.
        torque_nm: Its torque per sample and joint, N m.
    """

    mass_kg: tuple[float, float, float]
    com_m: tuple[tuple[float, float, float], ...]
    torque_nm: Array

    def com(self) -> Array:
        """The centre of mass's estimate, flange frame, m."""
        return np.array([c[0] for c in self.com_m])

    def as_json(self) -> dict[str, object]:
        """The ``payload`` entry of ``diagnosis.json``'s ``torques``."""
        m, lo, hi = self.mass_kg
        return {
            "mass_kg": {"value": m, "ci": [lo, hi]},
            "com_m": {
                "value": [c[0] for c in self.com_m],
                "ci": [[c[1], c[2]] for c in self.com_m],
                "frame": "flange",
            },
        }


class PayloadModel:
    """The regressor of a recording's motion, for payload fits (module doc).

    Args:
        arm: The arm (its kinematics; its inertias are not used).
        q_rad, qd_rad_s, qdd_rad_s2: The motion, samples x joints.
    """

    def __init__(self, arm: ArmModel, q_rad: Array, qd_rad_s: Array, qdd_rad_s2: Array) -> None:
        self._model, self._data = arm.model, arm.model.createData()
        self._motion = (q_rad, qd_rad_s, qdd_rad_s2)
        # filled on demand: a decision on a few thousand samples needs no more
        self._regressor = np.zeros((len(q_rad), arm.dof, 10))
        self._have = np.zeros(len(q_rad), dtype=bool)
        flange = self._model.frames[arm.frame_ids["flange"]]
        self._rot = np.asarray(flange.placement.rotation, dtype=float)
        self._pos = np.asarray(flange.placement.translation, dtype=float)

    def regressor_at(self, idx: NDArray[np.int64]) -> Array:
        """The last joint's regressor columns at samples ``idx``, len(idx) x joints x 10."""
        q, qd, qdd = self._motion
        for k in idx[~self._have[idx]]:
            self._regressor[k] = pin.computeJointTorqueRegressor(
                self._model, self._data, q[k], qd[k], qdd[k]
            )[:, -10:]
        self._have[idx] = True
        return self._regressor[idx]

    @property
    def regressor(self) -> Array:
        """The regressor at every sample, samples x joints x 10."""
        return self.regressor_at(np.arange(len(self._have)))

    def delayed(self, t_s: Array, latency_s: float) -> PayloadModel:
        """The same model with its regressor read at ``t_s - latency_s`` (a torque
        stream that lags its motion)."""
        n, dof, k = self.regressor.shape
        flat = self.regressor.reshape(n, dof * k)
        out = object.__new__(PayloadModel)
        out._model, out._data, out._motion = self._model, self._data, self._motion
        out._rot, out._pos = self._rot, self._pos
        out._regressor = np.column_stack(
            [np.interp(t_s - latency_s, t_s, flat[:, i]) for i in range(dof * k)]
        ).reshape(n, dof, k)
        out._have = np.ones(n, dtype=bool)
        return out

    def unit_torque(self, com_flange_m: Array, idx: NDArray[np.int64] | None = None) -> Array:
        """Torques of 1 kg at ``com_flange_m`` (flange frame) at samples ``idx`` (all if
        None), samples x joints, N m."""
        reg = self.regressor if idx is None else self.regressor_at(idx)
        out: Array = reg @ payload_parameters(self._in_joint(com_flange_m))
        return out

    def _in_joint(self, com_flange_m: Array) -> Array:
        return np.asarray(self._rot @ com_flange_m + self._pos, dtype=float)

    def fit(
        self, r_nm: Array, columns: list[Array], sigma_nm: Array, rows: NDArray[np.int64]
    ) -> tuple[float, Array]:
        """Mass and centre (flange frame) by variable projection on ``rows``, with each
        joint's linear terms ``columns[j]`` (samples x terms) fitted alongside.

        Args:
            r_nm: Measured minus model torques, samples x joints.
            columns: Per joint, its linear terms' columns.
            sigma_nm: Per joint, its noise floor (the weights).
            rows: The samples fitted.
        """
        prob = _Problem(self, r_nm, columns, sigma_nm, rows)

        def resid(c: Array) -> Array:
            mat = np.column_stack([prob.u(c), prob.linear])
            x = np.linalg.lstsq(mat, prob.b, rcond=None)[0]
            out: Array = prob.b - mat @ x
            return out

        res = least_squares(resid, np.zeros(3), x_scale=0.05, max_nfev=60)
        c = np.asarray(res.x, dtype=float)
        mat = np.column_stack([prob.u(c), prob.linear])
        return float(np.linalg.lstsq(mat, prob.b, rcond=None)[0][0]), c

    def final(
        self,
        r_nm: Array,
        columns: list[Array],
        sigma_nm: Array,
        rows: NDArray[np.int64],
        mass_kg: float,
        com_m: Array,
    ) -> PayloadFit:
        """The payload with 95 % intervals: least squares over ``(m, c)`` and the
        joints' terms together from ``(mass_kg, com_m)``; Wald intervals inflated by
        the reduced chi-square and the residual's lag correlation, as
        :mod:`diagnosis.fit`."""
        prob = _Problem(self, r_nm, columns, sigma_nm, rows)

        def resid(p: Array) -> Array:
            out: Array = prob.b - p[0] * prob.u(p[1:4]) - prob.linear @ p[4:]
            return out

        def jac(p: Array) -> Array:
            return -np.column_stack([prob.u(p[1:4]), p[0] * prob.du(p[1:4]), prob.linear])

        x0 = np.linalg.lstsq(prob.linear, prob.b - mass_kg * prob.u(com_m), rcond=None)[0]
        p0 = np.concatenate([[mass_kg], com_m, x0])
        res = least_squares(resid, p0, jac=jac, max_nfev=20)
        j, r = jac(res.x), np.asarray(res.fun)
        red = max(1.0, float(r @ r) / max(len(r) - len(p0), 1))
        rho = residual_correlation(r[: len(rows)])
        cov = np.linalg.pinv(j.T @ j) * red * (1 + rho) / (1 - rho)
        half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
        p = np.asarray(res.x, dtype=float)
        return PayloadFit(
            (float(p[0]), float(p[0] - half[0]), float(p[0] + half[0])),
            tuple((float(p[i]), float(p[i] - half[i]), float(p[i] + half[i])) for i in (1, 2, 3)),
            p[0] * self.unit_torque(p[1:4]),
        )


class _Problem:
    """One weighted fit's fixed parts: the rows' regressor, the joints' linear columns
    (block-diagonal over the joints) and the right-hand side; rows of the stacked
    system are (joint, sample) pairs."""

    def __init__(
        self,
        model: PayloadModel,
        r_nm: Array,
        columns: list[Array],
        sigma_nm: Array,
        rows: NDArray[np.int64],
    ) -> None:
        self.model = model
        n, dof = len(rows), len(columns)
        self.weights = np.repeat(1.0 / sigma_nm, n)
        self.reg = model.regressor_at(rows).transpose(1, 0, 2).reshape(n * dof, 10)
        self.reg *= self.weights[:, None]
        widths = [a.shape[1] for a in columns]
        self.linear = np.zeros((n * dof, sum(widths)))
        start = 0
        for j, a in enumerate(columns):
            self.linear[j * n : (j + 1) * n, start : start + widths[j]] = a[rows] / sigma_nm[j]
            start += widths[j]
        self.b = (r_nm[rows] / sigma_nm).T.ravel()

    def u(self, com_flange_m: Array) -> Array:
        """The weighted torques of 1 kg at the centre, stacked."""
        out: Array = self.reg @ payload_parameters(self.model._in_joint(com_flange_m))
        return out

    def du(self, com_flange_m: Array) -> Array:
        """Their derivative by the centre's three flange coordinates (stacked x 3)."""
        c = self.model._in_joint(com_flange_m)
        d_joint = np.zeros((10, 3))  # d pi / d c (last joint's frame)
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            d_inertia = 2 * c[k] * np.eye(3) - np.outer(e, c) - np.outer(c, e)
            d_joint[1 + k, k] = 1.0
            d_joint[4:, k] = [
                d_inertia[0, 0], d_inertia[0, 1], d_inertia[1, 1],
                d_inertia[0, 2], d_inertia[1, 2], d_inertia[2, 2],
            ]  # fmt: skip
        out: Array = self.reg @ d_joint @ self.model._rot
        return out
