"""``hricell command move|pause|resume|stop|cancel``: send one robot command to a running
cell as a sender (``--as``, default ``operator``) and print what the event handler
answers (docs/robot-interface.md, "The event handler")."""

from __future__ import annotations

import argparse
import os
import queue
import sys
import time

from tools.standalone import add_bus_args

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``command`` to the CLI."""
    p = sub.add_parser(
        "command",
        help="send the robot a command (move, pause, resume, stop, cancel) as a sender",
    )
    p.add_argument("kind", choices=("move", "pause", "resume", "stop", "cancel"))
    p.add_argument("--joints", help="move: joint angles, rad, comma-separated (one per joint)")
    p.add_argument(
        "--pose",
        help="move: tool position x,y,z (m) in the base frame, and optionally its "
        "quaternion qx,qy,qz,qw (default: pointing down)",
    )
    p.add_argument("--speed", type=float, default=0.2, help="fraction of the speed limits")
    p.add_argument("--tag", default="", help="move: text carried to the robot's status")
    p.add_argument("--target", default="", help="cancel: the request id ('' = all yours)")
    p.add_argument(
        "--as",
        dest="sender",
        default="operator",
        help="the sender: its class in the event handler's [senders] is the priority "
        "(default: operator)",
    )
    p.add_argument("--id", dest="request_id", help="the request id (default: made up)")
    p.add_argument(
        "--wait", action="store_true", help="wait until it is done (a move: at its goal)"
    )
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for answers")
    add_bus_args(p)


def run(args: argparse.Namespace) -> int:
    """Send the command; 0 accepted (done with ``--wait``), 1 rejected, preempted or
    cancelled, 2 bad arguments or no bus, 3 no answer in time."""
    from bus import ZenohBus
    from bus.messages import CommandResult
    from tools.robot_command.core import EXIT, ResultWatch, build_command
    from tools.standalone import bus_from_args

    request_id = args.request_id or f"cli-{os.getpid()}-{time.time_ns() % 10**9}"
    cmd = build_command(
        args.kind, args.sender, request_id, time.time_ns(), args.joints, args.pose,
        args.speed, args.tag, args.target,
    )  # fmt: skip
    bus_config, cell_id, _host = bus_from_args(args)
    bus = ZenohBus(bus_config, cell_id)
    results: queue.Queue[CommandResult] = queue.Queue()
    try:
        bus.subscribe(
            bus.key(f"commands/{args.sender}/result"),
            CommandResult,
            lambda _k, r: results.put(r),
        )
        if not bus.wait_connected(timeout_s=min(args.timeout, 5.0)):
            print(f"hricell command: no router reachable for cell {cell_id!r}", file=sys.stderr)
            return EXIT["error"]
        bus.publish(bus.key(f"commands/{args.sender}"), cmd)
        print(f"sent {cmd.kind} {request_id} as {args.sender} on commands/{args.sender}")
        watch = ResultWatch(request_id, args.wait)
        deadline = time.monotonic() + args.timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                r = results.get(timeout=left)
            except queue.Empty:
                break
            code = watch.step(r)
            if r.request_id == request_id:
                print(f"{r.status}" + (f": {r.reason}" if r.reason else ""))
            if code is not None:
                return code
        said = ", ".join(r.status for r in watch.seen) or "nothing"
        print(
            f"hricell command: {said} within {args.timeout} s on commands/{args.sender}/result "
            f"(is the cell's event handler running, and is {args.sender!r} in its senders?)",
            file=sys.stderr,
        )
        return EXIT["timeout"]
    finally:
        bus.close()
