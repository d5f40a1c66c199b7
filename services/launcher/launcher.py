"""The per-host launcher: starts a host's services as child processes and keeps them up."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from services.cellconfig import CellConfig, HostConfig
from services.launcher.restart import RestartTracker

__all__ = ["Child", "Launcher", "wait_for_endpoint"]


def wait_for_endpoint(endpoint: str, timeout_s: float) -> bool:
    """Wait until a ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` endpoint accepts connections
    (TLS runs over TCP; a connection is enough); True if it did.

    Endpoints of other protocols are not probed (returns True at once).
    """
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return True
    host, _, port = addr.rpartition(":")
    host = host.strip("[]")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


@dataclass
class Child:
    """One supervised service process."""

    instance: str
    host: str
    kind: str
    argv: list[str]
    tracker: RestartTracker
    safety_critical: bool
    #: Added to the process's nice value at start.
    nice: int = 0
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restart_at: float | None = None
    log_file: IO[bytes] | None = None
    exits: list[int] = field(default_factory=list)


class Launcher:
    """Runs the services of one or more hosts of a cell on this machine.

    Routers start first (and are waited for), services after; on stop the
    services get SIGTERM first and routers last, then SIGKILL after the grace
    time. A child that exits is restarted per its policy with backoff; a
    safety-critical child is only restarted with a logged reason.

    Args:
        cell: The validated cell config.
        hosts: The hosts to run.
        log: The launcher's logger.
        log_dir: If given, each child's stderr goes to ``log_dir/<instance>.log``.
        python: Interpreter for the children.
    """

    def __init__(
        self,
        cell: CellConfig,
        hosts: list[HostConfig],
        log: logging.Logger,
        log_dir: Path | None = None,
        python: str = sys.executable,
    ) -> None:
        self.cell = cell
        self.hosts = hosts
        self.log = log
        self.log_dir = log_dir
        self.children: list[Child] = []
        self._stopping = False
        for host in hosts:
            for name in cell.host_services(host):
                svc = cell.service(name)
                argv = [
                    python,
                    "-m",
                    "services.cli",
                    "run",
                    name,
                    "--config",
                    str(Path(cell.path).resolve()),
                    "--host",
                    host.name,
                ]
                self.children.append(
                    Child(
                        instance=name,
                        host=host.name,
                        kind=svc.kind,
                        argv=argv,
                        tracker=RestartTracker(svc.restart),
                        safety_critical=svc.safety_critical,
                        nice=svc.nice,
                    )
                )

    def _spawn(self, child: Child) -> None:
        stderr: IO[bytes] | None = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            if child.log_file is None:
                child.log_file = open(self.log_dir / f"{child.instance}.log", "ab")  # noqa: SIM115
            stderr = child.log_file
        # Own process group: a terminal's Ctrl-C reaches the launcher only, which then
        # stops the children in order (routers last). Not an own session: Linux
        # schedules each session as a group of its own (autogroup), which would make
        # every service's nice value (and its threads') count only against itself.
        child.proc = subprocess.Popen(
            child.argv, stdin=subprocess.DEVNULL, stderr=stderr, process_group=0
        )
        if child.nice:
            # After the fork, not in it (preexec_fn is unsafe with threads): the child
            # is still importing then, and its threads inherit the main one's value.
            try:
                mine = os.getpriority(os.PRIO_PROCESS, 0)
                os.setpriority(os.PRIO_PROCESS, child.proc.pid, min(19, mine + child.nice))
            except OSError as exc:
                self.log.warning(
                    "%s runs at nice 0, not %d: %s",
                    child.instance,
                    child.nice,
                    exc,
                    extra={"instance": child.instance},
                )
        child.started_at = time.monotonic()
        child.restart_at = None
        self.log.info(
            "started %s", child.instance, extra={"instance": child.instance, "pid": child.proc.pid}
        )

    def start(self) -> None:
        """Start routers, wait for them to listen, then start every service."""
        routers = [c for c in self.children if c.kind == "router"]
        for child in routers:
            self._spawn(child)
        for host in self.hosts:
            if host.router is not None:
                for endpoint in host.router.listen:
                    if not wait_for_endpoint(endpoint, timeout_s=10.0):
                        self.log.warning("router of %s not listening on %s", host.name, endpoint)
        for child in self.children:
            if child.kind != "router":
                self._spawn(child)

    def poll(self) -> None:
        """Reap exited children and start the ones whose restart is due."""
        now = time.monotonic()
        for child in self.children:
            if child.proc is not None:
                code = child.proc.poll()
                if code is None:
                    continue
                child.exits.append(code)
                ran = now - child.started_at
                child.proc = None
                if self._stopping:
                    continue
                decision = child.tracker.on_exit(code, ran)
                if decision.restart and child.safety_critical:
                    self.log.warning(
                        "restarting safety-critical %s: %s; the robot side stays stopped "
                        "until its heartbeat and outputs are fresh again",
                        child.instance,
                        decision.reason,
                        extra={"instance": child.instance, "exit_code": code},
                    )
                else:
                    level = logging.WARNING if code != 0 else logging.INFO
                    self.log.log(
                        level,
                        "%s exited: %s",
                        child.instance,
                        decision.reason,
                        extra={"instance": child.instance, "exit_code": code},
                    )
                if decision.restart:
                    child.restart_at = now + decision.delay_s
            elif child.restart_at is not None and now >= child.restart_at and not self._stopping:
                self._spawn(child)

    def pids(self) -> dict[str, int]:
        """Process id of each running child."""
        return {c.instance: c.proc.pid for c in self.children if c.proc is not None}

    def running(self) -> bool:
        """True while any child is alive or due to restart."""
        return any(c.proc is not None or c.restart_at is not None for c in self.children)

    def stop(self, grace_s: float | None = None) -> None:
        """SIGTERM the services, then the routers; SIGKILL what outlives the grace time."""
        self._stopping = True
        grace = self.cell.launcher.stop_timeout_s if grace_s is None else grace_s
        for group in (
            [c for c in self.children if c.kind != "router"],
            [c for c in self.children if c.kind == "router"],
        ):
            for child in group:
                child.restart_at = None
                if child.proc is not None and child.proc.poll() is None:
                    child.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace
            for child in group:
                if child.proc is None:
                    continue
                try:
                    child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.log.warning("%s ignored SIGTERM; killing it", child.instance)
                    child.proc.kill()
                    child.proc.wait()
                child.exits.append(child.proc.returncode)
                child.proc = None
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None

    def run(self, stop: threading.Event, duration_s: float | None = None) -> int:
        """Start, supervise until ``stop`` is set (or ``duration_s`` passes), then stop all.

        Returns:
            0 (children's failures are logged and handled by restart policies).
        """
        self.start()
        deadline = time.monotonic() + duration_s if duration_s is not None else None
        try:
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                self.poll()
                if not self.running():
                    self.log.info("every service has exited")
                    break
                stop.wait(0.05)
        finally:
            self.stop()
        return 0
