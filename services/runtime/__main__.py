"""``python -m services.runtime SERVICE --config FILE [--host NAME]``: one service process,
as the launcher starts it.

The same as ``hricell run``, without the command line: building ``hricell``'s parser
imports every command's module (calibration, safety check, diagnosis: OpenCV, SciPy,
the safety library), which a health monitor or a router never needs. This entry loads
the runtime, the cell file's own service settings and that service's node only.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence

from kinematics.jit import interpret_kernels
from services.runtime.process import launcher_pid, run_service


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments and run the service; its exit code."""
    p = argparse.ArgumentParser(prog="python -m services.runtime")
    p.add_argument("service", help="service instance name from the config")
    p.add_argument("--config", required=True, help="cell config (TOML)")
    p.add_argument("--host", help="host name (default: the host that lists the service)")
    p.add_argument(
        "--interpreted-kernels",
        action="store_true",
        help="run kernels as plain Python, without loading numba (registry.Kind.compiled)",
    )
    args = p.parse_args(argv)
    if args.interpreted_kernels:
        interpret_kernels()  # before any kernel module is imported
    return run_service(args.config, args.service, args.host, launcher_pid(os.environ))


if __name__ == "__main__":
    raise SystemExit(main())
