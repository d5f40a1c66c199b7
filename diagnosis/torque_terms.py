"""One joint's torque terms (:mod:`diagnosis.torque`): the four linear candidates,
chosen per joint by held-out score.

- ``torque_scale``: ``(s - 1) tau_model`` (the sensor's gain, or the model's inertia
  scale),
- ``torque_offset``: ``o`` (the sensor's zero),
- ``coulomb_friction``: ``f_c tanh(qd / V_SMOOTH)`` (a Coulomb force smoothed over
  ``V_SMOOTH``; [GAZ-PANDA] identify a sigmoid of the same shape on the Panda),
- ``viscous_friction``: ``f_v qd``.

Every subset of the four is fitted on the training samples by least squares and
scored on the held-out ones (the position diagnosis's split) by chi-square against
the channel's noise floor plus ``k ln N`` (BIC), among the subsets whose every term
moves the torque by at least ``MIN_EFFECT`` of the noise floor (RMS over the held-out
samples): with tens of thousands of samples a term far below the noise is still
"significant", and a gain that small is what differentiating the positions leaves
in the model's torque, not a sensor's (docs/diagnose.md). A term whose 95 % interval
holds its null value is dropped and the subsets without it chosen from. Intervals are
the least squares', inflated by the reduced chi-square and the residual's lag-1
autocorrelation, as in :mod:`diagnosis.fit`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from diagnosis.locate import noise_floor, residual_correlation
from diagnosis.unexplained import MAX_RATIO
from sim.robot_effects import COULOMB_SMOOTHING_RAD_S

__all__ = [
    "MIN_EFFECT",
    "PAYLOAD_ROWS",
    "TERMS",
    "V_SMOOTH",
    "JointTorqueFit",
    "Selection",
    "fit_joint",
    "term_columns",
]

Array = NDArray[np.float64]

#: Velocity over which the Coulomb term changes sign, rad/s (the simulator's).
V_SMOOTH = COULOMB_SMOOTHING_RAD_S
#: The smallest effect of a term kept, as a share of the channel's noise floor (RMS).
MIN_EFFECT = 0.25
#: Training samples the payload's nonlinear fit uses (every k-th; all score).
PAYLOAD_ROWS = 2000
TERMS = ("torque_scale", "torque_offset", "coulomb_friction", "viscous_friction")
_NULL = {
    "torque_scale": 1.0,
    "torque_offset": 0.0,
    "coulomb_friction": 0.0,
    "viscous_friction": 0.0,
}
_UNITS = {
    "torque_scale": "",
    "torque_offset": "N m",
    "coulomb_friction": "N m",
    "viscous_friction": "N m s/rad",
}


@dataclass(frozen=True)
class JointTorqueFit:
    """One joint's torque channel after the fit.

    Attributes:
        channel: ``tau<j>_nm``.
        terms: The selected terms, with their values (the scale as ``s``, not
            ``s - 1``) and 95 % intervals.
        heldout_rms_before_nm: Held-out RMS of measured minus model, N m.
        heldout_rms_after_nm: The same with the selected terms.
        noise_floor_nm: The channel's noise floor, N m.
    """

    channel: str
    terms: dict[str, tuple[float, float, float]]
    heldout_rms_before_nm: float
    heldout_rms_after_nm: float
    noise_floor_nm: float

    def as_json(self) -> dict[str, object]:
        """The ``torques`` entry of ``diagnosis.json``."""
        return {
            "channel": self.channel,
            "terms": {
                k: {"value": v, "ci": [lo, hi], "unit": _UNITS[k]}
                for k, (v, lo, hi) in self.terms.items()
            },
            "heldout_rms_before": self.heldout_rms_before_nm,
            "heldout_rms_after": self.heldout_rms_after_nm,
            "noise_floor_rms": self.noise_floor_nm,
            "unit": "N m",
        }


def term_columns(tau_model: Array, qd: Array) -> dict[str, Array]:
    return {
        "torque_scale": tau_model,
        "torque_offset": np.ones_like(tau_model),
        "coulomb_friction": np.tanh(qd / V_SMOOTH),
        "viscous_friction": qd,
    }


def fit_joint(
    channel: str,
    r: Array,
    cols: dict[str, Array],
    train: NDArray[np.int64],
    held: NDArray[np.int64],
    min_sigma: float = 0.0,
    only: tuple[str, ...] | None = None,
    sigma_nm: float | None = None,
) -> tuple[JointTorqueFit, float]:
    own = float(noise_floor(r[:, None])[0]) if sigma_nm is None else sigma_nm
    sigma = max(own, min_sigma)
    n_held = len(held)
    # Under a floor above the channel's own noise, a residual within the floor is not
    # noise to explain term by term: any term would fit part of its structure.
    quiet = own < min_sigma and float(np.sqrt(np.mean(r[held] ** 2))) <= MAX_RATIO * sigma
    # Every subset from the four columns' Gram matrices: a few 4 x 4 solves per joint
    # instead of a least squares over the samples each.
    full = np.column_stack([cols[t] for t in TERMS])
    at, ah = full[train], full[held]
    g_train, b_train = at.T @ at, at.T @ r[train]
    g_held, b_held, rr_held = ah.T @ ah, ah.T @ r[held], float(r[held] @ r[held])

    def select(excluded: set[str]) -> tuple[float, tuple[str, ...], Array, Array]:
        best: tuple[float, tuple[str, ...], Array, Array] | None = None
        for k in range(1 if quiet and only is None else len(TERMS) + 1):
            for subset in itertools.combinations(TERMS, k):
                if (only is not None and subset != only) or excluded.intersection(subset):
                    continue
                idx = [TERMS.index(t) for t in subset]
                x = np.zeros(0)
                if subset:
                    x = np.asarray(
                        np.linalg.lstsq(g_train[np.ix_(idx, idx)], b_train[idx], rcond=None)[0],
                        dtype=float,
                    )
                effect = np.abs(x) * np.sqrt(np.diag(g_held)[idx] / max(n_held, 1))
                if only is None and np.any(effect < MIN_EFFECT * sigma):
                    continue
                chi2 = (
                    rr_held - 2 * float(x @ b_held[idx]) + float(x @ g_held[np.ix_(idx, idx)] @ x)
                )
                score = max(chi2, 0.0) / sigma**2 + k * math.log(max(n_held, 2))
                if best is None or score < best[0]:
                    best = (score, subset, x, full[:, idx])
        assert best is not None
        return best

    def intervals(
        subset: tuple[str, ...], x: Array, a: Array
    ) -> dict[str, tuple[float, float, float]]:
        if not subset:
            return {}
        rt = r[train] - a[train] @ x
        dof = max(len(train) - len(x), 1)
        red = max(1.0, float(rt @ rt) / dof / sigma**2)
        rho = residual_correlation(rt)
        cov = np.linalg.pinv(a[train].T @ a[train]) * sigma**2 * red * (1 + rho) / (1 - rho)
        half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
        out: dict[str, tuple[float, float, float]] = {}
        for i, name in enumerate(subset):
            v = float(x[i]) + _NULL[name]
            out[name] = (v, v - float(half[i]), v + float(half[i]))
        return out

    # A term whose 95 % interval holds its null value (a gain of 1, else 0) is not
    # found: the subsets without it are chosen from instead.
    excluded: set[str] = set()
    while True:
        score, subset, x, a = select(excluded)
        terms = intervals(subset, x, a)
        null = {t for t, (_, lo, hi) in terms.items() if lo <= _NULL[t] <= hi}
        if not null or only is not None:
            break
        excluded |= null
    after = r[held] - (a[held] @ x if subset else 0.0)
    fit = JointTorqueFit(
        channel,
        terms,
        float(np.sqrt(np.mean(r[held] ** 2))),
        float(np.sqrt(np.mean(after**2))),
        sigma,
    )
    return fit, score


@dataclass(frozen=True)
class Selection:
    """The per-joint selection of terms on one split."""

    channels: list[str]
    train: NDArray[np.int64]
    held: NDArray[np.int64]
    min_sigma_nm: float

    @property
    def penalty(self) -> float:
        """BIC's cost of one more parameter."""
        return math.log(max(len(self.held), 2))

    @property
    def rows(self) -> NDArray[np.int64]:
        """The training samples a nonlinear fit uses."""
        return self.train[:: max(1, len(self.train) // PAYLOAD_ROWS)]

    def columns(self, model: Array, qd: Array) -> list[dict[str, Array]]:
        """Every joint's term columns for model torques and velocities."""
        return [term_columns(model[:, j], qd[:, j]) for j in range(len(self.channels))]

    def chosen(self, cols: list[dict[str, Array]], fits: list[JointTorqueFit]) -> list[Array]:
        """The selected terms' columns per joint."""
        n = len(next(iter(cols[0].values())))
        return [
            np.column_stack([cols[j][t] for t in f.terms]) if f.terms else np.zeros((n, 0))
            for j, f in enumerate(fits)
        ]

    def fit(
        self,
        res: Array,
        cols: list[dict[str, Array]],
        subsets: list[tuple[str, ...]] | None = None,
        sigma: Array | None = None,
    ) -> tuple[list[JointTorqueFit], float]:
        """Each joint's best subset (or the given ones) and the summed held-out score;
        the noise floors from ``res`` unless given (``res`` is then read only at the
        split's samples)."""
        out = [
            fit_joint(
                name, res[:, j], cols[j], self.train, self.held, self.min_sigma_nm,
                None if subsets is None else subsets[j],
                None if sigma is None else float(sigma[j]),
            )
            for j, name in enumerate(self.channels)
        ]  # fmt: skip
        return [f for f, _ in out], sum(score for _, score in out)

    def decimated(self, samples: int) -> Selection:
        """The same split on about ``samples`` of its samples (every k-th)."""
        k = max(1, (len(self.train) + len(self.held)) // samples)
        return Selection(self.channels, self.train[::k], self.held[::k], self.min_sigma_nm)
