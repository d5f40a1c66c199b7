"""``hricell bench diagnosis``: the sim-vs-real diagnosis on its scored sets: joint
recordings with concealed effects (diagnosis/generate.py) and MCAP recordings of
the simulated cell with concealed camera effects and braking delays
(diagnosis/mcap_cases.py): identification rates, the null clean rate, the
parameter error, held-out residual over noise, and seconds of diagnosis per minute
of recording."""

from __future__ import annotations

from diagnosis.generate import bench_cases, load_arm
from diagnosis.score import SCORED_SEED, run_cases
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric

__all__ = ["run"]


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the diagnosis metrics to ``report``."""
    quick = opts.quick
    arm = load_arm()
    cases = bench_cases(SCORED_SEED, arm.dof, quick)
    score = run_cases(arm, cases)
    n = {k: sum(r.kind == k for r in score.results) for k in ("single", "pair", "null")}
    minutes = sum(r.minutes for r in score.results)
    report.add(
        Metric(
            "diagnosis.s_per_min",
            float(score.s_per_min),
            "s/min",
            goal=Goal(5.0),
            note=f"wall; joint channels, 6 joints at 250 Hz, {minutes:.1f} min of recordings; "
            f"CPU {score.cpu_s_per_min:.2f} s/min",
        )
    )
    report.add(
        Metric(
            "diagnosis.single_accuracy",
            float(score.rate("single")),
            "fraction",
            goal=Goal(0.9, higher_is_better=True),
            note=f"{n['single']} single-effect cases, exactly the hidden effect named",
        )
    )
    report.add(
        Metric(
            "diagnosis.pair_accuracy",
            float(score.rate("pair")),
            "fraction",
            goal=Goal(0.75, higher_is_better=True),
            note=f"{n['pair']} two-effect cases, both named and nothing else",
        )
    )
    report.add(
        Metric(
            "diagnosis.null_clean_rate",
            float(score.rate("null")),
            "fraction",
            goal=Goal(0.95, higher_is_better=True),
            note=f"{n['null']} null recordings without any finding",
        )
    )
    report.add(
        Metric(
            "diagnosis.param_error_median",
            float(score.param_error_median),
            "ratio",
            goal=Goal(0.15),
            note=f"relative error of {len(score.param_errors)} fitted hidden parameters",
        )
    )
    stream = [r for r in score.results if r.stream]
    report.add(
        Metric(
            "diagnosis.stream_case_accuracy",
            float(score.rate("stream")),
            "fraction",
            note=f"{len(stream)} cases of quantised encoders (14 and 16 bits, null and "
            "latency) and a frozen expected channel: the hidden effects named and only the "
            "frozen channel unexplained (also counted in their single / null rows)",
        )
    )
    med, within = score.heldout_ratio()
    report.add(
        Metric(
            "diagnosis.heldout_over_noise_median",
            float(med),
            "ratio",
            goal=Goal(1.2),
            note=f"held-out RMS / noise floor after the fit; {within:.2f} of cases within 1.2x",
        )
    )
    _torques(report, quick)
    _cameras(report, quick)


def _torques(report: BenchReport, quick: bool) -> None:
    """Concealed friction, offset, gain and payload on a simulated Panda's torque
    channels (diagnosis/torque_cases.py), the scored seeds."""
    from diagnosis.torque_cases import run_torque_cases, torque_cases

    score = run_torque_cases(torque_cases(SCORED_SEED, quick))
    n = len(score.results)
    for name, kind, what in (
        (
            "torque_single_accuracy",
            "single",
            "one hidden term on one joint, or a payload, exactly it found",
        ),
        (
            "torque_pair_accuracy",
            "pair",
            "friction on one joint and an offset on another, or a payload and friction",
        ),
        ("torque_null_clean_rate", "null", "no hidden term, none found"),
    ):
        report.add(Metric(f"diagnosis.{name}", float(score.rate(kind)), "fraction", note=what))
    report.add(
        Metric(
            "diagnosis.torque_param_error_median",
            float(score.param_error_median),
            "ratio",
            goal=Goal(0.15),
            note=f"{n} cases, 7 joints at 1 kHz, RNEA of the measured motion; "
            f"{score.s_per_min:.2f} s per minute of recording",
        )
    )


def _cameras(report: BenchReport, quick: bool) -> None:
    """The MCAP mode on recordings of the simulated cell with hidden camera effects
    and braking delays (diagnosis/mcap_cases.py), its own scored seeds."""
    from diagnosis.camera_score import run_camera_cases
    from diagnosis.mcap_cases import camera_cases

    score = run_camera_cases(camera_cases(SCORED_SEED, quick))
    n = {k: sum(r.kind == k for r in score.results) for k in ("single", "pair", "null")}
    minutes = sum(r.minutes for r in score.results)
    report.add(
        Metric(
            "diagnosis.mcap_s_per_min",
            float(score.s_per_min),
            "s/min",
            note=f"wall, whole MCAP diagnosis (1 camera at 2 fps, joints at 125 Hz, markers, "
            f"skeletons), {minutes:.1f} min of recordings; CPU {score.cpu_s_per_min:.2f} s/min",
        )
    )
    for name, kind, goal, what in (
        ("camera_single_accuracy", "single", 0.9, "single-effect cases, exactly it named"),
        ("camera_pair_accuracy", "pair", 0.75, "two-effect cases, both named, nothing else"),
        ("camera_null_clean_rate", "null", 0.95, "null recordings without any finding"),
    ):
        report.add(
            Metric(
                f"diagnosis.{name}",
                float(score.rate(kind)),
                "fraction",
                goal=Goal(goal, higher_is_better=True),
                note=f"{n[kind]} {what}",
            )
        )
    report.add(
        Metric(
            "diagnosis.camera_param_error_median",
            float(score.param_error_median),
            "ratio",
            goal=Goal(0.15),
            note=f"{len(score.param_errors)} fitted hidden effects (depth-signature error for "
            "depth-changing effects, relative error otherwise)",
        )
    )
    med, within = score.heldout_ratio()
    report.add(
        Metric(
            "diagnosis.camera_heldout_over_noise_median",
            float(med),
            "ratio",
            goal=Goal(1.2),
            note=f"held-out RMS / noise floor after the fit; {within:.2f} of cases within 1.2x",
        )
    )
