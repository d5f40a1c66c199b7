"""Choose the camera effects greedily on held-out samples: forward selection (at most
``MAX_EFFECTS``), a new effect must gain more than ``ACCEPT`` and have a parameter whose
95 % interval excludes its configured value; candidates within ``AMBIGUOUS`` of the best
are reported as ambiguous; an effect confined to part of the recording is fitted on its
window; backward elimination then drops an effect the later ones made redundant."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from diagnosis.camera_effects import (
    CAMERA_EFFECTS,
    CameraData,
    Window,
    evaluate,
)
from diagnosis.camera_fit import (
    CameraFit,
    fit_camera_set,
    score_gain,
)

__all__ = [
    "CameraStep",
    "select_camera",
]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

ACCEPT = 10.0
AMBIGUOUS = 10.0
MAX_EFFECTS = 3


@dataclass
class CameraStep:
    """One greedy step."""

    chosen: str
    fit: CameraFit
    before: CameraFit
    candidates: dict[str, CameraFit]
    gains: dict[str, float]
    ambiguous_with: list[str]


class _Fits:
    """Fits by set of effects (and window): backward elimination reuses the greedy
    steps' fits; a windowed effect, not refitted later, keeps its interval."""

    def __init__(self, data: CameraData) -> None:
        self.data = data
        self.done: dict[tuple[frozenset[str], Window | None], CameraFit] = {}
        self.window_ci: dict[str, tuple[float, float]] = {}

    def __call__(
        self, effects: list[str], start: Array | None = None, window: Window | None = None
    ) -> CameraFit:
        if window is not None and window.effect not in effects:
            window = None
        key = (frozenset(effects), window)
        if key not in self.done:
            fit = fit_camera_set(self.data, effects, start, window)
            if window is not None and effects == [window.effect]:
                self.window_ci = {q: fit.ci[q] for q in CAMERA_EFFECTS[window.effect].params}
            elif window is not None:
                fit.ci = self.window_ci | fit.ci
            self.done[key] = fit
        return self.done[key]


def _frame_gain(data: CameraData, before: CameraFit, fit: CameraFit) -> tuple[Array, Array]:
    """Per frame (in time order): the summed -2 log L gain of ``fit`` with its effect
    everywhere over ``before``, at every sample."""
    idx = np.arange(len(data.z))
    a = evaluate(data, before.x, idx, before.window).nll
    b = evaluate(data, fit.x, idx).nll
    g = np.where(np.isfinite(a) & np.isfinite(b), a - b, 0.0)
    times, inv = np.unique(data.t_s, return_inverse=True)
    sums: Array = np.bincount(inv, weights=g, minlength=len(times)).astype(float)
    return np.asarray(times, dtype=float), sums


def _best_span(gain: Array) -> tuple[int, int]:
    """The run of frames with the largest summed gain (maximum subarray)."""
    best, run, start, span = -np.inf, 0.0, 0, (0, 0)
    for k, g in enumerate(gain):
        run, start = (float(g), k) if run <= 0 else (run + float(g), start)
        if run > best:
            best, span = run, (start, k)
    return span


def _windowed(data: CameraData, fit: CameraFit, before: CameraFit, fits: _Fits) -> CameraFit | None:
    """The effect of ``fit`` limited to the frames where it gains (a change point
    pair located by a maximum subarray over the per-frame gains), if they are less
    than 85 % of the run; the edges are moved once more after the refit."""
    name = fit.effects[-1]
    times, gain = _frame_gain(data, before, fit)
    a, b = _best_span(gain)
    if len(times) < 4 or b - a + 1 >= 0.85 * len(times):
        return None
    out = fits([name], None, Window(name, float(times[a]), float(times[b])))
    times, gain = _frame_gain(data, before, replace(out, window=None))
    a, b = _best_span(gain)
    w = Window(name, float(times[a]), float(times[b]))
    if w != out.window and b - a + 1 < 0.85 * len(times):
        trial = fits([name], None, w)
        if score_gain(before, trial) > score_gain(before, out):
            out = trial
    return out


def select_camera(
    data: CameraData, candidates: list[str] | None = None
) -> tuple[CameraFit, list[CameraStep]]:
    """Greedy forward selection over the camera effects (in the first step also each
    depth-changing effect limited to the frames where it gains, when that is part of
    the run), then backward elimination."""
    names = list(CAMERA_EFFECTS if candidates is None else candidates)
    fits = _Fits(data)
    current = fits([])
    steps: list[CameraStep] = []
    while len(current.effects) < MAX_EFFECTS:
        # no early stop on a chi-square that looks like noise: with tens of thousands
        # of samples a depth bias of a tenth of the noise passes it, the likelihood
        # ratio below does not
        scored = {
            n: fits([*current.effects, n], current.x, current.window)
            for n in names
            if n not in current.effects
        }
        if not current.effects:
            for n in names:
                if CAMERA_EFFECTS[n].kind == "mean":
                    f = _windowed(data, scored[n], current, fits)
                    if f is not None:
                        scored[f"{n}@window"] = f
        gains = {n: score_gain(current, f) for n, f in scored.items()}
        ok = {n: g for n, g in gains.items() if scored[n].distinct(n.split("@")[0], data.base)}
        if not ok:
            break
        best = max(ok, key=lambda n: ok[n])
        if ok[best] <= ACCEPT:
            break
        base = best.split("@")[0]
        amb = sorted(
            {
                n.split("@")[0]
                for n, g in ok.items()
                if n.split("@")[0] != base and ok[best] - g < AMBIGUOUS and g > ACCEPT
            }
        )
        cands = {n: f for n, f in scored.items()}
        cands[base] = scored[best]
        steps.append(CameraStep(base, scored[best], current, cands, gains | {base: ok[best]}, amb))
        current = scored[best]
    return _prune(data, current, steps, fits)


def _prune(
    data: CameraData, final: CameraFit, steps: list[CameraStep], fits: _Fits
) -> tuple[CameraFit, list[CameraStep]]:
    dropped = False
    while len(final.effects) > 1:
        trials = [
            fits([e for e in final.effects if e != drop], final.x, final.window)
            for drop in final.effects
        ]
        losses = [score_gain(t, final) for t in trials]  # what each effect still adds
        k = int(np.argmin(losses))
        weak = [e for e in final.effects if not final.distinct(e, data.base)]
        if weak:
            k = final.effects.index(weak[0])
        elif losses[k] > ACCEPT:
            break
        final, dropped = trials[k], True
    if not dropped:
        return final, steps
    by = {s.chosen: s for s in steps}
    kept: list[str] = []
    rebuilt: list[CameraStep] = []
    before = fits([])
    for s in steps:
        if s.chosen not in final.effects:
            continue
        kept.append(s.chosen)
        fit = final if len(kept) == len(final.effects) else fits(list(kept), before.x, final.window)
        old = by[s.chosen]
        rebuilt.append(
            CameraStep(s.chosen, fit, before, old.candidates, old.gains, old.ambiguous_with)
        )
        before = fit
    return final, rebuilt
