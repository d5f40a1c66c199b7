"""Health monitor node: heartbeats in, ``monitor/health`` out."""

from __future__ import annotations

import time

from bus import BaseBus
from bus.messages import Heartbeat, Message
from services.health_monitor.core import HealthMonitorCore, HealthMonitorSettings
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["HealthMonitorNode"]


class HealthMonitorNode(Node):
    """Subscribes to ``health/*`` and publishes the summary periodically."""

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        settings: HealthMonitorSettings = ctx.settings
        self.core = HealthMonitorCore(settings)
        self.tick_period_s = settings.publish_period_s
        self._out_key = bus.key("monitor/health")

    def inputs(self) -> dict[str, type[Message]]:
        return {self.bus.key("health/*"): Heartbeat}

    def on_message(self, key: str, msg: Message) -> Outputs:
        assert isinstance(msg, Heartbeat)
        self.core.step(msg, time.time_ns())
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        return [(self._out_key, self.core.summary(now_ns))]
