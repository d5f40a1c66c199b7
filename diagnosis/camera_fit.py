"""Fit a set of camera effects on a training part of the depth samples (the camera
counterpart of ``fit.py``): the geometric and depth-bias parameters by robust least
squares with the noise fixed, the noise coefficient by a one-dimensional search, again
the means with the new noise, and the dropout thresholds by a search of the Bernoulli
likelihood; scores compare two fits on the held-out samples both can explain, with
BIC's penalty ``k ln N``."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import minimize_scalar

from diagnosis.camera_effects import (
    CAMERA_EFFECTS,
    FIT_SAMPLES,
    OUTLIER,
    OUTLIER_DENSITY,
    PARAM_BOUNDS,
    CameraData,
    Evaluation,
    Window,
    evaluate,
)
from diagnosis.camera_model import (
    GEOMETRY,
    PARAMS,
    geometry,
    noise_sigma,
    valid_probability,
)

__all__ = [
    "CameraFit",
    "consistent",
    "fit_camera_set",
    "score_gain",
]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]


@dataclass
class CameraFit:
    """A fitted set of camera effects (one of them perhaps only in a time window)."""

    effects: list[str]
    x: Array
    ci: dict[str, tuple[float, float]]
    n_params: int
    held_nll: Array  # per held-out sample
    window: Window | None = None

    def distinct(self, name: str, base: Array) -> bool:
        """A parameter of effect ``name`` whose interval excludes the configured value."""
        for p in CAMERA_EFFECTS[name].params:
            lo, hi = self.ci.get(p, (-math.inf, math.inf))
            b = float(base[PARAMS.index(p)])
            if lo > b or hi < b:
                return True
        return False


def _free(effects: list[str], kind: str) -> list[int]:
    return [
        PARAMS.index(p)
        for e in effects
        if CAMERA_EFFECTS[e].kind == kind
        for p in CAMERA_EFFECTS[e].params
    ]


def _fit_means(
    data: CameraData,
    x: Array,
    free: list[int],
    idx: NDArray[np.int64],
    window: Window | None = None,
) -> tuple[Array, dict[str, tuple[float, float]]]:
    if len(idx) > FIT_SAMPLES:  # evenly spread training samples suffice for the fit
        idx = idx[np.linspace(0, len(idx) - 1, FIT_SAMPLES).astype(np.int64)]
    ev = evaluate(data, x, idx, window)
    near = np.abs(ev.zm - ev.mean) < 0.3 + 0.1 * np.nan_to_num(ev.mean)
    sel = ev.present & ev.geometry.valid & near
    use = idx[sel]
    # the noise of the model's depth, not of the measured one: weights that follow
    # the measurement's own noise would pull the fit towards short readings
    sig = ev.sigma[sel]

    fixed_geometry = not any(PARAMS[i] in GEOMETRY for i in free)
    g0 = ev.geometry.z_m[sel]
    i_s, i_o = PARAMS.index("scale"), PARAMS.index("offset_m")
    inside = np.ones(len(use), dtype=bool)
    if window is not None:
        inside = (data.t_s[use] >= window.start_s) & (data.t_s[use] <= window.end_s)
        w_idx = [PARAMS.index(q) for q in CAMERA_EFFECTS[window.effect].params]

    def at(xx: Array, sel_: NDArray[np.bool_]) -> Array:
        if fixed_geometry:
            zg = g0[sel_]
        else:
            zg = geometry(data.view, data.xd[use[sel_]], data.yd[use[sel_]], xx).z_m
        return np.asarray(xx[i_s] * zg + xx[i_o])

    def resid(v: Array) -> Array:
        xx = x.copy()
        xx[free] = v
        m = np.empty(len(use))
        m[inside] = at(xx, inside)
        if window is not None and (~inside).any():
            xo = xx.copy()
            xo[w_idx] = data.base[w_idx]
            m[~inside] = at(xo, ~inside)
        r = (data.z[use] - m) / sig
        return np.asarray(np.where(np.isfinite(r), r, 0.0))

    lo = np.array([PARAM_BOUNDS[PARAMS[i]][0] for i in free])
    hi = np.array([PARAM_BOUNDS[PARAMS[i]][1] for i in free])
    sc = np.array([_scale_of(PARAMS[i]) for i in free])
    v, jac, r, w = _gauss_newton(resid, np.clip(x[free], lo, hi), lo, hi, sc)
    out = x.copy()
    out[free] = v
    dof = max(len(r) - len(free), 1)
    red = max(1.0, float(np.sum(w * r * r)) / dof)
    try:
        # directions the depths do not see (singular values below 1e-9 of the largest)
        # are left out rather than spreading their infinite variance over the others
        cov = np.linalg.pinv(jac.T @ (w[:, None] * jac), rcond=1e-9) * red
    except np.linalg.LinAlgError:
        cov = np.full((len(free), len(free)), np.inf)
    half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    ci = {PARAMS[i]: (float(out[i] - half[k]), float(out[i] + half[k])) for k, i in enumerate(free)}
    return out, ci


def _huber(r: Array, c: float = 3.0) -> Array:
    a = np.abs(r)
    out: Array = np.where(a <= c, 1.0, c / np.maximum(a, 1e-12))
    return out


def _robust_cost(r: Array, c: float = 3.0) -> float:
    a = np.abs(r)
    return float(np.sum(np.where(a <= c, 0.5 * r * r, c * a - 0.5 * c * c)))


def _gauss_newton(
    resid: object, v0: Array, lo: Array, hi: Array, scale: Array, iterations: int = 30
) -> tuple[Array, Array, Array, Array]:
    """Damped Gauss-Newton with Huber weights (iteratively reweighted), forward
    differences of a tenth of each parameter's scale, steps clipped to the bounds.
    Fewer residual evaluations than a general trust-region solver: each iteration
    costs one per parameter plus one or two (scipy's ``least_squares`` against it:
    ``scripts/bench_camera_solver.py``, docs/bench.md)."""
    assert callable(resid)
    v = v0.copy()
    r = resid(v)
    cost = _robust_cost(r)
    lam = 1e-3
    jac = np.zeros((len(r), len(v)))
    for _ in range(iterations):
        h = 0.1 * scale
        for k in range(len(v)):
            dv = v.copy()
            dv[k] += h[k] if dv[k] + h[k] <= hi[k] else -h[k]
            jac[:, k] = (resid(dv) - r) / (dv[k] - v[k])
        w = _huber(r)
        a = jac.T @ (w[:, None] * jac)
        g = jac.T @ (w * r)
        improved = False
        for _ in range(6):
            # a pseudo-inverse: a direction that changes no depth (a pose error parallel
            # to the planes in view) gets no step rather than one to the bound
            step = -np.linalg.pinv(a + np.diag(np.diag(a) * lam), rcond=1e-9) @ g
            trial = np.clip(v + step, lo, hi)
            rt = resid(trial)
            ct = _robust_cost(rt)
            if ct < cost:
                v, r, cost, improved = trial, rt, ct, True
                lam = max(lam / 10.0, 1e-6)
                break
            lam *= 10.0
        if not improved or np.all(np.abs(step) < 1e-3 * scale):
            break
    return v, jac, r, _huber(r)


def _scale_of(name: str) -> float:
    for e in CAMERA_EFFECTS.values():
        if name in e.params:
            return e.scale[e.params.index(name)]
    return 1.0


def _gauss_nll(r: Array, sigma: Array) -> float:
    z = r / sigma
    dens = (1 - OUTLIER) * np.exp(-0.5 * z * z) / (
        math.sqrt(2 * math.pi) * sigma
    ) + OUTLIER * OUTLIER_DENSITY
    return float(-2.0 * np.sum(np.log(dens)))


def _fit_noise(
    data: CameraData, x: Array, idx: NDArray[np.int64], window: Window | None = None
) -> tuple[Array, tuple[float, float]]:
    ev = evaluate(data, x, idx, window)
    ok = ev.present & ev.geometry.valid
    r, m = (data.z[idx] - ev.mean)[ok], ev.mean[ok]
    k = PARAMS.index("noise_coeff_per_m")

    def f(logc: float) -> float:
        xx = x.copy()
        xx[k] = math.exp(logc)
        return _gauss_nll(r, noise_sigma(data.view, m, xx))

    grid = np.linspace(math.log(1e-5), math.log(0.05), 40)
    vals = [f(g) for g in grid]
    g0 = int(np.argmin(vals))
    lo_g, hi_g = grid[max(g0 - 1, 0)], grid[min(g0 + 1, len(grid) - 1)]
    res = minimize_scalar(f, bounds=(lo_g, hi_g), method="bounded", options={"xatol": 1e-4})
    best = float(res.x)
    fbest = float(res.fun)
    out = x.copy()
    out[k] = math.exp(best)

    # profile interval: where -2 log L rises by 3.84
    def edge(direction: float) -> float:
        step, g = 0.002, best
        for _ in range(2000):
            g += direction * step
            if f(g) - fbest > 3.84:
                return math.exp(g)
            step *= 1.3
        return math.exp(g)

    return out, (edge(-1.0), edge(1.0))


_DROP = ("range_min_m", "range_max_m", "max_incidence_deg")


def _drop_nll(data: CameraData, ev: Evaluation, x: Array) -> float:
    pv = valid_probability(data.view, ev.geometry, np.nan_to_num(ev.mean, nan=1.0), ev.sigma, x)
    ok = ev.geometry.valid
    return float(-2.0 * np.sum(np.where(ev.present, np.log(pv), np.log1p(-pv))[ok]))


def _fit_dropout(
    data: CameraData, x: Array, idx: NDArray[np.int64], window: Window | None = None
) -> tuple[Array, dict[str, tuple[float, float]], int]:
    """The dropout thresholds: for each, a grid over the samples' quantiles then a
    bounded search beside the best grid value, twice round; a threshold moves off
    its configured value only if that gains more than BIC's ``ln N``; intervals
    from the profile (where ``-2 log L`` rises by 3.84)."""
    ev = evaluate(data, x, idx, window)
    ok = ev.geometry.valid
    mean = ev.mean[ok]
    ang = np.degrees(np.arccos(np.clip(ev.geometry.cos_incidence[ok], 0.0, 1.0)))
    q = np.linspace(0.0, 1.0, 61)
    # the far limit first: it is the usual one, and a near limit fitted first could
    # drop everything (as cheap as explaining nothing when half the pixels are missing)
    grids = {
        "range_max_m": np.quantile(mean, q),
        "max_incidence_deg": np.quantile(ang, q),
        "range_min_m": np.quantile(mean, 0.5 * q),
    }
    cur = x.copy()

    def f(name: str, value: float) -> float:
        xx = cur.copy()
        xx[PARAMS.index(name)] = value
        return _drop_nll(data, ev, xx)

    for _ in range(2):
        for name, grid in grids.items():
            k = PARAMS.index(name)
            vals = np.array([f(name, float(g)) for g in grid])
            j = int(np.argmin(vals))
            lo, hi = float(grid[max(j - 1, 0)]), float(grid[min(j + 1, len(grid) - 1)])
            best_v, best_f = float(grid[j]), float(vals[j])
            if hi > lo:
                res = minimize_scalar(lambda v, n=name: f(n, v), bounds=(lo, hi), method="bounded")
                if float(res.fun) < best_f:
                    best_v, best_f = float(res.x), float(res.fun)
            if best_f < f(name, float(cur[k])):
                cur[k] = best_v
    ci: dict[str, tuple[float, float]] = {}
    moved = 0
    penalty = math.log(max(len(idx), 2))
    for name in grids:
        k = PARAMS.index(name)
        b = float(data.base[k])
        best = f(name, float(cur[k]))
        if f(name, b) - best <= penalty:
            cur[k] = b
            ci[name] = (-math.inf, math.inf)
            continue
        moved += 1
        ci[name] = (
            _profile_edge(lambda v, n=name: f(n, v), float(cur[k]), best, -1.0),
            _profile_edge(lambda v, n=name: f(n, v), float(cur[k]), best, 1.0),
        )
    return cur, ci, moved


def _profile_edge(f: object, at: float, fbest: float, direction: float) -> float:
    """Where ``f`` (a -2 log L) rises 3.84 above ``fbest`` going from ``at``."""
    assert callable(f)
    step = 1e-3 * max(abs(at), 1.0)
    v = at
    for _ in range(60):
        v = at + direction * step
        if f(v) - fbest > 3.84:
            return float(v)
        step *= 1.5
    return float(v)


def fit_camera_set(
    data: CameraData,
    effects: list[str],
    start: Array | None = None,
    window: Window | None = None,
) -> CameraFit:
    """Fit ``effects`` jointly on the training samples (module docstring); with
    ``window`` (an effect alone, present only in part of the run) on the training
    samples of the frames inside it."""
    if window is not None and effects == [window.effect]:
        inside = (data.t_s[data.train] >= window.start_s) & (data.t_s[data.train] <= window.end_s)
        fit = fit_camera_set(replace(data, train=data.train[inside]), effects, start)
        held = evaluate(data, fit.x, data.held, window).nll
        return CameraFit(fit.effects, fit.x, fit.ci, fit.n_params + 2, held, window)
    if window is not None and window.effect not in effects:
        window = None
    x = (data.base if start is None else start).copy()
    # effects not in the set keep their configured values
    for name, eff in CAMERA_EFFECTS.items():
        if name not in effects:
            for p in eff.params:
                x[PARAMS.index(p)] = data.base[PARAMS.index(p)]
    ci: dict[str, tuple[float, float]] = {}
    means = _free(effects, "mean")
    n_params = len(means)
    if window is not None:  # the windowed effect stays as fitted; the others are global
        means = [i for i in means if PARAMS[i] not in CAMERA_EFFECTS[window.effect].params]
        n_params += 2 + len(CAMERA_EFFECTS[window.effect].params)
    if means:
        x, c = _fit_means(data, x, means, data.train, window)
        ci |= c
    if "depth_noise_quadratic" in effects:
        x, c1 = _fit_noise(data, x, data.train, window)
        ci["noise_coeff_per_m"] = c1
        n_params += 1
        if means:
            x, c = _fit_means(data, x, means, data.train, window)
            ci |= c
    if "depth_dropout" in effects:
        x, c2, moved = _fit_dropout(data, x, data.train, window)
        ci |= c2
        n_params += max(moved, 1)
    held = evaluate(data, x, data.held, window).nll
    return CameraFit(list(effects), x, ci, n_params, held, window)


def _gain(before: CameraFit, after: CameraFit) -> tuple[float, int]:
    ok = np.isfinite(before.held_nll) & np.isfinite(after.held_nll)
    n = int(ok.sum())
    return float(np.sum(before.held_nll[ok] - after.held_nll[ok])), n


def score_gain(before: CameraFit, after: CameraFit) -> float:
    """Held-out ``-2 log L`` gain of ``after`` over ``before`` minus BIC's extra penalty."""
    g, n = _gain(before, after)
    return g - (after.n_params - before.n_params) * math.log(max(n, 2))


def consistent(data: CameraData, fit: CameraFit) -> bool:
    """Held-out residuals within white noise of the model (chi-square p > 1e-3) and
    the missing pixels within what the dropout model expects (|z| < 3.3)."""
    ev = evaluate(data, fit.x, data.held)
    ok = ev.geometry.valid
    pres = ok & ev.present
    r = (ev.zm - ev.mean)[pres] / ev.sigma[pres]
    r = r[np.abs(r) < 8.0]  # the outlier part of the model
    chi_ok = stats.chi2.sf(float(np.sum(r * r)), max(len(r), 1)) > 1e-3
    pv = ev.p_valid[ok]
    missing = float((~ev.present[ok]).sum())
    expect = float(np.sum(1 - pv))
    sd = math.sqrt(max(float(np.sum(pv * (1 - pv))), 1.0))
    return bool(chi_ok and abs(missing - expect) / sd < 3.3)
