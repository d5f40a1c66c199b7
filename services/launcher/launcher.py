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
from services.launcher.heartbeat_feed import HeartbeatFeed
from services.launcher.liveness import Liveness
from services.launcher.restart import RestartTracker
from services.launcher.run_as import RunAs
from services.registry import kind as registry_kind

__all__ = ["Child", "Launcher", "wait_for_endpoint"]

#: How long to wait for a process to be gone after SIGKILL. A process in
#: uninterruptible sleep (a hung disk or device driver) outlives it; it is then
#: logged and left rather than holding up the stop.
KILL_WAIT_S = 5.0

#: How long the launcher's own bus session may take to close.
BUS_CLOSE_S = 5.0

_CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def loop_thread_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) the main thread of ``pid`` has used, which runs a
    service's loop; None where unknown (not Linux, or the process is gone)."""
    try:
        with open(f"/proc/{pid}/task/{pid}/stat", "rb") as f:
            fields = f.read().rpartition(b")")[2].split()
        return (int(fields[11]) + int(fields[12])) * _CLOCK_TICK_S
    except (OSError, ValueError, IndexError):
        return None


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
    #: Why the launcher is stopping it while it runs (its heartbeat stopped), if it is.
    hung: str | None = None
    #: When it gets SIGKILL if it has not exited after that SIGTERM (monotonic s).
    kill_at: float | None = None
    #: Times it was stopped because its heartbeat stopped while its process ran.
    hangs: int = 0
    #: The OS user it runs as, if not the launcher's (``[security] users``).
    run_as: RunAs | None = None


class Launcher:
    """Runs the services of one or more hosts of a cell on this machine.

    Routers start first (and are waited for), services after; on stop the
    services get SIGTERM first and routers last, then SIGKILL after the grace
    time. A child that exits is restarted per its policy with backoff; a
    safety-critical child is only restarted with a logged reason. A service whose
    process runs but whose heartbeat stopped (``[launcher] heartbeat_timeout_s``,
    ``start_timeout_s``; see :mod:`services.launcher.liveness`) is stopped the same way
    and restarted per its policy; the launcher watches heartbeats on a bus session of
    its own (of the first host), and supervises processes only until that is up.

    Args:
        cell: The validated cell config.
        hosts: The hosts to run.
        log: The launcher's logger.
        log_dir: If given, each child's stderr goes to ``log_dir/<instance>.log``.
        python: Interpreter for the children.
        run_as: The instances that run as an OS user of their own
            (:func:`services.launcher.run_as.resolve_users`, checked by the caller).
    """

    def __init__(
        self,
        cell: CellConfig,
        hosts: list[HostConfig],
        log: logging.Logger,
        log_dir: Path | None = None,
        python: str = sys.executable,
        run_as: dict[str, RunAs] | None = None,
    ) -> None:
        self.cell = cell
        self.hosts = hosts
        self.log = log
        self.log_dir = log_dir
        self.children: list[Child] = []
        self._stopping = False
        #: Set (by a second Ctrl-C) to stop the children now, without their grace time.
        self.hurry = threading.Event()
        lc = cell.launcher
        self._liveness = Liveness(lc.heartbeat_limit_s(), lc.start_timeout_s)
        self._feed: HeartbeatFeed | None = None
        # CPU samples often enough to cover a heartbeat timeout with about 20.
        self._cpu_period_s = max(0.25, lc.heartbeat_limit_s() / 20)
        self._next_cpu = 0.0
        for host in hosts:
            for name in cell.host_services(host):
                svc = cell.service(name)
                argv = [
                    python,
                    "-m",
                    "services.runtime",  # `hricell run` without the whole command line
                    name,
                    "--config",
                    str(Path(cell.path).resolve()),
                    "--host",
                    host.name,
                ]
                if not registry_kind(svc.kind).compiled:
                    argv.append("--interpreted-kernels")
                self.children.append(
                    Child(
                        instance=name,
                        host=host.name,
                        kind=svc.kind,
                        argv=argv,
                        tracker=RestartTracker(svc.restart),
                        safety_critical=svc.safety_critical,
                        nice=svc.nice,
                        run_as=(run_as or {}).get(name),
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
        # The child asks the kernel for SIGTERM when this process ends (killed outright
        # too), if it still is this process's child when it starts; see
        # services.runtime.process.die_with_launcher.
        env = {**os.environ, "HRICELL_LAUNCHER_PID": str(os.getpid())}
        # As its own user if it has one: the cell's group only, and what it writes
        # (kernel cache files) stays writable by the group.
        ra = child.run_as
        child.proc = subprocess.Popen(
            child.argv,
            stdin=subprocess.DEVNULL,
            stderr=stderr,
            process_group=0,
            env=env,
            user=None if ra is None else ra.uid,
            group=None if ra is None else ra.gid,
            extra_groups=None if ra is None else [],
            umask=-1 if ra is None else 0o007,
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
        if child.kind != "router":  # a router has no loop of its own to hang
            self._liveness.watch(child.instance, child.proc.pid, time.monotonic_ns())
            if self._feed is not None:
                self._feed.want(frozenset(self._liveness.watched()))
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
        lc = self.cell.launcher
        watched = any(c.kind != "router" for c in self.children)
        if watched and (lc.heartbeat_limit_s() > 0 or lc.start_timeout_s > 0):
            self._feed = HeartbeatFeed(self.cell, self.hosts[0], self.log)
            self._feed.start()
        for child in self.children:
            if child.kind != "router":
                self._spawn(child)

    def _terminate(self, child: Child) -> None:
        """SIGTERM, and SIGCONT: a stopped process (SIGSTOP, a debugger) handles its
        SIGTERM only once it runs again."""
        assert child.proc is not None
        child.proc.send_signal(signal.SIGTERM)
        child.proc.send_signal(signal.SIGCONT)

    def _stop_hung(self, now: float) -> None:
        """Take the heartbeats received since the last poll; SIGTERM the hung children."""
        if self._feed is None:
            return
        for hb, received_ns in self._feed.drain():
            self._liveness.step(hb, received_ns)
        self._feed.want(frozenset(self._liveness.watched()))
        if now >= self._next_cpu:
            self._next_cpu = now + self._cpu_period_s
            at_ns = time.monotonic_ns()
            for instance, pid in self._liveness.watched():
                cpu_s = loop_thread_cpu_s(pid)
                if cpu_s is not None:
                    self._liveness.cpu(instance, pid, cpu_s, at_ns)
        for hung in self._liveness.due(time.monotonic_ns()):
            child = next(
                (
                    c
                    for c in self.children
                    if c.instance == hung.instance and c.proc is not None and c.proc.pid == hung.pid
                ),
                None,
            )
            if child is None or child.proc is None or child.proc.poll() is not None:
                continue  # it exited meanwhile: reaped below as any exit
            child.hung = hung.reason
            child.hangs += 1
            child.kill_at = now + self.cell.launcher.stop_timeout_s
            self.log.warning(
                "%s: %s while its process %d runs; stopping it (hang %d)",
                child.instance,
                hung.reason,
                hung.pid,
                child.hangs,
                extra={"instance": child.instance, "pid": hung.pid},
            )
            self._terminate(child)

    def poll(self) -> None:
        """Stop hung children, reap exited ones and start those whose restart is due."""
        now = time.monotonic()
        if not self._stopping:
            self._stop_hung(now)
        for child in self.children:
            if child.proc is not None:
                code = child.proc.poll()
                if code is None:
                    if child.kill_at is not None and now >= child.kill_at:
                        self.log.warning(
                            "%s ignored SIGTERM; killing it",
                            child.instance,
                            extra={"instance": child.instance},
                        )
                        child.proc.kill()
                        child.kill_at = None
                    continue
                child.exits.append(code)
                ran = now - child.started_at
                self._liveness.forget(child.instance, child.proc.pid)
                child.proc = None
                hung, child.hung, child.kill_at = child.hung, None, None
                if self._stopping:
                    continue
                decision = child.tracker.on_exit(code, ran, hung)
                if decision.restart and child.safety_critical:
                    self.log.warning(
                        "restarting safety-critical %s: %s; the robot side stays stopped "
                        "until its heartbeat and outputs are fresh again",
                        child.instance,
                        decision.reason,
                        extra={"instance": child.instance, "exit_code": code},
                    )
                else:
                    level = logging.WARNING if code != 0 or hung else logging.INFO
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

    def hangs(self) -> dict[str, int]:
        """Per instance, the times it was stopped because its heartbeat stopped while its
        process ran (0 for none)."""
        out: dict[str, int] = {}
        for c in self.children:
            out[c.instance] = out.get(c.instance, 0) + c.hangs
        return out

    def running(self) -> bool:
        """True while any child is alive or due to restart."""
        return any(c.proc is not None or c.restart_at is not None for c in self.children)

    def stop(self, grace_s: float | None = None) -> None:
        """SIGTERM the services, then the routers; SIGKILL what outlives the grace time.

        Bounded: at most the grace time per group, :data:`KILL_WAIT_S` per group after
        SIGKILL and :data:`BUS_CLOSE_S` for the launcher's bus session (which closes
        first: the services' last heartbeats need no judging).
        """
        self._stopping = True
        grace = self.cell.launcher.stop_timeout_s if grace_s is None else grace_s
        if self._feed is not None:
            self._feed.close(BUS_CLOSE_S)
            self._feed = None
        for group in (
            [c for c in self.children if c.kind != "router"],
            [c for c in self.children if c.kind == "router"],
        ):
            for child in group:
                child.restart_at = None
                child.kill_at = None
                if child.proc is not None and child.proc.poll() is None:
                    self._terminate(child)
            deadline = time.monotonic() + grace
            killed: list[Child] = []
            for child in group:
                if child.proc is None:
                    continue
                if not self._wait_exit(child.proc, deadline):
                    if self.hurry.is_set():
                        self.log.warning("stopping at once: killing %s", child.instance)
                    else:
                        self.log.warning("%s ignored SIGTERM; killing it", child.instance)
                    child.proc.kill()
                    killed.append(child)
                    continue
                child.exits.append(child.proc.returncode)
                child.proc = None
            deadline = time.monotonic() + KILL_WAIT_S
            for child in killed:
                assert child.proc is not None
                try:
                    child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.log.error(
                        "%s (pid %d) outlived SIGKILL by %.0f s (uninterruptible sleep?); "
                        "leaving it",
                        child.instance,
                        child.proc.pid,
                        KILL_WAIT_S,
                    )
                    child.proc = None
                    continue
                child.exits.append(child.proc.returncode)
                child.proc = None
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None

    def _wait_exit(self, proc: subprocess.Popen[bytes], deadline: float) -> bool:
        """Wait for ``proc`` to exit until ``deadline`` (monotonic s) or :attr:`hurry`;
        True if it exited."""
        while proc.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0 or self.hurry.is_set():
                return False
            try:
                proc.wait(timeout=min(left, 0.1))
            except subprocess.TimeoutExpired:
                continue
        return True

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
