"""``hricell bench [PART ...] [--quick] [--long] [--json FILE] [--profile PART]``.

Runs the parts named (default ``all``: every part in :data:`services.bench.PARTS`),
prints one table (figure, baseline, ratio, goal, met/MISSED) and the goals, and
writes the metrics as JSON. Each part runs in a fresh interpreter of its own
(:mod:`services.bench.isolated`), so none measures in the state another left; a part
that fails is reported and the others still run (exit code 1). While they run, a
thread of this process times a fixed piece of Python work once a second
(:mod:`services.bench.machine_gauge`): ``machine.slowdown_<part>`` says how much slower
than at its fastest in the run the machine was while that part ran. ``--profile PART``
runs that part in this process under pyinstrument and writes
``<profile-dir>/profile-PART.html``; the pipeline part also records a py-spy flame
graph of each service process it runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from services.bench import PARTS, BenchOptions, BenchReport, load_part
from services.bench.framework import Metric
from services.bench.isolated import BenchPartError, run_isolated
from services.bench.machine_gauge import MachineGauge, slowdown_over

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """Add the ``bench`` subcommand to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        "bench", help=f"run benchmarks (parts: {', '.join(PARTS)}, or 'all'); one table"
    )
    p.add_argument("parts", nargs="*", default=["all"])
    p.add_argument("--quick", action="store_true", help="short runs for a smoke test")
    p.add_argument(
        "--long", action="store_true", help="the run-length checks too (pipeline: 10 minutes)"
    )
    p.add_argument("--json", type=Path, help="write the metrics here")
    p.add_argument(
        "--profile",
        metavar="PART",
        help="run PART under pyinstrument and write <profile-dir>/profile-PART.html",
    )
    p.add_argument("--profile-dir", type=Path, default=Path("out"), help="where profiles go")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark parts ``args`` names; 0, 1 if a part failed, 2 on a usage error."""
    parts = list(PARTS) if args.parts == ["all"] else list(args.parts)
    if args.profile:
        if args.parts not in (["all"], [args.profile]):
            print(
                "hricell bench: --profile PART runs PART alone; name no other part", file=sys.stderr
            )
            return 2
        parts = [args.profile]
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        print(
            f"hricell bench: unknown part(s) {', '.join(unknown)}; parts: {', '.join(PARTS)}",
            file=sys.stderr,
        )
        return 2
    opts = BenchOptions(
        quick=args.quick,
        long=args.long,
        profile_dir=args.profile_dir if args.profile else None,
    )
    report = BenchReport()
    profiles: list[Path] = []
    failed: list[str] = []
    windows: dict[str, tuple[float, float]] = {}
    with MachineGauge() as gauge:
        for part in parts:
            print(f"running bench part {part} ...", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            if args.profile:
                profiles.append(_profiled(part, load_part(part), report, opts, args.profile_dir))
            else:
                try:
                    run_isolated(part, report, opts)
                except BenchPartError as exc:
                    print(f"hricell bench: {exc}", file=sys.stderr, flush=True)
                    failed.append(part)
                    continue
            windows[part] = (t0, time.monotonic())
            print(f"bench part {part}: {windows[part][1] - t0:.0f} s", file=sys.stderr, flush=True)
    _add_slowdowns(report, gauge, windows)
    print(report.table())
    print()
    print(report.goals())
    if args.json:
        report.write_json(args.json)
        print(f"wrote {args.json}")
    for path in profiles:
        print(f"wrote profile {path}")
    if args.profile:
        for svg in sorted(args.profile_dir.glob(f"profile-{args.profile}-*.svg")):
            if svg.stat().st_mtime >= report.started:
                print(f"wrote profile {svg}")
    if failed:
        print(f"hricell bench: part(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _add_slowdowns(
    report: BenchReport, gauge: MachineGauge, windows: dict[str, tuple[float, float]]
) -> None:
    """Each part's ``machine.slowdown_<part>``: how much slower than at its fastest the
    machine ran a fixed piece of work while the part ran (context, not a goal)."""
    samples = gauge.samples
    if not samples:
        return
    fastest_ms = min(s.cost_s for s in samples) * 1e3
    for part, (t0, t1) in windows.items():
        sd = slowdown_over(samples, t0, t1)
        if sd is None:
            continue
        report.add(
            Metric(
                f"machine.slowdown_{part}",
                sd.p50,
                "ratio",
                note=(
                    f"median while {part} ran; worst {sd.worst:.2f}, {sd.samples} samples: "
                    f"the same Python work once a second over its fastest ({fastest_ms:.2f} "
                    "ms CPU) in this run"
                ),
            )
        )


def _profiled(part: str, fn: Any, report: BenchReport, opts: BenchOptions, folder: Path) -> Path:
    from pyinstrument import Profiler

    profiler = Profiler(interval=0.001)
    profiler.start()
    try:
        fn(report, opts)
    finally:
        profiler.stop()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"profile-{part}.html"
    path.write_text(profiler.output_html())
    return path
