"""Assembly program node: ``ar/real_parts`` and its command results in, commands out."""

from __future__ import annotations

import time

from bus import BaseBus
from bus.messages import CommandResult, HealthSummary, Message, RealParts
from services.assembly.core import AssemblyCore, AssemblySettings
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["AssemblyNode"]


class AssemblyNode(Node):
    """Runs :class:`AssemblyCore`: one move at a time through the event handler."""

    tick_period_s = 0.1

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        super().__init__(ctx, bus)
        self.settings: AssemblySettings = ctx.settings
        self.core = AssemblyCore(self.settings)
        self._out = bus.key(f"commands/{self.settings.sender}")
        self._results = bus.key(f"commands/{self.settings.sender}/result")
        self._parts = bus.key("ar/real_parts")
        self._health = bus.key("monitor/health")
        #: The program's clock runs (``start_on``).
        self.started = self.settings.start_on == "at_start"

    def inputs(self) -> dict[str, type[Message]]:
        inputs: dict[str, type[Message]] = {self._parts: RealParts, self._results: CommandResult}
        if not self.started:
            inputs[self._health] = HealthSummary
        return inputs

    def on_message(self, key: str, msg: Message) -> Outputs:
        if isinstance(msg, HealthSummary):
            self.started = self.started or msg.all_healthy
            return ()
        if isinstance(msg, RealParts):
            self.core.on_parts(msg)
            return ()
        assert isinstance(msg, CommandResult)
        if msg.status == "rejected":
            self.log.warning(f"move {msg.request_id} rejected: {msg.reason}")
        return [(self._out, c) for c in self.core.on_result(msg, time.time_ns())]

    def on_tick(self, now_ns: int) -> Outputs:
        if not self.started:
            return ()
        return [(self._out, c) for c in self.core.tick(now_ns)]

    def status(self) -> tuple[str, str]:
        c = self.core
        if not self.started:
            return "ok", "waiting for the cell to be ready"
        return "ok", f"{c.done_parts} parts assembled, {c.moves_sent} moves, {c.rejected} rejected"
