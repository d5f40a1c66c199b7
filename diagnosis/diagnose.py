"""The diagnosis of one pair of joint streams: locate, name, fit, score on held-out.

The held-out part is every third or so block of the run (blocks of 1/20 of it,
indices 2, 5 and 8 of every ten: 30 % of the samples, spread over the whole run),
so an effect present in only part of the run is seen by both parts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from diagnosis.channels import ChannelCheck, check_channel
from diagnosis.effects import EFFECTS, Active, Index, make_context, predict
from diagnosis.fit import ACCEPT, Data, SetFit, Step, consistent_with_noise, select
from diagnosis.locate import (
    channel_stats,
    elevated_segment,
    flagged_windows,
    noise_floor,
    regions,
)
from diagnosis.table import JointTable, common_channels
from diagnosis.torque import torque_report
from diagnosis.unexplained import unexplained_channels, verdict

if TYPE_CHECKING:
    from kinematics.model import ArmModel

__all__ = ["CANDIDATES", "Diagnosis", "diagnose_arrays", "diagnose_tables", "heldout_mask"]

Array = NDArray[np.float64]

CANDIDATES = ["latency", "clock_drift", "servo_lag", "backlash", "gravity_sag", "joint_offset"]
HELD_BLOCKS = (2, 5, 8)
FIT_RESIDUALS = 12000  # training residuals the least squares uses (all held-out ones score)


@dataclass
class Diagnosis:
    """The result: the report dict (``diagnosis.json``) and what the plots need.

    ``data.sigma`` is what the fit weighs each channel by (infinite for a channel not
    fitted: one stream frozen); ``noise_sigma`` is each channel's noise floor.
    """

    report: dict[str, object]
    channels: list[str]
    data: Data
    final: SetFit
    steps: list[Step]
    warnings: list[str] = field(default_factory=list)
    noise_sigma: Array = field(default_factory=lambda: np.zeros(0))
    checks: list[ChannelCheck] = field(default_factory=list)

    def residual(self, effects: list[Active]) -> Array:
        """Measured minus predicted at every sample."""
        idx = np.arange(len(self.data.ctx.t))
        out: Array = self.data.measured - predict(self.data.ctx, effects, idx)
        return out


def heldout_mask(t: Array) -> NDArray[np.bool_]:
    """The held-out samples of times ``t`` (s): blocks ``HELD_BLOCKS`` of every ten of
    a twentieth of the span (at least 0.5 s)."""
    block = max((t[-1] - t[0]) / 20.0, 0.5)
    b = np.floor((t - t[0]) / block).astype(np.int64) % 10
    return np.isin(b, HELD_BLOCKS)


def _split(t: Array) -> tuple[Index, Index]:
    held = heldout_mask(t)
    return np.flatnonzero(~held), np.flatnonzero(held)


def _rms(x: Array) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def diagnose_tables(
    expected: JointTable,
    measured: JointTable,
    gravity_fn: Callable[[Array], Array] | None = None,
    arm: ArmModel | None = None,
) -> Diagnosis:
    """Diagnose ``measured`` against ``expected`` (joint channels; tool channels are
    located but effects are fitted on the joints when there are any), and the measured
    torque channels against the model's (:mod:`diagnosis.torque`: the expected
    table's, or the inverse dynamics of ``arm`` when it has identified inertias)."""
    channels, warnings = common_channels(expected, measured)
    warnings = [*expected.warnings, *measured.warnings, *warnings]
    joints = [c for c in channels if c.startswith("q")]
    fit_channels = joints or channels
    if not joints:
        gravity_fn = None
    e = np.column_stack([expected.column(c) for c in fit_channels])
    m = np.column_stack([measured.column(c) for c in fit_channels])
    diag = diagnose_arrays(
        expected.t_s, e, measured.t_s, m, fit_channels, gravity_fn if joints else None, warnings
    )
    if measured.torque_names:
        _torques(diag, expected, measured, arm)
    return diag


def _torques(
    diag: Diagnosis, expected: JointTable, measured: JointTable, arm: ArmModel | None
) -> None:
    """Add the torque channels' fits to ``diag``'s report (``torques``), their
    unexplained channels, and the verdict that follows."""
    names = measured.torque_names
    joints = measured.joint_names
    if len(joints) != len(names):
        diag.warnings.append(
            f"torque channels {names} need the measured positions of the same joints "
            f"(found {joints}); not diagnosed"
        )
        return
    exp = None
    if all(c in expected.names for c in names):
        exp = (expected.t_s, np.column_stack([expected.column(c) for c in names]))
    tr = torque_report(
        measured.t_s,
        np.column_stack([measured.column(c) for c in joints]),
        np.column_stack([measured.column(c) for c in names]),
        names,
        heldout_mask,
        arm,
        exp,
    )
    if tr.report is None:
        diag.warnings.append(f"{tr.warning} (--robot gives a model with link inertias)")
        return
    report = diag.report
    report["torques"] = tr.report
    unexplained = [*report["unexplained"], *tr.unexplained]  # type: ignore[misc]
    named = [*report["findings"], *(f for f in tr.fits if f.terms)]  # type: ignore[misc]
    if tr.payload is not None:
        named.append(tr.payload)
    if tr.latency_s is not None:
        named.append(tr.latency_s)
    report["unexplained"] = unexplained
    report["verdict"] = verdict(named, report["ambiguous"], unexplained)  # type: ignore[arg-type]


def diagnose_arrays(
    t_exp: Array,
    q_exp: Array,
    t_meas: Array,
    q_meas: Array,
    channels: list[str],
    gravity_fn: Callable[[Array], Array] | None = None,
    warnings: list[str] | None = None,
    min_sigma: float = 0.0,
    interpolation: str = "cubic",
) -> Diagnosis:
    """The diagnosis of arrays (samples x channels) on their own time bases.

    ``min_sigma`` is the least noise floor a channel is given (a simulator's encoders
    have none; their resolution is the floor a real one would have); a quantised
    channel's floor is never below its rounding noise (:mod:`diagnosis.channels`), and
    a channel one of whose streams stands still while the other moves is not fitted
    (it is reported unexplained). ``interpolation`` reads the expected stream between
    its samples (see :func:`diagnosis.effects.make_context`)."""
    warnings = list(warnings or [])
    inside = (t_meas >= t_exp[0]) & (t_meas <= t_exp[-1])
    if inside.sum() < 50:
        raise ValueError("the measured and expected streams overlap in fewer than 50 samples")
    if (~inside).any():
        warnings.append(f"{int((~inside).sum())} measured samples outside the expected time span")
    t, m = t_meas[inside], q_meas[inside]
    ctx = make_context(t_exp, q_exp, t, gravity_fn, interpolation)
    if gravity_fn is None:
        warnings.append("gravity_sag not assessable: no --robot given (needs the arm model)")
    every = np.arange(len(t))
    r0 = m - predict(ctx, [], every)
    overlap = (t_exp >= t[0]) & (t_exp <= t[-1])
    e_span = q_exp[overlap] if overlap.sum() >= 3 else q_exp
    checks = [check_channel(c, e_span[:, j], m[:, j]) for j, c in enumerate(channels)]
    quantisation = np.array([c.quantisation_sigma for c in checks])
    sigma = np.maximum(np.maximum(noise_floor(r0, quantisation), quantisation), min_sigma)
    for c in checks:
        if c.quantised:
            warnings.append(
                f"{c.name}: quantised (expected step {c.unit.format(c.expected_step)}, "
                f"measured {c.unit.format(c.measured_step)}); noise floor at least "
                f"{c.unit.format(c.quantisation_sigma)}"
            )
        if not c.comparable and not c.agrees:
            warnings.append(f"{c.name}: {c.describe()}; not fitted")
    # A channel not fitted weighs nothing: its residual is not the effects' to explain.
    fit_sigma = np.where([c.comparable for c in checks], sigma, np.inf)
    train, held = _split(t)
    n_fit = max(500, FIT_RESIDUALS // m.shape[1])
    if len(train) > n_fit:  # fitting cost: evenly spread training samples suffice
        train = train[np.linspace(0, len(train) - 1, n_fit).astype(np.int64)]
    data = Data(ctx, m, fit_sigma, train, held)
    z0 = r0 / fit_sigma
    seg = elevated_segment(t, z0)
    window = None
    if (
        seg is not None
        and seg.gain > 50
        and seg.end_s - seg.start_s < 0.85 * (t[-1] - t[0])
        and seg.outside < 1.5
        and seg.inside > 2.0 * seg.outside
    ):
        window = (seg.start_s, seg.end_s)
    # One BLAS thread: the fits multiply tall, thin matrices (thousands of residuals x a
    # few parameters), where BLAS threads cost more than they save on a loaded machine.
    with threadpool_limits(limits=1, user_api="blas"):
        final, steps = select(data, CANDIDATES, window)
    locate: dict[str, object] = {
        "channels": [
            s.__dict__ | {"consistent": s.consistent} for s in channel_stats(channels, r0, sigma)
        ],
        "time_windows": flagged_windows(t, z0),
        "segment": None if seg is None else seg.__dict__,
        "regions": regions(channels, z0, ctx.velocity, m),
        "noise_floor_method": "1.4826 MAD of residual second differences / sqrt(6), per "
        "channel, at least the quantisation noise step / sqrt(12)",
    }
    for entry, c in zip(locate["channels"], checks, strict=True):  # type: ignore[call-overload]
        entry |= {"unit": c.unit.si, "quantised": c.quantised, "fitted": c.comparable}
    diag = Diagnosis({}, channels, data, final, steps, warnings, sigma, checks)
    diag.report = _report(diag, locate, window)
    return diag


def _finding(diag: Diagnosis, step: Step, n: int) -> dict[str, object]:
    data, names = diag.data, diag.channels
    before = diag.residual(step.before.effects)
    after = diag.residual(step.fit.effects)
    gain = step.before.held_per_channel - step.fit.held_per_channel
    chans = [names[j] for j in range(n) if gain[j] > ACCEPT] or [names[int(np.argmax(gain))]]
    cj = [names.index(c) for c in chans]
    active = next(a for a in step.fit.effects if a.name == step.chosen)
    spec = EFFECTS[step.chosen]
    params: dict[str, object] = {}
    ci: dict[str, object] = {}
    final_active = next((a for a in diag.final.effects if a.name == step.chosen), active)
    lo_hi = diag.final.ci.get(step.chosen, step.fit.ci.get(step.chosen, []))
    k = 0
    for p in spec.params:
        # A sparse per-joint effect fitted tied is one value, reported as such.
        one = not p.per_joint or (p.sparse and final_active.tied)
        if one:
            params[p.name] = float(final_active.x[k])
            ci[p.name] = list(lo_hi[k])
        else:
            params[p.name] = {names[j]: float(final_active.x[k + j]) for j in range(n)}
            ci[p.name] = {names[j]: list(lo_hi[k + j]) for j in range(n)}
        k += n if p.per_joint else 1
    when_added: dict[str, object] = {}
    k = 0
    for p in spec.params:
        size = n if p.per_joint else 1
        vals = active.x[k : k + size]
        one = not p.per_joint or (p.sparse and active.tied)
        when_added[p.name] = float(vals[0]) if one else {names[j]: float(vals[j]) for j in range(n)}
        k += size
    zb, za = before / data.sigma, after / data.sigma
    dz = np.sum(zb[:, cj] ** 2 - za[:, cj] ** 2, axis=1, keepdims=True)
    windows = flagged_windows(data.ctx.t, np.sqrt(np.maximum(dz, 0.0) / len(cj)))
    where: dict[str, object] = {"time_windows": windows}
    if active.window is not None:
        where["effect_window_s"] = list(active.window)
    if spec.exposed_by == "velocity":
        v = data.ctx.velocity[:, cj]
        where["region"] = {
            "moving_positive_rms_before": _rms(before[:, cj][v > 0]),
            "moving_negative_rms_before": _rms(before[:, cj][v < 0]),
        }
    elif spec.exposed_by == "gravity_torque" and data.ctx.gravity is not None:
        where["region"] = {"sag_joints": [f"q{j + 1}_rad" for j in data.ctx.sag_joints]}
    noise = float(np.sqrt(np.mean(diag.noise_sigma[cj] ** 2)))
    runner = _runner_up(step)
    ev = (
        f"held-out chi^2 {step.before.chi2_held:.4g} -> {step.fit.chi2_held:.4g} "
        f"({step.fit.n_params - step.before.n_params} parameter(s)); "
        + (
            f"the best other candidate scored {runner:.4g} worse"
            if math.isfinite(runner)
            else "no other candidate had a parameter distinguishable from off"
        )
    )
    held_at_zero = final_active.joints is not None and not final_active.tied
    return {
        "effect": step.chosen,
        "channels": chans,
        "joints": [names[j] for j in (final_active.joints if held_at_zero else range(n))],  # type: ignore[union-attr]
        "tied": bool(final_active.tied),
        "where": where,
        "parameters": params,
        "parameter_ci": ci,
        "parameters_when_selected": when_added,
        "rms_before": _rms(before[:, cj]),
        "rms_after": _rms(after[:, cj]),
        "heldout_rms_before": _rms(before[data.held][:, cj]),
        "heldout_rms_after": _rms(after[data.held][:, cj]),
        "noise_floor_rms": noise,
        "evidence": ev,
    }


def _runner_up(step: Step) -> float:
    others = [f.score for k, f in step.candidates.items() if k.split("@")[0] != step.chosen]
    return (min(others) - step.fit.score) if others else math.inf


def _report(diag: Diagnosis, locate: dict[str, object], window: object) -> dict[str, object]:
    n = len(diag.channels)
    findings, ambiguous = [], []
    for step in diag.steps:
        f = _finding(diag, step, n)
        if step.ambiguous_with:
            fits = {step.chosen: f}
            for other in step.ambiguous_with:
                alt = step.candidates.get(other) or step.candidates.get(f"{other}@window")
                if alt is None:
                    continue
                alt_step = Step(other, alt, step.before, step.candidates, [])
                g = _finding(diag, alt_step, n)
                fits[other] = g
            spread = max(
                abs(f.score - step.fit.score)
                for k, f in step.candidates.items()
                if k.split("@")[0] in fits
            )
            ambiguous.append(
                {
                    "effects": sorted(fits),
                    "fits": fits,
                    "evidence": f"held-out scores within {spread:.3g} (chi^2 units): "
                    "this data cannot tell them apart",
                }
            )
        else:
            findings.append(f)
    held_n = len(diag.data.held) * n
    final_after = diag.residual(diag.final.effects)
    sigma = diag.noise_sigma
    unexplained = unexplained_channels(
        diag.checks, diag.data.ctx.t, final_after, diag.data.held, sigma
    )
    return {
        "verdict": verdict(findings, ambiguous, unexplained),
        "findings": findings,
        "ambiguous": ambiguous,
        "unexplained": unexplained,
        "channels": diag.channels,
        "units": {c.name: c.unit.si for c in diag.checks},
        "quantised": {
            c.name: {
                "expected_step": c.expected_step,
                "measured_step": c.measured_step,
                "noise_sigma": c.quantisation_sigma,
            }
            for c in diag.checks
            if c.quantised
        },
        "samples": len(diag.data.ctx.t),
        "heldout_fraction": len(diag.data.held) / len(diag.data.ctx.t),
        "heldout_consistent_with_noise": consistent_with_noise(diag.final, held_n),
        "heldout_rms_final": _rms(final_after[diag.data.held]),
        "heldout_rms_per_channel": {
            c: _rms(final_after[diag.data.held, j]) for j, c in enumerate(diag.channels)
        },
        "noise_floor_rms": float(np.sqrt(np.mean(sigma**2))),
        "noise_floor_per_channel": dict(zip(diag.channels, map(float, sigma), strict=True)),
        "window_candidate_s": window,
        "locate": locate,
        "warnings": diag.warnings,
    }
