"""``braking_delay``: the robot stops later, or brakes more gently, than the
configured controller (``[services.sim.controller] reaction_s``,
``brake_decel_factor``).

It shows only around protective stops, so it is assessed only when the recording
has them (a ``stop`` in the override stream the simulator follows). The candidate
changes the commanded trajectory itself, so it is fitted by re-simulating the
recording with the controller's reaction time lengthened by ``braking_delay_s``
and its braking deceleration scaled by ``brake_decel_ratio``, minimising the joint
residual's chi-square over the training samples of the stop windows (from each
stop request until 1.5 s after it, or the resume). The controller reacts at its
steps, so the chi-square is flat in the delay between two steps: a lattice of
delays one joint-state period apart up to 0.25 s (then half a period beside the
best two) with the ratio fitted for each by a bounded search; delays acting at the same step
are one and the middle of them is reported. The held-out samples of the stop
windows score it, with BIC's penalty for its two parameters. Intervals: the
delays and ratios whose chi-square is within 3.84 (times its reduced value) of
the best. Each trial re-simulates only the controller, from a copy of the
simulator taken just before the first stop (:class:`diagnosis.resim.JointRunner`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from diagnosis.locate import noise_floor
from diagnosis.recording import RecordedStreams, Series
from diagnosis.resim import JointRunner
from sim.scene import SimSettings

__all__ = ["BrakingFit", "at_times", "braking_settings", "fit_braking", "stop_windows"]

Array = NDArray[np.float64]
ACCEPT = 10.0
HELD_BLOCKS = (2, 5, 8)
MIN_SIGMA = 2e-5  # rad, as the joint channels of the MCAP mode (mcap_mode.MIN_JOINT_SIGMA)


def stop_windows(
    settings: SimSettings, rec: RecordedStreams, after_s: float = 1.5
) -> list[tuple[int, int]]:
    """(start, end) ns of each protective stop in the recorded override stream."""
    items = rec.overrides.get(settings.override_stream, [])
    out: list[tuple[int, int]] = []
    stop_at: int | None = None
    for t, m in items:
        if m.stop and stop_at is None:
            stop_at = t
        elif not m.stop and stop_at is not None:
            out.append((stop_at, min(t, stop_at + int(after_s * 1e9))))
            stop_at = None
    if stop_at is not None:
        out.append((stop_at, stop_at + int(after_s * 1e9)))
    return out


def braking_settings(settings: SimSettings, delay_s: float, ratio: float) -> SimSettings:
    """``settings`` whose controller reacts ``delay_s`` later and brakes ``ratio`` as hard."""
    c = settings.controller
    ctrl = msgspec.structs.replace(
        c,
        reaction_s=max(0.0, c.reaction_s + delay_s),
        brake_decel_factor=c.brake_decel_factor * ratio,
    )
    return msgspec.structs.replace(settings, controller=ctrl)


@dataclass
class BrakingFit:
    """The fitted braking effect."""

    delay_s: float
    ratio: float
    ci: dict[str, tuple[float, float]]
    chi2_held_before: float
    chi2_held_after: float
    n_held: int
    rms_before: float
    rms_after: float
    heldout_rms_before: float
    heldout_rms_after: float
    noise_floor_rms: float
    windows_s: list[tuple[float, float]]
    expected: Series
    baseline: Series

    @property
    def gain(self) -> float:
        """Held-out chi-square gain minus BIC's penalty for two parameters."""
        return self.chi2_held_before - self.chi2_held_after - 2 * math.log(max(self.n_held, 2))

    @property
    def distinct(self) -> bool:
        """An interval excludes "as configured" (no delay, ratio 1)."""
        lo, hi = self.ci["braking_delay_s"]
        lo2, hi2 = self.ci["brake_decel_ratio"]
        return lo > 0 or hi < 0 or lo2 > 1 or hi2 < 1


def at_times(exp: Series, t_ns: NDArray[np.int64]) -> Array:
    tt = (exp.t_ns - exp.t_ns[0]) / 1e9
    tm = (t_ns - exp.t_ns[0]) / 1e9
    return np.column_stack(
        [np.interp(tm, tt, exp.values[:, j]) for j in range(exp.values.shape[1])]
    )


def fit_braking(
    settings: SimSettings,
    config_dir: Path,
    rec: RecordedStreams,
    origin_ns: int,
    end_ns: int,
    baseline: Series,
) -> BrakingFit | None:
    """Fit the braking effect on the recorded joint states (None without stops)."""
    meas = rec.joints
    wins = stop_windows(settings, rec)
    if meas is None or not wins or len(baseline) < 10:
        return None
    last = min(end_ns, max(b for _, b in wins))  # nothing after the last stop is scored
    t = meas.t_ns
    inside = np.zeros(len(t), dtype=bool)
    for a, b in wins:
        inside |= (t >= a) & (t <= b)
    inside &= (t >= baseline.t_ns[0]) & (t <= baseline.t_ns[-1])
    if inside.sum() < 20:
        return None
    blk = np.floor((t - t[0]) / max((t[-1] - t[0]) / 20.0, 5e8)).astype(np.int64) % 10
    held = inside & np.isin(blk, HELD_BLOCKS)
    train = inside & ~held
    r0 = meas.values - at_times(baseline, t)
    sigma = np.maximum(noise_floor(r0), MIN_SIGMA)
    cache: dict[tuple[float, float], Series] = {}
    falls = [
        tt for tt, m in rec.overrides.get(settings.override_stream, []) if m.scale < 1.0 or m.stop
    ]
    runner = JointRunner(settings, config_dir, rec, origin_ns, last, min(falls))

    def expected(delay: float, ratio: float) -> Series:
        key = (round(delay, 6), round(ratio, 6))
        if key not in cache:
            cache[key] = runner.run(braking_settings(settings, delay, ratio).controller)
        return cache[key]

    def chi2(delay: float, ratio: float, sel: NDArray[np.bool_]) -> float:
        r = (meas.values[sel] - at_times(expected(delay, ratio), t[sel])) / sigma
        return float(np.sum(r * r))

    # The reaction acts at the controller's steps, so the chi-square is flat in the
    # delay between steps: a lattice of delays, and for each the braking ratio by a
    # bounded search (it acts continuously).
    period = 1.0 / settings.joint_state_rate_hz

    def best_ratio(delay: float, iterations: int) -> tuple[float, float]:
        res = minimize_scalar(
            lambda lq: chi2(delay, math.exp(lq), train),
            bounds=(math.log(0.3), math.log(2.0)),
            method="bounded",
            options={"xatol": 3e-3, "maxiter": iterations},
        )
        return math.exp(float(res.x)), float(res.fun)

    # the profile over a lattice of delays one step apart (each with its best ratio),
    # then half a step beside the best two
    prof: dict[float, tuple[float, float]] = {0.0: (1.0, chi2(0.0, 1.0, train))}
    for dl in np.arange(0.0, 0.25 + 1e-9, period):
        key = round(float(dl), 9)
        got = best_ratio(key, 7)
        if key not in prof or got[1] < prof[key][1]:
            prof[key] = got
    for d0 in sorted(prof, key=lambda k: prof[k][1])[:2]:
        for dl in (d0 - period / 2, d0, d0 + period / 2):
            key = round(float(dl), 9)
            if key < 0:
                continue
            got = best_ratio(key, 12)
            if key not in prof or got[1] < prof[key][1]:
                prof[key] = got
    d = min(prof, key=lambda k: prof[k][1])
    q, f_best = prof[d]
    n_train = int(train.sum()) * meas.values.shape[1]
    red = max(1.0, f_best / max(n_train - 2, 1))
    near = [k for k, (_, f) in prof.items() if f - f_best <= 3.84 * red]
    # delays that act at the same controller step are one: report the middle of the
    # best ones that are (nearly) as good as the best
    same = [k for k, (_, f) in prof.items() if f - f_best <= max(1e-9 * f_best, 1e-6)]
    d = 0.5 * (min(same) + max(same))
    q = prof[min(same, key=lambda k: prof[k][1])][0]
    polish = minimize_scalar(  # the ratio to the data's precision at the chosen delay
        lambda r: chi2(d, r, train),
        bounds=(0.98 * q, 1.02 * q),
        method="bounded",
        options={"xatol": 1e-6 * q, "maxiter": 30},
    )
    if float(polish.fun) < chi2(d, q, train):
        q, f_best = float(polish.x), min(f_best, float(polish.fun))
    ci = {
        "braking_delay_s": (min(near) - period / 2, max(near) + period / 2),
        "brake_decel_ratio": _ratio_interval(lambda r: chi2(d, r, train), q, f_best, red),
    }
    exp_fit = expected(d, q)
    n_held = int(held.sum()) * meas.values.shape[1]

    def rms(e: Series, sel: NDArray[np.bool_]) -> float:
        r = meas.values[sel] - at_times(e, t[sel])
        return float(np.sqrt(np.mean(r * r))) if sel.any() else 0.0

    t0 = baseline.t_ns[0]
    return BrakingFit(
        d,
        q,
        ci,
        chi2(0.0, 1.0, held),
        chi2(d, q, held),
        n_held,
        rms(baseline, inside),
        rms(exp_fit, inside),
        rms(baseline, held),
        rms(exp_fit, held),
        float(np.sqrt(np.mean(sigma**2))),
        [((a - t0) / 1e9, (b - t0) / 1e9) for a, b in wins],
        exp_fit,
        baseline,
    )


def _ratio_interval(f: object, q: float, f_best: float, red: float) -> tuple[float, float]:
    """Where the chi-square ``f`` of the ratio rises 3.84 (times the reduced
    chi-square) above its best, stepping out from ``q``."""
    assert callable(f)
    out = []
    for sign in (-1.0, 1.0):
        step, v = 0.002 * q, q
        for _ in range(40):
            v = q + sign * step
            if v <= 0 or f(v) - f_best > 3.84 * red:
                break
            step *= 1.6
        out.append(v)
    return out[0], out[1]
