"""``hricell bench [PART ...] [--quick] [--long] [--json FILE] [--profile PART]``.

Runs the parts named (default ``all``: every part in :data:`tools.bench.PARTS`),
prints one table (figure, baseline, ratio, goal, met/MISSED) and the goals, and
writes the metrics as JSON. Each part runs in a fresh interpreter of its own
(:mod:`tools.bench.isolated`), so none measures in the state another left; a part
that fails is reported and the others still run (exit code 1). ``--profile PART``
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

from tools.bench import PARTS, BenchOptions, BenchReport, load_part
from tools.bench.isolated import BenchPartError, run_isolated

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
        print(f"bench part {part}: {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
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
