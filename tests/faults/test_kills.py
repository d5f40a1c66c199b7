"""Services killed with SIGKILL during a running demo cell (issue 12).

The demo cell runs under ``hricell launch``, every service its own process; the test
kills, one after another, the skeleton tracker, the supervisor, the simulator (the
cameras and the simulated controller) and the arm tracker. For each kill it waits
for the launcher's restart and the cell's resumption, then reads the recording:

- the stop: the first override published with scale 0 at or after the deadline of the
  killed input (its last message's stamp + the freshness limit the consumer applies),
  for the supervisor's decision (``safety/speed_override``) and the command to the
  controller (``robot/driver/override``); measured and printed; the goal (issue 12)
  is 100 ms after the deadline. The test asserts the stop came (within 1 s: the
  mechanism, not the machine's speed) and that no override above 0 was published
  between the deadline and the restart;
- the restart (a new pid in the heartbeats) and the resumption (an override above 0
  from fresh inputs);
- nothing lost in the recording but the killed process's own messages: the
  supervisor's override sequence numbers have no gap within one process's life.

The arm tracker is not a safety input (the supervisor uses the encoders): its kill
must not stop the robot, only its estimates pause.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from bus import ZenohBus
from bus.codec import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import Heartbeat, JointState, Message, Skeletons, SpeedOverride
from safety import load_safety_config
from services.cellconfig import load_cell_config
from services.demo_config import demo_config
from services.demo_warmup import warm_up

from ..conftest import hricell, wait_until

ROOT = Path(__file__).resolve().parents[2]
MS = 1_000_000


@dataclass
class Kill:
    victim: str
    pid: int
    at_ns: int
    restarted_pid: int = 0


def _cell(tmp_path: Path, port: int) -> Path:
    (tmp_path / "demo").mkdir()
    path = demo_config(ROOT / "configs/demo.toml", tmp_path / "demo", viewer=False)
    text = path.read_text().replace("127.0.0.1:7457", f"127.0.0.1:{port}")
    path.write_text(text)
    return path


def _overrides(rec: Path, key_suffix: str) -> list[tuple[int, SpeedOverride]]:
    codec = Codec()
    out = []
    for m in RecordingReader(rec).messages():
        if m.key.endswith(key_suffix):
            out.append((m.log_time_ns, codec.decode(m.data, SpeedOverride)))
    return out


def _last_stamp_before(rec: Path, key_suffix: str, kind: type[Message], t_ns: int) -> int:
    """Stamp of the last ``kind`` message on ``key_suffix`` logged before ``t_ns``."""
    codec = Codec()
    last = 0
    for m in RecordingReader(rec).messages():
        if m.key.endswith(key_suffix) and m.log_time_ns <= t_ns:
            last = max(last, codec.decode(m.data, kind).stamp_ns)
    return last


def stop_latency_s(overrides: list[tuple[int, SpeedOverride]], deadline_ns: int) -> float | None:
    """Seconds from ``deadline_ns`` to the first override at scale 0 stamped at or after
    it (0 if the one in force at the deadline already was), or None if none came."""
    before = [o for _, o in overrides if o.stamp_ns < deadline_ns]
    if before and (before[-1].stop or before[-1].scale == 0.0):
        return 0.0
    for _, o in overrides:
        if o.stamp_ns >= deadline_ns and (o.stop or o.scale == 0.0):
            return (o.stamp_ns - deadline_ns) / 1e9
    return None


@pytest.mark.timeout(420)
def test_killed_services_stop_the_robot_are_restarted_and_the_cell_resumes(
    tmp_path: Path, port: int, client_bus: Callable[[str, str], ZenohBus]
) -> None:
    cfg = _cell(tmp_path, port)
    cell = load_cell_config(cfg)
    warm_up(cell, cfg.parent)  # compiled kernels cached, as `hricell demo` does
    launcher = hricell(
        "launch", "--config", str(cfg), "--host", "all", "--log-dir", str(tmp_path / "logs"),
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    kills: list[Kill] = []
    try:
        bus = client_bus("demo", f"tcp/127.0.0.1:{port}")
        pids: dict[str, int] = {}
        overrides: list[SpeedOverride] = []
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, hb: pids.__setitem__(hb.service, hb.pid)
        )
        bus.subscribe(
            bus.key("safety/speed_override"), SpeedOverride, lambda _k, m: overrides.append(m)
        )
        want = {"sim", "skeleton", "safety", "robot", "arm_tracker", "recorder"}
        wait_until(lambda: want <= set(pids), 90, "the demo cell's services up")

        def moving() -> bool:
            return bool(overrides) and overrides[-1].scale > 0.0 and not overrides[-1].stop

        wait_until(moving, 90, "the robot allowed to move")
        for victim in ("skeleton", "safety", "sim", "arm_tracker"):
            old = pids[victim]
            kill = Kill(victim, old, time.time_ns())
            os.kill(old, signal.SIGKILL)
            kills.append(kill)
            wait_until(lambda v=victim, o=old: pids.get(v, o) != o, 60, f"{victim} restarted")
            kill.restarted_pid = pids[victim]
            n = len(overrides)
            wait_until(lambda n=n: len(overrides) > n and moving(), 90, f"resume after {victim}")
    finally:
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(60)
        except subprocess.TimeoutExpired:
            launcher.kill()
    rec = tmp_path / "demo" / "recording.mcap"
    fresh = load_safety_config(ROOT / "configs/demo_safety.toml").freshness
    decided = _overrides(rec, "/safety/speed_override")
    commanded = _overrides(rec, "/robot/driver/override")
    limits: dict[str, tuple[str, type[Message], float]] = {
        "skeleton": ("/human/skeletons", Skeletons, fresh.skeletons_max_age_s),
        "sim": ("/robot/joint_state", JointState, fresh.joint_state_max_age_s),
    }
    rows = []
    for k in kills:
        if k.victim == "safety":
            # The robot service's watchdog: the last override + its deadline (0.1 s).
            last = max(o.stamp_ns for t, o in decided if t <= k.at_ns)
            deadline = last + 100 * MS
            lat = stop_latency_s(commanded, deadline)
            rows.append((k.victim, "robot/driver/override", lat))
            assert lat is not None and lat < 1.0, (k, lat)
        elif k.victim in limits:
            suffix, kind, max_age = limits[k.victim]
            deadline = _last_stamp_before(rec, suffix, kind, k.at_ns) + int(max_age * 1e9)
            lat = stop_latency_s(decided, deadline)
            lat_cmd = stop_latency_s(commanded, deadline)
            rows.append((k.victim, "safety/speed_override", lat))
            rows.append((k.victim, "robot/driver/override", lat_cmd))
            assert lat is not None and lat < 1.0, (k, lat)
            assert lat_cmd is not None and lat_cmd < 1.5, (k, lat_cmd)
            # Nothing faster than a stop between the deadline and the restart's resumption.
            gap = [o for _, o in decided if deadline + 50 * MS <= o.stamp_ns <= k.at_ns + 2e9]
            assert all(o.scale == 0.0 for o in gap), k
        else:  # the arm tracker: not a safety input, the robot is not stopped for it
            during = [o for _, o in decided if k.at_ns <= o.stamp_ns <= k.at_ns + 1e9]
            assert during and not all(o.stop and "arm" in o.reason for o in during)
    for victim, stream, lat in rows:
        print(f"kill {victim:12s} stop on {stream:24s} {lat * 1000:7.1f} ms after the deadline")
    # The supervisor's overrides are recorded without a gap in each process's life.
    seqs = np.array([o.seq for _, o in decided])
    lives = np.split(seqs, np.where(np.diff(seqs) < 0)[0] + 1)
    assert len(lives) == 2  # one kill of the supervisor
    for life in lives:
        missing = int(life[-1] - life[0] + 1 - len(np.unique(life)))
        assert missing == 0, f"{missing} overrides of one supervisor life missing"
