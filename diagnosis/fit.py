"""Fit candidate effects on the training part, score them on the held-out part, and
choose greedily.

Likelihood: Gaussian residuals with each channel's noise floor, so
``-2 log L = chi^2 = sum((measured - predicted) / sigma)^2``. A set of effects is
fitted jointly (bounded least squares, several starts for the new effect) on the
training samples; its score is the held-out ``chi^2 + k ln N`` (k parameters, N
held-out residuals: BIC's penalty). Greedy: add the candidate with the best score
while it beats the current model by more than ``ACCEPT``, at most three, and stop
earlier once the held-out residual is consistent with the noise; then drop any
effect the later ones made redundant (backward elimination). A new effect must
also have a parameter whose confidence interval excludes "off". Two candidates
whose scores are within ``AMBIGUOUS`` of each other are indistinguishable on this
data and are reported as ambiguous with both fits.

Confidence intervals are Wald intervals from the Gauss-Newton Hessian (the
least-squares Jacobian), inflated by the residual's reduced chi-square and by its
lag-1 autocorrelation (the effective number of independent samples), since real
residuals are rarely white.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import least_squares

from diagnosis.effects import EFFECTS, Active, Context, Index, ParamSpec, predict
from diagnosis.locate import residual_correlation

__all__ = ["ACCEPT", "AMBIGUOUS", "Data", "SetFit", "Step", "fit_set", "select"]

Array = NDArray[np.float64]

ACCEPT = 10.0  # held-out score gain (chi^2 units) needed to add an effect
AMBIGUOUS = 10.0  # score difference below which two candidates cannot be told apart
MAX_EFFECTS = 3
WINDOWED = 6  # candidates also tried limited to the located time window (all six: an
# effect present in part of the run can score worse than none when fitted globally)


@dataclass
class Data:
    """The streams to explain."""

    ctx: Context
    measured: Array  # N x n at ctx.t
    sigma: Array  # n
    train: Index  # sample indices
    held: Index

    def chi2(self, effects: list[Active], idx: Index) -> Array:
        """Per-channel chi-square at samples ``idx``."""
        r = (predict(self.ctx, effects, idx) - self.measured[idx]) / self.sigma
        return np.asarray(np.sum(r * r, axis=0))


@dataclass
class SetFit:
    """A fitted set of effects."""

    effects: list[Active]
    chi2_train: float
    chi2_held: float
    held_per_channel: Array
    n_params: int
    score: float
    ci: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def params(self, name: str) -> Array:
        """The fitted parameter vector of effect ``name``."""
        return next(a.x for a in self.effects if a.name == name)


def _free(a: Active, p: ParamSpec, n: int) -> list[int] | None:
    """The entries of parameter ``p`` of ``a`` the fit moves (indices into its full
    per-joint vector); None for one value tied over every joint."""
    if not p.per_joint:
        return [0]
    if not p.sparse:
        return list(range(n))
    if a.tied:
        return None
    return list(a.joints) if a.joints is not None else list(range(n))


def _size(a: Active, n: int) -> int:
    """Free parameters of ``a``: what the fit moves and BIC counts."""
    return sum(1 if f is None else len(f) for f in (_free(a, p, n) for p in EFFECTS[a.name].params))


def _layout(effects: list[Active], n: int) -> list[tuple[int, int]]:
    spans, k = [], 0
    for a in effects:
        size = _size(a, n)
        spans.append((k, k + size))
        k += size
    return spans


def _bounds(effects: list[Active], n: int) -> tuple[Array, Array, Array]:
    lo, hi, sc = [], [], []
    for a in effects:
        for p in EFFECTS[a.name].params:
            free = _free(a, p, n)
            m = 1 if free is None else len(free)
            lo += [p.lo] * m
            hi += [p.hi] * m
            sc += [p.scale] * m
    return np.array(lo), np.array(hi), np.array(sc)


def _pack(a: Active, n: int) -> Array:
    """``a``'s free parameters out of its full vector (a tied one: its first joint's)."""
    out, k = [], 0
    for p in EFFECTS[a.name].params:
        width = n if p.per_joint else 1
        full = a.x[k : k + width]
        free = _free(a, p, n)
        out.append(full[:1] if free is None else full[free])
        k += width
    return np.concatenate(out) if out else np.zeros(0)


def _unpack(a: Active, v: Array, n: int) -> Array:
    """The full vector of ``a`` from its free parameters ``v`` (held joints at 0)."""
    out, k = [], 0
    for p in EFFECTS[a.name].params:
        free = _free(a, p, n)
        if not p.per_joint:
            out.append(v[k : k + 1])
            k += 1
        elif free is None:
            out.append(np.full(n, v[k]))
            k += 1
        else:
            full = np.zeros(n)
            full[free] = v[k : k + len(free)]
            out.append(full)
            k += len(free)
    return np.concatenate(out) if out else np.zeros(0)


def _with(effects: list[Active], x: Array, n: int) -> list[Active]:
    return [
        dataclasses.replace(a, x=_unpack(a, x[s:e], n))
        for a, (s, e) in zip(effects, _layout(effects, n), strict=True)
    ]


def fit_set(data: Data, effects: list[Active], new: str | None = None) -> SetFit:
    """Fit ``effects`` jointly on the training part (their ``x`` are the start;
    effect ``new`` is tried from each of its starting values)."""
    n = data.measured.shape[1]
    lo, hi, sc = _bounds(effects, n)
    x0 = np.concatenate([_pack(a, n) for a in effects]) if effects else np.zeros(0)
    train = data.train
    meas = data.measured[train]

    def resid(x: Array) -> Array:
        r = (predict(data.ctx, _with(effects, x, n), train) - meas) / data.sigma
        return np.asarray(r.ravel())

    if new is not None:
        k = [a.name for a in effects].index(new)
        s, e = _layout(effects, n)[k]
        best = None
        for start in EFFECTS[new].params[0].starts:
            x = x0.copy()
            x[s:e] = start
            c = float(np.sum(resid(x) ** 2))
            if best is None or c < best[0]:
                best = (c, x)
        assert best is not None
        x0 = best[1]
    x0 = np.clip(x0, lo, hi)
    res = least_squares(resid, x0, bounds=(lo, hi), x_scale=sc, method="trf", max_nfev=60)
    fitted = _with(effects, res.x, n)
    chi2_train = float(2.0 * res.cost)
    held = data.chi2(fitted, data.held)
    n_held = len(data.held) * n
    n_params = len(res.x) + 2 * sum(1 for a in effects if a.window is not None)
    fit = SetFit(
        fitted,
        chi2_train,
        float(held.sum()),
        held,
        n_params,
        float(held.sum()) + n_params * math.log(max(n_held, 2)),
    )
    fit.ci = _intervals(res, fitted, len(train) * n, n)
    return fit


def _intervals(
    res: object, effects: list[Active], m: int, n: int
) -> dict[str, list[tuple[float, float]]]:
    jac = np.asarray(res.jac)  # type: ignore[attr-defined]
    r = np.asarray(res.fun)  # type: ignore[attr-defined]
    k = jac.shape[1]
    dof = max(m - k, 1)
    red = max(1.0, float(r @ r) / dof)
    rho = residual_correlation(r, n)
    infl = red * (1 + rho) / (1 - rho)
    try:
        cov = np.linalg.pinv(jac.T @ jac) * infl
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    x = np.asarray(res.x)  # type: ignore[attr-defined]
    out: dict[str, list[tuple[float, float]]] = {}
    for a, (s, e) in zip(effects, _layout(effects, n), strict=True):
        # One interval per entry of the full vector: a tied value's for every joint,
        # (0, 0) for a joint held at 0.
        lo, hi = _unpack(a, x[s:e] - half[s:e], n), _unpack(a, x[s:e] + half[s:e], n)
        out[a.name] = [(float(u), float(v)) for u, v in zip(lo, hi, strict=True)]
    return out


@dataclass
class Step:
    """One greedy step: the chosen fit, the model before it, all candidates scored."""

    chosen: str
    fit: SetFit
    before: SetFit
    candidates: dict[str, SetFit]
    ambiguous_with: list[str]


def _start(name: str, n: int) -> Array:
    spec = EFFECTS[name]
    return np.concatenate(
        [np.full(n if p.per_joint else 1, p.starts[0], dtype=float) for p in spec.params]
    )


def _sparse(name: str) -> bool:
    return any(p.sparse for p in EFFECTS[name].params)


def _new(name: str, n: int, window: tuple[float, float] | None = None) -> Active:
    """A candidate as first tried: a sparse per-joint effect tied over the joints."""
    return Active(name, _start(name, n), window, tied=_sparse(name))


def _per_joint(data: Data, current: SetFit, name: str) -> SetFit | None:
    """Effect ``name`` fitted joint by joint on top of ``current``, then refitted on the
    joints whose interval excludes 0 alone (the others held at 0): the model BIC then
    weighs against the tied one. None when no joint's value can be told from 0."""
    n = data.measured.shape[1]
    # An effect of gravity moves only the joints whose gravity torque varies.
    joints = tuple(data.ctx.sag_joints) if EFFECTS[name].needs_gravity else None
    start = Active(name, _start(name, n), joints=joints)
    free = fit_set(data, [*current.effects, start], new=name)
    ci = free.ci.get(name, [])
    candidates = joints if joints is not None else range(n)
    keep = tuple(j for j in candidates if ci[j][0] > 0.0 or ci[j][1] < 0.0)
    if not keep:
        return None
    if len(keep) == len(candidates):
        return free
    fitted = free.effects[-1]
    return fit_set(data, [*free.effects[:-1], dataclasses.replace(fitted, joints=keep)])


def _best_window(t: Array, gain: Array) -> tuple[float, float]:
    """The time span with the largest summed ``gain`` (maximum subarray)."""
    best, best_ij, run, start = -np.inf, (0, 0), 0.0, 0
    for k, g in enumerate(gain):
        if run <= 0.0:
            run, start = float(g), k
        else:
            run += float(g)
        if run > best:
            best, best_ij = run, (start, k)
    return float(t[best_ij[0]]), float(t[best_ij[1]])


def _refine_window(data: Data, fit: SetFit, current: SetFit, rounds: int = 2) -> SetFit:
    """Move the new effect's window edges to the samples that maximise the likelihood
    gain (over all samples: the edges are two change points, located on the whole
    run), then refit the parameters on the training part; keep the refit if better."""
    for _ in range(rounds):
        new = fit.effects[-1]
        unwindowed = [*fit.effects[:-1], dataclasses.replace(new, window=None)]
        tr = np.arange(len(data.ctx.t))  # edges from every sample (2 parameters)
        with_ = (predict(data.ctx, unwindowed, tr) - data.measured[tr]) / data.sigma
        without = (predict(data.ctx, current.effects, tr) - data.measured[tr]) / data.sigma
        gain = np.sum(without**2 - with_**2, axis=1)
        window = _best_window(data.ctx.t[tr], gain)
        if new.window is not None and np.allclose(window, new.window, atol=1e-9):
            break
        trial = [*fit.effects[:-1], dataclasses.replace(new, window=window)]
        refit = fit_set(data, trial)
        if refit.chi2_train > fit.chi2_train + 1e-6:
            break
        fit = refit
    return fit


def consistent_with_noise(fit: SetFit, n_held: int) -> bool:
    """Held-out chi-square within what white noise gives (p > 1e-3)."""
    return bool(stats.chi2.sf(fit.chi2_held, n_held) > 1e-3)


def select(
    data: Data,
    candidates: list[str],
    window: tuple[float, float] | None = None,
    max_effects: int = MAX_EFFECTS,
) -> tuple[SetFit, list[Step]]:
    """Greedy forward selection over ``candidates`` (plus each limited to ``window``)."""
    n = data.measured.shape[1]
    n_held = len(data.held) * n
    current = fit_set(data, [])
    steps: list[Step] = []
    while len(current.effects) < max_effects:
        if consistent_with_noise(current, n_held):
            break
        taken = {a.name for a in current.effects}
        scored: dict[str, SetFit] = {}
        for name in candidates:
            if name in taken or (EFFECTS[name].needs_gravity and data.ctx.gravity is None):
                continue
            trial = [*current.effects, _new(name, n)]
            scored[name] = fit_set(data, trial, new=name)
            if _sparse(name):  # one value for every joint, or a value on some joints
                joints = _per_joint(data, current, name)
                if joints is not None and joints.score < scored[name].score:
                    scored[name] = joints
        if window is not None and not current.effects:
            # the same effects limited to the located window
            for name in sorted(scored, key=lambda k: scored[k].score)[:WINDOWED]:
                trial = [_new(name, n, window)]
                f = fit_set(data, trial, new=name)
                scored[f"{name}@window"] = _refine_window(data, f, current)
        scored = {k: f for k, f in scored.items() if _distinct_from_off(f, k.split("@")[0])}
        if not scored:
            break
        best_key = min(scored, key=lambda k: scored[k].score)
        best = scored[best_key]
        if current.score - best.score <= ACCEPT:
            break
        base = best_key.split("@")[0]
        ambiguous = sorted(
            {
                k.split("@")[0]
                for k, f in scored.items()
                if k.split("@")[0] != base
                and f.score - best.score < AMBIGUOUS
                and current.score - f.score > ACCEPT
            }
        )
        steps.append(Step(base, best, current, scored, ambiguous))
        current = best
    return _prune(data, current, steps)


def _distinct_from_off(fit: SetFit, name: str) -> bool:
    """Some parameter of effect ``name`` has a confidence interval excluding 0 (off).
    On white noise this adds nothing to the score test; on real, correlated
    residuals the score overstates the evidence and the interval does not."""
    return any(lo > 0.0 or hi < 0.0 for lo, hi in fit.ci.get(name, []))


def _prune(data: Data, final: SetFit, steps: list[Step]) -> tuple[SetFit, list[Step]]:
    """Backward elimination: drop an effect chosen early that the later ones make
    redundant (refit without it scores no worse than ``ACCEPT``), then rebuild the
    steps over the remaining effects in their order of selection."""
    dropped = False
    while len(final.effects) > 1:
        trials = []
        for k in range(len(final.effects)):
            rest = [
                dataclasses.replace(a, x=a.x.copy()) for i, a in enumerate(final.effects) if i != k
            ]
            trials.append(fit_set(data, rest))
        best = min(trials, key=lambda f: f.score)
        weak = [a for a in final.effects if not _distinct_from_off(final, a.name)]
        if weak:  # an effect the (autocorrelation-aware) interval cannot tell from off
            best = trials[[a.name for a in final.effects].index(weak[0].name)]
        elif best.score > final.score + ACCEPT:
            break
        final, dropped = best, True
    if not dropped:
        return final, steps
    by_name = {s.chosen: s for s in steps}
    remaining = [a for a in final.effects]
    chosen: list[Active] = []
    rebuilt: list[Step] = []
    before = fit_set(data, [])
    while remaining:  # the kept effects again in order of gain (greedy)
        options = []
        for a in remaining:
            trial = [*chosen, a]
            options.append((final if len(trial) == len(final.effects) else fit_set(data, trial), a))
        fit, a = min(options, key=lambda o: o[0].score)
        old = by_name[a.name]
        rebuilt.append(Step(a.name, fit, before, old.candidates, old.ambiguous_with))
        chosen.append(a)
        remaining = [b for b in remaining if b is not a]
        before = fit
    return final, rebuilt
