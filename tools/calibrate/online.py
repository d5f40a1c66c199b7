"""`hricell calibrate WHAT --online`: the calibration service run on the live bus until it has
written its file."""

from __future__ import annotations

import argparse
import json
import threading
import time

import msgspec

from bus.errors import CalibrationError
from services.calibration.node import CalibrationNode, CalibrationSettings
from tools.standalone import standalone_node

__all__ = ["run_online"]


def run_online(args: argparse.Namespace) -> int:
    """Run the calibration node on the zenoh bus until it has written its file; the
    exit code (130 if interrupted)."""

    table = {
        "procedure": args.what,
        "camera": args.camera,
        "out": str(args.out.resolve()),
        "board": args.board,
        "robot": str(args.robot.resolve()),
        "registration": str(args.registration.resolve()) if args.registration else "",
        "samples": args.samples,
        "every_s": args.every_s,
        "mount": args.mount,
        "image": args.image,
        "marker_radius_m": args.marker_radius_m,
        "threshold_m": args.threshold_m,
        "max_joint_speed_rad_s": args.max_joint_speed,
    }
    try:
        settings = msgspec.convert(table, CalibrationSettings)
    except msgspec.ValidationError as exc:
        raise CalibrationError(f"settings: {exc}") from None
    with standalone_node("calibration", settings, args) as (node, stop):
        assert isinstance(node, CalibrationNode)
        runner = threading.Thread(target=node.run, args=(stop,), daemon=True)
        runner.start()
        deadline = time.monotonic() + args.timeout
        shown = ""
        while not (node.core.done or node.failure or stop.is_set()):
            if time.monotonic() > deadline:
                raise CalibrationError(
                    f"timed out after {args.timeout:g} s on the bus: {node.core.progress()}"
                )
            if node.core.progress() != shown:
                shown = node.core.progress()
                print(f"  {shown}", flush=True)
            time.sleep(0.2)
    if node.failure:
        raise CalibrationError(node.failure)
    if node.core.solution is None:
        return 130  # interrupted
    for line in node.core.solution.report:
        print(line)
    print(f"wrote {node.core.out}")
    if args.json:
        args.json.write_text(json.dumps(node.core.solution.result, indent=2) + "\n")
    return 0
