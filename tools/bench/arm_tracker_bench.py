"""``hricell bench arm_tracker``: tool accuracy against the simulator's truth, raw vs the
per-point filters vs the joint-space EKF with the encoders, two realistic cameras, one
of them covered for 5 s."""

from __future__ import annotations

from configs import CONFIGS_DIR
from tools.bench.arm_tracker_evaluate import TrackerScenario, run_tracker_on_sim
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric

__all__ = ["run"]

CONFIGS = CONFIGS_DIR
VIEWS = (((1.3, 0.9, 1.3), (0.35, 0.0, 0.35)), ((1.2, -0.6, 1.3), (0.45, 0.0, 0.2)))


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the arm tracker accuracy metrics to ``report``."""
    quick = opts.quick
    seconds, cover = (6.0, (1, 1.0, 6.0)) if quick else (12.0, (1, 3.0, 8.0))
    result = run_tracker_on_sim(
        CONFIGS, TrackerScenario(views=VIEWS, seconds=seconds, occluded=cover)
    )
    note = (
        f"realistic sim, 2 cameras, cam1 covered {cover[1]:.0f}-{cover[2]:.0f} s, "
        f"{result.frames} frame times, {len(result.raw)} with all three estimates"
    )
    report.add(Metric("arm_tracker.rms_raw_m", result.rms("raw"), "m", note=note))
    report.add(
        Metric(
            "arm_tracker.rms_filtered_m",
            result.rms("filtered"),
            "m",
            baseline=result.rms("raw"),
            note="per-point constant-velocity filters (camera readings; the encoders referee)",
        )
    )
    report.add(
        Metric(
            "arm_tracker.filtered_over_raw",
            result.rms("filtered") / result.rms("raw"),
            "ratio",
            goal=Goal(0.8),
            note="per-point filters / raw tool RMS: wrong depths ridden through, not adopted",
        )
    )
    alone = run_tracker_on_sim(
        CONFIGS,
        TrackerScenario(views=VIEWS, seconds=seconds, occluded=cover, encoder_referee=False),
    )
    report.add(
        Metric(
            "arm_tracker.filtered_over_raw_cameras_only",
            alone.rms("filtered") / alone.rms("raw"),
            "ratio",
            note="the same with the encoders not refereeing: the cameras judge each other "
            "(one camera while cam1 is covered)",
        )
    )
    report.add(
        Metric(
            "arm_tracker.rms_fused_m",
            result.rms("fused"),
            "m",
            baseline=result.rms("raw"),
            note="joint-space EKF: encoders predict, markers correct",
        )
    )
    report.add(
        Metric(
            "arm_tracker.rms_encoders_m",
            result.rms("encoders"),
            "m",
            note="FK of the encoders alone (sag, backlash, quantisation)",
        )
    )
    report.add(
        Metric(
            "arm_tracker.fused_over_raw",
            result.rms("fused") / result.rms("raw"),
            "ratio",
            goal=Goal(0.5),
            note="fused / raw tool RMS",
        )
    )
    report.add(
        Metric(
            "arm_tracker.max_step_sigma",
            result.max_step_sigma(),
            "sigma",
            goal=Goal(3.0),
            note=f"largest jump of the fused estimate within 0.5 s of the cover going on "
            f"or off, in the EKF's own sigmas ({len(result.steps)} frames)",
        )
    )
    plate = run_tracker_on_sim(
        CONFIGS,
        TrackerScenario(views=VIEWS, seconds=3.0 if quick else 8.0, targets="aruco_plate"),
    )
    note = f"ArUco plate instead of the coloured markers, {len(plate.raw)} frame times"
    report.add(Metric("arm_tracker.aruco_rms_raw_m", plate.rms("raw"), "m", note=note))
    report.add(
        Metric(
            "arm_tracker.aruco_rms_fused_m",
            plate.rms("fused"),
            "m",
            note="the same EKF on the plate's three corners",
        )
    )
