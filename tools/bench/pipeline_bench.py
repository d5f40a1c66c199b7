"""``hricell bench pipeline``: depth frames published -> speed override received, through
the real services on a real zenoh bus (router, one skeleton tracker per camera, the
safety supervisor: each its own process), at 30 fps, for 1, 2 and 4 people and 1 and
2 cameras.

The frames are rendered once beforehand (:mod:`tools.bench.pipeline_frames`) and
played from this process (:mod:`tools.bench.pipeline_probe`), so what is
measured is the pipeline, not the simulator. Baselines in the same run
(:mod:`tools.bench.pipeline_baseline`): the same frames through the same cores
in this process without the bus, and a frame-sized payload's transit over the same
router. Each camera count runs in a cell of its own (the supervisor holds every
skeleton source it has seen for good), primed with a few seconds of frames before
its first point so that first-use costs are not measured. Memory: the services'
resident sets over the run (``--long``: 10 minutes at 2 cameras and 2 people).
Last, the demo's whole cell (:mod:`tools.bench.pipeline_demo`): every service of
``configs/demo.toml`` at the demo's camera rates, its depth frame -> override latency
per camera from its own recording (not with ``--quick``); the part first prints how
its own cell differs from the demo's.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from configs import CONFIGS_DIR
from tools.bench.framework import BenchOptions, BenchReport
from tools.bench.pipeline_baseline import InProcess, frame_transit_ms, in_process
from tools.bench.pipeline_cell import (
    HOST,
    PipelineCell,
    connect,
    profile_services,
    tracker_name,
    wait_profiles,
    write_cell_config,
)
from tools.bench.pipeline_demo import (
    DEMO_PLAN,
    demo_baseline,
    differences_text,
    measure_demo_cell,
    report_demo_cell,
)
from tools.bench.pipeline_frames import CAMERAS, FPS, FrameSet, render_frames
from tools.bench.pipeline_memory import MemoryWatch, cpu_s
from tools.bench.pipeline_probe import PointResult, Probe
from tools.bench.pipeline_report import report_long, report_pipeline

__all__ = ["LONG_S", "MAIN", "POINTS", "PipelineRun", "Plan", "run"]

CONFIGS = CONFIGS_DIR
#: (people, cameras) of the scaling table.
POINTS = ((1, 1), (2, 1), (4, 1), (1, 2), (2, 2), (4, 2))
QUICK_POINTS = ((2, 2),)
#: The point of the issue's goal: 2 cameras, 2 people.
MAIN = (2, 2)
LONG_S = 600.0


@dataclass(frozen=True)
class Plan:
    """How long each phase runs.

    Attributes:
        points: (people, cameras) to measure.
        loop_s: Length of the rendered loop of frames.
        prime_s: Frames played into a freshly started cell before its first point.
        warm_s: Frames played at the start of each point, not measured.
        measure_s: Measured seconds of a point.
        main_measure_s: Measured seconds of :data:`MAIN`.
        transit_n: Frame-sized payloads echoed for the transit baseline.
    """

    points: tuple[tuple[int, int], ...]
    loop_s: float
    prime_s: float
    warm_s: float
    measure_s: float
    main_measure_s: float
    transit_n: int


def plan_for(opts: BenchOptions) -> Plan:
    """The quick (smoke) or full plan."""
    if opts.quick:
        return Plan(QUICK_POINTS, 2.0, 2.0, 1.0, 2.0, 2.0, 30)
    return Plan(POINTS, 4.0, 6.0, 2.0, 10.0, 20.0, 150)


@dataclass
class PipelineRun:
    """Everything measured, for the report.

    Attributes:
        results: Per (people, cameras) point.
        transit_ms: One-way times of frame-sized payloads.
        memory: Per camera count, the resident sets over that cell's points.
        long: The ``--long`` run, if any, and its memory.
    """

    results: dict[tuple[int, int], PointResult] = field(default_factory=dict)
    transit_ms: list[float] = field(default_factory=list)
    memory: dict[int, MemoryWatch] = field(default_factory=dict)
    long: tuple[PointResult, MemoryWatch] | None = None


def _cell_points(
    cams: int, plan: Plan, sets: dict[int, FrameSet], opts: BenchOptions, out: PipelineRun
) -> None:
    """Launch the ``cams``-camera cell and measure its points into ``out``."""
    from services.cellconfig import load_cell_config
    from tools.bench.bus_bench import free_tcp_port

    cameras = CAMERAS[:cams]
    names = {c.name: tracker_name(c.name) for c in cameras}
    services = (*names.values(), "safety")
    played = tuple(names)
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        path = write_cell_config(Path(tmp), endpoint, cameras, CONFIGS)
        cell = load_cell_config(path)
        with PipelineCell(path, Path(tmp) / "logs"):
            bus = connect(cell.bus_for(cell.host(HOST)), endpoint, 60.0)
            probe = Probe(bus, names)
            try:
                probe.wait_for(services, 120.0)
                first = sets[min(sets)]
                probe.start_joint_states(first.joint_names, first.q_home_rad)
                if not out.transit_ms:
                    out.transit_ms = frame_transit_ms(
                        bus, endpoint, first.payload_bytes, plan.transit_n
                    )
                _say(f"{cams} camera(s): priming the services for {plan.prime_s:.0f} s")
                probe.prime(sets[max(sets)], played, plan.prime_s, 120.0)
                pids = {s: probe.heartbeats[s].pid for s in services}
                with MemoryWatch(pids, 1.0) as memory:
                    for people, n in plan.points:
                        if n != cams:
                            continue
                        main = (people, n) == MAIN
                        seconds = plan.main_measure_s if main else plan.measure_s
                        spies = []
                        if main and opts.profile_dir is not None:
                            spies = profile_services(pids, plan.warm_s + seconds, opts.profile_dir)
                        _say(f"{people} people, {n} camera(s): {seconds:.0f} s")
                        cpu0, t0 = _cpu(pids), time.monotonic()
                        r = probe.play(sets[people], played, plan.warm_s, seconds)
                        cpu1, wall = _cpu(pids), time.monotonic() - t0
                        r.busy = {s: (cpu1[s] - cpu0[s]) / wall for s in cpu0 if s in cpu1}
                        out.results[(people, n)] = r
                        wait_profiles(spies)
                        _check_alive(probe, pids, Path(tmp) / "logs")
                out.memory[cams] = memory
                if opts.long and cams == MAIN[1]:
                    _say(f"the {LONG_S:.0f} s run at {MAIN[0]} people, {MAIN[1]} cameras")
                    with MemoryWatch(pids, 10.0) as long_memory:
                        result = probe.play(sets[MAIN[0]], played, plan.warm_s, LONG_S)
                    out.long = (result, long_memory)
            finally:
                probe.close()
                bus.close()


def _check_alive(probe: Probe, pids: dict[str, int], logs: Path) -> None:
    """Raise if a service was restarted (a crash is a result, not noise to average)."""
    for service, pid in pids.items():
        now = probe.heartbeats[service].pid
        if now != pid:
            log = logs / f"{service}.log"
            tail = log.read_text().splitlines()[-5:] if log.exists() else []
            raise RuntimeError(
                f"{service} was restarted during the benchmark (pid {pid} -> {now}); "
                "its log ends: " + " | ".join(tail)
            )


def _cpu(pids: dict[str, int]) -> dict[str, float]:
    """CPU seconds used so far by each service and by this process (``player``)."""
    got = {s: cpu_s(p) for s, p in pids.items()}
    out = {s: v for s, v in got.items() if v is not None}
    t = os.times()
    out["player"] = t.user + t.system
    return out


def _say(text: str) -> None:
    print(f"bench pipeline: {text}", file=sys.stderr, flush=True)


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the pipeline metrics to ``report``."""
    print(differences_text(), file=sys.stderr, flush=True)
    plan = plan_for(opts)  # both plans hold MAIN, where the --long run goes
    counts = sorted({p for p, _ in plan.points})
    sets: dict[int, FrameSet] = {}
    base: dict[int, InProcess] = {}
    for people in counts:
        _say(f"rendering {plan.loop_s:.0f} s of {people} people walking, {len(CAMERAS)} cameras")
        sets[people] = render_frames(people, plan.loop_s, CONFIGS)
        # Before any cell starts, so it has the machine to itself (and the kernels
        # the services load are compiled and cached by then).
        base[people] = in_process(
            sets[people], tuple(c.name for c in CAMERAS), CONFIGS, round(plan.warm_s * FPS)
        )
    # The same at the camera's pace: what the trackers' work costs with the process idle
    # between frames, as in the services (a shared host gives an idle core back cold).
    paced = in_process(
        sets[MAIN[0]], tuple(c.name for c in CAMERAS), CONFIGS, round(plan.warm_s * FPS), True
    )
    demo_base = None
    if not opts.quick:  # the demo's cell takes minutes to come up: not a smoke test's
        _say(f"the demo's frames: {DEMO_PLAN.frames_s:.0f} s of its scenario, cores in process")
        demo_base = demo_baseline(DEMO_PLAN)
    measured = PipelineRun()
    for cams in sorted({c for _, c in plan.points}):
        _cell_points(cams, plan, sets, opts, measured)
    demo_cell = None if demo_base is None else measure_demo_cell(DEMO_PLAN)
    report_pipeline(report, plan.points, MAIN, sets, base, measured, paced)
    if demo_cell is not None and demo_base is not None:
        report_demo_cell(report, demo_cell, demo_base)
    if measured.long is not None:
        report_long(report, MAIN, *measured.long)
