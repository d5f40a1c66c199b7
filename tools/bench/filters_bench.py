"""``hricell bench filters``: filterpy's per-point loop against the compiled filter bank,
for 3, 100 and 10,000 points, plus the whole arm-tracker step."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from configs import CONFIGS_DIR
from kinematics import KalmanBank
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric

__all__ = ["run"]

DT = 1 / 30


def _filterpy_bank(n: int, z: np.ndarray, r: np.ndarray) -> tuple[list[Any], KalmanBank]:
    """``n`` filterpy filters and a bank of ``n`` points, the same model, both started
    on ``z[0]`` (the bank compiled)."""
    from filterpy.kalman import KalmanFilter

    f = np.eye(6)
    f[:3, 3:] = np.eye(3) * DT
    q = np.zeros((6, 6))
    q[:3, :3] = np.eye(3) * 4 * DT**4 / 4
    q[:3, 3:] = q[3:, :3] = np.eye(3) * 4 * DT**3 / 2
    q[3:, 3:] = np.eye(3) * 4 * DT**2
    kfs = []
    for i in range(n):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.r_[z[0, i], 0, 0, 0]
        kf.P = np.eye(6) * 0.01
        kf.F, kf.Q, kf.R = f, q, r[i]
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        kfs.append(kf)
    bank = KalmanBank(n, 3, sigma_accel=2.0, gate=1e12)
    valid = np.ones(n, dtype=bool)
    bank.update(z[0], r, valid, 0)  # initialise
    bank.update(z[1], r, valid, int(DT * 1e9))  # compile predict and update before timing
    return kfs, bank


def _us_per_point(
    n: int, steps: int, fp_steps: int, z: np.ndarray, r: np.ndarray, rounds: int
) -> tuple[float, float]:
    """(filterpy, bank) µs per point update, the median block of each: ``rounds``
    rounds of a block of filterpy steps then a block of bank steps (``fp_steps`` and
    ``steps`` in all), so both see the machine in the same state."""
    kfs, bank = _filterpy_bank(n, z, r)
    valid = np.ones(n, dtype=bool)
    fp_times: list[float] = []
    bank_times: list[float] = []
    fp_block, bank_block = max(1, fp_steps // rounds), max(1, steps // rounds)
    s_fp = s_bank = 0
    for _ in range(rounds):
        t0 = time.perf_counter()
        for s in range(s_fp, s_fp + fp_block):
            for i, kf in enumerate(kfs):
                kf.predict()
                kf.update(z[s, i])
        fp_times.append((time.perf_counter() - t0) / fp_block)
        s_fp += fp_block
        t0 = time.perf_counter()
        for s in range(s_bank, s_bank + bank_block):
            bank.update(z[s], r, valid, int((s + 2) * DT * 1e9))
        bank_times.append((time.perf_counter() - t0) / bank_block)
        s_bank += bank_block
    return _median_per_point_us(fp_times, n), _median_per_point_us(bank_times, n)


def _median_per_point_us(step_times_s: list[float], n: int) -> float:
    """The median block's time per step and point, µs: a block the machine's other
    work interrupted counts once, not by its length (one sum over all steps did)."""
    return float(np.median(step_times_s)) / n * 1e6


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the filter metrics to ``report``."""
    quick = opts.quick
    rng = np.random.default_rng(0)
    for n in (3, 100, 10_000):
        steps = (
            max(3, (300 if quick else 3000) // max(1, n // 30))
            if n > 3
            else (300 if quick else 3000)
        )
        # At 10,000 points a bank step is ~4 ms and a filterpy step ~0.25 s: enough of
        # each for a median of five blocks (three when quick).
        rounds = 3 if quick else 5
        if n == 10_000:
            steps, fp_steps = (9, 3) if quick else (30, 5)
        else:
            fp_steps = steps
        z = rng.normal(size=(max(steps, fp_steps) + 1, n, 3))
        r = np.array([np.diag(rng.uniform(1e-6, 1e-4, 3)) for _ in range(n)])
        fp, bank = _us_per_point(n, steps, fp_steps, z, r, rounds)
        goal = Goal(50.0, higher_is_better=True) if n == 10_000 else None
        report.add(Metric(f"filters.filterpy_us_per_point_{n}", fp, "us"))
        report.add(
            Metric(
                f"filters.bank_us_per_point_{n}", bank, "us", note="baseline filterpy", baseline=fp
            )
        )
        report.add(
            Metric(
                f"filters.speedup_{n}",
                fp / bank,
                "ratio",
                goal=goal,
                note="filterpy / bank, same equations",
            )
        )
    fused_ms, vision_ms = _tracker_step_ms(quick)
    report.add(
        Metric(
            "filters.tracker_step_ms",
            fused_ms,
            "ms",
            goal=Goal(1.0),
            note="markers + 3 filters + pose + IK + joint EKF, one 640x480 frame",
        )
    )
    report.add(
        Metric(
            "filters.tracker_step_vision_only_ms",
            vision_ms,
            "ms",
            note="the same without encoders (hidden markers searched in the whole image)",
        )
    )


def _tracker_step_ms(quick: bool) -> tuple[float, float]:
    """The whole arm-tracker step on simulated frames, ms: (with the encoders: markers,
    3 filters, pose, IK and the EKF; vision only: the same without the EKF)."""

    from bus.messages import RawImage
    from sensors.camera_frames import depth_m, rgb_pixels
    from tools.bench.arm_tracker_evaluate import collect_streams, sim_with_cameras, tracker_for

    configs = CONFIGS_DIR
    sim, cams = sim_with_cameras(configs, (((1.2, -0.6, 1.3), (0.45, 0.0, 0.2)),))
    frames, encoders = collect_streams(sim, 1.0 if quick else 3.0)
    decoded = []
    for stamp, f in sorted(frames.items()):
        rgb, depth = f.get("camera/cam0/rgb"), f.get("camera/cam0/depth")
        if isinstance(rgb, RawImage) and isinstance(depth, RawImage):
            decoded.append(
                (
                    stamp,
                    rgb_pixels(rgb),
                    depth_m(depth),
                )
            )
    out = []
    for with_encoders in (True, False):
        core = tracker_for(sim, cams)
        k = 0
        t_total = 0.0
        for i, (stamp, rgb, depth) in enumerate(decoded):
            while with_encoders and k < len(encoders) and encoders[k][0] <= stamp + 8_000_000:
                core.joint_state(*encoders[k])  # as they would have arrived by then
                k += 1
            if i == 0:
                core.step("cam0", stamp, rgb, depth)  # compile (or load) every kernel it uses
                continue
            t0 = time.perf_counter()
            core.step("cam0", stamp, rgb, depth)
            t_total += time.perf_counter() - t0
        out.append(t_total / (len(decoded) - 1) * 1e3)
    return out[0], out[1]
