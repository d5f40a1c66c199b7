"""Joint torque channels: what the measured torques say that the arm's rigid-body model
does not (friction, a torque sensor's offset and gain).

The expected torque of each sample is the model's: the expected table's ``tau<j>_nm``
where it has them, else the inverse dynamics (Pinocchio's RNEA, the config's
identified link inertias) of the measured motion. The velocities and accelerations of
that motion come from a cubic Savitzky-Golay filter over ``SMOOTHING_S`` of the
positions resampled at their median step: a plain difference of 1 kHz positions makes
accelerations whose noise swamps the inertial torque.

Candidate terms, per joint, all linear in their parameters, added to the expected
torque:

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
in the model's torque, not a sensor's (docs/diagnose.md). The best is the joint's
model.
Intervals are the least squares', inflated by the reduced chi-square and the
residual's lag-1 autocorrelation, as in :mod:`diagnosis.fit`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from diagnosis.locate import noise_floor, residual_correlation
from diagnosis.payload import PayloadFit, PayloadModel
from diagnosis.unexplained import MAX_RATIO
from kinematics import ArmModel
from sim.robot_effects import COULOMB_SMOOTHING_RAD_S

__all__ = [
    "MIN_EFFECT",
    "SMOOTHING_S",
    "TERMS",
    "V_SMOOTH",
    "JointTorqueFit",
    "TorqueReport",
    "diagnose_torques",
    "motion",
    "torque_report",
]

Array = NDArray[np.float64]

#: The Savitzky-Golay window for velocities and accelerations, s.
SMOOTHING_S = 0.051
#: Velocity over which the Coulomb term changes sign, rad/s (the simulator's).
V_SMOOTH = COULOMB_SMOOTHING_RAD_S
#: The smallest effect of a term kept, as a share of the channel's noise floor (RMS).
MIN_EFFECT = 0.25
#: Training samples the payload's nonlinear fit uses (every k-th; all score).
PAYLOAD_ROWS = 2000
TERMS = ("torque_scale", "torque_offset", "coulomb_friction", "viscous_friction")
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


def motion(t_s: Array, q_rad: Array) -> tuple[Array, Array, Array, Array]:
    """``(t, q, qd, qdd)`` on a uniform grid at the positions' median step."""
    dt = float(np.median(np.diff(t_s)))
    t = np.arange(t_s[0], t_s[-1], dt)
    q = np.column_stack([np.interp(t, t_s, q_rad[:, j]) for j in range(q_rad.shape[1])])
    window = max(5, round(SMOOTHING_S / dt) | 1)  # odd, as the filter needs
    qd = savgol_filter(q, window, 3, deriv=1, delta=dt, axis=0)
    qdd = savgol_filter(q, window, 3, deriv=2, delta=dt, axis=0)
    return t, q, qd, qdd


def _columns(tau_model: Array, qd: Array) -> dict[str, Array]:
    return {
        "torque_scale": tau_model,
        "torque_offset": np.ones_like(tau_model),
        "coulomb_friction": np.tanh(qd / V_SMOOTH),
        "viscous_friction": qd,
    }


def _fit_joint(
    channel: str,
    r: Array,
    cols: dict[str, Array],
    train: NDArray[np.int64],
    held: NDArray[np.int64],
    min_sigma: float = 0.0,
    only: tuple[str, ...] | None = None,
) -> tuple[JointTorqueFit, float]:
    own = float(noise_floor(r[:, None])[0])
    sigma = max(own, min_sigma)
    n_held = len(held)
    best: tuple[float, tuple[str, ...], Array, Array] | None = None
    # Under a floor above the channel's own noise, a residual within the floor is not
    # noise to explain term by term: any term would fit part of its structure.
    quiet = own < min_sigma and float(np.sqrt(np.mean(r[held] ** 2))) <= MAX_RATIO * sigma
    # Every subset from the four columns' Gram matrices: a few 4 x 4 solves per joint
    # instead of a least squares over the samples each.
    full = np.column_stack([cols[t] for t in TERMS])
    at, ah = full[train], full[held]
    g_train, b_train = at.T @ at, at.T @ r[train]
    g_held, b_held, rr_held = ah.T @ ah, ah.T @ r[held], float(r[held] @ r[held])
    for k in range(1 if quiet and only is None else len(TERMS) + 1):
        for subset in itertools.combinations(TERMS, k):
            if only is not None and subset != only:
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
            chi2 = rr_held - 2 * float(x @ b_held[idx]) + float(x @ g_held[np.ix_(idx, idx)] @ x)
            score = max(chi2, 0.0) / sigma**2 + k * math.log(max(n_held, 2))
            if best is None or score < best[0]:
                a = full[:, idx]
                best = (score, subset, x, a)
    assert best is not None
    score, subset, x, a = best
    terms: dict[str, tuple[float, float, float]] = {}
    if subset:
        rt = r[train] - a[train] @ x
        dof = max(len(train) - len(x), 1)
        red = max(1.0, float(rt @ rt) / dof / sigma**2)
        rho = residual_correlation(rt)
        cov = np.linalg.pinv(a[train].T @ a[train]) * sigma**2 * red * (1 + rho) / (1 - rho)
        half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
        for i, name in enumerate(subset):
            v = float(x[i]) + (1.0 if name == "torque_scale" else 0.0)
            terms[name] = (v, v - float(half[i]), v + float(half[i]))
    after = r[held] - (a[held] @ x if subset else 0.0)
    fit = JointTorqueFit(
        channel,
        terms,
        float(np.sqrt(np.mean(r[held] ** 2))),
        float(np.sqrt(np.mean(after**2))),
        sigma,
    )
    return fit, score


def diagnose_torques(
    t_s: Array,
    tau_measured_nm: Array,
    tau_model_nm: Array,
    qd_rad_s: Array,
    channels: list[str],
    held: NDArray[np.bool_],
    min_sigma_nm: float = 0.0,
    payload: PayloadModel | None = None,
) -> tuple[list[JointTorqueFit], PayloadFit | None]:
    """Fit each joint's torque terms, and a payload shared by all joints (module doc).

    Args:
        t_s: Sample times, s.
        tau_measured_nm: Measured torques (samples x joints).
        tau_model_nm: The model's torques at the same samples.
        qd_rad_s: Joint velocities at the same samples.
        channels: ``tau<j>_nm`` per column.
        held: The held-out samples.
        min_sigma_nm: The least noise floor of a channel, N m (a simulator's torques
            have no noise).
        payload: The motion's payload regressor, if a payload is a candidate.

    Returns:
        One fit per joint (after the payload, if one is found), and the payload.
    """
    train, held_idx = np.flatnonzero(~held), np.flatnonzero(held)
    cols = [_columns(tau_model_nm[:, j], qd_rad_s[:, j]) for j in range(len(channels))]
    r = tau_measured_nm - tau_model_nm

    def per_joint(
        res: Array, subsets: list[tuple[str, ...]] | None = None
    ) -> tuple[list[JointTorqueFit], float]:
        out = [
            _fit_joint(
                name, res[:, j], cols[j], train, held_idx, min_sigma_nm,
                None if subsets is None else subsets[j],
            )
            for j, name in enumerate(channels)
        ]  # fmt: skip
        return [f for f, _ in out], sum(score for _, score in out)

    fits, score = per_joint(r)
    if payload is None:
        return fits, None
    sigma = np.array([f.noise_floor_nm for f in fits])
    full = [np.column_stack([c[t] for t in TERMS]) for c in cols]
    rows = train[:: max(1, len(train) // PAYLOAD_ROWS)]
    mass, com = payload.fit(r, full, sigma, rows)
    if mass <= 0.0:
        return fits, None
    tau_p = mass * payload.unit_torque(com)
    with_payload, score_p = per_joint(r - tau_p)
    effect = np.sqrt(np.mean(tau_p[held_idx] ** 2, axis=0)) / sigma
    if score_p + 4 * math.log(max(len(held_idx), 2)) >= score or effect.max() < MIN_EFFECT:
        return fits, None
    chosen = [
        np.column_stack([cols[j][t] for t in f.terms]) if f.terms else np.zeros((len(r), 0))
        for j, f in enumerate(with_payload)
    ]
    found = payload.final(r, chosen, sigma, rows, mass, com)
    for _ in range(3):  # the joints' terms and the payload, to a fixed point
        fits, _ = per_joint(r - found.torque_nm)
        if [tuple(f.terms) for f in fits] == [tuple(f.terms) for f in with_payload]:
            break
        with_payload = fits
        chosen = [
            np.column_stack([cols[j][t] for t in f.terms]) if f.terms else np.zeros((len(r), 0))
            for j, f in enumerate(fits)
        ]
        com = np.array([c[0] for c in found.com_m])
        found = payload.final(r, chosen, sigma, rows, found.mass_kg[0], com)
    # "before" is the model alone, without the payload either
    before = np.sqrt(np.mean(r[held_idx] ** 2, axis=0))
    fits = [
        dataclasses.replace(f, heldout_rms_before_nm=float(b))
        for f, b in zip(fits, before, strict=True)
    ]
    return fits, found


@dataclass(frozen=True)
class TorqueReport:
    """The torque channels of one stream, diagnosed (:func:`torque_report`).

    Attributes:
        report: ``diagnosis.json``'s ``torques`` entry (``model``, ``channels``), None
            when the torques could not be diagnosed (``warning`` says why).
        fits: One fit per joint.
        unexplained: ``unexplained`` entries for the channels the terms do not explain.
        warning: Why the torques were not diagnosed, or None.
        payload: The payload found on the flange, or None.
    """

    report: dict[str, object] | None
    fits: list[JointTorqueFit]
    unexplained: list[dict[str, object]]
    warning: str | None = None
    payload: PayloadFit | None = None


def torque_report(
    t_s: Array,
    q_rad: Array,
    tau_nm: Array,
    names: list[str],
    held_of: Callable[[Array], NDArray[np.bool_]],
    arm: ArmModel | None,
    expected: tuple[Array, Array] | None = None,
    min_sigma_nm: float = 0.0,
) -> TorqueReport:
    """Diagnose measured joint torques against the model's (module doc).

    Args:
        t_s: Measured sample times, s.
        q_rad: Measured positions (samples x joints), rad.
        tau_nm: Measured torques at the same samples, N m.
        names: ``tau<j>_nm`` per joint.
        held_of: The held-out mask for a uniform grid of times (the position
            diagnosis's split).
        arm: The arm whose inverse dynamics is the model when ``expected`` is None.
        expected: ``(t_s, tau_nm)`` of expected torques, if the expected stream has
            them.
        min_sigma_nm: The least noise floor of a channel, N m.

    Returns:
        The fits and the report entries, or a warning when there is no model.
    """
    t, q, qd, qdd = motion(t_s, q_rad)
    tau = np.column_stack([np.interp(t, t_s, tau_nm[:, j]) for j in range(len(names))])
    if expected is not None:
        t_e, tau_e = expected
        model = np.column_stack([np.interp(t, t_e, tau_e[:, j]) for j in range(len(names))])
        source = "the expected stream's torques"
    elif arm is not None and arm.has_dynamics and arm.dof == len(names):
        model = np.array([arm.inverse_dynamics(q[k], qd[k], qdd[k]) for k in range(len(t))])
        source = f"inverse dynamics of {arm.config.name}'s identified inertias"
    else:
        return TorqueReport(
            None,
            [],
            [],
            f"{', '.join(names)}: no expected torques (the expected stream has none, and "
            "the robot model has no identified link inertias); not diagnosed",
        )
    pm = PayloadModel(arm, q, qd, qdd) if arm is not None and arm.dof == len(names) else None
    fits, payload = diagnose_torques(t, tau, model, qd, names, held_of(t), min_sigma_nm, pm)
    unexplained: list[dict[str, object]] = [
        {
            "channel": f.channel,
            "unit": "N m",
            "time_windows": [(float(t[0]), float(t[-1]))],
            "heldout_rms": f.heldout_rms_after_nm,
            "noise_floor_rms": f.noise_floor_nm,
            "evidence": f"held-out RMS {f.heldout_rms_after_nm / f.noise_floor_nm:.3g}x "
            "its noise floor after the torque terms: no candidate explains it",
        }
        for f in fits
        if f.heldout_rms_after_nm > MAX_RATIO * f.noise_floor_nm
    ]
    report: dict[str, object] = {"model": source, "channels": [f.as_json() for f in fits]}
    if payload is not None:
        report["payload"] = payload.as_json()
    return TorqueReport(report, fits, unexplained, payload=payload)
