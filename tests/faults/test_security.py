"""A secured cell on real processes: the host's router (TLS, mutual authentication,
the access control generated from the cell) and the real software robot, with real
zenoh sessions holding the cell's certificates (see docs/security.md).

What they show:
- the robot applies the supervisor's speed override and never an override published
  by any other identity; nobody but the robot reaches the controller's override key;
- a client without a certificate, or with one from another CA, cannot join; one with
  a certificate of this CA but an unknown name joins and can do nothing;
- robot commands reach the robot only from the event handler;
- camera streams are written only by the camera/sim identities, read by everyone.
"""

from __future__ import annotations

import datetime as dt
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import pytest

from bus import BusError, ZenohBus
from bus.messages import ArCommand, RawImage, RobotCommand, SpeedOverride
from bus.messages.base import FoxgloveTime
from configs import CONFIGS_DIR
from services.cellconfig import OPERATOR_IDENTITY, CellConfig, load_cell_config
from services.launcher import wait_for_endpoint
from tools.certs import issue_cert, load_ca
from tools.certs.cell import make_cell_certs

from ..conftest import free_port, hricell, wait_until

CONFIG = """
[cell]
id = "sec"

[security]
certs = "certs"

[launcher]
heartbeat_period_s = 0.2

[[hosts]]
name = "cellpc"
services = ["robot"]

[hosts.router]
listen = ["{endpoint}"]

# Only cellpc's router and robot run. The services of host "tests" are identities the
# tests take on (certificates are issued only for services some host runs).
[[hosts]]
name = "tests"
services = ["safety", "events", "sim", "assembly"]

[hosts.bus]
connect = ["{endpoint}"]

[services.robot]
kind = "robot"
robot = "{robot}"

[services.safety]
kind = "safety_supervisor"

[services.events]
kind = "event_handler"

[services.sim]
kind = "sim"

[services.assembly]
kind = "assembly"
"""


@dataclass
class SecuredCell:
    cell: CellConfig
    endpoint: str
    log_dir: Path
    opened: list[ZenohBus] = field(default_factory=list)

    def bus_as(self, identity: str) -> ZenohBus:
        """A client session holding ``identity``'s certificate, linked to the router."""
        bus = ZenohBus(self.cell.bus_for(self.cell.host("cellpc"), identity), "sec")
        self.opened.append(bus)
        assert bus.wait_connected(10.0, settle_s=0.3), f"{identity} did not link to the router"
        return bus

    def close_all(self) -> None:
        for b in self.opened:
            b.close()
        self.opened.clear()


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecuredCell]:
    root = tmp_path_factory.mktemp("secured")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    robot = CONFIGS_DIR / "robots" / "lrmate200ib_opw.toml"
    cfg = root / "cell.toml"
    cfg.write_text(CONFIG.format(endpoint=endpoint, robot=robot))
    cell = load_cell_config(cfg)
    make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    log_dir = root / "logs"
    proc = hricell(
        "launch",
        "--config",
        str(cfg),
        "--host",
        "cellpc",
        "--log-dir",
        str(log_dir),
        "--no-warm-up",  # nothing here needs numba kernels before it starts
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    s = SecuredCell(cell=cell, endpoint=endpoint, log_dir=log_dir)
    try:
        assert wait_for_endpoint(endpoint, timeout_s=30), "the secured router never listened"
        yield s
    finally:
        s.close_all()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture
def cell(secured: SecuredCell) -> Iterator[SecuredCell]:
    yield secured
    secured.close_all()


def _override(scale: float, seq: int, reason: str) -> SpeedOverride:
    return SpeedOverride(stamp_ns=time.time_ns(), scale=scale, stop=False, seq=seq, reason=reason)


def _publish_for(
    bus: ZenohBus,
    key: str,
    make: Callable[[int], object],
    seconds: float,
    stop: threading.Event | None = None,
) -> int:
    """Publish ``make(i)`` on ``key`` at about 50 Hz for ``seconds`` (or until ``stop``)."""
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end and not (stop is not None and stop.is_set()):
        bus.publish(key, make(n))  # type: ignore[arg-type]
        n += 1
        time.sleep(0.02)
    return n


def test_the_robot_applies_only_the_supervisors_override(cell: SecuredCell) -> None:
    # The controller's view: what the real software robot sends to its driver.
    controller = cell.bus_as("sim")
    driver: list[SpeedOverride] = []
    heard: list[ArCommand] = []
    controller.subscribe(
        controller.key("robot/driver/override"), SpeedOverride, lambda _k, m: driver.append(m)
    )
    controller.subscribe(controller.key("ar/command"), ArCommand, lambda _k, m: heard.append(m))
    wait_until(lambda: len(driver) > 10, 20, "the robot's protective stops on its driver stream")
    assert all(m.stop and m.scale == 0.0 for m in driver)  # no supervisor yet: held stopped

    # Intruders: other identities of the cell, publishing "full speed" at 50 Hz, on the
    # supervisor's key and on the controller's own key.
    intruders = [cell.bus_as("assembly"), cell.bus_as(OPERATOR_IDENTITY), cell.bus_as("events")]
    start = len(driver)
    threads = [
        threading.Thread(
            target=_publish_for,
            args=(b, b.key(k), lambda i: _override(1.0, i, "intruder"), 1.5),
        )
        for b in intruders
        for k in ("safety/speed_override", "robot/driver/override")
    ]
    for t in threads:
        t.start()
    for b in intruders:  # the intruders are linked and heard on an open stream
        b.publish(b.key("ar/command"), ArCommand(stamp_ns=time.time_ns(), action="list"))
    for t in threads:
        t.join()
    time.sleep(0.3)
    during = driver[start:]
    assert len(during) > 50, "the robot kept its 100 Hz driver stream"
    assert all(m.stop and m.scale == 0.0 for m in during), [m for m in during if not m.stop][:3]
    assert not any(m.reason == "intruder" for m in driver)
    assert len(heard) >= len(intruders), "intruders' open-stream publications arrive"

    # The supervisor's override is applied.
    supervisor = cell.bus_as("safety")
    start, seen = len(driver), threading.Event()
    t = threading.Thread(
        target=_publish_for,
        args=(supervisor, supervisor.key("safety/speed_override"), lambda i: _override(0.5, i, "")),
        kwargs={"seconds": 10.0, "stop": seen},
    )
    t.start()
    try:
        wait_until(
            lambda: any(m.scale == 0.5 and not m.stop for m in driver[start:]),
            10,
            "the supervisor's 0.5 override on the robot's driver stream",
        )
    finally:
        seen.set()
        t.join()


def test_a_client_holding_the_routers_key_cannot_drive_the_robot(cell: SecuredCell) -> None:
    """Issue 26, row 3: a client session using ``router_<host>.key`` published as a
    router (which may forward anything): 500 forged overrides reached the robot. A
    router no longer takes its own certificate as a router's."""
    controller = cell.bus_as("sim")
    driver: list[SpeedOverride] = []
    controller.subscribe(
        controller.key("robot/driver/override"), SpeedOverride, lambda _k, m: driver.append(m)
    )
    wait_until(lambda: len(driver) > 10, 20, "the robot's protective stops on its driver stream")
    intruder = cell.bus_as("router_cellpc")
    start = len(driver)
    heard: list[ArCommand] = []
    controller.subscribe(controller.key("ar/command"), ArCommand, lambda _k, m: heard.append(m))
    for key in ("safety/speed_override", "robot/driver/override"):
        _publish_for(intruder, intruder.key(key), lambda i: _override(1.0, i, "intruder"), 0.75)
    intruder.publish(intruder.key("ar/command"), ArCommand(stamp_ns=time.time_ns(), action="list"))
    time.sleep(0.3)
    during = driver[start:]
    assert len(during) > 50 and all(m.stop and m.scale == 0.0 for m in during)
    assert not any(m.reason == "intruder" for m in driver)
    assert heard, "the intruder is linked (its publication on an open stream arrives)"


def test_the_robot_subscriber_sees_the_supervisor_and_no_one_else(cell: SecuredCell) -> None:
    robot = cell.bus_as("robot")
    got: list[SpeedOverride] = []
    robot.subscribe(robot.key("safety/speed_override"), SpeedOverride, lambda _k, m: got.append(m))
    supervisor, intruder = cell.bus_as("safety"), cell.bus_as("assembly")
    key = "safety/speed_override"
    for i in range(20):
        intruder.publish(intruder.key(key), _override(1.0, i, "intruder"))
        supervisor.publish(supervisor.key(key), _override(0.2, i, "supervisor"))
        time.sleep(0.01)
    wait_until(
        lambda: sum(m.reason == "supervisor" for m in got) == 20, 10, "20 supervisor overrides"
    )
    time.sleep(0.3)
    assert [m.reason for m in got] == ["supervisor"] * 20


def _tls_without(cell: SecuredCell, **tls: str) -> ZenohBus:
    base = cell.cell.bus_for(cell.cell.host("cellpc"))
    assert base.tls is not None
    return ZenohBus(
        msgspec.structs.replace(base, tls=msgspec.structs.replace(base.tls, **tls)), "sec"
    )


def test_a_client_without_a_valid_certificate_cannot_join(
    cell: SecuredCell, tmp_path: Path
) -> None:
    # No certificate at all.
    with pytest.raises(BusError, match="cannot open zenoh session"):
        _tls_without(cell, connect_certificate="", connect_private_key="")
    # A certificate of another cell's CA (same names, same cell id: only the CA differs).
    other = make_cell_certs(cell.cell, tmp_path / "other", dt.datetime.now(dt.UTC))
    assert other[0].status == "new"
    with pytest.raises(BusError, match="cannot open zenoh session"):
        _tls_without(
            cell,
            connect_certificate=str(tmp_path / "other" / "safety.pem"),
            connect_private_key=str(tmp_path / "other" / "safety.key"),
        )
    # Plain TCP to the TLS listener.
    base = cell.cell.bus_for(cell.cell.host("cellpc"))
    with pytest.raises(BusError, match="cannot open zenoh session"):
        ZenohBus(
            msgspec.structs.replace(
                base, connect=(cell.endpoint.replace("tls/", "tcp/"),), tls=None
            ),
            "sec",
        )
    # A valid certificate joins, and the router survived the attempts.
    ok = cell.bus_as("safety")
    assert ok.peers()[0] == 1


def test_a_certificate_of_this_ca_with_an_unknown_name_can_do_nothing(
    cell: SecuredCell, tmp_path: Path
) -> None:
    d = cell.cell.certs_dir()
    ca = load_ca((d / "ca.pem").read_bytes(), (d / "ca.key").read_bytes(), str(d))
    stranger = issue_cert(ca, "stranger.sec.hricell", (), dt.datetime.now(dt.UTC), 1)
    (tmp_path / "s.pem").write_bytes(stranger.cert_pem())
    (tmp_path / "s.key").write_bytes(stranger.key_pem())
    bus = _tls_without(
        cell,
        connect_certificate=str(tmp_path / "s.pem"),
        connect_private_key=str(tmp_path / "s.key"),
    )
    cell.opened.append(bus)
    assert bus.wait_connected(10.0)  # authenticated: it is the cell's CA
    listener, member = cell.bus_as("events"), cell.bus_as("assembly")
    got: list[str] = []
    listener.subscribe(listener.key("ar/command"), ArCommand, lambda _k, m: got.append(m.frame_id))
    time.sleep(0.3)
    for _ in range(10):
        bus.publish(
            bus.key("ar/command"), ArCommand(stamp_ns=time.time_ns(), action="list", frame_id="x")
        )
        member.publish(
            member.key("ar/command"),
            ArCommand(stamp_ns=time.time_ns(), action="list", frame_id="m"),
        )
        time.sleep(0.02)
    wait_until(lambda: got.count("m") == 10, 10, "the cell member's 10 commands")
    time.sleep(0.2)
    assert "x" not in got
    # And it hears nothing either.
    heard: list[ArCommand] = []
    bus.subscribe(bus.key("ar/command"), ArCommand, lambda _k, m: heard.append(m))
    time.sleep(0.3)
    for _ in range(5):
        member.publish(member.key("ar/command"), ArCommand(stamp_ns=time.time_ns(), action="list"))
        time.sleep(0.02)
    time.sleep(0.3)
    assert heard == []


def _command(sender: str, i: int) -> RobotCommand:
    return RobotCommand(
        stamp_ns=time.time_ns(), request_id=f"{sender}-{i}", sender=sender, kind="stop"
    )


def test_robot_commands_come_only_from_the_event_handler(cell: SecuredCell) -> None:
    robot = cell.bus_as("robot")
    events = cell.bus_as("events")
    got: list[str] = []
    robot.subscribe(robot.key("robot/command"), RobotCommand, lambda _k, m: got.append(m.sender))
    to_events: list[str] = []
    events.subscribe(
        events.key("commands/*"), RobotCommand, lambda _k, m: to_events.append(m.sender)
    )
    app, operator = cell.bus_as("assembly"), cell.bus_as(OPERATOR_IDENTITY)
    for i in range(10):
        for bus, who in ((app, "assembly"), (operator, "operator")):
            bus.publish(bus.key("robot/command"), _command(who, i))
        app.publish(app.key("commands/assembly"), _command("assembly", i))  # the proper route
        events.publish(events.key("robot/command"), _command("events", i))
        time.sleep(0.02)
    wait_until(lambda: got.count("events") == 10, 10, "the event handler's 10 robot commands")
    wait_until(lambda: len(to_events) == 10, 10, "the application's 10 commands to the handler")
    time.sleep(0.3)
    assert set(got) == {"events"}


def test_camera_streams_are_read_only_but_to_the_camera_services(cell: SecuredCell) -> None:
    sim, app = cell.bus_as("sim"), cell.bus_as("assembly")
    readers = [cell.bus_as("safety"), cell.bus_as(OPERATOR_IDENTITY)]
    got: list[list[str]] = [[] for _ in readers]
    for r, sink in zip(readers, got, strict=True):
        r.subscribe(r.key("camera/*/depth"), RawImage, lambda _k, m, s=sink: s.append(m.frame_id))

    def image(who: str) -> RawImage:
        now = time.time_ns()
        return RawImage(
            stamp_ns=now,
            timestamp=FoxgloveTime.from_ns(now),
            frame_id=who,
            width=2,
            height=1,
            encoding="16UC1",
            step=4,
            data=bytes(4),
        )

    # New subscriptions take a moment to reach the publishers through the router (a
    # fresh-clone run under load lost the first images so): count only once the
    # simulator's images arrive.
    def routed() -> bool:
        sim.publish(sim.key("camera/front/depth"), image("warm-up"))
        return all("warm-up" in sink for sink in got)

    wait_until(routed, 10, "the routes from the simulator to both readers")
    time.sleep(0.3)
    for sink in got:
        sink.clear()
    for _ in range(10):
        sim.publish(sim.key("camera/front/depth"), image("sim"))
        app.publish(app.key("camera/front/depth"), image("assembly"))
        time.sleep(0.02)
    for sink in got:
        wait_until(lambda s=sink: s.count("sim") == 10, 10, "the simulator's 10 depth images")
    time.sleep(0.3)
    assert all(set(s) == {"sim"} for s in got)


TWO_HOSTS = """
[cell]
id = "sec"

[security]

[[hosts]]
name = "vision"
services = ["safety", "assembly"]

[hosts.router]
listen = ["{a}"]

[[hosts]]
name = "control"
services = ["robot", "events"]

[hosts.router]
listen = ["{b}"]
connect = ["{a}"]

[services.safety]
kind = "safety_supervisor"

[services.assembly]
kind = "assembly"

[services.robot]
kind = "robot"

[services.events]
kind = "event_handler"
"""


def test_two_hosts_link_their_routers_over_tls_and_both_enforce(tmp_path: Path) -> None:
    a, b = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    cfg = tmp_path / "cell.toml"
    cfg.write_text(TWO_HOSTS.format(a=a, b=b))
    cell = load_cell_config(cfg)
    make_cell_certs(cell, cell.certs_dir(), dt.datetime.now(dt.UTC))
    routers = [
        hricell("run", f"router_{h}", "--config", str(cfg), stderr=subprocess.DEVNULL)
        for h in ("vision", "control")
    ]
    opened: list[ZenohBus] = []

    def bus_as(identity: str, host: str) -> ZenohBus:
        bus = ZenohBus(cell.bus_for(cell.host(host), identity), "sec")
        opened.append(bus)
        assert bus.wait_connected(10.0)
        return bus

    try:
        assert wait_for_endpoint(a, 30) and wait_for_endpoint(b, 30)
        robot = bus_as("robot", "control")
        got: list[str] = []
        robot.subscribe(
            robot.key("safety/speed_override"), SpeedOverride, lambda _k, m: got.append(m.reason)
        )
        # The supervisor on the other host, an intruder on each host.
        supervisor, far, near = (
            bus_as("safety", "vision"),
            bus_as("assembly", "vision"),
            bus_as("events", "control"),
        )
        key = "safety/speed_override"

        def crossed() -> bool:  # until the routers have linked and exchanged interest
            supervisor.publish(supervisor.key(key), _override(0.3, 0, "supervisor"))
            return "supervisor" in got

        wait_until(crossed, 20, "the supervisor's override across the router link")
        got.clear()
        for i in range(20):
            for bus, who in ((far, "far"), (near, "near"), (supervisor, "supervisor")):
                bus.publish(bus.key(key), _override(1.0 if who != "supervisor" else 0.3, i, who))
            time.sleep(0.01)
        wait_until(lambda: got.count("supervisor") >= 20, 10, "20 supervisor overrides")
        time.sleep(0.3)
        assert set(got) == {"supervisor"}
    finally:
        for bus in opened:
            bus.close()
        for r in routers:
            r.send_signal(signal.SIGINT)
        for r in routers:
            try:
                r.wait(timeout=20)
            except subprocess.TimeoutExpired:
                r.kill()
