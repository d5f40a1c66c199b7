"""Why the camera fit has its own damped Gauss-Newton (``diagnosis/camera_fit.py``)
rather than scipy's ``least_squares``: both on the concealed camera-effect cases of
``hricell bench diagnosis``, interleaved case by case in one process.

Usage: .venv/bin/python scripts/bench_camera_solver.py [--full]

scipy runs ``least_squares(method="trf", loss="huber", f_scale=3)`` in each
parameter's own scale (the unknowns are offsets from the start in units of
``_scale_of``) with ``diff_step=0.1``: the same forward-difference step as the
Gauss-Newton's (a tenth of the scale; the depths are piecewise in the pose, so a
fine step sees edges, not slopes), the same bounds, and the same covariance from one
Jacobian at the solution. Prints, for each solver, the cases named correctly, the
median parameter error, the held-out RMS over the noise floor, the wall time (each
case records its MCAP file too, the same for both) and the residual evaluations.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

import diagnosis.camera_fit as camera_fit
from diagnosis.camera_score import run_camera_case
from diagnosis.mcap_cases import camera_cases
from diagnosis.score import SCORED_SEED, Score

Array = NDArray[np.float64]
Resid = Callable[[Array], Array]
GAUSS_NEWTON = camera_fit._gauss_newton


class Counter:
    """Counts residual evaluations."""

    def __init__(self) -> None:
        self.n = 0

    def wrap(self, resid: Resid) -> Resid:
        def counted(v: Array) -> Array:
            self.n += 1
            return resid(v)

        return counted


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--full", action="store_true", help="the full case set (default: quick)")
    args = p.parse_args()
    count = Counter()

    def gauss_newton(
        resid: Resid, v0: Array, lo: Array, hi: Array, scale: Array, iterations: int = 30
    ) -> tuple[Array, Array, Array, Array]:
        return GAUSS_NEWTON(count.wrap(resid), v0, lo, hi, scale, iterations)

    def scipy_trf(
        resid: Resid, v0: Array, lo: Array, hi: Array, scale: Array, iterations: int = 30
    ) -> tuple[Array, Array, Array, Array]:
        resid = count.wrap(resid)
        res = least_squares(
            lambda u: resid(v0 + scale * u),
            np.zeros_like(v0),
            bounds=((lo - v0) / scale, (hi - v0) / scale),
            loss="huber",
            f_scale=3.0,
            diff_step=0.1,
            method="trf",
            max_nfev=iterations * (len(v0) + 2),
        )
        v = v0 + scale * res.x
        r = resid(v)
        jac = np.zeros((len(r), len(v)))
        for k in range(len(v)):
            dv = v.copy()
            h = 0.1 * scale[k]
            dv[k] += h if dv[k] + h <= hi[k] else -h
            jac[:, k] = (resid(dv) - r) / (dv[k] - v[k])
        return v, jac, r, camera_fit._huber(r)

    solvers = {"gauss_newton": gauss_newton, "scipy_trf": scipy_trf}
    results: dict[str, list[object]] = {name: [] for name in solvers}
    wall = dict.fromkeys(solvers, 0.0)
    evals = dict.fromkeys(solvers, 0)
    names = list(solvers)
    for i, case in enumerate(camera_cases(SCORED_SEED, quick=not args.full)):
        for name in names if i % 2 == 0 else names[::-1]:
            camera_fit._gauss_newton = solvers[name]  # type: ignore[assignment]
            count.n = 0
            t = time.perf_counter()
            results[name].append(run_camera_case(case))
            wall[name] += time.perf_counter() - t
            evals[name] += count.n
    camera_fit._gauss_newton = GAUSS_NEWTON
    print("solver        single  pair  null  param err  held-out/noise  wall s  evaluations")
    for name in names:
        s = Score(results[name])  # type: ignore[arg-type]
        med, _ = s.heldout_ratio()
        print(
            f"{name:12s}  {s.rate('single'):6.3f}  {s.rate('pair'):4.2f}  {s.rate('null'):4.2f}"
            f"  {float(s.param_error_median):9.4f}  {float(med):14.3f}  {wall[name]:6.1f}"
            f"  {evals[name]:11d}"
        )
    print(
        f"scipy / Gauss-Newton: wall {wall['scipy_trf'] / wall['gauss_newton']:.2f}, "
        f"evaluations {evals['scipy_trf'] / evals['gauss_newton']:.2f}"
    )


if __name__ == "__main__":
    main()
