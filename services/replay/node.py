"""Replay node: republishes a recording's payloads, untouched, with their original timing."""

from __future__ import annotations

import threading

import zenoh

from bus import BaseBus
from bus.mcap_reader import RecordingReader
from services.replay.core import ReplaySettings
from services.runtime.node import HeartbeatSource, Node, Pacer, ServiceContext

__all__ = ["ReplayNode"]


class ReplayNode(Node):
    """Publishes every recorded message at its log-time offset (scaled by ``rate``).

    The process exits when the recording ends (unless ``loop``), so a launcher
    with the default ``on-failure`` policy does not start it again.
    """

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: ReplaySettings = ctx.settings
        self.path = ctx.resolve(self.settings.file)
        self._exclude = [zenoh.KeyExpr(k) for k in self.settings.exclude]
        self.published = 0
        RecordingReader(self.path)  # fail now, not mid-run, if the file is missing

    def _excluded(self, key: str, cache: dict[str, bool]) -> bool:
        hit = cache.get(key)
        if hit is None:
            ke = zenoh.KeyExpr(key)
            hit = cache[key] = any(e.intersects(ke) for e in self._exclude)
        return hit

    def run(self, stop: threading.Event) -> None:
        heart = HeartbeatSource(self.ctx, self.bus, None)
        # Publishing before the bus has learnt of the subscribers would lose the start.
        if not self.bus.wait_connected(timeout_s=5.0):
            self.log.warning("no other session reachable after 5 s; replaying anyway")
        pacer = Pacer(self.settings.rate, idle=heart.maybe_beat)
        cache: dict[str, bool] = {}
        try:
            while not stop.is_set():
                reader = RecordingReader(self.path, self.settings.keys)
                first_ns: int | None = None
                pacer.restart()
                for m in reader.messages():
                    if self._excluded(m.key, cache):
                        continue
                    if first_ns is None:
                        first_ns = m.log_time_ns
                    if not pacer.wait(m.log_time_ns - first_ns, stop):
                        break
                    self.bus.publish_raw(m.key, m.data, m.encoding)
                    self.published += 1
                if reader.damage:
                    self.log.warning("recording damaged: %s", reader.damage)
                if not self.settings.loop:
                    break
            self.log.info("replay finished", extra={"published": self.published})
        finally:
            heart.beat("stopping", "")
