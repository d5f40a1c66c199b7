"""Two hosts, two launchers, two zenoh routers linked over TCP on loopback."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

from bus import ZenohBus
from bus.messages import HealthSummary, Skeletons
from services.launcher import wait_for_endpoint

from ..conftest import free_port, hricell, wait_until, write_kinect_v1


def test_publisher_on_one_host_reaches_subscriber_on_the_other(
    tmp_path: Path,
    write_config: Callable[..., Path],
    client_bus: Callable[..., ZenohBus],
) -> None:
    write_kinect_v1(tmp_path / "person.csv", frames=120)
    ep_a, ep_b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    cfg = write_config(f"""
        [cell]
        id = "mh"
        [launcher]
        heartbeat_period_s = 0.2
        [[hosts]]
        name = "vision"
        services = ["people"]
        [hosts.router]
        listen = ["{ep_a}"]
        [[hosts]]
        name = "control"
        services = ["mon"]
        [hosts.router]
        listen = ["{ep_b}"]
        connect = ["{ep_a}"]
        [hosts.bus]
        mode = "client"
        connect = ["{ep_b}"]
        listen = []
        [services.people]
        kind = "skeleton_player"
        file = "person.csv"
        loop = true
        [services.mon]
        kind = "health_monitor"
        expect = ["people", "mon"]
        publish_period_s = 0.2
    """)
    a = hricell("launch", "--config", str(cfg), "--host", "vision", stderr=subprocess.DEVNULL)
    b = hricell("launch", "--config", str(cfg), "--host", "control", stderr=subprocess.DEVNULL)
    try:
        # Listen on host "control" only, as a client: what arrives crossed the router link.
        assert wait_for_endpoint(ep_b, timeout_s=30), "router of host control never listened"
        bus = client_bus("mh", ep_b, mode="client")
        skeletons: list[Skeletons] = []
        health: list[HealthSummary] = []
        bus.subscribe(bus.key("human/skeletons"), Skeletons, lambda _k, m: skeletons.append(m))
        bus.subscribe(bus.key("monitor/health"), HealthSummary, lambda _k, m: health.append(m))
        wait_until(lambda: len(skeletons) > 10, 30, "skeletons from host vision via host control")
        assert any(s.people for s in skeletons)

        def all_seen() -> bool:
            if not health:
                return False
            by = {s.service: s for s in health[-1].services}
            return all(
                by.get(n) is not None and by[n].healthy for n in ("people", "mon", "router_vision")
            )

        wait_until(all_seen, 30, "the monitor on control to see vision's services healthy")
    finally:
        for p in (b, a):
            p.send_signal(signal.SIGINT)
        assert a.wait(timeout=30) == 0 and b.wait(timeout=30) == 0
