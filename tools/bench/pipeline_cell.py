"""The cell the pipeline benchmark runs: a router, one skeleton tracker per camera and
the safety supervisor, each its own OS process started by ``hricell launch``.

The trackers publish ``human/skeletons`` with their instance names as sources; the
supervisor holds each source on its own (``safety.skeleton_sources``). The services
are peers that join through the host's router, as in the demo cell, with the demo's
inbox depth (2).
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import TracebackType

from bus import BusConfig, BusError, ZenohBus
from services.launcher.launcher import wait_for_endpoint
from sim.scene import CameraSpec

__all__ = [
    "BENCH_CELL",
    "HOST",
    "PipelineCell",
    "connect",
    "profile_services",
    "tracker_name",
    "wait_profiles",
    "write_cell_config",
]

BENCH_CELL = "bench"
HOST = "bench"
#: The demo cell's inbox depth: a tracker that falls behind works on the newest frames.
QUEUE_DEPTH = 2


def tracker_name(camera: str) -> str:
    """The skeleton service (and ``Skeletons.source``) of ``camera``."""
    return f"skeleton_{camera}"


def write_cell_config(
    folder: Path, endpoint: str, cameras: tuple[CameraSpec, ...], configs: Path
) -> Path:
    """Write the cell's TOML into ``folder``; returns its path."""
    robot = configs / "robots/lrmate200ib_opw.toml"
    names = [tracker_name(c.name) for c in cameras]
    services = ", ".join(f'"{n}"' for n in [*names, "safety"])
    text = f"""
        [cell]
        id = "{BENCH_CELL}"
        [bus]
        queue_depth = {QUEUE_DEPTH}
        [launcher]
        heartbeat_period_s = 0.5
        [[hosts]]
        name = "{HOST}"
        services = [{services}]
        [hosts.router]
        listen = ["{endpoint}"]
        [services.safety]
        kind = "safety_supervisor"
        config = "{configs / "safety.toml"}"
        robot = "{robot}"
        """
    for cam, name in zip(cameras, names, strict=True):
        text += f"""
        [services.{name}]
        kind = "skeleton"
        robot = "{robot}"
        [services.{name}.camera]
        name = "{cam.name}"
        look_from_m = {list(cam.look_from_m)}
        look_at_m = {list(cam.look_at_m)}
        fps = {cam.fps}
        """
    path = folder / "cell.toml"
    path.write_text(textwrap.dedent(text))
    return path


class PipelineCell:
    """``hricell launch`` of the cell for a ``with`` block; SIGINT (then kill) after.

    Args:
        config: The cell config.
        log_dir: Where the services log.
        host: The host of the config to launch.
        warm_up: Compile the cell's kernels before starting it (the launcher's
            default); the pipeline's own cell needs not, its cores ran in this
            process first.
    """

    def __init__(
        self, config: Path, log_dir: Path, host: str = HOST, warm_up: bool = False
    ) -> None:
        self.config = config
        self.log_dir = log_dir
        self.host = host
        self.warm_up = warm_up
        self.process: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> PipelineCell:
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "launch",
                "--config",
                str(self.config),
                "--host",
                self.host,
                "--log-dir",
                str(self.log_dir),
                *(() if self.warm_up else ("--no-warm-up",)),
            ],
            stderr=subprocess.DEVNULL,
        )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        p = self.process
        if p is None:
            return
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def connect(
    config: BusConfig, endpoint: str, timeout_s: float, cell_id: str = BENCH_CELL
) -> ZenohBus:
    """A session of the cell (as its services join it), once the router listens."""
    if not wait_for_endpoint(endpoint, timeout_s):
        raise RuntimeError(f"the bench cell's router did not listen on {endpoint}")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return ZenohBus(config, cell_id)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def profile_services(
    pids: dict[str, int], seconds: float, folder: Path
) -> list[subprocess.Popen[bytes]]:
    """Start py-spy on each process of ``pids`` for ``seconds``; flame graphs go to
    ``folder/profile-pipeline-<service>.svg``. Returns the py-spy processes (none if
    py-spy is not installed)."""
    exe = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    if not Path(exe).exists():
        print("bench pipeline: py-spy is not installed; no service profiles", file=sys.stderr)
        return []
    folder.mkdir(parents=True, exist_ok=True)
    procs = []
    for name, pid in pids.items():
        out = folder / f"profile-pipeline-{name}.svg"
        cmd = [exe, "record", "--pid", str(pid), "--duration", str(max(1, round(seconds)))]
        cmd += ["-o", str(out), "--nonblocking", "--rate", "100"]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        print(f"bench pipeline: profiling {name} (pid {pid}) into {out}", file=sys.stderr)
    return procs


def wait_profiles(procs: list[subprocess.Popen[bytes]]) -> None:
    """Wait for the py-spy processes; say on stderr if one failed."""
    for spy in procs:
        _, err = spy.communicate(timeout=120)
        if spy.returncode != 0:
            print(f"bench pipeline: py-spy failed: {err.decode()[-300:]}", file=sys.stderr)
