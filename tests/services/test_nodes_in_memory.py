"""Service nodes driven through the real node loop on the in-memory bus."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import InMemoryBus
from bus.mcap_reader import RecordingReader
from bus.messages import HealthSummary, Heartbeat, JointState
from services.health_monitor import HealthMonitorCore, HealthMonitorSettings
from services.health_monitor.node import HealthMonitorNode
from services.recorder import RecorderSettings
from services.recorder.node import RecorderNode
from services.replay import ReplaySettings
from services.replay.node import ReplayNode
from services.runtime import Node, ServiceContext

from ..conftest import wait_until


def _hb(service: str, pid: int = 10, status: str = "ok", stamp: int = 1) -> Heartbeat:
    return Heartbeat(
        stamp_ns=stamp,
        service=service,
        kind="k",
        host="h",
        pid=pid,
        seq=0,
        uptime_s=0.0,
        period_s=0.1,
        status=status,
    )  # type: ignore[arg-type]


def test_health_core_marks_missing_stale_degraded_and_restarts() -> None:
    core = HealthMonitorCore(HealthMonitorSettings(expect=("a", "b", "c"), stale_after_periods=3))
    core.step(_hb("a"), received_ns=0)
    core.step(_hb("c", status="degraded"), received_ns=0)
    core.step(_hb("a", pid=11), received_ns=int(0.2e9))
    s = {r.service: r for r in core.summary(now_ns=int(0.25e9)).services}
    assert s["a"].healthy and s["a"].restarts == 1
    assert s["b"].status == "missing" and not s["b"].healthy
    assert s["c"].status == "degraded"
    late = {r.service: r for r in core.summary(now_ns=int(2e9)).services}
    assert late["a"].status == "stale"


@pytest.fixture
def running() -> Iterator[list[tuple[Node, threading.Event]]]:
    started: list[tuple[Node, threading.Event]] = []
    yield started
    for _node, stop in started:
        stop.set()


def _start(node: Node, running: list[tuple[Node, threading.Event]]) -> threading.Thread:
    stop = threading.Event()
    running.append((node, stop))
    t = threading.Thread(target=node.run, args=(stop,), daemon=True)
    t.start()
    return t


def _ctx(kind: str, settings: object, tmp: Path | None = None) -> ServiceContext:
    return ServiceContext(
        cell_id="t",
        instance=kind,
        kind=kind,
        host="h",
        settings=settings,
        heartbeat_period_s=0.05,
        config_dir=tmp or Path("."),
    )


def test_health_node_survives_bad_heartbeats(running: list[tuple[Node, threading.Event]]) -> None:
    bus = InMemoryBus("t")
    summaries: list[HealthSummary] = []
    bus.subscribe(bus.key("monitor/health"), HealthSummary, lambda _k, m: summaries.append(m))
    node = HealthMonitorNode(
        _ctx("health_monitor", HealthMonitorSettings(publish_period_s=0.05)), bus
    )
    _start(node, running)
    key = bus.key("health/intruder")
    bus.publish_raw(key, b"{not json", "application/json;hricell.Heartbeat")
    bus.publish_raw(key, b'{"stamp_ns": -4}', "application/json;hricell.Heartbeat")
    bus.publish_raw(key, _hb("x").__class__.__name__.encode(), "application/json;hricell.Other")
    bus.publish(bus.key("health/good"), _hb("good", stamp=time.time_ns()))
    wait_until(
        lambda: any(any(r.service == "good" for r in s.services) for s in summaries),
        5,
        "a summary listing the good service",
    )
    assert bus.rejects.counts() == {key: 3}
    assert "expected 'hricell.Heartbeat'" in (bus.rejects.last_reason(key) or "")
    assert bus.callback_errors == 0


def test_record_then_replay_gives_back_the_same_bytes(
    tmp_path: Path, running: list[tuple[Node, threading.Event]]
) -> None:
    src = InMemoryBus("t")
    rec = RecorderNode(_ctx("recorder", RecorderSettings(out="rec.mcap"), tmp_path), src)
    t = _start(rec, running)
    wait_until(lambda: any("health/recorder" in s.key for s in src.published), 5, "recorder up")
    sent = []
    for i in range(50):
        msg = JointState(stamp_ns=1000 + i, names=("j1",), position_rad=(i * 0.01,))
        src.publish(src.key("robot/joint_state"), msg)
        sent.append(src.codec.encode(msg))
    wait_until(lambda: rec.recorder.messages_written >= 50, 5, "50 messages written")
    running[-1][1].set()
    t.join(5)
    assert (tmp_path / "rec.mcap").exists()
    summary = RecordingReader(tmp_path / "rec.mcap").summarize()
    assert summary.damage is None and summary.indexed
    assert summary.per_key["hricell/t/robot/joint_state"] == 50

    dst = InMemoryBus("t")
    got: list[bytes] = []
    dst.subscribe_raw(dst.key("robot/joint_state"), lambda s: got.append(s.payload))
    replay = ReplayNode(_ctx("replay", ReplaySettings(file="rec.mcap", rate=0), tmp_path), dst)
    replay.run(threading.Event())  # returns when the recording ends
    assert got == sent
    # Heartbeats of the recording are not replayed by default.
    assert not any("health/recorder" in s.key for s in dst.published)


def test_recorder_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "rec.mcap").write_bytes(b"old")
    node = RecorderNode(
        _ctx("recorder", RecorderSettings(out="rec.mcap"), tmp_path), InMemoryBus("t")
    )
    node.close()
    assert (tmp_path / "rec.mcap").read_bytes() == b"old"
    assert node.out_path == tmp_path / "rec.1.mcap"
