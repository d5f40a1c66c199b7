"""The ``hricell`` command line."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from bus import HricellError, all_json_schemas
from bus.codec import protobuf_schema
from bus.mcap_reader import RecordingReader
from configs import resolve
from tools.standalone import add_bus_args, run_standalone

__all__ = ["build_parser", "main"]

log = logging.getLogger("hricell.cli")


def _version() -> str:
    """The installed distribution's version (``unknown`` when run from a bare checkout)."""
    try:
        return importlib.metadata.version("hricell")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="hricell",
        description="Human-robot collaborative work cell services on a zenoh bus.",
    )
    parser.add_argument("--version", action="version", version=f"hricell {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("launch", help="start a host's services and keep them running")
    p.add_argument("--config", required=True, type=resolve, help="cell config (TOML)")
    p.add_argument("--host", required=True, help="host name from the config, or 'all'")
    p.add_argument("--duration", type=float, help="stop everything after this many seconds")
    p.add_argument("--log-dir", type=Path, help="write each service's log to DIR/NAME.log")
    p.add_argument(
        "--no-warm-up",
        action="store_true",
        help="skip compiling the services' kernels before they start",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="validate the config and every file it refers to, start nothing, exit 0 if good",
    )

    p = sub.add_parser(
        "warm-up",
        help="compile every kernel a cell's services call, so none compiles while they run",
    )
    p.add_argument("--config", required=True, type=resolve, help="cell config (TOML)")
    p.add_argument("--host", default="all", help="host name from the config, or 'all'")
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="processes to compile in (default: one per usable CPU, at most 2)",
    )

    p = sub.add_parser("run", help="run one service in this process")
    p.add_argument("service", help="service instance name from the config")
    p.add_argument("--config", required=True, type=resolve, help="cell config (TOML)")
    p.add_argument("--host", help="host it runs on (default: the host listing it)")

    p = sub.add_parser("view", help="open the 3D cell viewer (the config's viewer service)")
    p.add_argument("--config", required=True, type=resolve, help="cell config (TOML)")
    p.add_argument("--name", help="viewer instance (default: the config's only viewer)")
    p.add_argument("--host", help="host it runs on (default: the host listing it)")

    p = sub.add_parser("record", help="record bus traffic to an MCAP file")
    p.add_argument("--out", required=True, type=Path, help="MCAP file to write")
    p.add_argument(
        "--recover",
        type=Path,
        metavar="DAMAGED",
        help="do not record: copy every readable message of the damaged recording DAMAGED "
        "into --out and report the damage (exit 1 if there was any)",
    )
    p.add_argument("--keys", nargs="*", default=[], help="key expressions (default: the cell)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    add_bus_args(p)

    p = sub.add_parser("replay", help="republish an MCAP recording with its timing")
    p.add_argument("file", type=Path)
    p.add_argument("--rate", type=float, default=1.0, help="1 = recorded timing, 0 = flat out")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--keys", nargs="*", default=[], help="key expressions to replay")
    p.add_argument(
        "--include-health",
        action="store_true",
        help="also replay recorded heartbeats and health summaries",
    )
    add_bus_args(p)

    p = sub.add_parser("camera", help="publish a camera: RealSense, Kinect v1 or a recording")
    p.add_argument(
        "--source",
        required=True,
        help="replay, or a registered camera source (realsense, freenect, plug-ins')",
    )
    p.add_argument("--name", default="camera", help="camera name in the keys")
    p.add_argument("--file", default="", help="MCAP recording (replay) or .bag file (realsense)")
    p.add_argument("--from-camera", default="", help="replay: camera name in the recording")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--serial", default="", help="RealSense serial number")
    add_bus_args(p)

    p = sub.add_parser("info", help="summarise an MCAP recording (and report damage)")
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON")

    p = sub.add_parser("schemas", help="write the JSON schema of every message")
    p.add_argument("--out", type=Path, required=True, help="directory")

    p = sub.add_parser("urdf", help="write the URDF of a robot config (Pinocchio, meshcat, ROS)")
    p.add_argument("--robot", required=True, type=resolve, help="configs/robots/NAME.toml")
    p.add_argument("--out", required=True, type=Path)

    from tools.bench.command import add_parser as add_bench

    add_bench(sub)

    from tools.calibrate.command import add_parser as add_calibrate

    add_calibrate(sub)

    from tools.safety_check.command import add_parser as add_safety_check
    from tools.scene.command import add_layout_parser, add_picture_parser
    from tools.scene.command import add_parser as add_scene

    add_safety_check(sub)
    add_scene(sub)
    add_picture_parser(sub)
    add_layout_parser(sub)

    from tools.gestures.command import add_parser as add_gestures
    from tools.robot_command.command import add_parser as add_command
    from tools.track.command import add_parser as add_track

    add_command(sub)
    add_gestures(sub)
    add_track(sub)

    from tools.diagnose.command import add_parser as add_diagnose

    add_diagnose(sub)

    from tools.certs.command import add_parser as add_certs

    add_certs(sub)

    from tools.ur_emulator.command import add_parser as add_ur_emulator

    add_ur_emulator(sub)

    p = sub.add_parser("demo", help="run the gesture-driven assembly demo and report on it")
    p.add_argument("--config", type=resolve, default="configs/demo.toml")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of cell time")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument(
        "--scenario",
        choices=["assembly", "two_people"],
        help="another scenario from the config's folder (default: the config itself)",
    )
    p.add_argument("--viewer", action="store_true", help="also run the 3D viewer")
    p.add_argument("--picture", type=Path, help="also write the report's picture here")
    return parser


def _cmd_launch(args: argparse.Namespace) -> int:
    from services.cellconfig import load_cell_config, router_instance_name
    from services.launcher import Launcher, check_keys, check_run_as, resolve_users, share_cache
    from services.launcher.host_claim import claim_hosts, default_run_dir
    from services.runtime import install_stop_handlers, setup_logging
    from tools.preflight import preflight

    logger = setup_logging("launcher", args.host)
    cell = load_cell_config(args.config)
    hosts = list(cell.hosts) if args.host == "all" else [cell.host(args.host)]
    names = [n for h in hosts for n in h.services]
    if args.check:  # while the cell runs too: no claim, nothing started
        preflight(cell, Path(args.config).parent, names)
        print(f"hricell launch: {args.config}: good ({len(names)} services on {len(hosts)} hosts)")
        return 0
    # Refused before anything starts: this cell running here already, a router port taken.
    with claim_hosts(cell, hosts, default_run_dir(dict(os.environ))):
        preflight(cell, Path(args.config).parent, names)  # broken files: nothing starts
        processes = names + [router_instance_name(h.name) for h in hosts if h.router]
        run_as = resolve_users(cell, processes)
        numba_cache = os.environ.get("NUMBA_CACHE_DIR")
        check_run_as(cell, run_as, os.geteuid(), numba_cache)
        if cell.secured:
            check_keys(cell, run_as, processes)
        if not args.no_warm_up:
            from tools.warm_up import warm_up

            # Compiled once here, not by every service at once as they start (they
            # would miss their deadlines on a fresh machine for half a minute).
            seconds = warm_up(cell, Path(args.config).parent, names)
            logger.info(f"compiled kernels ready in {seconds:.1f} s")
        if run_as and numba_cache:
            share_cache(Path(numba_cache), next(iter(run_as.values())).gid)
        stop = threading.Event()
        launcher = Launcher(cell, hosts, logger, log_dir=args.log_dir, run_as=run_as)
        install_stop_handlers(stop, hurry=launcher.hurry)
        return launcher.run(stop, args.duration)


def _cmd_warm_up(args: argparse.Namespace) -> int:
    from services.cellconfig import load_cell_config
    from tools.warm_up import warm_up

    cell = load_cell_config(args.config)
    hosts = list(cell.hosts) if args.host == "all" else [cell.host(args.host)]
    names = [n for h in hosts for n in h.services]
    seconds = warm_up(cell, Path(args.config).parent, names, workers=args.workers)
    print(f"hricell warm-up: {len(names)} services' kernels ready in {seconds:.1f} s")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from services.recorder import RecorderSettings

    if args.recover is not None:
        from bus.mcap_recover import recover

        report = recover(args.recover, args.out)
        print("\n".join(report.lines()))
        return 1 if report.damage else 0

    if args.out.exists() and not args.force:
        print(f"hricell record: {args.out} exists; use --force to overwrite", file=sys.stderr)
        return 2
    settings = RecorderSettings(out=str(args.out.resolve()), keys=tuple(args.keys), overwrite=True)
    return run_standalone("recorder", settings, args, args.duration)


def _cmd_replay(args: argparse.Namespace) -> int:
    from services.replay import DEFAULT_EXCLUDE, ReplaySettings

    settings = ReplaySettings(
        file=str(args.file.resolve()),
        rate=args.rate,
        loop=args.loop,
        keys=tuple(args.keys),
        exclude=() if args.include_health else DEFAULT_EXCLUDE,
    )
    return run_standalone("replay", settings, args, None)


def _cmd_camera(args: argparse.Namespace) -> int:
    from services.camera import CameraSettings

    file = str(Path(args.file).resolve()) if args.file else ""
    try:
        settings = CameraSettings(
            source=args.source,
            name=args.name,
            file=file,
            from_camera=args.from_camera,
            rate=args.rate,
            loop=args.loop,
            serial=args.serial,
        )
    except ValueError as exc:  # an unknown source names the registered ones
        print(f"hricell camera: {exc}", file=sys.stderr)
        return 2
    return run_standalone("camera", settings, args, None)


def _cmd_info(args: argparse.Namespace) -> int:
    s = RecordingReader(args.file).summarize()
    if args.json:
        print(json.dumps(s.__dict__ | {"duration_s": s.duration_s}, indent=2))
    else:
        print(f"{s.path}: {s.messages} messages over {s.duration_s:.2f} s, indexed={s.indexed}")
        for key in sorted(s.per_key):
            print(f"  {key:<50} {s.per_key[key]:>8}  {s.schemas[key]}")
        if s.damage:
            print(f"  DAMAGED: {s.damage}")
    return 1 if s.damage else 0


def _cmd_schemas(args: argparse.Namespace) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    schemas = all_json_schemas()
    for name, data in schemas.items():
        (args.out / f"{name}.json").write_bytes(data)
        descriptors = protobuf_schema(name)
        if descriptors is not None:  # its wire format: the binary FileDescriptorSet
            (args.out / f"{name}.fds").write_bytes(descriptors)
    print(f"wrote {len(schemas)} schemas to {args.out}")
    return 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    from kinematics import ArmModel, load_robot_config, to_urdf

    arm = ArmModel.from_config(load_robot_config(args.robot))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(to_urdf(arm))
    print(f"wrote {args.out} ({arm.config.name}, {arm.dof} joints)")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from tools.bench.command import run

    return run(args)


def _cmd_demo(args: argparse.Namespace) -> int:
    from services.launcher.host_claim import default_run_dir
    from tools.demo.command import run_demo

    return run_demo(
        Path(args.config),
        args.duration,
        args.out,
        args.scenario,
        args.viewer,
        args.picture,
        run_dir=default_run_dir(dict(os.environ)),
    )


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from tools.calibrate.command import run

    return run(args)


def _cmd_layout(args: argparse.Namespace) -> int:
    from tools.scene.command import run_layout

    return run_layout(args)


def _cmd_track(args: argparse.Namespace) -> int:
    from tools.track.command import run

    return run(args)


def _cmd_gestures(args: argparse.Namespace) -> int:
    from tools.gestures.command import run

    return run(args)


def _cmd_command(args: argparse.Namespace) -> int:
    from tools.robot_command.command import run

    return run(args)


def _cmd_scene_picture(args: argparse.Namespace) -> int:
    from tools.scene.command import run_picture

    return run_picture(args)


def _cmd_scene(args: argparse.Namespace) -> int:
    from tools.scene.command import run

    return run(args)


def _cmd_safety_check(args: argparse.Namespace) -> int:
    from tools.safety_check.command import run

    return run(args)


def _cmd_diagnose(args: argparse.Namespace) -> int:
    from tools.diagnose.command import run

    return run(args)


def _cmd_diagnose_bench(args: argparse.Namespace) -> int:
    from tools.diagnose.command import run_bench

    return run_bench(args)


def _cmd_ur_emulator(args: argparse.Namespace) -> int:
    from tools.ur_emulator.command import run

    return run(args)


def _cmd_certs(args: argparse.Namespace) -> int:
    from tools.certs.command import run

    return run(args)


def _cmd_view(args: argparse.Namespace) -> int:
    from services.cellconfig import load_cell_config
    from services.runtime.process import run_service

    name = args.name
    if name is None:
        cell = load_cell_config(args.config)
        viewers = sorted(n for n, svc in cell.services.items() if svc.kind == "viewer")
        if len(viewers) != 1:
            found = ", ".join(viewers) or "none"
            print(
                f"hricell view: {args.config}: needs exactly one service of kind 'viewer' "
                f'(found: {found}); add [services.viewer] with kind = "viewer" to a host, '
                "or name one with --name",
                file=sys.stderr,
            )
            return 2
        name = viewers[0]
    return run_service(args.config, name, args.host)


def _cmd_run(args: argparse.Namespace) -> int:
    from services.runtime.process import launcher_pid, run_service

    return run_service(args.config, args.service, args.host, launcher_pid(os.environ))


_COMMANDS = {
    "launch": _cmd_launch,
    "warm-up": _cmd_warm_up,
    "run": _cmd_run,
    "view": _cmd_view,
    "record": _cmd_record,
    "replay": _cmd_replay,
    "camera": _cmd_camera,
    "info": _cmd_info,
    "schemas": _cmd_schemas,
    "urdf": _cmd_urdf,
    "bench": _cmd_bench,
    "demo": _cmd_demo,
    "calibrate": _cmd_calibrate,
    "safety-check": _cmd_safety_check,
    "scene": _cmd_scene,
    "scene-picture": _cmd_scene_picture,
    "command": _cmd_command,
    "gestures": _cmd_gestures,
    "track": _cmd_track,
    "layout": _cmd_layout,
    "diagnose": _cmd_diagnose,
    "diagnose-bench": _cmd_diagnose_bench,
    "certs": _cmd_certs,
    "ur-emulator": _cmd_ur_emulator,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hricell`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return _COMMANDS[args.command](args)
    except HricellError as exc:
        print(f"hricell {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader of our output has gone (``hricell info | head``): not an error.
        # Point stdout at /dev/null so the interpreter's last flush does not fail too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports a writer killed by it


if __name__ == "__main__":
    raise SystemExit(main())
