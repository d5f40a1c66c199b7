"""The demo cell under ``hricell launch`` for fault tests: start it, kill its services,
and judge each kill from the recording (used by test_kills and the soak)."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil

from bus import BusConfig, ZenohBus
from bus.codec import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import Heartbeat, JointState, Message, Skeletons, SpeedOverride
from safety import load_safety_config
from services.cellconfig import load_cell_config
from services.demo_config import demo_config
from services.warm_up import warm_up

from ..conftest import hricell, wait_until

ROOT = Path(__file__).resolve().parents[2]
MS = 1_000_000
#: The robot service's override deadline (services/robot: ``override_deadline_s``).
ROBOT_OVERRIDE_DEADLINE_S = 0.1
#: Services whose death must stop the robot, and those whose death must not.
SAFETY_VICTIMS = ("skeleton", "safety", "sim")
OTHER_VICTIMS = ("arm_tracker",)


@dataclass
class Kill:
    """One SIGKILL: the victim, its pid, when (wall clock, ns)."""

    victim: str
    pid: int
    at_ns: int


@dataclass
class RunningCell:
    """What the test sees of the running demo cell on its own bus session."""

    bus: ZenohBus
    pids: dict[str, int] = field(default_factory=dict)
    overrides: list[SpeedOverride] = field(default_factory=list)
    kills: list[Kill] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def moving(self) -> bool:
        """Whether the latest override lets the robot move."""
        o = self.overrides[-1] if self.overrides else None
        return o is not None and o.scale > 0.0 and not o.stop

    def rss_mb(self) -> dict[str, float]:
        """Resident memory of each service process, MB."""
        out = {}
        for name, pid in dict(self.pids).items():
            try:
                out[name] = psutil.Process(pid).memory_info().rss / 1e6
            except psutil.NoSuchProcess:
                pass
        return out

    def kill(self, victim: str, resume_timeout_s: float = 90.0) -> Kill:
        """SIGKILL ``victim``, wait for its restart and for the cell to resume."""
        old = self.pids[victim]
        k = Kill(victim, old, time.time_ns())
        os.kill(old, signal.SIGKILL)
        self.kills.append(k)
        wait_until(lambda: self.pids.get(victim, old) != old, 60, f"{victim} restarted")
        n = len(self.overrides)
        wait_until(
            lambda: len(self.overrides) > n and self.moving(),
            resume_timeout_s,
            f"the cell resumed after {victim} was killed",
        )
        return k


@contextmanager
def demo_cell(tmp_path: Path, port: int) -> Iterator[RunningCell]:
    """The demo cell, recording to ``tmp_path/demo/recording.mcap``, for the block."""
    (tmp_path / "demo").mkdir(exist_ok=True)
    cfg = demo_config(ROOT / "configs/demo.toml", tmp_path / "demo", viewer=False)
    cfg.write_text(cfg.read_text().replace("127.0.0.1:7457", f"127.0.0.1:{port}"))
    warm_up(load_cell_config(cfg), cfg.parent)  # compiled kernels cached, as `hricell demo`
    launcher = hricell(
        "launch", "--config", str(cfg), "--host", "all", "--log-dir", str(tmp_path / "logs"),
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    bus = ZenohBus(BusConfig(mode="peer", connect=(f"tcp/127.0.0.1:{port}",)), "demo")
    cell = RunningCell(bus)
    try:
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, hb: cell.pids.__setitem__(hb.service, hb.pid)
        )
        bus.subscribe(
            bus.key("safety/speed_override"),
            SpeedOverride,
            lambda _k, m: cell.overrides.append(m),
        )
        want = {"sim", "skeleton", "safety", "robot", "arm_tracker", "recorder"}
        wait_until(lambda: want <= set(cell.pids), 90, "the demo cell's services up")
        wait_until(cell.moving, 90, "the robot allowed to move")
        yield cell
    finally:
        bus.close()
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(60)
        except subprocess.TimeoutExpired:
            launcher.kill()


def _read(rec: Path) -> dict[str, list[tuple[int, Message]]]:
    codec = Codec()
    types: dict[str, type[Message]] = {
        "/safety/speed_override": SpeedOverride,
        "/robot/driver/override": SpeedOverride,
        "/human/skeletons": Skeletons,
        "/robot/joint_state": JointState,
    }
    out: dict[str, list[tuple[int, Message]]] = {k: [] for k in types}
    for m in RecordingReader(rec).messages():
        for suffix, kind in types.items():
            if m.key.endswith(suffix):
                out[suffix].append((m.log_time_ns, codec.decode(m.data, kind)))
    return out


def stop_latency_s(overrides: list[tuple[int, Message]], deadline_ns: int) -> float | None:
    """Seconds from ``deadline_ns`` to the first override at scale 0 stamped at or after
    it (0 if the one in force at the deadline already was), or None if none came."""
    ovs = [o for _, o in overrides if isinstance(o, SpeedOverride)]
    before = [o for o in ovs if o.stamp_ns < deadline_ns]
    if before and (before[-1].stop or before[-1].scale == 0.0):
        return 0.0
    for o in ovs:
        if o.stamp_ns >= deadline_ns and (o.stop or o.scale == 0.0):
            return (o.stamp_ns - deadline_ns) / 1e9
    return None


@dataclass(frozen=True)
class KillVerdict:
    """What the recording says of one kill.

    Attributes:
        kill: The kill.
        deadline_ns: When the killed input went stale for its consumer (0: not a
            safety input).
        decided_s: Deadline to the supervisor's stop (None: none; 0: already stopped).
        commanded_s: Deadline to the stop sent to the controller.
        faster_after_deadline: Overrides above 0 published after the deadline and
            before the victim's replacement could have caught up (must be 0).
    """

    kill: Kill
    deadline_ns: int
    decided_s: float | None
    commanded_s: float | None
    faster_after_deadline: int


def judge_kills(rec: Path, kills: list[Kill]) -> tuple[list[KillVerdict], int, int]:
    """Each kill's verdict, the overrides missing from the recording within a
    supervisor's life (sequence numbers skipped), and the overrides recorded."""
    fresh = load_safety_config(ROOT / "configs/demo_safety.toml").freshness
    streams = _read(rec)
    decided, commanded = streams["/safety/speed_override"], streams["/robot/driver/override"]
    limits = {
        "skeleton": ("/human/skeletons", fresh.skeletons_max_age_s),
        "sim": ("/robot/joint_state", fresh.joint_state_max_age_s),
    }
    out = []
    for k in kills:
        if k.victim == "safety":
            stamps = [o.stamp_ns for t, o in decided if t <= k.at_ns]
            deadline = max(stamps) + int(ROBOT_OVERRIDE_DEADLINE_S * 1e9)
            out.append(KillVerdict(k, deadline, None, stop_latency_s(commanded, deadline), 0))
        elif k.victim in limits:
            suffix, max_age = limits[k.victim]
            last = max(m.stamp_ns for t, m in streams[suffix] if t <= k.at_ns)
            deadline = last + int(max_age * 1e9)
            faster = sum(
                1
                for _, o in decided
                if isinstance(o, SpeedOverride)
                and deadline + 50 * MS <= o.stamp_ns <= k.at_ns + 2_000 * MS
                and o.scale > 0.0
            )
            out.append(
                KillVerdict(
                    k,
                    deadline,
                    stop_latency_s(decided, deadline),
                    stop_latency_s(commanded, deadline),
                    faster,
                )
            )
        else:
            out.append(KillVerdict(k, 0, None, None, 0))
    seqs = np.array([o.seq for _, o in decided if isinstance(o, SpeedOverride)])
    missing = 0
    for life in np.split(seqs, np.where(np.diff(seqs) < 0)[0] + 1):
        if len(life):
            missing += int(life[-1] - life[0] + 1 - len(np.unique(life)))
    return out, missing, len(seqs)


def verdict_lines(verdicts: list[KillVerdict]) -> list[str]:
    """One printable line per kill."""

    def ms(v: float | None) -> str:
        return "   none" if v is None else f"{v * 1000:7.1f}"

    return [
        f"kill {v.kill.victim:12s} stop decided {ms(v.decided_s)} ms, "
        f"commanded {ms(v.commanded_s)} ms after the deadline"
        for v in verdicts
    ]
