"""``hricell safety-check RECORDING_OR_SKELETON_FILE... [--json FILE]``: the safety-rule
test on recorded skeleton streams (see docs/safety.md, section "safety-check").

Exit codes: 0 every file checked with zero violations; 1 a violation somewhere; 2 a
file could not be read (one line per file on stderr; the other files are still
checked and reported).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bus.errors import HricellError
from configs import CONFIGS_DIR, resolve
from safety import load_safety_config
from tools.safety_check.core import CheckResult, CheckSettings, run_check
from tools.safety_check.streams import DEFAULT_DISTANCE_M, Placement, load_skeleton_stream

__all__ = ["DEFAULT_CONFIG", "DEFAULT_ROBOT", "add_parser", "run", "table"]

DEFAULT_CONFIG = CONFIGS_DIR / "safety.toml"
DEFAULT_ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``safety-check`` to the CLI."""
    p = sub.add_parser(
        "safety-check",
        help="replay recorded skeleton streams against the simulated robot cycle under "
        "the safety supervisor; table of separations, margins, stops and violations",
    )
    p.add_argument(
        "files",
        nargs="+",
        type=Path,
        metavar="RECORDING_OR_SKELETON_FILE",
        help="MCAP recordings of human/skeletons, or Kinect MSRC-12 / KinectReader files",
    )
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument("--config", type=resolve, default=DEFAULT_CONFIG, help="safety config (TOML)")
    p.add_argument("--robot", type=resolve, default=DEFAULT_ROBOT, help="robot description (TOML)")
    p.add_argument(
        "--distance",
        type=float,
        default=DEFAULT_DISTANCE_M,
        help="Kinect files: the person's mean spine-base distance in front of the robot, m",
    )
    p.add_argument(
        "--base-T-kinect",
        dest="base_T_kinect",
        type=float,
        nargs=6,
        metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
        help="Kinect files: the sensor's pose in the robot base frame (m, rad) "
        "instead of the automatic placement",
    )
    p.add_argument(
        "--offset",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("DX", "DY", "DZ"),
        help="shift every joint by this after placement, m (Kinect and MCAP)",
    )
    p.add_argument("--rate", type=float, default=100.0, help="supervisor cycle rate, Hz")
    p.add_argument(
        "--latency", type=float, default=0.0, help="skeletons arrive this long after their stamp, s"
    )
    p.add_argument("--max-seconds", type=float, help="replay at most this much of each stream")
    p.add_argument(
        "--all-joints-at-limit",
        dest="planned_motion",
        action="store_false",
        help="bound the robot's speed with every joint at its limit instead of by its "
        "planned motion (the current and next move)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="judge the recording as it is: no plausibility check of its skeletons, every "
        "violation counted in 'violations' (the supervisor still checks its input)",
    )


def table(results: list[CheckResult], failed: dict[str, str]) -> Table:
    """The results as a rich table (failed files last)."""
    t = Table(title="hricell safety-check", show_lines=False)
    for col, justify in (
        ("recording", "left"),
        ("s", "right"),
        ("person m", "right"),
        ("min sep m", "right"),
        ("min margin m", "right"),
        ("stopped s", "right"),
        ("slowed s", "right"),
        ("stops", "right"),
        ("moves/min (alone)", "right"),
        ("violations", "right"),
        ("at implausible", "right"),
        ("implausible frames", "right"),
        ("skipped", "right"),
    ):
        t.add_column(col, justify=justify)  # type: ignore[arg-type]

    def f(v: float | None, nd: int) -> str:
        return "-" if v is None else f"{v:.{nd}f}"

    for r in results:
        t.add_row(
            r.name,
            f(r.duration_s, 1),
            f(r.person_distance_m, 2),
            f(r.min_separation_m, 3),
            f(r.min_margin_m, 3),
            f(r.time_stopped_s, 2),
            f(r.time_slowed_s, 2),
            str(r.stops),
            f"{r.moves_per_min:.1f} ({r.moves_per_min_alone:.1f})",
            str(r.violations) if r.violations == 0 else f"[bold red]{r.violations}[/]",
            str(r.violations_at_implausible),
            str(r.implausible_frames),
            str(r.skipped),
        )
    for name in failed:
        t.add_row(Path(name).stem, "[red]unreadable[/]", *["-"] * 11)
    return t


def run(args: argparse.Namespace) -> int:
    """Run ``hricell safety-check``."""
    config = load_safety_config(args.config)
    placement = Placement(
        distance_m=args.distance,
        base_T_kinect=tuple(args.base_T_kinect) if args.base_T_kinect else None,
        offset_m=tuple(args.offset),
    )
    settings = CheckSettings(
        rate_hz=args.rate,
        latency_s=args.latency,
        max_seconds=args.max_seconds,
        strict=args.strict,
        planned_motion=args.planned_motion,
    )
    results: list[CheckResult] = []
    failed: dict[str, str] = {}
    for path in args.files:
        try:
            stream = load_skeleton_stream(path, placement, config.frame_id)
        except (HricellError, OSError) as exc:
            msg = str(exc) if isinstance(exc, HricellError) else f"{path}: {exc.strerror}"
            failed[str(path)] = msg
            print(msg, file=sys.stderr)
            continue
        for line in stream.skipped[:3]:
            print(f"skipped: {line}", file=sys.stderr)
        if len(stream.skipped) > 3:
            print(f"skipped: ... {len(stream.skipped) - 3} more in {path}", file=sys.stderr)
        results.append(run_check(stream, config, args.robot, settings))
    Console(width=180).print(table(results, failed))
    alone = sum(r.moves_done_alone for r in results)
    if alone:
        minutes = sum(r.duration_s for r in results) / 60.0
        done = sum(r.moves_done for r in results)
        print(
            f"productivity: {done / minutes:.1f} moves/min with the person, "
            f"{alone / minutes:.1f} alone ({done / alone:.2f})"
        )
    if failed:
        print(f"{len(failed)} file(s) could not be checked: {', '.join(failed)}", file=sys.stderr)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {
            "recordings": [r.to_json() for r in results],
            "failed": [{"path": p, "error": e} for p, e in failed.items()],
            "settings": {
                "config": str(args.config),
                "robot": str(args.robot),
                "rate_hz": args.rate,
                "latency_s": args.latency,
                "max_seconds": args.max_seconds,
                "strict": args.strict,
                "planned_motion": args.planned_motion,
            },
        }
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    if failed:
        return 2
    return 1 if any(r.violations for r in results) else 0
