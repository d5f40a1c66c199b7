"""Recorder node: every sample on the recorded keys into the MCAP file."""

from __future__ import annotations

import dataclasses
import time

from bus import BaseBus, RawSample, cell_prefix
from bus.mcap_writer import ChannelLimitError, McapRecorder, describe_metadata
from services.recorder.core import RecorderSettings, free_path
from services.runtime.node import Node, Outputs, ServiceContext

__all__ = ["RecorderNode"]


class RecorderNode(Node):
    """Subscribes raw to the configured keys and writes them as they arrive."""

    tick_period_s = 0.1

    def __init__(self, ctx: ServiceContext, bus: BaseBus) -> None:
        settings: RecorderSettings = ctx.settings
        # The recorder must not lose data to a shallow inbox.
        ctx = dataclasses.replace(ctx, queue_depth=settings.queue_depth)
        super().__init__(ctx, bus)
        self.settings = settings
        self.keys = settings.keys or (f"{cell_prefix(ctx.cell_id)}/**",)
        self.out_path = free_path(ctx.resolve(settings.out), settings.overwrite)
        self.recorder = McapRecorder(
            self.out_path,
            flush_period_s=settings.flush_period_s,
            compression=settings.compression,
            metadata=describe_metadata(
                {
                    "cell": ctx.cell_id,
                    "keys": list(self.keys),
                    "recorder": ctx.instance,
                    "host": ctx.host,
                    "start_ns": time.time_ns(),
                }
            ),
        )
        self.log.info("recording", extra={"out": str(self.out_path), "keys": list(self.keys)})

    def raw_inputs(self) -> tuple[str, ...]:
        return self.keys

    def on_raw(self, sample: RawSample) -> Outputs:
        try:
            self.recorder.write(sample)
        except ChannelLimitError as exc:
            self.bus.rejects.reject(sample.key, exc.problem)
        self.recorder.maybe_flush(time.time_ns())
        return ()

    def on_tick(self, now_ns: int) -> Outputs:
        self.recorder.maybe_flush(now_ns)
        return ()

    def close(self) -> None:
        self.recorder.close()
        self.log.info(
            "recording closed",
            extra={"out": str(self.out_path), "messages": self.recorder.messages_written},
        )
