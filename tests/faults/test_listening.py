"""No service listens on anything but its configured endpoints; the viewer's page and
the AR overlay's MJPEG stream are on loopback unless configured otherwise.

A small cell runs under a real launcher; every process under it (services and their
children, e.g. the viewer's meshcat server) is inspected with psutil: every
listening TCP socket and every bound UDP socket must be a configured router endpoint
or on loopback. In a secured cell, services are clients and listen on nothing at
all but the viewer's and overlay's loopback pages.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import psutil
import pytest

from bus import ZenohBus
from bus.messages import Heartbeat
from configs import CONFIGS_DIR
from services.cellconfig import load_cell_config
from services.launcher import wait_for_endpoint
from tools.certs.cell import make_cell_certs

from ..cells import cell_toml
from ..conftest import REPO_ROOT, free_port, hricell, wait_until, write_kinect_v1

SERVICES = ("mon", "people", "viewer", "ar", "safety")


@dataclass(frozen=True)
class Socket:
    pid: int
    name: str
    proto: str
    ip: str
    port: int

    def __str__(self) -> str:
        return f"{self.name} (pid {self.pid}) {self.proto} {self.ip}:{self.port}"


def _process_name(p: psutil.Process) -> str:
    cmd = p.cmdline()
    for flag in ("run", "services.runtime", "-m"):
        if flag in cmd and cmd.index(flag) + 1 < len(cmd):
            return cmd[cmd.index(flag) + 1]
    return " ".join(cmd[:3])


def listening_sockets(root_pid: int) -> list[Socket]:
    """Listening TCP and bound, unconnected UDP sockets of ``root_pid``'s descendants."""
    out: list[Socket] = []
    for p in psutil.Process(root_pid).children(recursive=True):
        try:
            name = _process_name(p)
            conns = p.net_connections(kind="inet")
        except psutil.NoSuchProcess:
            continue
        for c in conns:
            tcp_listen = c.type == socket.SOCK_STREAM and c.status == psutil.CONN_LISTEN
            udp_bound = c.type == socket.SOCK_DGRAM and not c.raddr
            if tcp_listen or udp_bound:
                proto = "tcp" if tcp_listen else "udp"
                out.append(Socket(p.pid, name, proto, c.laddr.ip, c.laddr.port))
    return out


def _loopback(ip: str) -> bool:
    return ipaddress.ip_address(ip.split("%")[0]).is_loopback


def _endpoint(endpoint: str) -> tuple[str, str, int]:
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    return "tcp" if proto in ("tcp", "tls") else proto, host.strip("[]"), int(port)


@dataclass
class RunningCell:
    launcher: subprocess.Popen[bytes]
    endpoint: str
    mjpeg: int
    bus: ZenohBus


def _run_cell(root: Path, scheme: str, secured: bool, bus_for_test: str) -> Iterator[RunningCell]:
    write_kinect_v1(root / "person.csv", frames=120)
    endpoint, mjpeg = f"{scheme}/127.0.0.1:{free_port()}", free_port()
    robot = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"
    safety = CONFIGS_DIR / "safety.toml"
    tables = {
        "mon": f'kind = "health_monitor"\nexpect = {json.dumps(SERVICES)}',
        "people": 'kind = "skeleton_player"\nfile = "person.csv"\nloop = true',
        "viewer": f'kind = "viewer"\nrobot = "{robot}"',
        "ar": f'kind = "ar_overlay"\nrobot = "{robot}"\nmjpeg_port = {mjpeg}',
        "safety": f'kind = "safety_supervisor"\nrobot = "{robot}"\nconfig = "{safety}"',
    }
    text = cell_toml("ls", endpoint, tables, host="cellpc", heartbeat_period_s=0.2)
    if secured:
        text += "\n[security]\n"
    cfg = root / "cell.toml"
    cfg.write_text(text)
    cell = load_cell_config(cfg)
    if secured:
        make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    launcher = hricell(
        "launch", "--config", str(cfg), "--host", "cellpc", "--log-dir", str(root / "logs"),
        "--no-warm-up", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    bus: ZenohBus | None = None
    try:
        assert wait_for_endpoint(endpoint, timeout_s=30), "the router never listened"
        bus = ZenohBus(cell.bus_for(cell.host("cellpc"), bus_for_test), "ls")
        seen: set[str] = set()
        bus.subscribe(bus.key("health/*"), Heartbeat, lambda _k, m: seen.add(m.service))
        wait_until(lambda: seen >= set(SERVICES), 60, f"heartbeats of {SERVICES}")
        yield RunningCell(launcher, endpoint, mjpeg, bus)
    finally:
        if bus is not None:
            bus.close()
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launcher.kill()


@pytest.fixture
def open_cell(tmp_path: Path) -> Iterator[RunningCell]:
    # The test's own session is a client: its sockets are not the cell's.
    yield from _run_cell(tmp_path, "tcp", secured=False, bus_for_test="operator")


@pytest.fixture
def secured_cell(tmp_path: Path) -> Iterator[RunningCell]:
    yield from _run_cell(tmp_path, "tls", secured=True, bus_for_test="operator")


def _check(cell: RunningCell) -> list[Socket]:
    # Give the viewer's server and the peers a moment past their first heartbeat.
    time.sleep(0.5)
    sockets = listening_sockets(cell.launcher.pid)
    router = _endpoint(cell.endpoint)
    stray = [s for s in sockets if not _loopback(s.ip) and (s.proto, s.ip, s.port) != router]
    assert stray == [], "listening beyond loopback and the configured endpoints:\n" + "\n".join(
        map(str, stray)
    )
    # The configured endpoint is there, on the router process only.
    owners = {s.name for s in sockets if (s.proto, s.ip, s.port) == router}
    assert owners == {"router_cellpc"}, owners
    # The viewer's page and the overlay's stream are served, on loopback.
    by_name: dict[str, list[Socket]] = {}
    for s in sockets:
        by_name.setdefault(s.name, []).append(s)
    assert any(s.port == cell.mjpeg and s.ip == "127.0.0.1" for s in by_name["ar"])
    meshcat = by_name.get("services.viewer.server", [])
    assert meshcat and all(s.ip == "127.0.0.1" for s in meshcat), meshcat
    return sockets


def test_open_cell_listens_on_loopback_and_its_endpoints(open_cell: RunningCell) -> None:
    sockets = _check(open_cell)
    # Peers listen where they are configured to: an ephemeral loopback port each.
    names = {s.name for s in sockets if s.proto == "tcp"}
    assert {"mon", "people", "safety"} <= names


def test_secured_cell_services_listen_on_nothing(secured_cell: RunningCell) -> None:
    sockets = _check(secured_cell)
    # Clients of the router: no zenoh listener in any service process.
    servers = {"router_cellpc", "ar", "services.viewer.server"}
    others = [s for s in sockets if s.name not in servers]
    assert others == [], "\n".join(map(str, others))


def _listen_ips(pid: int) -> set[str]:
    return {
        c.laddr.ip
        for c in psutil.Process(pid).net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN
    }


def test_viewer_server_binds_what_is_configured() -> None:
    from services.viewer import ViewerSettings
    from services.viewer.server import start_server

    for bind, expected in (("127.0.0.1", {"127.0.0.1"}), ("0.0.0.0", {"0.0.0.0", "127.0.0.1"})):
        proc, zmq_url, web_url = start_server(bind)
        try:
            assert zmq_url.startswith("tcp://127.0.0.1:")  # the node's link: always loopback
            assert web_url.startswith("http://127.0.0.1:")
            assert _listen_ips(proc.pid) == expected
        finally:
            proc.kill()
            proc.wait()
    with pytest.raises(ValueError, match="not an IP address"):
        ViewerSettings(bind="everywhere")


def test_viewer_server_dies_with_its_viewer() -> None:
    import sys

    code = (
        "from services.viewer.server import start_server\n"
        "p, _, _ = start_server('127.0.0.1')\n"
        "print(p.pid, flush=True)\n"
        "import time; time.sleep(60)\n"
    )
    with subprocess.Popen(
        [sys.executable, "-c", code], cwd=REPO_ROOT, stdout=subprocess.PIPE
    ) as viewer:
        assert viewer.stdout is not None
        server = psutil.Process(int(viewer.stdout.readline()))
        viewer.send_signal(signal.SIGKILL)
    server.wait(timeout=10)  # raises psutil.TimeoutExpired if it outlives the viewer
