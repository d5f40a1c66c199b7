"""``hricell bench arm_tracker``: tool accuracy against the simulator's truth, raw vs the
per-point filters vs the fusion with the encoders, in two camera views."""

from __future__ import annotations

from pathlib import Path

from services.arm_tracker.evaluate import run_tracker_on_sim
from services.bench.framework import BenchReport, Goal, Metric

__all__ = ["run"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
VIEW = ((1.3, 0.9, 1.3), (0.35, 0.0, 0.35))


def run(report: BenchReport, quick: bool) -> None:
    """Add the arm tracker accuracy metrics to ``report``."""
    result = run_tracker_on_sim(CONFIGS, VIEW[0], VIEW[1], 3.0 if quick else 6.0)
    note = f"realistic sim, one camera, {result.frames} frames, {len(result.raw)} with all three"
    report.add(Metric("arm_tracker.rms_raw_m", result.rms("raw"), "m", note=note))
    report.add(
        Metric(
            "arm_tracker.rms_filtered_m",
            result.rms("filtered"),
            "m",
            note="per-point constant-velocity filters",
        )
    )
    report.add(
        Metric("arm_tracker.rms_fused_m", result.rms("fused"), "m", note="fused with the encoders")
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
