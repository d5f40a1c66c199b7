"""The pipeline benchmark's metrics: the goal point with its per-stage breakdown, the
scaling table, the tracker's per-frame cost per people count, and memory."""

from __future__ import annotations

from typing import TYPE_CHECKING

from tools.bench.framework import BenchReport, Goal, Metric, percentile
from tools.bench.pipeline_baseline import InProcess
from tools.bench.pipeline_frames import CAMERAS, FPS, FrameSet
from tools.bench.pipeline_memory import MemoryWatch
from tools.bench.pipeline_probe import PointResult

if TYPE_CHECKING:
    from tools.bench.pipeline_bench import PipelineRun

__all__ = ["critical_path_ms", "report_long", "report_pipeline"]

Point = tuple[int, int]


def _p(values: list[float], q: float) -> float:
    return percentile(sorted(values), q) if values else float("nan")


def critical_path_ms(base: InProcess, cameras: tuple[str, ...]) -> list[float]:
    """Per instant of the in-process run: the slowest camera's decode + track, then a
    supervisor cycle (what the pipeline would take with no bus and a core per camera)."""
    n = len(base.tracker_ms[cameras[0]])
    return [
        max(base.tracker_ms[c][i] for c in cameras) + base.supervisor_ms[cameras[-1]][i]
        for i in range(n)
    ]


def report_pipeline(
    report: BenchReport,
    points: tuple[Point, ...],
    main_point: Point,
    sets: dict[int, FrameSet],
    base: dict[int, InProcess],
    run: PipelineRun,
    paced: InProcess | None = None,
) -> None:
    """Add every metric of the (non-long) run to ``report`` (``paced``: the in-process
    run of the main point's frames at the camera rate, if made)."""
    main = run.results[main_point]
    _goal_point(report, main, base[main_point[0]], sets[main_point[0]])
    _stages(report, main, base[main_point[0]], run.transit_ms, sets[main_point[0]])
    for point in points:
        r = run.results[point]
        lat = r.latencies()
        people, n = point
        report.add(
            Metric(
                f"pipeline.latency_p99_ms_{people}p_{n}c",
                _p(lat, 0.99),
                "ms",
                note=f"p50 {_p(lat, 0.5):.1f} ms, {r.dropped} of {len(r.stamps) * n} frames "
                f"dropped, {r.people_seen:.1f} people per skeleton message; baseline in-process",
                baseline=_p(critical_path_ms(base[people], r.cameras), 0.99),
            )
        )
        report.add(Metric(f"pipeline.frames_dropped_{people}p_{n}c", float(r.dropped), "frames"))
    _people_cost(report, base)
    if paced is not None:
        _paced(report, main_point[0], base[main_point[0]], paced)
    _memory(report, run.memory)


def _goal_point(report: BenchReport, main: PointResult, base: InProcess, frames: FrameSet) -> None:
    cams = main.cameras
    ideal = critical_path_ms(base, cams)
    lat = main.latencies()
    note = (
        f"{len(cams)} cameras, {frames.people} people, {FPS:.0f} fps, {len(lat)} frame "
        f"instants ({frames.payload_bytes / 1024:.0f} KiB per frame); baseline the same "
        "frames through the same cores in one process, no bus: the slowest camera's "
        "decode + track, then a supervisor cycle"
    )
    report.add(
        Metric("pipeline.latency_p50_ms", _p(lat, 0.5), "ms", note=note, baseline=_p(ideal, 0.5))
    )
    serial = base.frame_ms
    report.add(
        Metric(
            "pipeline.latency_p99_ms",
            _p(lat, 0.99),
            "ms",
            goal=Goal(15.0),
            note=f"one camera after the other in one process: p50 {_p(serial, 0.5):.1f}, "
            f"p99 {_p(serial, 0.99):.1f} ms",
            baseline=_p(ideal, 0.99),
        )
    )
    report.add(Metric("pipeline.latency_max_ms", max(lat), "ms", baseline=max(ideal)))
    done = ", ".join(
        f"{c} {main.processed[c]}/{len(main.stamps)} (inbox dropped {main.inbox_dropped[c]})"
        for c in cams
    )
    report.add(
        Metric(
            "pipeline.frames_dropped",
            float(main.dropped),
            "frames",
            goal=Goal(0.0),
            note=f"frames published but not tracked, all trackers; tracked {done}; "
            f"{main.late_publishes} instants published > 5 ms late by the player",
        )
    )
    for k, (service, busy) in enumerate(main.busy.items()):
        report.add(
            Metric(
                f"pipeline.busy_{service}",
                busy,
                "cpu s/s",
                note=""
                if k
                else "CPU seconds per wall second over the point (warm-up included): a "
                "single-threaded service near 1 has no time to spare; player = this process",
            )
        )


def _stages(
    report: BenchReport,
    main: PointResult,
    base: InProcess,
    transit_ms: list[float],
    frames: FrameSet,
) -> None:
    """Where the time goes: tracker stage, supervisor stage, transit."""
    cams = main.cameras
    tracked = [x for c in cams for x in base.tracker_ms[c]]
    stages = ", ".join(
        f"{k} {v:.2f}" for k, v in base.stages_ms.items() if k not in ("refine", "finish")
    )
    report.add(
        Metric(
            "pipeline.skeleton_latency_p50_ms",
            _p(main.skeleton_ms, 0.5),
            "ms",
            note="stage 1: depth frame published -> skeleton message received (transit, "
            "queue, decode, track, publish); baseline decode + track in one process, "
            f"median ms: {stages}",
            baseline=_p(tracked, 0.5),
        )
    )
    report.add(
        Metric(
            "pipeline.skeleton_latency_p99_ms",
            _p(main.skeleton_ms, 0.99),
            "ms",
            baseline=_p(tracked, 0.99),
        )
    )
    sup = [x for c in cams for x in base.supervisor_ms[c]]
    report.add(
        Metric(
            "pipeline.supervisor_latency_p50_ms",
            _p(main.supervisor_ms, 0.5),
            "ms",
            note="stage 2: the last camera's skeleton message received -> override "
            "received; baseline the supervisor cycle on a skeleton message in one process",
            baseline=_p(sup, 0.5),
        )
    )
    report.add(
        Metric(
            "pipeline.supervisor_latency_p99_ms",
            _p(main.supervisor_ms, 0.99),
            "ms",
            baseline=_p(sup, 0.99),
        )
    )
    report.add(
        Metric(
            "pipeline.frame_transit_p50_ms",
            _p(transit_ms, 0.5),
            "ms",
            note=f"a {frames.payload_bytes / 1024:.0f} KiB payload to a peer of the same "
            f"router and back, halved (raw zenoh, {len(transit_ms)} at {FPS:.0f} Hz)",
        )
    )
    report.add(Metric("pipeline.frame_transit_p99_ms", _p(transit_ms, 0.99), "ms"))


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else 0.0


def _paced(report: BenchReport, people: int, back_to_back: InProcess, paced: InProcess) -> None:
    """The tracker's cost per frame at the camera's pace against back to back."""
    cams = tuple(c.name for c in CAMERAS)
    t = [x for c in cams for x in paced.tracker_ms[c]]
    b = [x for c in cams for x in back_to_back.tracker_ms[c]]
    report.add(
        Metric(
            f"pipeline.tracker_ms_{people}p_paced",
            _p(t, 0.5),
            "ms",
            baseline=_p(b, 0.5),
            note=f"the same frames in one process at the camera rate, idle between "
            f"instants as the services are (p99 {_p(t, 0.99):.1f}); baseline back to back",
        )
    )


def _people_cost(report: BenchReport, base: dict[int, InProcess]) -> None:
    """The tracker's cost per camera frame against the number of people."""
    cams = tuple(c.name for c in CAMERAS)
    steps = {}
    for people in sorted(base):
        t = [x for c in cams for x in base[people].tracker_ms[c]]
        steps[people] = _p(t, 0.5)
        st = ", ".join(
            f"{k} {v:.2f}"
            for k, v in base[people].stages_ms.items()
            if k not in ("refine", "finish")
        )
        r = [x for c in cams for x in base[people].after_ms[c]]
        report.add(
            Metric(
                f"pipeline.tracker_ms_{people}p",
                steps[people],
                "ms",
                note=f"decode + track per camera frame in one process, median (p99 "
                f"{_p(t, 0.99):.1f}); {base[people].people_seen:.1f} people tracked; ms: {st}; "
                f"after the message (gestures, background update, the next frame's "
                f"hypotheses): mean {_mean(r):.2f}, p99 {_p(r, 0.99):.1f}",
            )
        )
    if 1 in steps and 4 in steps:
        report.add(
            Metric(
                "pipeline.cost_4p_over_1p",
                steps[4] / steps[1],
                "ratio",
                goal=Goal(4.0),
                note="tracker cost per frame at 4 people / at 1: <= 4 is no worse than "
                f"linear in people (2 people / 1: {steps.get(2, float('nan')) / steps[1]:.2f})",
            )
        )


def _memory(report: BenchReport, memory: dict[int, MemoryWatch]) -> None:
    growth = {
        f"{s} ({cams}c)": ab for cams, w in memory.items() for s, ab in w.first_last_mb().items()
    }
    worst = max(growth, key=lambda s: growth[s][1] - growth[s][0])
    detail = ", ".join(f"{s} {a:.0f}->{z:.0f}" for s, (a, z) in growth.items())
    spans = ", ".join(f"{w.span_s:.0f} s ({c}c)" for c, w in memory.items())
    report.add(
        Metric(
            "pipeline.rss_growth_mb",
            growth[worst][1] - growth[worst][0],
            "MiB",
            note=f"largest growth of a service's resident set over a cell's measured points "
            f"({spans}): {worst}; MiB: {detail}; the 10-minute flatness check is --long",
        )
    )


def report_long(
    report: BenchReport, main_point: Point, result: PointResult, memory: MemoryWatch
) -> None:
    """Add the ``--long`` run's metrics: memory slope, latency, drops."""
    slopes = memory.slope_mb_per_min(skip_s=60.0)
    worst = max(slopes, key=lambda s: slopes[s])
    detail = ", ".join(f"{s} {a:.0f}->{z:.0f}" for s, (a, z) in memory.first_last_mb().items())
    lat = result.latencies()
    report.add(
        Metric(
            "pipeline.long_rss_slope_mb_per_min",
            slopes[worst],
            "MiB/min",
            goal=Goal(1.0),
            note=f"{memory.span_s / 60:.0f} min at {main_point[1]} cameras, {main_point[0]} "
            f"people: the steepest resident-set slope after the first minute ({worst}); "
            f"MiB: {detail}",
        )
    )
    report.add(
        Metric(
            "pipeline.long_latency_p99_ms",
            _p(lat, 0.99),
            "ms",
            note=f"p50 {_p(lat, 0.5):.1f} ms over {len(lat)} instants",
        )
    )
    report.add(Metric("pipeline.long_frames_dropped", float(result.dropped), "frames"))
