"""Located channels without effect models: marker points, the tracked tool, skeleton
joints. Each is the measured 3D point minus the expected one at the measured
stamps; the report says per point how large the residual is against its noise
floor (second differences, as for joints), whether it is white, and in which
time windows it is not noise. The joint effects that explain the joints are not
fitted here again: a marker that moves with the arm shows the same effect
through the kinematics."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from diagnosis.locate import channel_stats, flagged_windows, noise_floor

__all__ = ["locate_points"]

Array = NDArray[np.float64]


def locate_points(
    t_s: Array,
    names: list[str],
    measured: Array,
    expected: Array,
    min_sigma_m: float = 1e-5,
    noise_free: bool = False,
) -> dict[str, object]:
    """Locate the residual of ``measured - expected`` points, both (N, P, 3), NaN
    where a point is missing. ``noise_free`` (the simulator's ground truth) takes
    ``min_sigma_m`` as the noise floor: second differences at a camera's few frames
    per second would take a smooth residual for noise."""
    r = measured - expected
    out: dict[str, object] = {"points": []}
    rows = []
    for j, name in enumerate(names):
        ok = np.all(np.isfinite(r[:, j]), axis=1)
        if ok.sum() < 10:
            continue
        rj = r[ok, j]  # (n, 3)
        sigma = np.full(3, min_sigma_m) if noise_free else np.maximum(noise_floor(rj), min_sigma_m)
        stats = channel_stats([f"{name}.x", f"{name}.y", f"{name}.z"], rj, sigma)
        z = rj / sigma
        norm = np.linalg.norm(rj, axis=1)
        rows.append(
            {
                "name": name,
                "samples": int(ok.sum()),
                "rms_m": float(np.sqrt(np.mean(norm**2))),
                "max_m": float(norm.max()),
                "mean_m": [float(v) for v in rj.mean(axis=0)],
                "noise_floor_m": float(np.sqrt(np.mean(sigma**2))),
                "chi2_per_dof": float(np.mean(z * z)),
                # whiteness says nothing of a residual far below its noise floor
                "consistent": all(
                    s.p_value > 1e-3 and (s.ljung_box_p > 1e-3 or s.chi2_per_dof < 0.25)
                    for s in stats
                ),
                "time_windows": flagged_windows(t_s[ok], z),
            }
        )
    out["points"] = rows
    out["consistent"] = all(bool(r["consistent"]) for r in rows)
    out["rms_m"] = float(np.sqrt(np.mean([float(r["rms_m"]) ** 2 for r in rows]))) if rows else 0.0  # type: ignore[arg-type]
    return out
