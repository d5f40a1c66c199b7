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
from diagnosis.torque_latency import fit_latency, shifted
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
#: Samples (training and held-out, every k-th) on which a payload is decided.
DECISION_SAMPLES = 6000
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


def diagnose_torques(
    t_s: Array,
    tau_measured_nm: Array,
    tau_model_nm: Array,
    qd_rad_s: Array,
    channels: list[str],
    held: NDArray[np.bool_],
    min_sigma_nm: float = 0.0,
    payload: PayloadModel | None = None,
) -> tuple[list[JointTorqueFit], PayloadFit | None, tuple[float, float, float] | None]:
    """Fit each joint's torque terms, and a payload and a latency shared by all joints
    (module doc): the payload first, then the latency of the model side (the model's
    torques with the payload's), each kept when it beats the model without it.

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
        One fit per joint (after the payload and the latency, where found), the
        payload, and the latency ``(value, low, high)`` in s.
    """
    sel = _Selection(channels, train=np.flatnonzero(~held), held=np.flatnonzero(held),
                     min_sigma_nm=min_sigma_nm)  # fmt: skip
    cols = sel.columns(tau_model_nm, qd_rad_s)
    r = tau_measured_nm - tau_model_nm
    fits, score = sel.fit(r, cols)
    sigma = np.array([f.noise_floor_nm for f in fits])
    # The shared candidates as models of their own, the best by held-out score plus
    # their parameters' cost: none, the payload, the latency, or both (each of the
    # two can take part of the other's torques when it is fitted alone).
    best: tuple[float, list[JointTorqueFit], PayloadFit | None, _Latency | None] = (
        score,
        fits,
        None,
        None,
    )
    with_payload = _payload(sel, payload, r, cols, sigma) if payload is not None else None
    if with_payload is not None:
        fits_p, score_p, found = with_payload
        best = min(best, (score_p + 4 * sel.penalty, fits_p, found, None), key=lambda b: b[0])
    late = _latency(sel, t_s, tau_measured_nm, tau_model_nm, qd_rad_s, sigma, None)
    if late is not None:
        best = min(best, (late.score + sel.penalty, late.fits, None, late), key=lambda b: b[0])
    if with_payload is not None and late is not None and payload is not None:
        both = _latency(sel, t_s, tau_measured_nm, tau_model_nm, qd_rad_s, sigma, found)
        if both is not None:
            # the payload refitted on the delayed motion, the joints' terms kept
            delayed = payload.delayed(t_s, both.value_s[0])
            r_d = tau_measured_nm - both.model_nm
            found_d = delayed.final(r_d, sel.chosen(both.cols, both.fits), sigma, sel.rows,
                                    found.mass_kg[0], found.com())  # fmt: skip
            fits_d, score_d = sel.fit(r_d - found_d.torque_nm, both.cols,
                                      [tuple(f.terms) for f in both.fits])  # fmt: skip
            best = min(best, (score_d + 5 * sel.penalty, fits_d, found_d, both), key=lambda b: b[0])
    _, fits, found_best, late_best = best
    # "before" is the model alone, without the payload or the latency either
    before = np.sqrt(np.mean(r[sel.held] ** 2, axis=0))
    fits = [
        dataclasses.replace(f, heldout_rms_before_nm=float(b))
        for f, b in zip(fits, before, strict=True)
    ]
    return fits, found_best, None if late_best is None else late_best.value_s


@dataclass(frozen=True)
class _Latency:
    """A torque latency fitted, and the joints' fits on the delayed model side."""

    value_s: tuple[float, float, float]
    fits: list[JointTorqueFit]
    score: float
    model_nm: Array
    cols: list[dict[str, Array]]


def _latency(
    sel: _Selection,
    t_s: Array,
    tau_measured_nm: Array,
    tau_model_nm: Array,
    qd_rad_s: Array,
    sigma: Array,
    payload: PayloadFit | None,
) -> _Latency | None:
    """The latency of the model side (the model's torques, with ``payload``'s), if it
    moves that side by ``MIN_EFFECT`` of some joint's floor."""
    side = tau_model_nm + (payload.torque_nm if payload is not None else 0.0)
    value = fit_latency(
        t_s,
        tau_measured_nm,
        side,
        qd_rad_s,
        lambda m, v: [np.column_stack([c[t] for t in TERMS]) for c in sel.columns(m, v)],
        sigma,
        sel.train,
    )
    side_d = shifted(t_s, side, value[0])
    moved = np.sqrt(np.mean((side_d - side)[sel.held] ** 2, axis=0)) / sigma
    if moved.max() < MIN_EFFECT:
        return None
    model_d = shifted(t_s, tau_model_nm, value[0])
    cols_d = sel.columns(model_d, shifted(t_s, qd_rad_s, value[0]))
    fits, score = sel.fit(tau_measured_nm - side_d, cols_d)
    return _Latency(value, fits, score, model_d, cols_d)


@dataclass(frozen=True)
class _Selection:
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
        return [_columns(model[:, j], qd[:, j]) for j in range(len(self.channels))]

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
            _fit_joint(
                name, res[:, j], cols[j], self.train, self.held, self.min_sigma_nm,
                None if subsets is None else subsets[j],
                None if sigma is None else float(sigma[j]),
            )
            for j, name in enumerate(self.channels)
        ]  # fmt: skip
        return [f for f, _ in out], sum(score for _, score in out)

    def decimated(self, samples: int) -> _Selection:
        """The same split on about ``samples`` of its samples (every k-th)."""
        k = max(1, (len(self.train) + len(self.held)) // samples)
        return _Selection(self.channels, self.train[::k], self.held[::k], self.min_sigma_nm)


def _payload(
    sel: _Selection,
    payload: PayloadModel,
    r: Array,
    cols: list[dict[str, Array]],
    sigma: Array,
) -> tuple[list[JointTorqueFit], float, PayloadFit] | None:
    """The payload, with the joints' terms refitted under it, if it beats the joints
    alone by more than its four parameters' cost and moves some joint by
    ``MIN_EFFECT`` of its floor. The decision is taken on ``DECISION_SAMPLES`` of the
    samples, with and without it alike, so a recording without a payload costs the
    regressor of those only."""
    dec = sel.decimated(DECISION_SAMPLES)
    full = [np.column_stack([c[t] for t in TERMS]) for c in cols]
    mass, com = payload.fit(r, full, sigma, dec.rows)
    if mass <= 0.0:
        return None
    idx = np.sort(np.concatenate([dec.train, dec.held]))
    tau_p = np.zeros_like(r)
    tau_p[idx] = mass * payload.unit_torque(com, idx)
    _, score_0 = dec.fit(r, cols, sigma=sigma)
    fits, score_p = dec.fit(r - tau_p, cols, sigma=sigma)
    effect = np.sqrt(np.mean(tau_p[dec.held] ** 2, axis=0)) / sigma
    if score_p + 4 * dec.penalty >= score_0 or effect.max() < MIN_EFFECT:
        return None
    fits, _ = sel.fit(r - mass * payload.unit_torque(com), cols)
    found = payload.final(r, sel.chosen(cols, fits), sigma, sel.rows, mass, com)
    for _ in range(3):  # the joints' terms and the payload, to a fixed point
        refit, score_p = sel.fit(r - found.torque_nm, cols)
        same = [tuple(f.terms) for f in refit] == [tuple(f.terms) for f in fits]
        fits = refit
        if same:
            break
        found = payload.final(r, sel.chosen(cols, fits), sigma, sel.rows, found.mass_kg[0],
                              found.com())  # fmt: skip
    return fits, score_p, found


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
        latency_s: The torque stream's latency found ``(value, low, high)``, s, or None.
    """

    report: dict[str, object] | None
    fits: list[JointTorqueFit]
    unexplained: list[dict[str, object]]
    warning: str | None = None
    payload: PayloadFit | None = None
    latency_s: tuple[float, float, float] | None = None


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
    fits, payload, latency = diagnose_torques(
        t, tau, model, qd, names, held_of(t), min_sigma_nm, pm
    )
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
    if latency is not None:
        report["latency_s"] = {"value": latency[0], "ci": [latency[1], latency[2]]}
    return TorqueReport(report, fits, unexplained, payload=payload, latency_s=latency)
