"""Joint torque channels: what the measured torques say that the arm's rigid-body model
does not (friction, a torque sensor's offset and gain, a payload, the stream's latency).

The expected torque of each sample is the model's: the expected table's ``tau<j>_nm``
where it has them, else the inverse dynamics (Pinocchio's RNEA, the config's
identified link inertias) of the measured motion. The velocities and accelerations of
that motion come from a cubic Savitzky-Golay filter over ``SMOOTHING_S`` of the
positions resampled at their median step: a plain difference of 1 kHz positions makes
accelerations whose noise swamps the inertial torque.

Per joint, four linear terms (:mod:`diagnosis.torque_terms`: gain, zero, Coulomb and
viscous friction); for all joints at once, a payload on the flange
(:mod:`diagnosis.payload`) and a latency of the torque stream
(:mod:`diagnosis.torque_latency`), chosen as models of their own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from diagnosis.payload import PayloadFit, PayloadModel
from diagnosis.torque_latency import fit_latency, shifted
from diagnosis.torque_terms import MIN_EFFECT, TERMS, V_SMOOTH, JointTorqueFit, Selection
from diagnosis.unexplained import MAX_RATIO
from kinematics import ArmModel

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
#: Samples (training and held-out, every k-th) on which a payload is decided.
DECISION_SAMPLES = 6000


def motion(t_s: Array, q_rad: Array) -> tuple[Array, Array, Array, Array]:
    """``(t, q, qd, qdd)`` on a uniform grid at the positions' median step."""
    dt = float(np.median(np.diff(t_s)))
    t = np.arange(t_s[0], t_s[-1], dt)
    q = np.column_stack([np.interp(t, t_s, q_rad[:, j]) for j in range(q_rad.shape[1])])
    window = max(5, round(SMOOTHING_S / dt) | 1)  # odd, as the filter needs
    qd = savgol_filter(q, window, 3, deriv=1, delta=dt, axis=0)
    qdd = savgol_filter(q, window, 3, deriv=2, delta=dt, axis=0)
    return t, q, qd, qdd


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
    sel = Selection(channels, train=np.flatnonzero(~held), held=np.flatnonzero(held),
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
    sel: Selection,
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


def _payload(
    sel: Selection,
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
