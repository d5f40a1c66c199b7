"""No orphans (issue 26, row 8): however the launcher ends (its terminal closed, two
quick Ctrl-Cs, killed outright), no process of its cell is left running."""

from __future__ import annotations

import fcntl
import os
import pty
import signal
import subprocess
import sys
import termios
import time
from collections.abc import Callable
from pathlib import Path

import psutil
import pytest

from ..cells import cell_toml
from ..conftest import REPO_ROOT, wait_until


def _cell_processes(cfg: Path) -> list[psutil.Process]:
    """Every process on the machine whose command line names ``cfg`` (the launcher
    and each service it started)."""
    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if str(cfg) in " ".join(p.info["cmdline"] or ()):
                found.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return found


def _launch(cfg: Path, **kw: object) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "launch", "--config", str(cfg), "--host", "a",
         "--no-warm-up"],
        cwd=REPO_ROOT, **kw,  # type: ignore[call-overload]
    )  # fmt: skip


def _running(cfg: Path, launcher: subprocess.Popen[bytes]) -> None:
    # The launcher, its router and both services.
    wait_until(lambda: len(_cell_processes(cfg)) >= 4, 60, "the cell's processes")
    time.sleep(1.0)  # past their start-up: each has installed its handlers


def _none_left(cfg: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while (left := _cell_processes(cfg)) and time.monotonic() < deadline:
        time.sleep(0.2)
    for p in left:
        p.kill()  # not to leave them to the next test
    assert not left, [(p.pid, p.info["cmdline"]) for p in left]


@pytest.fixture
def cfg(tmp_path: Path, port: int, write_config: Callable[..., Path]) -> Path:
    out = tmp_path / "rec.mcap"
    services = {"health_monitor": 'expect = ["recorder"]', "recorder": f'out = "{out}"'}
    return write_config(cell_toml("orph", f"tcp/127.0.0.1:{port}", services))


@pytest.mark.timeout(120)
def test_closing_the_launchers_terminal_stops_the_whole_cell(cfg: Path) -> None:
    master, slave = pty.openpty()
    # Its own session, with the pty as its controlling terminal (as in a terminal window).
    launcher = _launch(
        cfg, stdin=slave, stdout=slave, stderr=slave, start_new_session=True,
        preexec_fn=lambda: fcntl.ioctl(0, termios.TIOCSCTTY, 0),
    )  # fmt: skip
    os.close(slave)
    try:
        _running(cfg, launcher)
        os.close(master)  # the terminal window closed: SIGHUP to the session's leader
        master = -1
        assert launcher.wait(60) == 0
    finally:
        if master >= 0:
            os.close(master)
        if launcher.poll() is None:
            launcher.kill()
    _none_left(cfg)


@pytest.mark.timeout(120)
def test_two_quick_ctrl_cs_stop_the_services_and_the_router(cfg: Path) -> None:
    launcher = _launch(cfg, stderr=subprocess.DEVNULL)
    try:
        _running(cfg, launcher)
        services = {p.pid for p in _cell_processes(cfg)} - {launcher.pid}
        launcher.send_signal(signal.SIGINT)
        # The second while the launcher waits for its services to stop (routers last).
        wait_until(
            lambda: len({p.pid for p in _cell_processes(cfg)} & services) < len(services),
            30,
            "a service stopping",
        )
        launcher.send_signal(signal.SIGINT)
        launcher.wait(60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    _none_left(cfg)


@pytest.mark.timeout(120)
def test_a_launcher_killed_outright_takes_its_services_with_it(cfg: Path) -> None:
    launcher = _launch(cfg, stderr=subprocess.DEVNULL)
    try:
        _running(cfg, launcher)
        launcher.send_signal(signal.SIGKILL)  # no handler runs: the kernel tells the children
        launcher.wait(10)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    _none_left(cfg)


def test_a_service_reads_its_launchers_pid_from_the_environment() -> None:
    from services.runtime.process import launcher_pid

    assert launcher_pid({"HRICELL_LAUNCHER_PID": "4242"}) == 4242
    assert launcher_pid({}) is None  # started by hand
    assert launcher_pid({"HRICELL_LAUNCHER_PID": "-1"}) is None
    assert launcher_pid({"HRICELL_LAUNCHER_PID": "12x"}) is None


_WAITER = """
import threading
from services.runtime.process import install_stop_handlers
stop = threading.Event()
install_stop_handlers(stop)
print("ready", flush=True)
while not stop.is_set():
    stop.wait(0)  # inside the event's lock most of the time, as a service's loop is
"""


def test_a_stop_signal_is_never_lost_in_a_loop_waiting_on_the_stop_event() -> None:
    """Setting the event in the signal handler itself could wait for ever on the lock the
    interrupted ``stop.wait`` held, and the process never stopped."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WAITER], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True
        )
        for _ in range(8)
    ]
    try:
        for p in procs:
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(0.05)
        for p in procs:
            p.send_signal(signal.SIGINT)
        hung = 0
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                hung += 1
        assert hung == 0, f"{hung} of {len(procs)} processes did not stop on SIGINT"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
            if p.stdout is not None:
                p.stdout.close()
