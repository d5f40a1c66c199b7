"""The launcher: services as processes, a recorder killed mid-run, restarts, clean stop."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from bus import ZenohBus
from bus.mcap_reader import RecordingReader
from bus.messages import Heartbeat, Skeletons

from ..cells import cell_toml
from ..conftest import hricell, wait_until, write_kinect_v1


def _cell(tmp_path: Path, endpoint: str, write_config: Callable[..., Path]) -> Path:
    write_kinect_v1(tmp_path / "person.csv", frames=120)
    services = {
        "mon": 'kind = "health_monitor"',
        "people": 'kind = "skeleton_player"\nfile = "person.csv"\nloop = true',
        "recorder": 'out = "rec/cell.mcap"\nflush_period_s = 0.5',
    }
    return write_config(
        cell_toml(
            "lk",
            endpoint,
            services,
            heartbeat_period_s=0.1,
            launcher="[launcher.restart]\nbackoff_initial_s = 0.2",
        )
    )


def test_recorder_killed_mid_run_keeps_all_but_the_last_second(
    tmp_path: Path,
    port: int,
    write_config: Callable[..., Path],
    client_bus: Callable[[str, str], ZenohBus],
) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = _cell(tmp_path, endpoint, write_config)
    launcher = hricell(
        "launch",
        "--config",
        str(cfg),
        "--host",
        "a",
        "--log-dir",
        str(tmp_path / "logs"),
        stderr=subprocess.DEVNULL,
    )
    try:
        bus = client_bus("lk", endpoint)
        pids: dict[str, set[int]] = {}
        skeletons: list[int] = []

        def on_beat(_k: str, hb: Heartbeat) -> None:
            pids.setdefault(hb.service, set()).add(hb.pid)

        bus.subscribe(bus.key("health/*"), Heartbeat, on_beat)
        bus.subscribe(
            bus.key("human/skeletons"), Skeletons, lambda _k, m: skeletons.append(m.stamp_ns)
        )
        wait_until(
            lambda: {"mon", "people", "recorder", "router_a"} <= set(pids),
            30,
            "heartbeats of router, two services and the recorder",
        )
        # Each is its own OS process.
        assert len({next(iter(pids[s])) for s in ("mon", "people", "recorder")}) == 3
        wait_until(lambda: len(skeletons) > 60, 20, "two seconds of skeletons")
        victim = next(iter(pids["recorder"]))
        kill_ns = time.time_ns()
        os.kill(victim, signal.SIGKILL)
        wait_until(lambda: len(pids["recorder"]) == 2, 20, "the launcher to restart the recorder")
        time.sleep(1.0)
    finally:
        launcher.send_signal(signal.SIGINT)
        assert launcher.wait(timeout=30) == 0

    killed = RecordingReader(tmp_path / "rec" / "cell.mcap")
    msgs = list(killed.messages())
    assert not killed.indexed  # no summary: the writer never finished
    skel = [m for m in msgs if m.key.endswith("human/skeletons")]
    assert len(skel) > 30
    last_ns = max(m.log_time_ns for m in msgs)
    assert kill_ns - last_ns <= 1_000_000_000, f"lost {(kill_ns - last_ns) / 1e9:.2f} s"
    # The restarted recorder wrote beside it, never over it, and closed cleanly on SIGINT.
    restarted = RecordingReader(tmp_path / "rec" / "cell.1.mcap").summarize()
    assert restarted.indexed and restarted.damage is None and restarted.messages > 0
    log = (tmp_path / "logs" / "recorder.log").read_text()
    assert "recording closed" in log
