"""Candidate joint effects as parameterised models applied to the expected stream.

The expected joints are resampled on a uniform grid (``Context``), then each active
effect is applied in the physical order the simulator uses: servo lag (first-order
motor lag, in continuous time), backlash (play operator), gravity
sag (deflection = -compliance x gravity torque on the sagging joints), then the
measurement: the stream's clock (``latency``: constant delay, ``clock_drift``: a
delay growing linearly from the first sample) and the encoders' zero error
(``joint_offset``). An effect may be limited to a time window (present only in
part of the run); outside it the prediction is the one without that effect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import lfilter

from kinematics.jit import njit

__all__ = [
    "EFFECTS",
    "Active",
    "Context",
    "EffectSpec",
    "Index",
    "ParamSpec",
    "make_context",
    "predict",
]

Array = NDArray[np.float64]
Index = NDArray[Any]  # sample indices


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (with its unit), bounds, scale and starting values.

    ``per_joint``: one value per joint channel. ``sparse`` (with ``per_joint``): the
    fit also tries one value tied over every joint, and the joints whose value it
    cannot tell from 0 held at 0, and keeps what scores best (:mod:`diagnosis.fit`).
    """

    name: str
    lo: float
    hi: float
    scale: float
    starts: tuple[float, ...]
    per_joint: bool = False
    sparse: bool = False


@dataclass(frozen=True)
class EffectSpec:
    """A candidate effect: its parameters and the variable that exposes it."""

    name: str
    params: tuple[ParamSpec, ...]
    exposed_by: str  # "velocity" | "time" | "gravity_torque"
    needs_gravity: bool = False
    description: str = ""

    def size(self, n_joints: int) -> int:
        """Number of scalar parameters for ``n_joints`` channels."""
        return sum(n_joints if p.per_joint else 1 for p in self.params)


EFFECTS: dict[str, EffectSpec] = {
    e.name: e
    for e in (
        EffectSpec(
            "latency",
            (ParamSpec("latency_s", -0.2, 0.5, 0.01, (0.001, 0.01, 0.05)),),
            "velocity",
            description="the measured stream is the physical one delayed by a constant",
        ),
        EffectSpec(
            "clock_drift",
            (ParamSpec("drift_ppm", -2e4, 2e4, 100.0, (50.0, 500.0, -500.0)),),
            "time",
            description="delay growing linearly with time (the two clocks run at different rates)",
        ),
        EffectSpec(
            "servo_lag",
            (
                ParamSpec(
                    "servo_lag_s", 0.0, 0.5, 0.01, (0.002, 0.01, 0.05), per_joint=True, sparse=True
                ),
            ),
            "velocity",
            description="first-order tracking lag of the joints behind the command",
        ),
        EffectSpec(
            "backlash",
            (
                ParamSpec(
                    "backlash_rad", 0.0, 0.1, 1e-3, (2e-4, 2e-3, 1e-2), per_joint=True, sparse=True
                ),
            ),
            "velocity",
            description="dead band on direction reversal: the link trails the motor by half of it",
        ),
        EffectSpec(
            "gravity_sag",
            (
                ParamSpec(
                    "gravity_compliance_rad_per_nm",
                    0.0,
                    0.05,
                    1e-4,
                    (1e-5, 1e-4, 1e-3),
                    per_joint=True,
                    sparse=True,
                ),
            ),
            "gravity_torque",
            needs_gravity=True,
            description="joint deflection proportional to the gravity torque",
        ),
        EffectSpec(
            "joint_offset",
            (ParamSpec("joint_offset_rad", -0.5, 0.5, 1e-3, (0.0,), per_joint=True),),
            "time",
            description="constant encoder zero error per joint",
        ),
    )
}


@dataclass
class Active:
    """An effect switched on: its parameter vector (a per-joint parameter has one value
    per joint channel) and an optional time window.

    ``tied``: a sparse per-joint parameter fitted as one value for every joint;
    ``joints``: otherwise the joints it is fitted on (the rest held at 0; None: all).
    """

    name: str
    x: Array
    window: tuple[float, float] | None = None
    tied: bool = False
    joints: tuple[int, ...] | None = None


@dataclass
class Context:
    """What every prediction needs, computed once per pair of streams.

    Attributes:
        t: Measured sample times, s.
        grid_t: Uniform grid over the expected stream, s.
        dt: Grid step, s.
        expected: Expected joints on the grid (G x n).
        gravity: Gravity torque of the expected joints on the grid (G x n), or None.
        sag_joints: 0-based joints that sag (where the gravity torque varies).
        t0: First measured time (clock drift grows from here).
        velocity: Expected joint velocities at the measured times.
        gravity_jac: d(gravity torque of the sag joints)/dq on the grid (G x s x n).
        lagged: Expected joints through a servo lag, by (joint, lag): a fit's finite
            differences move one joint's lag at a time, so the others are reused.
    """

    t: Array
    grid_t: Array
    dt: float
    expected: Array
    gravity: Array | None
    sag_joints: list[int]
    t0: float
    velocity: Array = field(default_factory=lambda: np.zeros((0, 0)))
    gravity_jac: Array = field(default_factory=lambda: np.zeros((0, 0, 0)))
    lagged: dict[tuple[int, float], Array] = field(default_factory=dict)


def make_context(
    t_exp: Array,
    q_exp: Array,
    t_meas: Array,
    gravity_fn: object = None,
    interpolation: str = "cubic",
) -> Context:
    """Resample the expected joints (cubic spline, or ``"linear"``) on a uniform grid
    of half the finer median sampling step (at least 0.5 ms). Linear is what a
    simulated controller does between its steps (its servo lag is exact for a
    command linear over a step), so a re-simulated expected stream is read that way."""
    dt = 0.5 * float(min(np.median(np.diff(t_exp)), np.median(np.diff(t_meas))))
    dt = max(dt, 5e-4)
    grid = np.arange(t_exp[0], t_exp[-1] + 0.5 * dt, dt)
    grid = grid[grid <= t_exp[-1]]
    # A cubic spline keeps the command's curvature between its samples: with linear
    # interpolation a lag and a delay shorter than the step differ only by its error.
    if interpolation == "linear":
        e = np.column_stack([np.interp(grid, t_exp, q_exp[:, j]) for j in range(q_exp.shape[1])])
    else:
        e = np.asarray(CubicSpline(t_exp, q_exp, axis=0)(grid), dtype=float)
    grav: Array | None = None
    sag: list[int] = []
    if callable(gravity_fn):
        step = max(1, round(0.004 / dt))  # gravity torque varies slowly: every 4 ms
        coarse = grid[::step]
        g = np.array([np.asarray(gravity_fn(q), dtype=float) for q in e[::step]])
        grav = np.column_stack([np.interp(grid, coarse, g[:, j]) for j in range(g.shape[1])])
        spread = np.ptp(grav, axis=0)
        sag = [j for j in range(grav.shape[1]) if spread[j] > 0.05 * max(spread.max(), 1e-12)]
        jac = _gravity_jacobian(gravity_fn, grid, e, sag, max(1, round(0.02 / dt)))
    ctx = Context(t_meas, grid, dt, e, grav, sag, float(t_meas[0]))
    if grav is not None:
        ctx.gravity_jac = jac
    ctx.velocity = np.column_stack(
        [np.interp(t_meas, grid, np.gradient(e[:, j], dt)) for j in range(e.shape[1])]
    )
    return ctx


def _gravity_jacobian(
    gravity_fn: object, grid: Array, e: Array, rows: list[int], step: int, h: float = 1e-5
) -> Array:
    """d(gravity torque of joints ``rows``)/dq along the expected joints (G x rows x n),
    by central differences every ``step`` grid points, interpolated between them."""
    assert callable(gravity_fn)
    n = e.shape[1]
    pts = e[::step]
    jac = np.zeros((len(pts), len(rows), n))
    for i, q in enumerate(pts):
        for k in range(n):
            dq = np.zeros(n)
            dq[k] = h
            up = np.asarray(gravity_fn(q + dq), dtype=float)[rows]
            down = np.asarray(gravity_fn(q - dq), dtype=float)[rows]
            jac[i, :, k] = (up - down) / (2 * h)
    coarse = grid[::step]
    flat = jac.reshape(len(pts), -1)
    out = np.column_stack([np.interp(grid, coarse, flat[:, c]) for c in range(flat.shape[1])])
    return out.reshape(len(grid), len(rows), n)


@njit(cache=True)  # type: ignore[misc]
def _play(u: Array, half: Array) -> Array:  # pragma: no cover - compiled
    out = np.empty_like(u)
    state = u[0].copy()
    for k in range(u.shape[0]):
        for j in range(u.shape[1]):
            lo = u[k, j] - half[j]
            hi = u[k, j] + half[j]
            if state[j] < lo:
                state[j] = lo
            elif state[j] > hi:
                state[j] = hi
            out[k, j] = state[j]
    return out


_PHYSICAL = ("servo_lag", "backlash", "gravity_sag")
_cache: dict[str, object] = {}


def lag_filter(y: Array, tau: float | Array, dt: float) -> Array:
    """First-order lag ``tau dy/dt = u - y`` of ``y`` (rows every ``dt``; ``tau`` one
    value, or one per column), exact for an input linear between samples, starting at
    rest on the first sample."""
    taus = np.broadcast_to(np.asarray(tau, dtype=float), (y.shape[1],))
    if np.all(taus <= 1e-7):
        return y
    out: Array = y.copy()
    # Columns sharing a lag are filtered together (a tied lag: one call).
    for value in np.unique(taus[taus > 1e-7]):
        cols = np.flatnonzero(taus == value)
        a = float(np.exp(-dt / value))
        b0 = 1.0 - value * (1.0 - a) / dt
        b1 = (1.0 - a) - b0
        zi = ((1.0 - b0) * y[0, cols])[None, :]
        out[:, cols] = lfilter([b0, b1], [1.0, -a], y[:, cols], axis=0, zi=zi)[0]
    return out


#: Lagged joint columns a context keeps (a few fits' worth of finite differences).
_LAGGED_MAX = 64


def _lagged(ctx: Context, taus: Array) -> Array:
    """The expected joints through per-joint lags ``taus``, column by column from
    ``ctx.lagged`` where that joint was lagged by that value before (the same numbers:
    each column is filtered on its own)."""
    out = np.empty_like(ctx.expected)
    for j, tau in enumerate(taus):
        key = (j, float(tau))
        col = ctx.lagged.get(key)
        if col is None:
            if len(ctx.lagged) >= _LAGGED_MAX:
                ctx.lagged.clear()
            col = lag_filter(ctx.expected[:, j : j + 1], float(tau), ctx.dt)[:, 0].copy()
            ctx.lagged[key] = col
        out[:, j] = col
    return out


def _physical(ctx: Context, effects: list[Active]) -> Array:
    key = repr([(a.name, a.x.tobytes()) for a in effects if a.name in _PHYSICAL])
    if _cache.get("ctx") is ctx and _cache.get("key") == key:  # the same ctx object
        return _cache["value"]  # type: ignore[return-value]
    y = ctx.expected
    by = {a.name: a for a in effects}
    if "servo_lag" in by:
        y = _lagged(ctx, by["servo_lag"].x[: y.shape[1]])
    if "backlash" in by:
        b = np.asarray(by["backlash"].x[: y.shape[1]], dtype=float)
        if np.any(b > 0):
            y = _play(np.ascontiguousarray(y), np.ascontiguousarray(0.5 * b))
    if "gravity_sag" in by and ctx.gravity is not None and ctx.sag_joints:
        # The torque at the lagged/backlashed joints, to first order about the expected.
        torque = ctx.gravity[:, ctx.sag_joints]
        if y is not ctx.expected and ctx.gravity_jac.size:
            torque = torque + np.einsum("gsk,gk->gs", ctx.gravity_jac, y - ctx.expected)
        y = y.copy()
        compliance = np.asarray(by["gravity_sag"].x, dtype=float)[ctx.sag_joints]
        y[:, ctx.sag_joints] -= compliance[None, :] * torque
    _cache["ctx"], _cache["key"], _cache["value"] = ctx, key, y
    return np.asarray(y)


def _measure(ctx: Context, y: Array, effects: list[Active], idx: Index) -> Array:
    by = {a.name: a for a in effects}
    t = ctx.t[idx]
    delay = np.zeros_like(t)
    if "latency" in by:
        delay = delay + float(by["latency"].x[0])
    if "clock_drift" in by:
        delay = delay + 1e-6 * float(by["clock_drift"].x[0]) * (t - ctx.t0)
    tq = np.clip(t - delay, ctx.grid_t[0], ctx.grid_t[-1])
    f = (tq - ctx.grid_t[0]) / ctx.dt
    i0 = np.clip(np.floor(f).astype(np.int64), 0, len(ctx.grid_t) - 2)
    w = (f - i0)[:, None]
    out = y[i0] * (1.0 - w) + y[i0 + 1] * w
    if "joint_offset" in by:
        out = out + by["joint_offset"].x[None, : out.shape[1]]
    return np.asarray(out)


def predict(ctx: Context, effects: list[Active], idx: Index) -> Array:
    """The measured joints at samples ``idx`` predicted with ``effects`` on."""
    y = _measure(ctx, _physical(ctx, effects), effects, idx)
    for k, a in enumerate(effects):
        if a.window is None:
            continue
        others = [b for i, b in enumerate(effects) if i != k]
        base = _measure(ctx, _physical(ctx, others), others, idx)
        t = ctx.t[idx]
        inside = ((t >= a.window[0]) & (t <= a.window[1]))[:, None]
        y = np.where(inside, y, base)
    return y
