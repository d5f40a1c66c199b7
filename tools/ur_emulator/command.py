"""``hricell ur-emulator``: an emulated UR controller on RTDE in its own process.

It listens on ``--host`` port 30004 (the RTDE port; any loopback 127.x.y.z will do)
and prints ``ready <host>:<port>`` once it does. A line on standard input is a console
command, answered on standard output:

- ``state``: the controller's state as one JSON line (slider, speed scaling, the
  program's command register, runtime state, safety mode, joints, moves);
- ``safety <mode>``: enter a safety mode (``normal``, ``protective_stop``,
  ``safeguard_stop``, ``emergency_stop``, ...) as the controller's safety system would;
- ``play``: resume a paused program (the dashboard's ``play``);
- ``quit``.

It is a separate process because ur_rtde's Python binding holds the interpreter lock
while it waits for the controller: in one process with it, the emulator could not
answer.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from services.robot.ur_protocol import REGISTERS, SafetyMode
from tools.ur_emulator.controller import EmulatedUr
from tools.ur_emulator.server import RTDE_PORT, RtdeServer

__all__ = ["add_parser", "main"]

_MODES = {
    "normal": SafetyMode.NORMAL,
    "reduced": SafetyMode.REDUCED,
    "protective_stop": SafetyMode.PROTECTIVE_STOP,
    "safeguard_stop": SafetyMode.SAFEGUARD_STOP,
    "emergency_stop": SafetyMode.ROBOT_EMERGENCY_STOP,
    "fault": SafetyMode.FAULT,
}


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:  # type: ignore[type-arg]
    """``hricell ur-emulator``'s arguments."""
    p: argparse.ArgumentParser = sub.add_parser(
        "ur-emulator", help="an emulated UR controller on RTDE (port 30004)"
    )
    _arguments(p)
    return p


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=RTDE_PORT)
    p.add_argument("--rate", type=float, default=500.0, help="controller cycle, Hz")
    p.add_argument("--q0", type=float, nargs=6, default=None, help="start joints, rad")


def state_line(ur: EmulatedUr) -> str:
    """The ``state`` answer."""
    with ur.lock:
        return json.dumps(
            {
                "slider": ur.slider,
                "speed_scaling": ur.scale,
                "command": int(ur.inputs.get(f"input_int_register_{REGISTERS.command}", 0)),
                "runtime_state": ur.runtime_state,
                "safety_mode": int(ur.safety_mode),
                "q_rad": [float(v) for v in ur.q_rad],
                "qd_rad_s": [float(v) for v in ur.qd_rad_s],
                "running": ur.running,
                "done": ur.done,
                "timestamp_s": ur.timestamp_s,
            }
        )


def run(args: argparse.Namespace) -> int:
    """Serve until ``quit`` or the end of standard input."""
    ur = EmulatedUr() if args.q0 is None else EmulatedUr(q_rad=np.array(args.q0))
    with RtdeServer(ur, args.host, args.port, args.rate):
        print(f"ready {args.host}:{args.port}", flush=True)
        for line in sys.stdin:
            word, _, rest = line.strip().partition(" ")
            if word == "state":
                print(state_line(ur), flush=True)
            elif word == "safety" and rest in _MODES:
                ur.safety_event(_MODES[rest])
                print("ok", flush=True)
            elif word == "play":
                ur.play()
                print("ok", flush=True)
            elif word == "quit":
                break
            elif word:
                print(
                    f"error: unknown command {line.strip()!r} (state, safety <mode>, play, quit)",
                    flush=True,
                )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tools.ur_emulator``."""
    p = argparse.ArgumentParser(prog="hricell ur-emulator", description=__doc__)
    _arguments(p)
    return run(p.parse_args(argv))
