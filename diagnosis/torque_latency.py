"""The latency of a torque stream: the torques read ``latency_s`` after the motion they
belong to (a drive that filters its current, a torque sensor's own sampling), one value
for all joints.

The model side (the model's torques and the velocities of the friction terms) is read
at ``t - latency_s``; at each latency every joint's four linear terms
(:mod:`diagnosis.torque`) are fitted on the training samples and the weighted
chi-square summed over the joints. A coarse grid over ``+-MAX_LATENCY_S`` and a golden
section around its best point give the minimum; the interval is the chi-square's
curvature there, inflated by the reduced chi-square and the residual's lag correlation
as the other terms'. Whether the latency is kept is :mod:`diagnosis.torque`'s choice
(held-out score with one more parameter).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from diagnosis.locate import residual_correlation

__all__ = ["MAX_LATENCY_S", "fit_latency", "shifted"]

Array = NDArray[np.float64]

#: The largest torque latency searched, s.
MAX_LATENCY_S = 0.1
#: The coarse grid's step, s.
GRID_STEP_S = 0.01
#: Training samples the search uses (every k-th).
SEARCH_ROWS = 3000


def shifted(t_s: Array, x: Array, latency_s: float) -> Array:
    """``x`` (samples x columns on ``t_s``) read at ``t_s - latency_s`` (the ends held)."""
    if latency_s == 0.0:
        return x
    return np.column_stack([np.interp(t_s - latency_s, t_s, x[:, j]) for j in range(x.shape[1])])


def fit_latency(
    t_s: Array,
    tau_measured_nm: Array,
    tau_model_nm: Array,
    qd_rad_s: Array,
    columns: Callable[[Array, Array], list[Array]],
    sigma_nm: Array,
    train: NDArray[np.int64],
) -> tuple[float, float, float]:
    """The latency that best explains the torques, ``(value, low, high)`` in s.

    Args:
        t_s: Uniform sample times, s.
        tau_measured_nm: Measured torques, samples x joints.
        tau_model_nm: The model's torques at ``t_s``.
        qd_rad_s: Joint velocities at ``t_s``.
        columns: The joints' term columns for a model torque and velocity.
        sigma_nm: Per joint, its noise floor.
        train: The training samples (the search uses ``SEARCH_ROWS`` of them).
    """

    rows = train[:: max(1, len(train) // SEARCH_ROWS)]
    t_rows = t_s[rows]

    def chi2(latency: float) -> tuple[float, Array]:
        # the model side read at the rows' times only, not shifted whole
        model = np.column_stack(
            [np.interp(t_rows - latency, t_s, tau_model_nm[:, j]) for j in range(sigma_nm.size)]
        )
        qd = np.column_stack(
            [np.interp(t_rows - latency, t_s, qd_rad_s[:, j]) for j in range(sigma_nm.size)]
        )
        resid = []
        for j, a in enumerate(columns(model, qd)):
            r = (tau_measured_nm[rows, j] - model[:, j]) / sigma_nm[j]
            aw = a / sigma_nm[j]
            x = np.linalg.lstsq(aw, r, rcond=None)[0]
            resid.append(r - aw @ x)
        out = np.concatenate(resid)
        return float(out @ out), out

    grid = np.arange(-MAX_LATENCY_S, MAX_LATENCY_S + GRID_STEP_S / 2, GRID_STEP_S)
    values = [chi2(float(d))[0] for d in grid]
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = minimize_scalar(lambda d: chi2(d)[0], bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-5})  # fmt: skip
    d = float(best.x)
    h = max(float(np.median(np.diff(t_s))), 1e-4)
    c0, r = chi2(d)
    curvature = (chi2(d + h)[0] - 2 * c0 + chi2(d - h)[0]) / h**2
    red = max(1.0, c0 / max(len(r) - 4 * tau_measured_nm.shape[1] - 1, 1))
    rho = residual_correlation(r[: len(rows)])
    var = 2.0 / curvature * red * (1 + rho) / (1 - rho) if curvature > 0 else math.inf
    half = 1.96 * math.sqrt(var)
    return d, d - half, d + half
