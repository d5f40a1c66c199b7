"""Simulator node: runs the cell simulator in real time and publishes every stream.

Inputs: the speed override from ``override_stream`` (``safety/speed_override``, or
the software robot's ``robot/driver/override``), fed to the simulated controller,
and with ``command_source = "bus"`` the software robot's ``robot/driver/command``
(moves and controls, applied in order between two simulation steps). Outputs:
camera streams, joint states, robot status and the ground-truth twins
(``sim/truth/*``), each stamped with its sensor's clock and published when the
simulated sensor would deliver it.
"""

from __future__ import annotations

import queue
import threading
import time

from bus import BaseBus
from bus.messages import DriverCommand, HealthSummary, SpeedOverride
from services.runtime.node import HeartbeatSource, Node, ServiceContext
from sim.engine import CellSim
from sim.scene import SimSettings

__all__ = ["SimNode"]

#: Longest sleep of the real-time loop (heartbeats, stop, the scenario's start): it
#: otherwise sleeps until the simulator's next joint state, frame or publication is due.
MAX_WAIT_S = 0.05
#: Frames later than this are skipped, not rendered late.
MAX_FRAME_LAG_NS = 50_000_000


class SimNode(Node):
    """Steps :class:`sim.engine.CellSim` against the wall clock."""

    kernel_modules = ("sim.", "kinematics.")

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: SimSettings = ctx.settings
        self.sim = CellSim(
            self.settings,
            ctx.config_dir,
            start_ns=time.time_ns(),
            script_started=self.settings.script_start == "at_start",
            render_thread=True,
        )
        #: Set on the first all-healthy summary (``script_start = "cell_ready"``).
        self.cell_ready = threading.Event()
        self.published = 0
        self.behind_s = 0.0
        self.commands: queue.SimpleQueue[DriverCommand] = queue.SimpleQueue()
        self.bad_commands = 0

    def run(self, stop: threading.Event) -> None:
        heart = HeartbeatSource(self.ctx, self.bus, None)
        self.bus.wait_connected(timeout_s=5.0)  # so the first messages are routed
        subs = [
            self.bus.subscribe(
                self.bus.key(self.settings.override_stream),
                SpeedOverride,
                lambda _k, m: self.sim.set_override(m.scale, m.stop, m.stamp_ns, time.time_ns()),
            )
        ]
        if self.settings.command_source == "bus":
            subs.append(
                self.bus.subscribe(
                    self.bus.key("robot/driver/command"),
                    DriverCommand,
                    lambda _k, m: self.commands.put(m),
                )
            )
        if self.settings.script_start == "cell_ready":
            subs.append(
                self.bus.subscribe(
                    self.bus.key("monitor/health"),
                    HealthSummary,
                    lambda _k, m: self.cell_ready.set() if m.all_healthy else None,
                )
            )
        keys: dict[str, str] = {}
        due_ns = time.time_ns()
        next_beat = time.monotonic()
        least_behind_s = float("inf")
        try:
            while not stop.is_set():
                if self.sim.script_start_ns is None and self.cell_ready.is_set():
                    self.sim.start_script(time.time_ns())
                    self.log.info("the cell is ready: the scenario starts")
                # Commands only queue on the controller, which acts on them at its next
                # step: applying them when that step is due changes nothing.
                self._apply_commands()
                now = time.time_ns()
                for out in self.sim.advance(now, max_frame_lag_ns=MAX_FRAME_LAG_NS):
                    key = keys.get(out.stream)
                    if key is None:
                        key = keys[out.stream] = self.bus.key(out.stream)
                    self.bus.publish(key, out.msg)
                    self.published += 1
                # How late the last of this work went out: its due time to now.
                self.behind_s = max(0.0, (time.time_ns() - min(due_ns, now)) / 1e9)
                # Degraded when it was behind for a whole heartbeat period, not for one
                # late step (a busy moment on the machine), so the status means it.
                least_behind_s = min(least_behind_s, self.behind_s)
                if time.monotonic() >= next_beat:
                    status, detail = ("ok", "")
                    if self.sim.script_start_ns is None:
                        detail = "scenario held until every service is healthy"
                    if least_behind_s > 0.1:
                        status, detail = (
                            "degraded",
                            f"simulation at least {least_behind_s:.2f} s behind real time "
                            f"for {self.ctx.heartbeat_period_s:.1f} s",
                        )
                    elif self.bad_commands or self.sim.controller.refused_ahead:
                        detail = (
                            f"{self.bad_commands} driver commands refused, "
                            f"{self.sim.controller.refused_ahead} overrides stamped ahead "
                            "refused"
                        )
                    elif self.sim.frames_skipped:
                        detail = (
                            f"{self.sim.frames_skipped} camera frames skipped to keep real time"
                        )
                    heart.beat(status, detail)
                    next_beat = time.monotonic() + self.ctx.heartbeat_period_s
                    least_behind_s = float("inf")
                due_ns = self.sim.next_due_ns()
                stop.wait(min(max(0.0, (due_ns - time.time_ns()) / 1e9), MAX_WAIT_S))
        finally:
            for sub in subs:
                sub.close()
            self.sim.close()
            heart.beat("stopping", "")

    def _apply_commands(self) -> None:
        """Hand the queued driver commands to the simulator, in arrival order."""
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                self.sim.command(cmd)
            except ValueError as exc:
                self.bad_commands += 1
                # Counted in the heartbeat's rejects (and logged, rate-limited) as well.
                self.bus.rejects.reject(self.bus.key("robot/driver/command"), f"refused: {exc}")
