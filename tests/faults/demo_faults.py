"""The demo cell under ``hricell launch`` for fault tests: start it, kill its services,
partition its two hosts, and judge each fault from the recording (used by test_kills
and the soak).

Split in two hosts, the cell runs as a real one would: host ``robot`` (the simulator,
i.e. the controller and the cameras, the supervisor, the software robot, the event
handler, assembly, the health monitor and the recorder) and host ``vision`` (the
skeleton and arm trackers, the AR overlay), each with its own launcher and zenoh
router, every service a client of its own host's router; the routers are linked
through a TCP proxy the test can cut. A cut takes the skeletons away from the
supervisor (and the camera frames from the trackers): the robot side must stop on its
own within the skeletons' deadline, and the cell must resume once the link is back.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from bus import BusConfig, ZenohBus
from bus.codec import Codec
from bus.mcap_reader import RecordingReader
from bus.messages import Heartbeat, JointState, Message, RobotStatus, Skeletons, SpeedOverride
from configs import CONFIGS_DIR
from safety import load_safety_config
from services.cellconfig import load_cell_config
from services.launcher import wait_for_endpoint
from tools.demo.config import demo_config, to_toml
from tools.warm_up import warm_up

from ..conftest import free_port, hricell, stop_launchers, wait_until
from .tcp_link import TcpLink

MS = 1_000_000
#: The robot service's override deadline (services/robot: ``override_deadline_s``).
ROBOT_OVERRIDE_DEADLINE_S = 0.1
#: The simulated controller's override timeout (sim ``ControllerSettings``): the software
#: robot dead, its driver overrides stop and the controller stops on its own.
SIM_OVERRIDE_TIMEOUT_S = 0.1
#: Services whose death must stop the robot, and those whose death must not.
SAFETY_VICTIMS = ("skeleton", "safety", "sim", "robot")
OTHER_VICTIMS = ("arm_tracker", "events")
#: The split cell's hosts (see the module's docstring).
VISION_SERVICES = ("skeleton", "arm_tracker", "ar")
#: How long after a kill an override above 0 counts against it, unless the victim's
#: replacement has made an input before.
RESTART_S = 2.0


@dataclass
class Fault:
    """One fault injected: a SIGKILL of service ``victim`` (pid ``pid``), or a
    ``"partition"`` of the two hosts (pid 0); from ``at_ns`` to ``until_ns`` (wall
    clock, ns: the kill plus :data:`RESTART_S`, or the link restored)."""

    victim: str
    pid: int
    at_ns: int
    until_ns: int


@dataclass
class RunningCell:
    """What the test sees of the running demo cell on its own bus session."""

    bus: ZenohBus
    pids: dict[str, int] = field(default_factory=dict)
    overrides: list[SpeedOverride] = field(default_factory=list)
    statuses: list[RobotStatus] = field(default_factory=list)
    faults: list[Fault] = field(default_factory=list)
    link: TcpLink | None = None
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

    def kill(self, victim: str, resume_timeout_s: float = 90.0) -> Fault:
        """SIGKILL ``victim``, wait for its restart and for the cell to resume."""
        old = self.pids[victim]
        at = time.time_ns()
        k = Fault(victim, old, at, at + int(RESTART_S * 1e9))
        os.kill(old, signal.SIGKILL)
        self.faults.append(k)
        wait_until(lambda: self.pids.get(victim, old) != old, 60, f"{victim} restarted")
        self._resumed(k, resume_timeout_s)
        return k

    def partition(self, seconds: float, silent: bool, resume_timeout_s: float = 90.0) -> Fault:
        """Cut the link between the hosts for ``seconds`` (``silent``: forward nothing
        but close nothing, as a pulled cable; else close every connection), restore it,
        and wait for the cell to resume."""
        assert self.link is not None, "a partition needs the cell split in two hosts"
        at = time.time_ns()
        self.link.cut(silent=silent)
        time.sleep(seconds)
        self.link.restore()
        f = Fault("partition", 0, at, time.time_ns())
        self.faults.append(f)
        self._resumed(f, resume_timeout_s)
        return f

    def _resumed(self, f: Fault, timeout_s: float) -> None:
        n, m = len(self.overrides), len(self.statuses)
        # The robot's death leaves the supervisor deciding: the controller moving again
        # is what shows that the robot's replacement drives it.
        wait_until(
            lambda: (
                len(self.overrides) > n
                and self.moving()
                and (f.victim != "robot" or any(s.speed_scale > 0 for s in self.statuses[m:]))
            ),
            timeout_s,
            f"the cell resumed after the {f.victim} fault",
        )


def _split(cfg: Path, robot_ep: str, vision_ep: str, link_port: int) -> None:
    """Rewrite the demo's one-host ``cfg`` as the two hosts of the module's docstring."""
    doc = tomllib.loads(cfg.read_text())
    [host] = doc["hosts"]
    vision = [s for s in host["services"] if s in VISION_SERVICES]
    robot = [s for s in host["services"] if s not in VISION_SERVICES]

    def side(name: str, services: list[str], ep: str, connect: list[str]) -> dict[str, Any]:
        router: dict[str, Any] = {"listen": [ep]}
        if connect:
            router["connect"] = connect
        bus = {"mode": "client", "connect": [ep], "listen": []}
        return {"name": name, "services": services, "router": router, "bus": bus}

    doc["hosts"] = [
        side("robot", robot, robot_ep, []),
        side("vision", vision, vision_ep, [f"tcp/127.0.0.1:{link_port}"]),
    ]
    cfg.write_text(to_toml(doc))


@contextmanager
def demo_cell(tmp_path: Path, port: int, split: bool = False) -> Iterator[RunningCell]:
    """The demo cell, recording to ``tmp_path/demo/recording.mcap``, for the block.

    Args:
        tmp_path: The test's folder.
        port: The (robot host's) router port.
        split: Run it as two hosts linked through a :class:`TcpLink` (the cell's
            ``link``), see the module's docstring.
    """
    (tmp_path / "demo").mkdir(exist_ok=True)
    cfg = demo_config(CONFIGS_DIR / "demo.toml", tmp_path / "demo", viewer=False)
    cfg.write_text(cfg.read_text().replace("127.0.0.1:7457", f"127.0.0.1:{port}"))
    robot_ep = f"tcp/127.0.0.1:{port}"
    link = TcpLink(port) if split else None
    if link is not None:
        _split(cfg, robot_ep, f"tcp/127.0.0.1:{free_port()}", link.port)
    warm_up(load_cell_config(cfg), cfg.parent)  # compiled kernels cached, as `hricell demo`
    hosts = ("robot", "vision") if split else ("all",)
    logs = tmp_path / "logs"
    launchers = [
        hricell(
            *("launch", "--config", str(cfg)),
            *("--host", h, "--log-dir", str(logs / h)),
            stderr=subprocess.DEVNULL,
        )
        for h in hosts
    ]
    bus: ZenohBus | None = None
    try:
        # A client needs its router listening; a peer connects when it can.
        if split:
            assert wait_for_endpoint(robot_ep, timeout_s=60), "the robot host's router is not up"
        bus = ZenohBus(BusConfig(mode="client" if split else "peer", connect=(robot_ep,)), "demo")
        cell = RunningCell(bus, link=link)
        bus.subscribe(
            bus.key("health/*"), Heartbeat, lambda _k, hb: cell.pids.__setitem__(hb.service, hb.pid)
        )
        bus.subscribe(
            bus.key("safety/speed_override"),
            SpeedOverride,
            lambda _k, m: cell.overrides.append(m),
        )
        bus.subscribe(bus.key("robot/status"), RobotStatus, lambda _k, m: cell.statuses.append(m))
        want = {"sim", "skeleton", "safety", "robot", "arm_tracker", "recorder"}
        wait_until(lambda: want <= set(cell.pids), 90, "the demo cell's services up")
        wait_until(cell.moving, 90, "the robot allowed to move")
        yield cell
    finally:
        if bus is not None:
            bus.close()
        stop_launchers(launchers, timeout_s=60.0)
        if link is not None:
            link.close()


def _read(rec: Path) -> dict[str, list[tuple[int, Message]]]:
    codec = Codec()
    types: dict[str, type[Message]] = {
        "/safety/speed_override": SpeedOverride,
        "/robot/driver/override": SpeedOverride,
        "/human/skeletons": Skeletons,
        "/robot/joint_state": JointState,
        "/robot/status": RobotStatus,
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
class FaultVerdict:
    """What the recording says of one fault.

    Attributes:
        fault: The fault.
        deadline_ns: When the killed input went stale for its consumer (0: not a
            safety input).
        decided_s: Deadline to the supervisor's stop (None: none; 0: already stopped).
        commanded_s: Deadline to the stop sent to the controller.
        stopped_s: Deadline to the controller at speed 0 (the robot's death: the
            controller's own override timeout is the deadline).
        faster_after_deadline: Overrides above 0 published 50 ms after the deadline
            and before the fault ended (the link was back, or :data:`RESTART_S` passed)
            or a new input was made (the victim's replacement): must be 0. For the
            robot's death, the controller's statuses that sped up after it stopped.
    """

    fault: Fault
    deadline_ns: int
    decided_s: float | None
    commanded_s: float | None
    faster_after_deadline: int
    stopped_s: float | None = None


def judge_faults(rec: Path, faults: list[Fault]) -> tuple[list[FaultVerdict], int, int]:
    """Each fault's verdict, the overrides missing from the recording within a
    supervisor's life (sequence numbers skipped), and the overrides recorded.

    The recording is the robot host's: a partition takes the skeletons away from its
    supervisor, so it is judged as the skeleton tracker's death is."""
    fresh = load_safety_config(CONFIGS_DIR / "demo_safety.toml").freshness
    streams = _read(rec)
    decided, commanded = streams["/safety/speed_override"], streams["/robot/driver/override"]
    limits = {
        "skeleton": ("/human/skeletons", fresh.skeletons_max_age_s),
        "partition": ("/human/skeletons", fresh.skeletons_max_age_s),
        "sim": ("/robot/joint_state", fresh.joint_state_max_age_s),
    }
    out = []
    for k in faults:
        if k.victim == "safety":
            # By stamp, not by when the recorder logged it: one published just before
            # the kill may be logged after it, and the robot may have it.
            stamps = [o.stamp_ns for _, o in decided if o.stamp_ns <= k.at_ns]
            deadline = max(stamps) + int(ROBOT_OVERRIDE_DEADLINE_S * 1e9)
            out.append(FaultVerdict(k, deadline, None, stop_latency_s(commanded, deadline), 0))
        elif k.victim == "robot":
            # The driver overrides it sent: the last one made before the kill feeds the
            # controller's watchdog until its timeout.
            driver = [o.stamp_ns for _, o in commanded]
            deadline = max(t for t in driver if t <= k.at_ns) + int(SIM_OVERRIDE_TIMEOUT_S * 1e9)
            until = min([k.until_ns, *(t for t in driver if t > k.at_ns)])
            status = sorted(
                (m for _, m in streams["/robot/status"] if isinstance(m, RobotStatus)),
                key=lambda m: m.stamp_ns,
            )
            stop = next((m for m in status if m.stamp_ns >= deadline and m.speed_scale == 0), None)
            stopped = None if stop is None else max(0, stop.stamp_ns - deadline) / 1e9
            after = [m.speed_scale for m in status if stop and stop.stamp_ns <= m.stamp_ns <= until]
            faster = int(np.sum(np.diff(after) > 0)) if len(after) > 1 else 0
            out.append(FaultVerdict(k, deadline, None, None, faster, stopped))
        elif k.victim in limits:
            suffix, max_age = limits[k.victim]
            # The newest input made before the fault (stamps are capture times: the
            # dead tracker, or one across the cut link, made none after it). Not the
            # newest logged before it: a skeleton in flight is logged a few ms later,
            # and the supervisor had it (a 15 fps frame early, once in a 10-minute soak).
            last = max(m.stamp_ns for _, m in streams[suffix] if m.stamp_ns <= k.at_ns)
            deadline = last + int(max_age * 1e9)
            # Until the fault ended or the replacement's first input was made, whichever
            # came first: a fresh input may move the robot again (a restart can be
            # quicker than RESTART_S).
            until = min(
                [k.until_ns, *(m.stamp_ns for _, m in streams[suffix] if m.stamp_ns > k.at_ns)]
            )
            faster = sum(
                1
                for _, o in decided
                if isinstance(o, SpeedOverride)
                and deadline + 50 * MS <= o.stamp_ns <= until
                and o.scale > 0.0
            )
            out.append(
                FaultVerdict(
                    k,
                    deadline,
                    stop_latency_s(decided, deadline),
                    stop_latency_s(commanded, deadline),
                    faster,
                )
            )
        else:
            out.append(FaultVerdict(k, 0, None, None, 0))
    seqs = np.array([o.seq for _, o in decided if isinstance(o, SpeedOverride)])
    missing = 0
    for life in np.split(seqs, np.where(np.diff(seqs) < 0)[0] + 1):
        if len(life):
            missing += int(life[-1] - life[0] + 1 - len(np.unique(life)))
    return out, missing, len(seqs)


def verdict_lines(verdicts: list[FaultVerdict]) -> list[str]:
    """One printable line per fault."""

    def ms(v: float | None) -> str:
        return "   none" if v is None else f"{v * 1000:7.1f}"

    return [
        f"{'cut' if v.fault.victim == 'partition' else 'kill'} {v.fault.victim:12s} "
        + (
            f"controller stopped {ms(v.stopped_s)} ms after its override timeout"
            if v.fault.victim == "robot"
            else f"stop decided {ms(v.decided_s)} ms, "
            f"commanded {ms(v.commanded_s)} ms after the deadline"
        )
        for v in verdicts
    ]
