"""Bad payloads through real zenoh sessions: dropped, counted per key, and the service lives on."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from bus import ZenohBus
from bus.messages import CommandResult, Heartbeat, JointState, RobotCommand, Skeletons

from ..cells import cell_toml
from ..conftest import copy_robot, hricell, wait_until

BAD_HEARTBEATS: dict[str, bytes] = {
    "malformed": b"{this is not json",
    "truncated": b'{"stamp_ns": 5, "service": "x", "ki',
    "wrong_type": json.dumps({"stamp_ns": 5, "service": 7}).encode(),
    "nan": b'{"stamp_ns":5,"service":"x","kind":"k","host":"h","pid":1,"seq":0,'
    b'"uptime_s":null,"period_s":0.5}',
    "unknown_version": b'{"schema_version":9,"stamp_ns":5,"service":"x","kind":"k","host":"h",'
    b'"pid":1,"seq":0,"uptime_s":0,"period_s":0.5}',
    "negative": b'{"stamp_ns":-5,"service":"x","kind":"k","host":"h","pid":1,"seq":0,'
    b'"uptime_s":0,"period_s":0.5}',
}


def _one_service_cell(endpoint: str, name: str, table: str) -> str:
    """A cell of one host: its router on ``endpoint`` and the service ``name``."""
    return cell_toml("fz", endpoint, {name: table}, heartbeat_period_s=0.1)


def test_service_process_counts_bad_payloads_and_keeps_running(
    write_config: Callable[..., Path], port: int, client_bus: Callable[[str, str], ZenohBus]
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = write_config(
        _one_service_cell(endpoint, "mon", 'kind = "health_monitor"\npublish_period_s = 0.1')
    )
    launcher = hricell("launch", "--config", str(cfg), "--host", "a", stderr=subprocess.DEVNULL)
    try:
        bus = client_bus("fz", endpoint)
        beats: list[Heartbeat] = []
        bus.subscribe(bus.key("health/mon"), Heartbeat, lambda _k, m: beats.append(m))
        wait_until(lambda: bool(beats), 20, "the health monitor's heartbeat")
        for name, payload in BAD_HEARTBEATS.items():
            for _ in range(3):
                bus.publish_raw(
                    bus.key(f"health/bad_{name}"), payload, "application/json;hricell.Heartbeat"
                )
        # A payload of the wrong schema on a heartbeat key.
        bus.publish(
            bus.key("health/bad_schema"), JointState(stamp_ns=1, names=("a",), position_rad=(0.0,))
        )
        expected = {bus.key(f"health/bad_{n}"): 3 for n in BAD_HEARTBEATS}
        expected[bus.key("health/bad_schema")] = 1

        def counted() -> bool:
            return bool(beats) and beats[-1].rejected == expected

        wait_until(counted, 10, f"rejection counters {expected}")
        # Still alive and still serving valid input.
        seq_before = beats[-1].seq
        bus.publish(
            bus.key("health/late"),
            Heartbeat(
                stamp_ns=time.time_ns(),
                service="late",
                kind="k",
                host="h",
                pid=1,
                seq=0,
                uptime_s=0.0,
                period_s=1.0,
            ),
        )
        from bus.messages import HealthSummary

        summaries: list[HealthSummary] = []
        bus.subscribe(bus.key("monitor/health"), HealthSummary, lambda _k, m: summaries.append(m))
        wait_until(
            lambda: any(s.service == "late" for m in summaries for s in m.services),
            10,
            "the monitor to list a valid heartbeat sent after the bad ones",
        )
        wait_until(lambda: beats[-1].seq > seq_before + 3, 10, "more heartbeats")
        assert launcher.poll() is None
    finally:
        launcher.send_signal(signal.SIGINT)
        assert launcher.wait(timeout=30) == 0


def test_array_lengths_and_nan_rejected_across_sessions(
    port: int, client_bus: Callable[[str, str], ZenohBus]
) -> None:
    from bus import BusConfig

    endpoint = f"tcp/127.0.0.1:{port}"
    server = ZenohBus(BusConfig(mode="peer", connect=(), listen=(endpoint,)), "fz")
    try:
        pub = client_bus("fz", endpoint)
        got: list[object] = []
        server.subscribe(server.key("robot/joint_state"), JointState, lambda _k, m: got.append(m))
        server.subscribe(server.key("human/skeletons"), Skeletons, lambda _k, m: got.append(m))
        time.sleep(0.5)
        js = server.key("robot/joint_state")
        sk = server.key("human/skeletons")
        pub.publish_raw(
            js, b'{"stamp_ns":1,"names":["a","b"],"position_rad":[1]}', "application/json"
        )
        pub.publish_raw(
            js, b'{"stamp_ns":1,"names":["a"],"position_rad":[null]}', "application/json"
        )
        pub.publish_raw(
            sk,
            b'{"stamp_ns":1,"people":[{"track_id":1,"joints":'
            b'[{"name":"head","position_m":[1,2]}]}]}',
            "application/json",
        )
        pub.publish(js, JointState(stamp_ns=2, names=("a",), position_rad=(0.5,)))
        wait_until(lambda: len(got) == 1, 10, "the one valid joint state")
        wait_until(lambda: server.rejects.total() == 3, 10, "three rejections")
        assert server.rejects.counts() == {js: 2, sk: 1}
        assert "length 3" in (server.rejects.last_reason(sk) or "")
    finally:
        server.close()


def test_wildcard_and_deep_commands_leave_the_event_handler_answering(
    write_config: Callable[..., Path], port: int, client_bus: Callable[[str, str], ZenohBus]
) -> None:
    """Issue 26, row 5 on real sessions: a put on ``commands/*``, ``commands/**`` or the
    whole cell (``**``) and a command nested 200,000 deep are refused and counted; no
    answer goes to a wildcard; a good command after them is answered."""
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = write_config(
        _one_service_cell(endpoint, "events", 'kind = "event_handler"\nrobot = "robots/arm.toml"')
    )
    copy_robot(cfg.parent)
    launcher = hricell(
        "launch", "--config", str(cfg), "--host", "a", "--no-warm-up", stderr=subprocess.DEVNULL
    )
    try:
        bus = client_bus("fz", endpoint)
        beats: list[Heartbeat] = []
        answers: list[tuple[str, CommandResult]] = []
        bus.subscribe(bus.key("health/events"), Heartbeat, lambda _k, m: beats.append(m))
        bus.subscribe(bus.key("commands/**"), CommandResult, lambda k, m: answers.append((k, m)))
        wait_until(lambda: bool(beats), 30, "the event handler's heartbeat")
        enc = "application/json;hricell.RobotCommand"
        cmd = RobotCommand(stamp_ns=time.time_ns(), request_id="r1", sender="operator", kind="stop")
        good = bus.codec.encode(cmd)
        deep = b'{"request_id":' + b"[" * 200_000 + b"]" * 200_000 + b"}"
        for key in ("commands/*", "commands/**", "**"):
            bus.publish_raw(bus.key(key), good, enc)
        bus.publish_raw(bus.key("commands/operator"), deep, enc)
        bus.publish_raw(bus.key("commands/operator"), b"[" * 200_000, enc)
        want = {bus.key(k): n for k, n in (("commands/*", 1), ("commands/**", 1), ("**", 1))}
        want[bus.key("commands/operator")] = 2
        # The put on `**` reaches every subscription of the handler: each refuses it.
        wait_until(
            lambda: all(beats[-1].rejected.get(k) == n for k, n in want.items()),
            10,
            f"the refusals counted: {want}",
        )
        bus.publish(bus.key("commands/operator"), cmd)
        wait_until(
            lambda: any(m.request_id == "r1" and m.status == "done" for _k, m in answers),
            10,
            "the good command answered",
        )
        assert all("*" not in k for k, _m in answers), answers  # nothing to a wildcard
        assert launcher.poll() is None
    finally:
        launcher.send_signal(signal.SIGINT)
        assert launcher.wait(timeout=30) == 0
