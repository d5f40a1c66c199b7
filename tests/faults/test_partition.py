"""A network partition between two hosts of a cell (issue 12).

The cell is split as a real one would be: host ``robot`` runs the simulator (the
controller, its encoders, the cameras) and the software robot; host ``perception``
runs the safety supervisor (fed by the simulator's ground-truth skeletons and the
encoders, both from the other host) and a recorder of what the supervisor decides.
Each host has its own launcher and zenoh router; only the routers link the hosts,
and every service is a client of its own host's router, so everything between the
hosts crosses that one link.

The link is cut while the robot moves, held cut, and restored:

- through a userspace TCP proxy between the routers (portable; the cut closes the
  connections, the way a peer's crash or a reset does);
- in network namespaces joined by a veth pair (root only): the cut takes the link
  down, so nothing is closed and zenoh only notices by its lease (a cable pulled).

Asserted: the robot side stops on its own within its deadline (the software robot's
``override_deadline_s`` plus one cycle, from the stamp of the last override it held
to the stamp of the protective stop it commanded), stays stopped while cut, and both
sides recover without help once the link is back: the supervisor decides on fresh
inputs again and the robot resumes its move. The figures are printed (and kept in
docs/faults.md). The soak variant (``-m soak``) repeats partitions of 1 to 25 s, closed
and silent, shorter and longer than zenoh's lease, and prints them as a table.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from bus import ZenohBus
from bus.codec import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import CommandResult, Heartbeat, RobotCommand, RobotStatus, SpeedOverride
from configs import CONFIGS_DIR
from services.launcher import wait_for_endpoint
from services.robot import RobotSettings

from ..conftest import REPO_ROOT, copy_robot, free_port, stop_launchers, wait_until
from .tcp_link import TcpLink

# A whole cell judged on its story or timing: not beside other tests (make test).
pytestmark = pytest.mark.alone

CELL = "part"
MS = 1_000_000
#: Back and forth, slowly, so a move is in progress whenever the link is cut.
GOALS = ((0.6, 0.2, -0.2, 0.0, -1.2, 0.0), (-0.9, 0.1, 0.1, 0.3, -1.4, 0.5))
ROBOT = RobotSettings()  # the test cell's robot runs with the defaults


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=10)


@dataclass(frozen=True)
class VethLink:
    """Network namespace ``ns`` (host perception) joined to the root namespace (host
    robot) by a veth pair: ``robot_ip`` on ``robot_if`` here, ``perception_ip`` there."""

    ns: str
    robot_if: str
    robot_ip: str
    perception_ip: str

    def cut(self) -> None:
        """Take the link down: packets are lost, no connection is closed."""
        _sh("ip", "link", "set", self.robot_if, "down")

    def restore(self) -> None:
        _sh("ip", "link", "set", self.robot_if, "up")


@contextlib.contextmanager
def veth_link() -> Iterator[VethLink]:
    """A fresh namespace and veth pair, named after this process; removed afterwards."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add); the TCP-proxy variant runs")
    if shutil.which("ip") is None:
        pytest.skip("iproute2's `ip` is not installed; the TCP-proxy variant runs")
    tag = os.getpid() % 100_000
    link = VethLink(
        ns=f"hricell_part{tag}",
        robot_if=f"hcr{tag}",
        robot_ip=f"10.{100 + tag // 256 % 150}.{tag % 256}.1",
        perception_ip=f"10.{100 + tag // 256 % 150}.{tag % 256}.2",
    )
    peer_if = f"hcp{tag}"
    try:
        _sh("ip", "netns", "add", link.ns)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create a network namespace here: {exc.stderr.decode().strip()}")
    try:
        _sh("ip", "link", "add", link.robot_if, "type", "veth", "peer", "name", peer_if)
        _sh("ip", "link", "set", peer_if, "netns", link.ns)
        _sh("ip", "addr", "add", f"{link.robot_ip}/30", "dev", link.robot_if)
        _sh("ip", "link", "set", link.robot_if, "up")
        inside = ("ip", "netns", "exec", link.ns, "ip")
        _sh(*inside, "addr", "add", f"{link.perception_ip}/30", "dev", peer_if)
        _sh(*inside, "link", "set", peer_if, "up")
        _sh(*inside, "link", "set", "lo", "up")
        yield link
    finally:
        # Deleting the namespace deletes both ends of the veth pair.
        subprocess.run(["ip", "netns", "del", link.ns], capture_output=True, timeout=10)
        subprocess.run(["ip", "link", "del", link.robot_if], capture_output=True, timeout=10)


def _cell(
    folder: Path,
    robot_listen: list[str],
    robot_local: str,
    perception_listen: list[str],
    perception_local: str,
    perception_connect: str,
) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    copy_robot(folder)
    (folder / "safety.toml").write_text((CONFIGS_DIR / "safety.toml").read_text())

    def toml_list(items: list[str]) -> str:
        return "[" + ", ".join(f'"{i}"' for i in items) + "]"

    path = folder / "cell.toml"
    path.write_text(f"""
[cell]
id = "{CELL}"
[launcher]
heartbeat_period_s = 0.2

[[hosts]]
name = "robot"
services = ["sim", "robot"]
[hosts.router]
listen = {toml_list(robot_listen)}
[hosts.bus]
mode = "client"
connect = ["{robot_local}"]
listen = []

[[hosts]]
name = "perception"
services = ["safety", "rec"]
[hosts.router]
listen = {toml_list(perception_listen)}
connect = ["{perception_connect}"]
[hosts.bus]
mode = "client"
connect = ["{perception_local}"]
listen = []

[services.sim]
robot = "robots/arm.toml"
command_source = "bus"
override_stream = "robot/driver/override"
[[services.sim.cameras]]
name = "tiny"        # the ground-truth skeletons come once per frame of the first camera
render_rgb = false
fps = 30.0
depth = {{ width = 80, height = 60, fx = 72.5, fy = 72.5, cx = 39.5, cy = 29.5 }}

[services.robot]
robot = "robots/arm.toml"

[services.safety]
kind = "safety_supervisor"
robot = "robots/arm.toml"
skeletons_stream = "sim/truth/skeletons"

[services.rec]
kind = "recorder"
out = "perception.mcap"
overwrite = true
keys = ["hricell/{CELL}/safety/**", "hricell/{CELL}/health/**"]
""")
    return path


@dataclass
class Seen:
    """What the test's client on the robot host's router received, with monotonic
    receive times in seconds."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    driver: list[tuple[float, SpeedOverride]] = field(default_factory=list)
    safety: list[tuple[float, SpeedOverride]] = field(default_factory=list)
    status: list[tuple[float, RobotStatus]] = field(default_factory=list)
    results: list[CommandResult] = field(default_factory=list)
    pids: dict[str, int] = field(default_factory=dict)

    def attach(self, bus: ZenohBus) -> None:
        def keep(store: list, stamp: bool = True) -> Callable[[str, object], None]:  # type: ignore[type-arg]
            def add(_k: str, m: object) -> None:
                with self.lock:
                    store.append((time.monotonic(), m) if stamp else m)

            return add

        bus.subscribe(bus.key("robot/driver/override"), SpeedOverride, keep(self.driver))
        bus.subscribe(bus.key("safety/speed_override"), SpeedOverride, keep(self.safety))
        bus.subscribe(bus.key("robot/status"), RobotStatus, keep(self.status))
        bus.subscribe(bus.key("robot/result"), CommandResult, keep(self.results, stamp=False))
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, hb: self.pids.__setitem__(hb.service, hb.pid)
        )

    def after(self, store: str, t: float) -> list[tuple[float, SpeedOverride]]:
        with self.lock:
            return [(ti, m) for ti, m in getattr(self, store) if ti > t]


@dataclass
class Figures:
    """One partition's measurements (seconds)."""

    stop_latency_s: float  # last override the robot held -> its protective stop (stamps)
    bound_s: float  # override_deadline_s + one cycle
    standstill_s: float  # last supervisor override received -> status speed_scale 0
    supervisor_stop_s: float  # last joint state the supervisor had -> its stop (stamps)
    relinked_s: float  # link restored -> first override decided since, on the robot host
    fresh_override_s: float  # link restored -> first fresh supervisor go on the robot host
    resumed_s: float  # link restored -> robot status speed_scale > 0.9 again


def _launch(
    cfg: Path, host: str, logs: Path, prefix: tuple[str, ...] = ()
) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "tools.cli", "launch", "--config", str(cfg),
         "--host", host, "--log-dir", str(logs / host)],
        cwd=REPO_ROOT,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip


def _moving(seen: Seen) -> bool:
    with seen.lock:
        return (
            bool(seen.status) and seen.status[-1][1].moving and seen.status[-1][1].speed_scale > 0.9
        )


def _send_moves(bus: ZenohBus, seen: Seen, moves: int) -> None:
    """Queue a long back-and-forth on the software robot (resent until accepted: it may
    still be joining its router)."""
    key = bus.key("robot/command")

    def send(i: int) -> None:
        bus.publish(
            key,
            RobotCommand(
                stamp_ns=time.time_ns(),
                request_id=f"m{i}",
                sender="test",
                kind="move_joints",
                goal_rad=GOALS[i % 2],
                speed_fraction=0.08,
            ),
        )

    def accepted(rid: str) -> bool:
        with seen.lock:
            return any(r.request_id == rid and r.status == "accepted" for r in seen.results)

    def first() -> bool:
        if not accepted("m0"):
            send(0)
            time.sleep(0.3)
        return accepted("m0")

    wait_until(first, 30, "the software robot to accept a move")
    for i in range(1, moves):
        send(i)


def _partition(
    seen: Seen, cut: Callable[[], None], restore: Callable[[], None], cut_s: float
) -> tuple[float, float]:
    """Cut the link for ``cut_s`` while the robot moves; returns (cut, restore) times."""
    wait_until(lambda: _moving(seen), 60, "the robot moving at full speed before the cut")
    t_cut = time.monotonic()
    cut()
    wait_until(
        lambda: any(m.stop for _, m in seen.after("driver", t_cut)), 10, "the robot's stop command"
    )
    wait_until(
        lambda: seen.status[-1][0] > t_cut and seen.status[-1][1].speed_scale == 0.0,
        10,
        "the controller at a standstill",
    )
    left = t_cut + cut_s - time.monotonic()
    if left > 0:
        time.sleep(left)
    t_restore = time.monotonic()
    restore()
    return t_cut, t_restore


def _figures(seen: Seen, t_cut: float, t_restore: float, recording: Path) -> Figures:
    with seen.lock:
        driver = list(seen.driver)
        safety = list(seen.safety)
        status = list(seen.status)
    # The robot's own commands to the controller: each non-stop one carries the stamp of
    # the override it holds; the protective stop carries the tick time it was decided.
    after_cut = [(t, m) for t, m in driver if t > t_cut]
    i_stop = next(i for i, (_, m) in enumerate(after_cut) if m.stop)
    held = next(
        m for _, m in reversed(driver[: len(driver) - len(after_cut) + i_stop]) if not m.stop
    )
    stop_cmd = after_cut[i_stop][1]
    stop_latency_s = (stop_cmd.stamp_ns - held.stamp_ns) / 1e9
    # While cut, after the stop: nothing but stops to the controller, and it stays still.
    during = [(t, m) for t, m in after_cut[i_stop:] if t < t_restore]
    assert all(m.stop for _, m in during), "a non-stop override reached the controller while cut"
    t_stop_cmd = after_cut[i_stop][0]
    last_received = max(t for t, _ in safety if t < t_stop_cmd)
    t_still = next(t for t, m in status if t > t_cut and m.speed_scale == 0.0)
    standstill_s = t_still - last_received
    held_still = [m.speed_scale for t, m in status if t_still <= t < t_restore]
    assert max(held_still) == 0.0, f"the robot moved while cut: {max(held_still)}"
    # Recovery on the robot host: the supervisor's decisions again, then a go on fresh
    # inputs (after its resume hold), then full speed.
    relinked = next(t for t, m in safety if t > t_restore and _decided_after(m, t_restore))
    fresh = next(
        t for t, m in safety if t > t_restore and not m.stop and _decided_after(m, t_restore)
    )
    t_resumed = next(t for t, m in status if t > t_restore and m.speed_scale > 0.9)
    first_motion = next(t for t, m in status if t > t_restore and m.speed_scale > 0.0)
    assert first_motion >= fresh, "the robot moved before a fresh override arrived"
    # The perception host's own view (its recording): the supervisor stopped for its
    # stale inputs while cut, and decided on fresh ones again after.
    codec = Codec()
    decided = [
        (m.log_time_ns, codec.decode(m.data, SpeedOverride))
        for m in RecordingReader(recording).messages()
        if m.key.endswith("/safety/speed_override")
    ]
    cut_ns = time.time_ns() - int((time.monotonic() - t_cut) * 1e9)
    restore_ns = cut_ns + int((t_restore - t_cut) * 1e9)
    stops = [m for t, m in decided if cut_ns < t < restore_ns and m.stop]
    assert stops, "the supervisor never stopped while the link was cut"
    first = stops[0]
    assert "joint_state stale" in first.reason or "skeletons stale" in first.reason, first.reason
    assert first.joint_state_stamp_ns is not None
    supervisor_stop_s = (first.stamp_ns - first.joint_state_stamp_ns) / 1e9
    assert any(t > restore_ns and not m.stop for t, m in decided), "the supervisor never recovered"
    return Figures(
        stop_latency_s=stop_latency_s,
        bound_s=ROBOT.override_deadline_s + 1.0 / ROBOT.rate_hz,
        standstill_s=standstill_s,
        supervisor_stop_s=supervisor_stop_s,
        relinked_s=relinked - t_restore,
        fresh_override_s=fresh - t_restore,
        resumed_s=t_resumed - t_restore,
    )


def _decided_after(m: SpeedOverride, t: float) -> bool:
    """Whether ``m`` was decided after monotonic time ``t`` (the hosts share a clock)."""
    return m.stamp_ns > time.time_ns() - int((time.monotonic() - t) * 1e9)


def _report(name: str, f: Figures, cut_s: float) -> None:
    print(
        f"\npartition ({name}, cut {cut_s:.1f} s):"
        f"\n  robot stop command       {f.stop_latency_s * 1e3:7.1f} ms after the last override it"
        f" held (bound: deadline {ROBOT.override_deadline_s * 1e3:.0f} ms + one"
        f" {1e3 / ROBOT.rate_hz:.0f} ms cycle = {f.bound_s * 1e3:.0f} ms)"
        f"\n  controller standstill    {f.standstill_s * 1e3:7.1f} ms after the last supervisor"
        " override received (includes reaction time and braking)"
        f"\n  supervisor stop          {f.supervisor_stop_s * 1e3:7.1f} ms after its last joint"
        " state's stamp (its freshness limit + one cycle)"
        f"\n  link back                {f.relinked_s * 1e3:7.1f} ms after the link returned (the"
        " first supervisor decision since, on the robot host)"
        f"\n  fresh go back            {f.fresh_override_s * 1e3:7.1f} ms after the link returned"
        " (includes the supervisor's 0.5 s resume hold)"
        f"\n  robot at full speed      {f.resumed_s * 1e3:7.1f} ms after the link returned"
        " (includes the supervisor's resume hold and ramp)"
    )


@dataclass(frozen=True)
class Cut:
    """One partition: how to cut, for how long, and its name in the report."""

    name: str
    cut: Callable[[], None]
    restore: Callable[[], None]
    seconds: float


def _scenario(
    tmp_path: Path,
    robot_local: str,
    launch: Callable[[], list[subprocess.Popen[bytes]]],
    cuts: list[Cut],
    client_bus: Callable[..., ZenohBus],
) -> list[Figures]:
    """Launch both hosts, partition them as ``cuts`` says (one after the other, the
    robot back at full speed before each), and check and report every partition."""
    launchers = launch()
    windows = []
    try:
        assert wait_for_endpoint(robot_local, timeout_s=30), (
            "the robot host's router never listened"
        )
        bus = client_bus(CELL, robot_local, mode="client")
        seen = Seen()
        seen.attach(bus)
        wait_until(
            lambda: {"sim", "robot", "safety", "rec"} <= set(seen.pids), 60, "every service up"
        )
        _send_moves(bus, seen, moves=12 * len(cuts))
        for c in cuts:
            t_cut, t_restore = _partition(seen, c.cut, c.restore, c.seconds)
            windows.append((t_cut, t_restore))
            wait_until(
                lambda t=t_restore: _moving(seen) and seen.status[-1][0] > t,  # type: ignore[misc]
                60,
                f"the robot resumed after the partition {c.name}",
            )
        time.sleep(0.5)  # the recorder flushes at least every 0.5 s
    finally:
        stop_launchers(launchers)
    out = []
    for c, (t_cut, t_restore) in zip(cuts, windows, strict=True):
        f = _figures(seen, t_cut, t_restore, tmp_path / "perception.mcap")
        _report(c.name, f, c.seconds)
        assert f.stop_latency_s <= f.bound_s, (
            f"{c.name}: the robot stopped {f.stop_latency_s * 1e3:.1f} ms after its last "
            f"override, beyond its deadline + one cycle ({f.bound_s * 1e3:.0f} ms)"
        )
        out.append(f)
    return out


def _proxy_cell(tmp_path: Path) -> tuple[Path, str, TcpLink]:
    pr, pp = free_port(), free_port()
    robot_ep, perception_ep = f"tcp/127.0.0.1:{pr}", f"tcp/127.0.0.1:{pp}"
    link = TcpLink(pr)
    cfg = _cell(
        tmp_path,
        robot_listen=[robot_ep],
        robot_local=robot_ep,
        perception_listen=[perception_ep],
        perception_local=perception_ep,
        perception_connect=f"tcp/127.0.0.1:{link.port}",
    )
    return cfg, robot_ep, link


def _veth_cell(tmp_path: Path, link: VethLink) -> tuple[Path, str]:
    pr, px = free_port(), free_port()
    robot_local = f"tcp/127.0.0.1:{pr}"
    robot_link = f"tcp/{link.robot_ip}:{px}"
    perception_local = "tcp/127.0.0.1:7447"  # the namespace's own loopback
    cfg = _cell(
        tmp_path,
        robot_listen=[robot_local, robot_link],
        robot_local=robot_local,
        perception_listen=[perception_local],
        perception_local=perception_local,
        perception_connect=robot_link,
    )
    return cfg, robot_local


def _launcher(
    cfg: Path, logs: Path, ns: str | None = None
) -> Callable[[], list[subprocess.Popen[bytes]]]:
    inside = ("ip", "netns", "exec", ns) if ns else ()
    return lambda: [_launch(cfg, "robot", logs), _launch(cfg, "perception", logs, inside)]


@pytest.mark.timeout(150)
def test_a_cut_tcp_link_between_the_routers_stops_the_robot_and_both_sides_recover(
    tmp_path: Path, client_bus: Callable[..., ZenohBus]
) -> None:
    cfg, robot_ep, link = _proxy_cell(tmp_path)
    try:
        cuts = [Cut("TCP proxy, connections closed", link.cut, link.restore, 3.0)]
        _scenario(tmp_path, robot_ep, _launcher(cfg, tmp_path / "logs"), cuts, client_bus)
        assert link.connections >= 2, "the routers never linked again through the proxy"
    finally:
        link.close()


@pytest.mark.timeout(150)
def test_a_downed_veth_link_between_network_namespaces_stops_the_robot_and_both_recover(
    tmp_path: Path, client_bus: Callable[..., ZenohBus]
) -> None:
    with veth_link() as link:
        cfg, robot_local = _veth_cell(tmp_path, link)
        cuts = [Cut("veth down", link.cut, link.restore, 3.0)]
        _scenario(
            tmp_path, robot_local, _launcher(cfg, tmp_path / "logs", link.ns), cuts, client_bus
        )


@pytest.mark.soak
@pytest.mark.timeout(900)
def test_repeated_partitions_short_and_longer_than_the_zenoh_lease_soak(
    tmp_path: Path, client_bus: Callable[..., ZenohBus]
) -> None:
    """Partitions of 1 to 25 s, shorter and longer than zenoh's 10 s lease (past it the
    routers drop the link and must reconnect): closed connections and silent cuts
    through the proxy, and a downed veth link where root allows."""
    lengths = (1.0, 4.0, 12.0, 2.0, 25.0)
    figures: list[tuple[str, Figures, float]] = []
    cfg, robot_ep, proxy = _proxy_cell(tmp_path / "proxy")
    try:
        cuts = [
            Cut(
                f"proxy {'silent' if i % 2 else 'closed'}",
                lambda i=i: proxy.cut(silent=bool(i % 2)),
                proxy.restore,
                s,
            )
            for i, s in enumerate(lengths)
        ]
        got = _scenario(
            tmp_path / "proxy", robot_ep, _launcher(cfg, tmp_path / "proxy/logs"), cuts, client_bus
        )
        figures += [(c.name, f, c.seconds) for c, f in zip(cuts, got, strict=True)]
    finally:
        proxy.close()
    if os.geteuid() == 0 and shutil.which("ip"):
        with veth_link() as link:
            cfg, robot_local = _veth_cell(tmp_path / "veth", link)
            cuts = [Cut("veth down", link.cut, link.restore, s) for s in lengths]
            got = _scenario(
                tmp_path / "veth",
                robot_local,
                _launcher(cfg, tmp_path / "veth/logs", link.ns),
                cuts,
                client_bus,
            )
            figures += [(c.name, f, c.seconds) for c, f in zip(cuts, got, strict=True)]
    print(
        "\npartitions:"
        f"\n  {'how':<15} {'cut s':>5} {'stop ms':>8} {'bound ms':>8} {'standstill ms':>13}"
        f" {'link back ms':>12} {'full speed ms':>13}"
    )
    for name, f, cut_s in figures:
        print(
            f"  {name:<15} {cut_s:5.1f} {f.stop_latency_s * 1e3:8.1f} {f.bound_s * 1e3:8.0f}"
            f" {f.standstill_s * 1e3:13.1f} {f.relinked_s * 1e3:12.1f} {f.resumed_s * 1e3:13.1f}"
        )
