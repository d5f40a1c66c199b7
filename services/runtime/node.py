"""The node: the thin shell that moves messages between the bus and a service core."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus import BaseBus, RawSample
from bus.messages import Heartbeat, Message
from services.runtime.compile_watch import process_compile_watch
from services.runtime.inbox import Inbox

__all__ = ["HeartbeatSource", "Node", "Outputs", "Pacer", "ServiceContext"]

#: What a node hands back to publish: ``(key, message)`` pairs.
Outputs = Iterable[tuple[str, Message]]


@dataclass(frozen=True)
class ServiceContext:
    """What a node knows about where it runs.

    Attributes:
        cell_id: The cell's id.
        instance: The service instance name.
        kind: The service kind.
        host: The host name.
        settings: The kind's validated settings.
        heartbeat_period_s: Heartbeat period.
        queue_depth: Inbox depth per key.
        inbox_max_bytes: Payload bytes (raw samples, images) the inbox holds at most;
            past it the oldest entries are dropped and counted, so a deep inbox of
            large frames cannot exhaust memory.
        config_dir: Directory of the cell config (relative paths resolve here).
        logger: The service's logger.
    """

    cell_id: str
    instance: str
    kind: str
    host: str
    settings: Any
    heartbeat_period_s: float = 0.5
    queue_depth: int = 4
    inbox_max_bytes: int = 256 << 20
    config_dir: Path = Path(".")
    logger: logging.Logger = field(default_factory=lambda: logging.getLogger("hricell"))

    def resolve(self, path: str) -> Path:
        """``path`` made absolute against the config's directory."""
        p = Path(path)
        return p if p.is_absolute() else (self.config_dir / p)


#: Seconds between two readings of the proportional set size: the kernel walks every
#: mapping for it (milliseconds in a large process), and it changes slowly.
PSS_PERIOD_S = 10.0


def _rss_bytes() -> int:
    """The process's resident set now (Linux ``/proc``); 0 where it cannot be read."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _pss_bytes() -> int:
    """The process's proportional set size now (Linux ``/proc/self/smaps_rollup``);
    0 where it cannot be read."""
    try:
        with open("/proc/self/smaps_rollup", "rb") as f:
            for line in f:
                if line.startswith(b"Pss:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return 0


class HeartbeatSource:
    """Builds a node's heartbeats (``health/<instance>``)."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus, inbox: Inbox | None) -> None:
        self._ctx = ctx
        self._bus = bus
        self._inbox = inbox
        self._seq = 0
        self._start = time.monotonic()
        self._next = self._start
        self._pss = 0
        self._pss_next = self._start
        self.key = bus.key(f"health/{ctx.instance}")
        # Created with the node's loop, once its cores (and their kernels) are imported.
        self.compiles = process_compile_watch()

    def maybe_beat(self, status: str = "ok", detail: str = "") -> None:
        """Publish a heartbeat if a period has passed since the last one."""
        now = time.monotonic()
        if now >= self._next:
            self.beat(status, detail)
            self._next = now + self._ctx.heartbeat_period_s

    def beat(self, status: str, detail: str, counts: dict[str, int] | None = None) -> None:
        """Publish one heartbeat (with the node's ``counts``, if any)."""
        now = time.monotonic()
        if now >= self._pss_next:
            self._pss = _pss_bytes()
            self._pss_next = now + PSS_PERIOD_S
        hb = Heartbeat(
            stamp_ns=time.time_ns(),
            service=self._ctx.instance,
            kind=self._ctx.kind,
            host=self._ctx.host,
            pid=os.getpid(),
            seq=self._seq,
            uptime_s=time.monotonic() - self._start,
            period_s=self._ctx.heartbeat_period_s,
            status=status,  # type: ignore[arg-type]
            detail=detail,
            rejected=self._bus.rejects.counts(),
            dropped_stale=self._inbox.dropped() if self._inbox else {},
            cpu_s=time.process_time(),
            rss_bytes=_rss_bytes(),
            pss_bytes=self._pss,
            kernels_compiled=self.compiles.count,
            counts=counts or {},
        )
        self._seq += 1
        self._bus.publish(self.key, hb)


class Node:
    """Base class of every service node.

    A subclass names its inputs, turns messages into outputs (usually by calling
    its core's ``step``) and optionally does periodic work in ``on_tick``. The
    default :meth:`run` loop delivers inputs from a bounded per-key inbox on one
    thread, so cores need no locks, and publishes heartbeats.

    Args:
        ctx: Where the node runs and its settings.
        bus: The bus to talk on.
    """

    #: Period of :meth:`on_tick` in seconds, or ``None`` for no ticks.
    tick_period_s: float | None = None
    #: Module name prefixes whose cached numba kernels the process loads before its
    #: loop starts (``services.runtime.kernel_cache``), so a first use mid-run (a
    #: tracker's first person) does not hold a frame while they load.
    kernel_modules: tuple[str, ...] = ()

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        self.ctx = ctx
        self.bus = bus
        self.log = ctx.logger

    # --- what subclasses provide ------------------------------------------------------
    def inputs(self) -> dict[str, type[Message]]:
        """Key expressions to subscribe to, with their message types."""
        return {}

    def raw_inputs(self) -> tuple[str, ...]:
        """Key expressions whose payloads the node wants undecoded."""
        return ()

    def queue_depths(self) -> dict[str, int]:
        """Input keys whose inbox queue keeps another number of messages than the
        cell's ``queue_depth`` (1: only the newest, for a camera's frames)."""
        return {}

    def inbox_lane(self, key: str, msg: Message) -> str:
        """The lane of ``key``'s inbox queue that ``msg`` waits in ("" for the key's own).

        Runs on the bus's delivery thread, so it must be quick. Lanes keep their own
        depth: messages of one lane never push out another's (the safety supervisor
        gives each skeleton source its own, so a burst from one tracker does not drop
        the other's message for the same instant)."""
        return ""

    def on_message(self, key: str, msg: Message) -> Outputs:
        """Handle one decoded input."""
        return ()

    def on_raw(self, sample: RawSample) -> Outputs:
        """Handle one raw input."""
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        """Periodic work; ``now_ns`` is the wall clock (for nodes that publish on time)."""
        return ()

    def tick_due_ns(self) -> int | None:
        """A wall-clock time (ns) at which :meth:`on_tick` must run even if its period
        has not come round, or ``None``: a node whose state expires at a known instant
        (an input's deadline) acts at that instant, not up to a period later."""
        return None

    def status(self) -> tuple[str, str]:
        """``(status, detail)`` for the heartbeat: ``ok`` or ``degraded``."""
        return "ok", ""

    def counts(self) -> dict[str, int]:
        """The node's own counters for the heartbeat (``Heartbeat.counts``)."""
        return {}

    def after_outputs(self) -> Outputs:
        """Work that can wait until an input's outputs are published (the skeleton
        tracker's gestures, background update and hypotheses for its next frame):
        called after each input's outputs have gone out. It delays the next input, not
        this one's outputs; what it returns is published in turn."""
        return ()

    def close(self) -> None:
        """Release resources (files, devices)."""

    # --- the loop -------------------------------------------------------------------
    def publish_all(self, outputs: Outputs) -> None:
        """Publish every ``(key, message)`` of ``outputs``."""
        for key, msg in outputs:
            self.bus.publish(key, msg)

    def run(self, stop: threading.Event) -> None:
        """Deliver inputs, ticks and heartbeats until ``stop`` is set."""
        inbox = Inbox(
            self.ctx.queue_depth, max_bytes=self.ctx.inbox_max_bytes, depths=self.queue_depths()
        )
        subs = [
            self.bus.subscribe(expr, t, lambda k, m: inbox.put(k, m, self.inbox_lane(k, m)))
            for expr, t in self.inputs().items()
        ]
        subs += [
            self.bus.subscribe_raw(expr, lambda s: inbox.put(s.key, s))
            for expr in self.raw_inputs()
        ]
        heart = HeartbeatSource(self.ctx, self.bus, inbox)
        period = self.ctx.heartbeat_period_s
        now = time.monotonic()
        next_beat = now
        next_tick = now + self.tick_period_s if self.tick_period_s else float("inf")
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_beat:
                    heart.beat(*self.status(), self.counts())
                    next_beat = now + period
                due_ns = self.tick_due_ns()
                due = now + (due_ns - time.time_ns()) / 1e9 if due_ns is not None else next_tick
                if now >= next_tick:
                    self.publish_all(self.on_tick(time.time_ns()))
                    assert self.tick_period_s is not None
                    # Skip missed ticks rather than bursting to catch up.
                    next_tick = max(next_tick + self.tick_period_s, now)
                elif now >= due:
                    self.publish_all(self.on_tick(time.time_ns()))
                    continue  # the node's next due time may be sooner than the period
                item = inbox.get(min(next_beat, next_tick, due) - time.monotonic())
                if item is None:
                    continue
                key, payload = item
                if isinstance(payload, RawSample):
                    self.publish_all(self.on_raw(payload))
                else:
                    self.publish_all(self.on_message(key, payload))
                self.publish_all(self.after_outputs())
        finally:
            for sub in subs:
                sub.close()
            try:
                heart.beat("stopping", "")
            finally:
                self.close()


class Pacer:
    """Releases timed items at their offsets from the start, scaled by ``rate``.

    Args:
        rate: 1 = real time, 2 = twice as fast, 0 = as fast as possible.
        idle: Called at least every ``idle_period_s`` while waiting (heartbeats).
        idle_period_s: Longest wait between two ``idle`` calls.
    """

    def __init__(self, rate: float, idle: Callable[[], None], idle_period_s: float = 0.1) -> None:
        if rate < 0:
            raise ValueError(f"rate = {rate}, must be >= 0 (0 = as fast as possible)")
        self.rate = rate
        self._idle = idle
        self._idle_period = idle_period_s
        self._start = time.monotonic()

    def restart(self) -> None:
        """Make now the start time (for looping)."""
        self._start = time.monotonic()

    def wait(self, offset_ns: int, stop: threading.Event) -> bool:
        """Wait until ``offset_ns`` after the start; False if ``stop`` was set."""
        if self.rate == 0:
            self._idle()
            return not stop.is_set()
        due = self._start + offset_ns / 1e9 / self.rate
        while True:
            self._idle()
            left = due - time.monotonic()
            if left <= 0:
                return not stop.is_set()
            if stop.wait(min(left, self._idle_period)):
                return False
