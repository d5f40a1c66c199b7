"""``hricell diagnose`` and ``hricell diagnose-bench`` (docs/diagnose.md).

``diagnose --expected CSV --measured CSV [--robot configs/robots/NAME.toml] --out DIR
[--write-effects FILE]``: the table mode. Exit 0 with a verdict of "match", 1 with
"mismatch" (the findings explain every channel), 3 with a channel left unexplained
("mismatch, partly explained" / "mismatch, unexplained"), 2 when an input is
malformed (``file:line:column: what is wrong``).
``--franka-log DIR`` converts the Franka Panda identification log into the two
tables (written into ``--out``) and diagnoses them.

``diagnose-bench [--set scored|dev] [--part joints|torques|cameras|all] [--quick]``:
recordings with concealed effects (joint tables; MCAP recordings of the simulated
cell with camera and braking effects), scored; prints the tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from bus.errors import ConfigError, HricellError
from configs import resolve
from diagnosis.unexplained import EXIT_CODES
from services.cellconfig import load_cell_config

if TYPE_CHECKING:
    from sim.scene import SimSettings

__all__ = ["add_parser", "load_sim_settings", "run", "run_bench"]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``diagnose`` and ``diagnose-bench`` to the CLI."""
    p = sub.add_parser(
        "diagnose",
        help="sim-vs-real diagnosis of a recording (MCAP) or of joint tables: locate the "
        "mismatch, name the effect left out, fit it, score it on held-out data",
    )
    p.add_argument(
        "recording",
        type=Path,
        nargs="?",
        help="an MCAP recording (docs/recording-format.md); needs --config (or --expected)",
    )
    p.add_argument(
        "--config",
        type=resolve,
        help="the cell config the recording came from (its [services.sim] is re-simulated)",
    )
    p.add_argument(
        "--max-frames",
        type=int,
        default=24,
        help="depth frames per camera the MCAP mode compares (evenly spread)",
    )
    p.add_argument(
        "--expected",
        type=Path,
        help="expected table (CSV), or with a recording: the expected recording (MCAP)",
    )
    p.add_argument("--measured", type=Path, help="measured table, CSV")
    p.add_argument(
        "--franka-log",
        type=Path,
        help="instead of the two tables: a Franka Panda identification log folder "
        "(../shared/data/franka_panda_ident_traj1)",
    )
    p.add_argument(
        "--robot",
        type=resolve,
        help="robot description: needed for gravity_sag, and its link inertias model the "
        "joint torques (tau<j>_nm columns, effort_nm in a recording)",
    )
    p.add_argument("--out", type=Path, required=True, help="report folder")
    p.add_argument("--write-effects", type=Path, help="write the fitted effects (TOML) here")
    p = sub.add_parser(
        "diagnose-bench",
        help="score the diagnosis on generated recordings with concealed effects",
    )
    p.add_argument("--set", choices=("scored", "dev"), default="scored")
    p.add_argument(
        "--part",
        choices=("joints", "torques", "cameras", "all"),
        default="all",
        help="joint tables (table mode), torque channels of a simulated Panda, and/or MCAP "
        "recordings with camera and braking effects",
    )
    p.add_argument("--quick", action="store_true", help="fewer cases")
    p.add_argument("--json", type=Path, help="write the per-case results here")


def run(args: argparse.Namespace) -> int:
    """``hricell diagnose``."""
    from diagnosis.diagnose import diagnose_tables
    from diagnosis.effects_file import write_effects
    from diagnosis.report import write_report
    from diagnosis.table import TableError, read_table, write_table

    if args.out.exists() and not args.out.is_dir():
        print(
            f"hricell diagnose: --out {args.out}: exists and is not a folder; give a folder "
            "for the report's files (the file is left as it is)",
            file=sys.stderr,
        )
        return 2
    if args.recording is not None:
        return _run_mcap(args)
    try:
        if args.franka_log is not None:
            from diagnosis.franka import franka_tables

            expected, measured = franka_tables(args.franka_log)
            for name, t in (("expected.csv", expected), ("measured.csv", measured)):
                write_table(args.out / name, t.t_s, t.names, t.values)
        elif args.expected is None or args.measured is None:
            print(
                "hricell diagnose: needs --expected and --measured (or --franka-log)",
                file=sys.stderr,
            )
            return 2
        else:
            expected, measured = read_table(args.expected), read_table(args.measured)
    except TableError as exc:
        print(f"hricell diagnose: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"hricell diagnose: {exc}", file=sys.stderr)
        return 2
    gravity = None
    arm = None
    if args.robot is not None:
        from diagnosis.generate import gravity_function
        from kinematics import ArmModel, load_robot_config

        try:
            arm = ArmModel.from_config(load_robot_config(args.robot))
        except HricellError as exc:
            print(f"hricell diagnose: {exc}", file=sys.stderr)
            return 2
        joints = [n for n in expected.joint_names if n in measured.names]
        if joints and len(joints) != arm.dof:
            print(
                f"hricell diagnose: {args.robot} has {arm.dof} joints, the tables {len(joints)}",
                file=sys.stderr,
            )
            return 2
        gravity = gravity_function(arm)
    t0 = time.perf_counter()
    try:
        diag = diagnose_tables(expected, measured, gravity, arm)  # type: ignore[arg-type]
    except ValueError as exc:
        print(f"hricell diagnose: {exc}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - t0
    for w in diag.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for line in write_report(diag, args.out):
        print(line)
    minutes = max(measured.duration_s, 1e-9) / 60.0
    print(
        f"({seconds:.2f} s for {measured.duration_s:.1f} s of recording, "
        f"{seconds / minutes:.2f} s per minute; report in {args.out})"
    )
    if args.write_effects is not None:
        write_effects(diag, args.write_effects, source=str(measured.path))
        print(f"wrote {args.write_effects}")
    return EXIT_CODES[str(diag.report["verdict"])]


def load_sim_settings(config: str | Path) -> tuple[SimSettings, Path]:
    """The ``[services.sim]`` settings of a cell config and the folder its paths
    resolve against.

    Raises:
        ConfigError: The config is invalid or has no service of kind ``sim``.
    """
    cfg = load_cell_config(config)
    sims = [s for s in cfg.services.values() if s.kind == "sim"]
    if not sims:
        raise ConfigError(
            str(config),
            "services",
            "no service of kind 'sim': the MCAP mode re-simulates the cell's "
            "[services.sim] settings (or give --expected OTHER.mcap)",
        )
    return sims[0].settings, Path(config).resolve().parent


def _run_mcap(args: argparse.Namespace) -> int:
    """``hricell diagnose RECORDING.mcap --config CELL.toml [--expected OTHER.mcap]``."""
    from diagnosis.effects_file import write_mcap_effects
    from diagnosis.mcap_mode import diagnose_recording
    from diagnosis.mcap_report import write_mcap_report

    settings = config_dir = None
    try:
        if args.config is not None:
            settings, config_dir = load_sim_settings(args.config)
        elif args.expected is None:
            print(
                "hricell diagnose: a recording needs --config CELL.toml (or --expected OTHER.mcap)",
                file=sys.stderr,
            )
            return 2
        diag = diagnose_recording(
            args.recording, settings, config_dir, args.expected, args.max_frames, args.robot
        )
    except (HricellError, OSError, ValueError) as exc:
        print(f"hricell diagnose: {exc}", file=sys.stderr)
        return 2
    for w in diag.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for line in write_mcap_report(diag, args.out):
        print(line)
    print(
        f"({diag.seconds:.2f} s for {diag.minutes * 60:.1f} s of recording, "
        f"{diag.seconds / max(diag.minutes, 1e-9):.2f} s per minute; report in {args.out})"
    )
    if args.write_effects is not None:
        write_mcap_effects(diag, args.write_effects, source=str(args.recording))
        print(f"wrote {args.write_effects}")
    return EXIT_CODES[str(diag.report["verdict"])]


def run_bench(args: argparse.Namespace) -> int:
    """``hricell diagnose-bench``."""
    from diagnosis.score import DEV_SEED, SCORED_SEED, CaseResult, Score

    seed = SCORED_SEED if args.set == "scored" else DEV_SEED

    def progress(r: CaseResult) -> None:
        print(f"  {r.case.name}: {'+'.join(r.found) or '-'} ({r.seconds:.2f} s)", file=sys.stderr)

    scores: dict[str, Score] = {}
    if args.part in ("joints", "all"):
        from diagnosis.generate import bench_cases, load_arm
        from diagnosis.score import run_cases

        arm = load_arm()
        cases = bench_cases(seed, arm.dof, args.quick)
        print(f"{len(cases)} {args.set} joint-table cases ...", file=sys.stderr, flush=True)
        scores["joints"] = run_cases(arm, cases, progress)
        print("joint tables (table mode):")
        print(scores["joints"].table())
    if args.part in ("torques", "all"):
        from diagnosis.torque_cases import run_torque_cases, torque_cases

        tcases = torque_cases(seed, args.quick)
        print(f"{len(tcases)} {args.set} torque cases ...", file=sys.stderr, flush=True)
        print("\ntorque channels (a simulated Panda, table mode):")
        print(run_torque_cases(tcases).table())
    if args.part in ("cameras", "all"):
        from diagnosis.camera_score import run_camera_cases
        from diagnosis.mcap_cases import camera_cases

        ccases = camera_cases(seed, args.quick)
        print(f"{len(ccases)} {args.set} MCAP cases ...", file=sys.stderr, flush=True)
        scores["cameras"] = run_camera_cases(ccases, progress)
        print("\nMCAP recordings (camera effects, braking):")
        print(scores["cameras"].table())
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            {
                "part": part,
                "case": r.case.name,
                "seed": r.case.seed,
                "truth": r.case.truth,
                "window_s": r.case.window_s,
                "found": r.found,
                "ambiguous": r.ambiguous,
                "parameters": r.parameters,
                "param_errors": r.param_errors,
                "heldout_over_noise": r.heldout_over_noise,
                "seconds": r.seconds,
                "correct": r.correct,
            }
            for part, score in scores.items()
            for r in score.results
        ]
        args.json.write_text(json.dumps(rows, indent=2, default=float) + "\n")
    return 0
